# make demo: build and run the validation scenario; make test: every test, Rust and Python.
# Works on a fresh clone with python3, cargo and gcc; builds only what changed.

VENV := .venv
PYTHON := $(VENV)/bin/python
# The project's runtime and test dependencies, read from pyproject.toml (one list only);
# `make lock` resolves them into requirements.lock, which is what .venv gets.
DEPENDENCIES = $(shell python3 -c 'import shlex, tomllib; p = tomllib.load(open("pyproject.toml", "rb"))["project"]; print(shlex.join(p["dependencies"] + p["optional-dependencies"]["dev"]))')
# The extension's Rust sources and manifests: it is rebuilt when any of them changes (the
# robot runtime, forage-robot, is not part of it).
EXTENSION_CRATES := crates/forage-py crates/forage-sim crates/forage-core crates/forage-mote crates/forage-hil
RUST_SOURCES := Cargo.toml $(wildcard Cargo.lock) $(shell find $(EXTENSION_CRATES) -name "*.rs" -o -name Cargo.toml 2>/dev/null)

# rustup installs cargo there; a non-login shell may not have it on PATH.
export PATH := $(HOME)/.cargo/bin:$(PATH)

# Debian packages some tests need, a group per make target below; `make debian` installs
# every missing one with one apt-get (each `apt-get update` costs seconds on a fresh machine).
# The browser tests drive Debian's Chromium through Playwright (never `playwright install`,
# whose browser downloads are not available everywhere).
BROWSER_PACKAGES := chromium
# The foreign-client tests of the beacon protocol use libcoap's coap-client; Debian's
# libcoap3-bin installs it as coap-client-notls (and -gnutls, -openssl), not coap-client.
COAP_PACKAGES := libcoap3-bin
# The Slurm tests start a one-node cluster of Debian's slurm-wlm, with munge for its
# authentication, and stop it after them (tests/test_slurm.py).
SLURM_PACKAGES := slurm-wlm munge
# The motor board's firmware is built with Debian's gcc-avr and avr-libc and tested in
# simavr (libsimavr-dev) by crates/forage-robot/tests/firmware_in_simavr.rs.
AVR_PACKAGES := gcc-avr avr-libc binutils-avr simavr libsimavr-dev
# The robot's camera finds the beacons' AprilTags with Debian's libapriltag
# (crates/forage-robot/src/camera.rs, through the shim in crates/forage-robot/native); its
# V4L2 capture (the v4l crate) has bindings that bindgen generates, with libclang.
APRILTAG_PACKAGES := libapriltag-dev libclang-dev

# Install the Debian packages among $(1) that are not installed yet, if any.
define apt_install
	@missing=""; for package in $(1); do \
	  dpkg-query -W -f='$${db:Status-Status}' $$package 2>/dev/null | grep -qx installed || missing="$$missing $$package"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "apt-get install$$missing"; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $$missing; \
	fi
endef

.PHONY: .venv build demo test clean debian chromium coap-client slurm avr firmware apriltag robot lock

.venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml requirements.lock
	python3 -m venv $(VENV)
	$(PYTHON) -m pip install -q -U pip
	$(PYTHON) -m pip install -q -r requirements.lock
	touch $@

# Resolve pyproject.toml's dependencies afresh (newest versions) and pin them all.
lock:
	rm -rf .lock-venv
	python3 -m venv .lock-venv
	.lock-venv/bin/python -m pip install -q -U pip
	.lock-venv/bin/python -m pip install -q maturin $(DEPENDENCIES)
	{ head -n 2 requirements.lock; .lock-venv/bin/python -m pip freeze; } > requirements.lock.new
	mv requirements.lock.new requirements.lock
	rm -rf .lock-venv

# The package's bytecode, compiled ahead: where PYTHONDONTWRITEBYTECODE is set (containers,
# CI), Python would compile every module from source at each command, a fifth of start-up.
build: $(VENV)/.built
	$(VENV)/bin/python -m compileall -q python/beaconforage

