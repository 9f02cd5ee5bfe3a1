"""`beaconforage mote serve` as a firmware author's foreign client meets it: libcoap's
`coap-client` discovers the beacons by multicast, reads a beacon and takes and releases its
lock, and finds the fencing tokens of a restart above the last run's, per docs/protocol.md."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from conftest import MOTE_COUNT, STATE_KEYS, assert_one_error_line, beaconforage, serving

pytestmark = pytest.mark.core

# Debian's libcoap3-bin installs coap-client-notls (and -gnutls, -openssl); other
# packagings install coap-client. The Makefile installs Debian's.
COAP_CLIENT = shutil.which("coap-client") or shutil.which("coap-client-notls")


@pytest.fixture(scope="module")
def coap_client() -> None:
    """For tests that use coap-client, which must be installed."""
    if COAP_CLIENT is None:
        if os.environ.get("BEACONFORAGE_REQUIRE_CORE") or os.environ.get("CI"):
            pytest.fail("coap-client is missing (make test installs Debian's libcoap3-bin)")
        pytest.skip("coap-client is not installed (Debian: libcoap3-bin)")


@pytest.fixture(scope="module")
def motes(coap_client: None, motes: int) -> int:
    """conftest's motes, for tests that reach them through coap-client."""
    return motes


def coap(*args: str | Path, wait: int = 5) -> subprocess.CompletedProcess[bytes]:
    """One coap-client request: gives up after `wait` s (-B), killed after 15."""
    assert COAP_CLIENT is not None
    return subprocess.run([COAP_CLIENT, "-B", str(wait), *map(str, args)], capture_output=True, timeout=15, check=True)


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


def take_lock(port: int, tmp_path: Path) -> dict[int, int]:
    """Robot 7 locks the beacon at `port` for 60 ticks: the answer, `{11: fence, 8: lease}`."""
    import cbor2

    lock = tmp_path / "lock.cbor"
    lock.write_bytes(cbor2.dumps({7: 7, 8: 60}))
    granted = tmp_path / f"granted-{port}-{time.monotonic_ns()}.cbor"
    done = coap("-m", "post", "-t", "60", "-f", lock, "-o", granted, f"coap://127.0.0.1:{port}/b/lock")
    assert granted.exists(), f"no lock from 127.0.0.1:{port}: {done.stderr.decode()}"
    return cbor2.loads(granted.read_bytes())


def test_coap_client_takes_and_releases_a_lock(motes: int, tmp_path: Path) -> None:
    import cbor2

    port = motes + 2
    granted = take_lock(port, tmp_path)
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


def test_coap_client_discovers_and_reads_every_beacon_by_multicast(motes: int, group: str, tmp_path: Path) -> None:
    import cbor2

    # -a 127.0.0.1 sends from loopback (see conftest's `group`); -w ends each answer with a
    # newline, -v 7 logs the address of each. The answers come within the 0.5 s leisure.
    done = coap("-a", "127.0.0.1", "-N", "-w", "-v", "7", f"coap://{group}/.well-known/core?rt=forage.beacon", wait=1)
    log = done.stdout.decode()
    answered = re.findall(r"<-> (\S+) UDP : received", log)
    assert sorted(answered) == sorted(f"127.0.0.1:{motes + i}" for i in range(MOTE_COUNT)), log
    assert log.count('</b>;rt="forage.beacon";ct=60\n') == MOTE_COUNT, log

    states = tmp_path / "states.cbor"
    coap("-a", "127.0.0.1", "-N", "-o", states, f"coap://{group}/b", wait=1)
    with states.open("rb") as answers:  # one CBOR map after another (a CBOR sequence, RFC 8742)
        decoder = cbor2.CBORDecoder(answers)
        ids = [decoder.decode()[0] for _ in range(MOTE_COUNT)]
        assert answers.read() == b"", "one answer from each beacon"
    assert sorted(ids) == list(range(MOTE_COUNT))


def test_fencing_tokens_of_a_restart_with_its_state_file_are_above_the_last_run_s(coap_client: None, tmp_path: Path) -> None:
    state = tmp_path / "epoch"
    fences = []
    for epoch in (1, 2):  # a missing file holds epoch 0
        with serving(1, "--state", state, tokens=f"fencing tokens from {epoch << 32 | 1} (epoch {epoch}, kept in {state})") as port:
            fences.append(take_lock(port, tmp_path)[11])
        assert state.read_text() == f"{epoch}\n"
    assert fences == [1 << 32 | 1, 2 << 32 | 1], "each run's first token is above every token of the run before"


def test_a_state_file_that_holds_no_epoch_is_one_error_line(tmp_path: Path) -> None:
    state = tmp_path / "epoch"
    state.write_text("three\n")
    process = beaconforage("mote", "serve", "--bind", "127.0.0.1:0", "--no-group", "--state", state, "--seconds", "0")
    assert_one_error_line(process, f'error: state file {state}: holds "three", not an epoch (a whole number from 0 to 4294967295)')
    assert state.read_text() == "three\n", "a bad state file is left as it was"


def test_mote_serve_names_its_multicast_group_or_its_absence() -> None:
    for options, line in (
        ((), "multicast group 224.0.1.187:5683 joined on 127.0.0.1"),
        (("--no-group",), "no multicast group: reach the motes by unicast"),
    ):
        process = beaconforage("mote", "serve", "--bind", "127.0.0.1:0", *options, "--seconds", "0")
        assert process.returncode == 0, process.stderr
        assert process.stdout.splitlines()[1] == line, process.stdout


def test_a_group_that_is_not_multicast_is_one_error_line() -> None:
    process = beaconforage("mote", "serve", "--bind", "127.0.0.1:0", "--group", "127.0.0.1:5683", "--seconds", "0")
    assert_one_error_line(process, "error: the group 127.0.0.1:5683 is not a multicast address")
