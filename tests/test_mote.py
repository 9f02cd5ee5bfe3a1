"""`beaconforage mote serve` as a firmware author's foreign client meets it: libcoap's
`coap-client` reads a beacon and takes and releases its lock, per docs/protocol.md."""

from __future__ import annotations

import os
import random
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from conftest import REPO, assert_one_error_line, beaconforage

pytestmark = pytest.mark.core

# Debian's libcoap3-bin installs coap-client-notls (and -gnutls, -openssl); other
# packagings install coap-client. The Makefile installs Debian's.
COAP_CLIENT = shutil.which("coap-client") or shutil.which("coap-client-notls")
COUNT = 3
STATE_KEYS = {0, 1, 2, 3, 4, 5, 6, 9, 10, 12}  # section 3.4: always present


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


def _command() -> list[str]:
    script = Path(sys.executable).with_name("beaconforage")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from beaconforage.cli import main; sys.exit(main())"]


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


@pytest.fixture(scope="module")
def motes() -> Iterator[int]:
    """Three motes on a free port range for 20 s; yields mote 0's port. Stopping them with
    SIGINT (Ctrl-C) must end the command cleanly."""
    if COAP_CLIENT is None:
        if os.environ.get("BEACONFORAGE_REQUIRE_CORE") or os.environ.get("CI"):
            pytest.fail("coap-client is missing (make test installs Debian's libcoap3-bin)")
        pytest.skip("coap-client is not installed (Debian: libcoap3-bin)")
    base = _free_udp_ports(COUNT)
    command = [*_command(), "mote", "serve", "--count", str(COUNT), "--bind", f"127.0.0.1:{base}", "--seconds", "20"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    try:
        lines = _read_lines(process, COUNT + 1, timeout=30)
        expected = [f"beacon {i} at coap://127.0.0.1:{base + i}/b" for i in range(COUNT)]
        assert lines == [*expected, f"serving {COUNT} motes for 20 s"], (lines, process.poll())
        yield base
        assert process.poll() is None, "the motes stopped before their 20 s"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=10)
        assert process.returncode == 0, stderr
        assert stderr.decode().strip() == "motes stopped"
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=10)


def coap(*args: str | Path) -> subprocess.CompletedProcess[bytes]:
    """One coap-client request: gives up after 5 s (-B), killed after 15."""
    assert COAP_CLIENT is not None
    return subprocess.run([COAP_CLIENT, "-B", "5", *map(str, args)], capture_output=True, timeout=15, check=True)


def read_state(port: int, tmp_path: Path) -> dict[int, object]:
    import cbor2

    out = tmp_path / f"state-{port}-{time.monotonic_ns()}.cbor"
    done = coap("-m", "get", "-o", out, f"coap://127.0.0.1:{port}/b")
    assert out.exists(), f"no answer from 127.0.0.1:{port}: {done.stderr.decode()}"
    return cbor2.loads(out.read_bytes())


def test_coap_client_reads_a_beacons_state(motes: int, tmp_path: Path) -> None:
    for beacon in range(COUNT):
        state = read_state(motes + beacon, tmp_path)
        assert STATE_KEYS <= set(state), state
        assert (state[0], state[1], state[2]) == (beacon, min(beacon, 2), 1), "id, kind (nest, food, regular), deployed"
        assert (state[3], state[4], state[5]) == (0.0, 0.0, 0.0)
        assert state[12] == 1125 and state[10] is False and 7 not in state


def test_coap_client_takes_and_releases_a_lock(motes: int, tmp_path: Path) -> None:
    import cbor2

    port = motes + 2
    lock = tmp_path / "lock.cbor"
    lock.write_bytes(cbor2.dumps({7: 7, 8: 60}))
    granted_file = tmp_path / "granted.cbor"
    coap("-m", "post", "-t", "60", "-f", lock, "-o", granted_file, f"coap://127.0.0.1:{port}/b/lock")
    granted = cbor2.loads(granted_file.read_bytes())
    assert granted[8] == 60 and granted[11] >= 1, granted
    state = read_state(port, tmp_path)
    assert (state[7], 0 < state[8] <= 60) == (7, True), "holder and lease left"

    # -e takes the payload on the command line, binary bytes percent-encoded.
    release = "".join(f"%{byte:02X}" for byte in cbor2.dumps({11: granted[11]}))
    coap("-m", "delete", "-t", "60", "-e", release, f"coap://127.0.0.1:{port}/b/lock")
    state = read_state(port, tmp_path)
    assert 7 not in state and 8 not in state, state
    assert state[6] == 2, "acquiring and releasing each raise the version"


def test_a_port_in_use_is_one_error_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        process = beaconforage("mote", "serve", "--count", "1", "--bind", f"127.0.0.1:{port}", "--seconds", "1")
    assert_one_error_line(process)
    assert f"127.0.0.1:{port}" in process.stderr and "in use" in process.stderr


def test_a_malformed_address_is_one_error_line() -> None:
    process = beaconforage("mote", "serve", "--bind", "localhost:x", "--seconds", "1")
    assert_one_error_line(process)


def test_coap_client_writes_pheromones_against_the_version_it_read(motes: int, tmp_path: Path) -> None:
    import cbor2

    port = motes + 1
    version = read_state(port, tmp_path)[6]
    body = tmp_path / "body.cbor"
    body.write_bytes(cbor2.dumps({3: 0.5, 4: 0.25, 5: -2.0}))
    if_match = f"1,0x{version:016x}"  # option 1, If-Match: the ETag is the version, 8 bytes
    coap("-m", "put", "-O", if_match, "-t", "60", "-f", body, f"coap://127.0.0.1:{port}/b/ph")
    state = read_state(port, tmp_path)
    assert state[6] == version + 1 and 0.4 < state[3] <= 0.5 and state[5] < -1.5, state
    stale = coap("-m", "put", "-O", if_match, "-t", "60", "-f", body, f"coap://127.0.0.1:{port}/b/ph")
    assert stale.stderr.decode().startswith("4.12"), "coap-client exits 0 and prints an error code on stderr"
    assert read_state(port, tmp_path)[6] == version + 1, "a stale If-Match writes nothing"
