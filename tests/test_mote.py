"""`beaconforage mote serve` as a firmware author's foreign client meets it: libcoap's
`coap-client` reads a beacon and takes and releases its lock, per docs/protocol.md."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from conftest import MOTE_COUNT, STATE_KEYS, assert_one_error_line, beaconforage

pytestmark = pytest.mark.core

# Debian's libcoap3-bin installs coap-client-notls (and -gnutls, -openssl); other
# packagings install coap-client. The Makefile installs Debian's.
COAP_CLIENT = shutil.which("coap-client") or shutil.which("coap-client-notls")


@pytest.fixture(scope="module")
def motes(motes: int) -> int:
    """conftest's motes, for tests that reach them through coap-client, which must be installed."""
    if COAP_CLIENT is None:
        if os.environ.get("BEACONFORAGE_REQUIRE_CORE") or os.environ.get("CI"):
            pytest.fail("coap-client is missing (make test installs Debian's libcoap3-bin)")
        pytest.skip("coap-client is not installed (Debian: libcoap3-bin)")
    return motes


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
    for beacon in range(MOTE_COUNT):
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