# maturin develop installs the package editable: Python edits need no rebuild.
#
# The extension is optimised by profile: built instrumented (in $(PGO)), it runs the short
# runs of PGO_TRAINING, a few seconds of the paper's experiments, and is built again with
# the branch and call counts they left. Every result is the same: the counts only guide
# where code is laid out and inlined (benches/RESULTS.md has what it gains). Every crate
# of the second build reads the counts, so after a change to the extension's Rust both
# builds run again and the second compiles everything. `--cfg profile_optimised` tells
# `beaconforage bench` which build it times. llvm-profdata comes with rustup's
# llvm-tools; where they cannot be had, the extension is built once without counts, with
# a warning.
PGO := target/pgo
PGO_TRAINING := "defaults --seed 3 --steps 9600" \
	"defaults --seed 3 --steps 9600 --set p_occlude=0.7" \
	"defaults --seed 2 --steps 9600 --set p_occlude=0.9 --set p_remove=0.5 --set p_optimize=0.5" \
	"defaults --seed 5 --steps 9600 --set p_occlude=0.3 --set p_unreliable=0.25" \
	"validation --seed 1 --robots 64"
MATURIN := VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/maturin develop --release --quiet
$(VENV)/.built: $(VENV)/.installed $(RUST_SOURCES)
	@profdata="$$(rustc --print sysroot)/lib/rustlib/$$(rustc -vV | sed -n 's/^host: //p')/bin/llvm-profdata"; \
	if [ ! -x "$$profdata" ]; then \
	  echo "rustup component add llvm-tools (llvm-profdata, for the profile-guided build)"; \
	  rustup component add llvm-tools >/dev/null 2>&1 || true; \
	fi; \
	if [ -x "$$profdata" ]; then \
	  set -e; rm -rf $(PGO)/counts; \
	  echo "building the extension instrumented, to count its branches"; \
	  CARGO_TARGET_DIR=$(PGO)/instrumented RUSTFLAGS="-Cprofile-generate=$(abspath $(PGO)/counts)" $(MATURIN); \
	  { (for run in $(PGO_TRAINING); do $(VENV)/bin/beaconforage run $$run > /dev/null || exit 1; done) && \
	    "$$profdata" merge -o $(PGO)/counts.profdata $(PGO)/counts && \
	    echo "building the extension optimised by the counts" && \
	    CARGO_TARGET_DIR=$(PGO)/optimised \
	      RUSTFLAGS="-Cprofile-use=$(abspath $(PGO)/counts.profdata) --cfg profile_optimised" $(MATURIN); } || \
	  { echo "error: the profile-guided build failed; the instrumented extension is still installed: make build again" >&2; exit 1; }; \
	else \
	  echo "warning: no llvm-profdata (rustup component add llvm-tools): the extension is built without profile-guided optimisation" >&2; \
	  $(MATURIN); \
	fi
	touch $@

demo: build
	$(VENV)/bin/beaconforage run scenarios/validation.toml --robots 8 --seed 1

debian:
	$(call apt_install,$(BROWSER_PACKAGES) $(COAP_PACKAGES) $(SLURM_PACKAGES) $(AVR_PACKAGES) $(APRILTAG_PACKAGES))

chromium:
	$(call apt_install,$(BROWSER_PACKAGES))

coap-client:
	$(call apt_install,$(COAP_PACKAGES))

slurm:
	$(call apt_install,$(SLURM_PACKAGES))

avr:
	$(call apt_install,$(AVR_PACKAGES))

firmware: avr
	$(MAKE) -C firmware

apriltag:
	$(call apt_install,$(APRILTAG_PACKAGES))

# The robot runtime, `forage-robot`, that `beaconforage robot` runs (docs/robot.md).
robot: apriltag
	cargo build --release -p forage-robot --bin forage-robot

# BEACONFORAGE_REQUIRE_CORE: tests that need the extension (or Chromium, or coap-client) fail
# instead of skipping.
test: debian build firmware robot
	cargo clippy --release --workspace --all-targets --features forage-mote/host -- -D warnings
	cargo test --release -p forage-core -p forage-sim -p forage-mote -p forage-hil -p forage-robot --features forage-mote/host
	$(VENV)/bin/ruff check python tests
	$(PYTHON) -m mypy.stubtest beaconforage._core
	BEACONFORAGE_REQUIRE_CORE=1 $(PYTHON) -m pytest -q

clean:
	rm -rf $(VENV) target python/beaconforage/_core*.so .pytest_cache firmware/build
	find python tests -name __pycache__ -type d -prune -exec rm -rf {} +
