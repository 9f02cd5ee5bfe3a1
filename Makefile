# make demo: build and run the validation scenario; make test: every test, Rust and Python.
# Works on a fresh clone with python3, cargo and gcc; builds only what changed.

VENV := .venv
PYTHON := $(VENV)/bin/python
# The project's runtime and test dependencies, read from pyproject.toml (one list only);
# `make lock` resolves them into requirements.lock, which is what .venv gets.
DEPENDENCIES = $(shell python3 -c 'import shlex, tomllib; p = tomllib.load(open("pyproject.toml", "rb"))["project"]; print(shlex.join(p["dependencies"] + p["optional-dependencies"]["dev"]))')
# Rust sources and manifests: the extension is rebuilt when any of them changes.
RUST_SOURCES := Cargo.toml $(wildcard Cargo.lock) $(shell find crates -name "*.rs" -o -name Cargo.toml 2>/dev/null)

# rustup installs cargo there; a non-login shell may not have it on PATH.
export PATH := $(HOME)/.cargo/bin:$(PATH)

# The browser tests drive Debian's Chromium through Playwright (never `playwright install`,
# whose browser downloads are not available everywhere).
CHROMIUM := /usr/bin/chromium
# The foreign-client tests of the beacon protocol use libcoap's coap-client; Debian's
# libcoap3-bin installs it as coap-client-notls (and -gnutls, -openssl), not coap-client.
COAP_CLIENT := /usr/bin/coap-client-notls
# The Slurm tests start a one-node cluster of Debian's slurm-wlm, with munge for its
# authentication, and stop it after them (tests/test_slurm.py).
SLURMD := /usr/sbin/slurmd
# The motor board's firmware is built with Debian's gcc-avr and avr-libc and tested in
# simavr (libsimavr-dev) by crates/forage-robot/tests/firmware_in_simavr.rs.
AVR_GCC := /usr/bin/avr-gcc
SIMAVR_HEADER := /usr/include/simavr/sim_avr.h
# The robot's camera finds the beacons' AprilTags with Debian's libapriltag
# (crates/forage-robot/src/camera.rs, through the shim in crates/forage-robot/native).
APRILTAG_HEADER := /usr/include/apriltag/apriltag.h
# Its V4L2 capture (the v4l crate) has bindings that bindgen generates, with libclang.
LIBCLANG_DEV := /usr/share/doc/libclang-dev/copyright

.PHONY: .venv build demo test clean chromium coap-client slurm firmware apriltag robot lock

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

build: $(VENV)/.built

# maturin develop installs the package editable: Python edits need no rebuild.
$(VENV)/.built: $(VENV)/.installed $(RUST_SOURCES)
	VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/maturin develop --release --quiet
	touch $@

demo: build
	$(VENV)/bin/beaconforage run scenarios/validation.toml --robots 8 --seed 1

chromium: $(CHROMIUM)

$(CHROMIUM):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium

coap-client: $(COAP_CLIENT)

$(COAP_CLIENT):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q libcoap3-bin

slurm: $(SLURMD)

$(SLURMD):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge

firmware: $(AVR_GCC) $(SIMAVR_HEADER)
	$(MAKE) -C firmware

$(AVR_GCC) $(SIMAVR_HEADER):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q gcc-avr avr-libc binutils-avr simavr libsimavr-dev

apriltag: $(APRILTAG_HEADER) $(LIBCLANG_DEV)

$(APRILTAG_HEADER):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q libapriltag-dev

$(LIBCLANG_DEV):
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q libclang-dev

# The robot runtime, `forage-robot`, that `beaconforage robot` runs (docs/robot.md).
robot: apriltag
	cargo build --release -p forage-robot --bin forage-robot

# BEACONFORAGE_REQUIRE_CORE: tests that need the extension (or Chromium, or coap-client) fail
# instead of skipping.
test: build chromium coap-client slurm firmware robot
	cargo clippy --release --workspace --all-targets --features forage-mote/host -- -D warnings
	cargo test --release -p forage-core -p forage-sim -p forage-mote -p forage-hil -p forage-robot --features forage-mote/host
	$(VENV)/bin/ruff check python tests
	$(PYTHON) -m mypy.stubtest beaconforage._core
	BEACONFORAGE_REQUIRE_CORE=1 $(PYTHON) -m pytest -q

clean:
	rm -rf $(VENV) target python/beaconforage/_core*.so .pytest_cache firmware/build
	find python tests -name __pycache__ -type d -prune -exec rm -rf {} +
