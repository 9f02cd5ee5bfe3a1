"""Shared test helpers: the Rust extension's availability, the CLI as a subprocess, and
the motes of `beaconforage mote serve` for the foreign-client tests."""

from __future__ import annotations

import importlib
import os
import random
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = REPO / "scenarios"


@pytest.fixture(scope="session", autouse=True)
def _ctrl_c_reaches_the_commands() -> None:
    """Tests stop the commands they start with Ctrl-C (SIGINT). A test run started in the
    background, where the shell ignores SIGINT (`make test &`), would pass that on to every
    command, and Python keeps an inherited ignore; restore the default for them."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _core_import_error() -> str | None:
    try:
        importlib.import_module("beaconforage._core")
    except ImportError as error:
        return str(error)
    return None


CORE_IMPORT_ERROR = _core_import_error()


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked `core` skip without the extension, except under `make test` or CI."""
    if item.get_closest_marker("core") is None or CORE_IMPORT_ERROR is None:
        return
    if os.environ.get("BEACONFORAGE_REQUIRE_CORE") or os.environ.get("CI"):
        pytest.fail(f"beaconforage._core must be built for this test: {CORE_IMPORT_ERROR}")
    pytest.skip(
        f"the Rust extension beaconforage._core is not built (`make build`): {CORE_IMPORT_ERROR}"
    )


def command() -> list[str]:
    """The `beaconforage` command: the installed script, or the package on PYTHONPATH."""
    script = Path(sys.executable).with_name("beaconforage")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from beaconforage.cli import main; sys.exit(main())"]


def beaconforage(*args: str | Path, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    """Run the `beaconforage` command as a user would, capturing its output."""
    return subprocess.run(
        [*command(), *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
        check=False,
    )


CHROMIUM = Path("/usr/bin/chromium")

# Debian's Chromium, headless, with nothing that reaches out to the network by itself.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing (`make chromium` installs Debian's chromium)"
    try:
        importlib.import_module("playwright.sync_api")
    except ImportError as error:
        return f"the playwright package is missing (`make build` installs it): {error}"
    return None


class Viewer:
    """A `beaconforage view` process on 127.0.0.1 with a free port; `url` is its page."""

    def __init__(self, *args: str | Path) -> None:
        self.process = subprocess.Popen(
            [*command(), "view", *map(str, args), "--host", "127.0.0.1", "--port", "0", "--no-browser"],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None
        line = self.process.stdout.readline()  # the server prints its URL once it listens
        if "http://" not in line:
            self.process.kill()
            _, errors = self.process.communicate(timeout=10)
            raise AssertionError(f"the viewer did not start: {line!r} {errors}")
        self.url = line.split(" at ", 1)[1].split()[0]

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.communicate()


def assert_one_error_line(process: subprocess.CompletedProcess[str], expected: str | None = None) -> None:
    """A user's mistake: exit status 2, nothing on stdout, one `error: ...` line on stderr
    (exactly `expected` when given)."""
    assert process.returncode == 2, process.stderr
    assert process.stdout == ""
    lines = process.stderr.splitlines()
    assert len(lines) == 1, process.stderr
    assert lines[0].startswith("error: ")
    if expected is not None:
        assert lines[0] == expected


MOTE_COUNT = 3
STATE_KEYS = {0, 1, 2, 3, 4, 5, 6, 9, 10, 12}  # docs/protocol.md section 3.4: always present
ALL_COAP_NODES = "224.0.1.187"  # RFC 7252 section 12.8
TOKENS_WITHOUT_STATE = "fencing tokens start at 1 again at every start (no --state)"


def _free_udp_ports(count: int) -> int:
    """A base port with `count` consecutive free UDP ports on loopback (a bounded search)."""
    for _ in range(50):
        base = random.randrange(20000, 60000)
        sockets = []
        try:
            for port in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sockets.append(s)
                s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in sockets:
                s.close()
    raise RuntimeError("no free UDP port range on 127.0.0.1")


def _read_lines(process: subprocess.Popen[bytes], count: int, timeout: float) -> list[str]:
    """The first `count` lines of the process's stdout, waiting at most `timeout` s."""
    assert process.stdout is not None
    data = b""
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as selector:
        selector.register(process.stdout, selectors.EVENT_READ)
        while data.count(b"\n") < count:
            left = deadline - time.monotonic()
            if left <= 0 or not selector.select(left):
                break
            chunk = os.read(process.stdout.fileno(), 4096)
            if not chunk:
                break
            data += chunk
    return data.decode().splitlines()[:count]


def group_port(base: int, count: int = MOTE_COUNT) -> int:
    """The multicast group's port of `serving(count)` whose mote 0 is on `base`: the one
    after the motes'."""
    return base + count


@contextmanager
def serving(
    count: int, *options: str | Path, tokens: str = TOKENS_WITHOUT_STATE, guard: str = "", seconds: int = 600
) -> Iterator[int]:
    """`beaconforage mote serve` with `options`: `count` motes on a free port range for `seconds`
    (a bound only: the module fixture's motes serve a whole test module, which took more
    than 20 s on a slow host),
    their multicast group on loopback at `group_port`; yields mote 0's port. It must say
    `tokens` of the fencing tokens, and its "serving" line end in `guard`. Stopping the motes with SIGINT (Ctrl-C) must end the
    command cleanly."""
    base = _free_udp_ports(count + 1)
    group = f"{ALL_COAP_NODES}:{group_port(base, count)}"
    serve = [*command(), "mote", "serve", "--count", str(count), "--bind", f"127.0.0.1:{base}", "--group", group, "--seconds", str(seconds)]
    process = subprocess.Popen([*serve, *map(str, options)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    try:
        lines = _read_lines(process, count + 3, timeout=30)
        expected = [f"beacon {i} at coap://127.0.0.1:{base + i}/b" for i in range(count)]
        expected += [f"multicast group {group} joined on 127.0.0.1", tokens, f"serving {count} mote{'' if count == 1 else 's'} for {seconds} s{guard}"]
        assert lines == expected, (lines, process.poll())
        yield base
        assert process.poll() is None, f"the motes stopped before their {seconds} s"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=10)
        assert process.returncode == 0, stderr
        assert stderr.decode().strip() == "motes stopped"
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=10)


@pytest.fixture(scope="module")
def motes() -> Iterator[int]:
    """Three motes without a key, one set per test module; yields mote 0's port."""
    with serving(MOTE_COUNT) as base:
        yield base


def loopback_multicast_missing() -> str | None:
    """Why this machine does not deliver a multicast datagram on loopback (sent from
    127.0.0.1 to the group joined on 127.0.0.1), or None."""
    listener, sender = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    with listener, sender:
        try:
            listener.bind((ALL_COAP_NODES, 0))
            membership = socket.inet_aton(ALL_COAP_NODES) + socket.inet_aton("127.0.0.1")
            listener.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            listener.settimeout(2)
            sender.bind(("127.0.0.1", 0))
            sender.sendto(b"probe", listener.getsockname())
            listener.recv(16)
        except OSError as error:
            return f"this machine delivers no multicast on loopback ({ALL_COAP_NODES} joined on 127.0.0.1): {error!r}"
    return None


@pytest.fixture(scope="module")
def group(motes: int) -> str:
    """The motes' multicast group, "ADDR:PORT". A robot reaches it from a socket bound to
    127.0.0.1: the kernel sends a multicast from a bound address out of that address's
    interface, loopback, where the motes joined it; nothing leaves the machine."""
    missing = loopback_multicast_missing()
    if missing is not None:
        pytest.skip(missing)
    return f"{ALL_COAP_NODES}:{group_port(motes)}"
