"""`beaconforage mote serve` as a firmware author's foreign client meets it: libcoap's
`coap-client` discovers the beacons by multicast, reads a beacon and takes and releases its
lock, and finds the fencing tokens of a restart above the last run's, per docs/protocol.md;
with a swarm key, its unsigned requests are refused and a request Python signs is granted."""

from __future__ import annotations

import hmac
import os
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from conftest import MOTE_COUNT, REPO, STATE_KEYS, _read_lines, assert_one_error_line, beaconforage, command, serving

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
        assert set(state) >= STATE_KEYS, state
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


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        (["--bind", "localhost:x"], "--bind localhost:x: not an address like 127.0.0.1:5683"),
        (["--bind", "[127.0.0.1]:5683"], "--bind [127.0.0.1]:5683: not an address like 127.0.0.1:5683"),
        (["--bind", "127.0.0.1:70000"], "--bind 127.0.0.1:70000: not an address like 127.0.0.1:5683"),
        (["--group", "224.0.1.187:5683", "--no-group"], "--group and --no-group exclude each other"),
        (["--group", "[ff02::fd]:5683"], "--group [ff02::fd]:5683: not an IPv4 address like 224.0.1.187:5683"),
        (["--group", "224.0.1.187:x"], "--group 224.0.1.187:x: not an address like 224.0.1.187:5683"),
    ],
    ids=["host-name", "v4-in-brackets", "port-too-big", "group-and-no-group", "v6-group", "group-port"],
)
def test_a_malformed_address_is_one_error_line(options: list[str], expected: str) -> None:
    process = beaconforage("mote", "serve", *options, "--seconds", "1")
    assert_one_error_line(process, f"error: {expected}")


@pytest.mark.parametrize("seconds", ["1e20", "inf"])
def test_motes_asked_to_serve_longer_than_a_clock_holds_serve_until_stopped(seconds: str) -> None:
    serve = [*command(), "mote", "serve", "--count", "1", "--bind", "127.0.0.1:0", "--no-group", "--seconds", seconds]
    process = subprocess.Popen(serve, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    try:
        lines = _read_lines(process, 4, timeout=30)
        assert lines[-1:] == [f"serving 1 mote for {float(seconds):g} s"], (lines, process.poll())
        time.sleep(0.5)
        assert process.poll() is None, "the motes stopped at once"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=10)
        assert (process.returncode, stderr.decode().strip()) == (0, "motes stopped")
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=10)


@pytest.mark.core
@pytest.mark.parametrize("seconds", [float("nan"), -1.0])
def test_a_wait_that_is_no_time_is_refused_before_anything_is_bound(tmp_path: Path, seconds: float) -> None:
    from beaconforage._core import serve_motes

    called = []
    with pytest.raises(ValueError, match=r"^seconds = (NaN|-1): must be a number of at least 0$"):
        serve_motes(1, ("127.0.0.1", 0), lambda *args: called.append(args), seconds, state=tmp_path / "state")
    assert called == [], "ready was called"
    assert not (tmp_path / "state").exists(), "the epoch was written"


def test_a_bare_address_serves_on_the_coap_port_and_ipv6_joins_no_group() -> None:
    # The CoAP port itself may be taken on a busy machine: an error naming it is an answer too.
    process = beaconforage("mote", "serve", "--bind", "::1", "--seconds", "0")
    if process.returncode == 0:
        assert process.stdout.splitlines()[:2] == ["beacon 0 at coap://[::1]:5683/b", "no multicast group: reach the motes by unicast"]
    else:
        assert_one_error_line(process)
        assert "[::1]:5683" in process.stderr, process.stderr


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


# The swarm key of the tests below, as a key file holds it (docs/protocol.md section 9).
KEY = bytes(range(0x40, 0x60))
UNAUTHORIZED = "4.01 this beacon needs a swarm-key tag (option 65001)"


def _signed_lock(message_id: int, token: bytes, holder: int, lease: int) -> bytes:
    """A signed CON POST /b/lock, built from docs/protocol.md section 9 with Python's hmac
    alone: an implementation of the tag independent of the mote's."""
    import cbor2

    payload = cbor2.dumps({7: holder, 8: lease})
    header = bytes([0x40 | len(token), 0x02]) + message_id.to_bytes(2, "big")  # CON, POST
    options = [(11, b"b"), (11, b"lock"), (12, bytes([60]))]  # Uri-Path b, lock; Content-Format 60
    mac_input = header + token + len(payload).to_bytes(2, "big")
    mac_input += b"".join(n.to_bytes(2, "big") + len(v).to_bytes(2, "big") + v for n, v in options) + payload
    tag = hmac.new(KEY, mac_input, "sha256").digest()[:8]
    # RFC 7252 section 3.1: option deltas; 65001 - 12 takes the 2-byte extension (nibble 14, minus 269).
    wire = b"\xb1b" + b"\x04lock" + b"\x11\x3c" + b"\xe8" + (65001 - 12 - 269).to_bytes(2, "big") + tag
    return header + token + wire + b"\xff" + payload


def test_a_keyed_mote_reads_to_coap_client_but_refuses_its_unsigned_lock(coap_client: None, tmp_path: Path) -> None:
    import cbor2

    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(0o600)
    with serving(1, "--key-file", key_file, guard=f"; swarm key from {key_file}, reads open") as port:
        state = read_state(port, tmp_path)
        assert (state[0], state[6]) == (0, 0), "reads are open: coap-client gets the state"
        lock = tmp_path / "lock.cbor"
        lock.write_bytes(cbor2.dumps({7: 7, 8: 60}))
        refused = coap("-m", "post", "-t", "60", "-f", lock, f"coap://127.0.0.1:{port}/b/lock")
        assert refused.stderr.decode().strip() == UNAUTHORIZED, "coap-client prints the code and the diagnostic"
        state = read_state(port, tmp_path)
        assert 7 not in state and state[6] == 0, "the unsigned lock changed nothing"

        # The key the file holds is the one the mote checks: a request signed with it is granted.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as robot:
            robot.settimeout(5)
            robot.sendto(_signed_lock(0x1234, b"\x7a", holder=7, lease=60), ("127.0.0.1", port))
            reply = robot.recv(1280)
        assert reply[:5] == bytes([0x61, 0x41, 0x12, 0x34, 0x7A]), f"an ACK 2.01 Created, got {reply.hex(' ')}"
        granted = cbor2.loads(reply[reply.index(0xFF, 5) + 1 :])
        assert granted == {8: 60, 11: 1}, granted
        state = read_state(port, tmp_path)
        assert (state[7], state[6]) == (7, 1), "robot 7 holds the lock"


def test_a_mote_with_closed_reads_refuses_coap_clients_unsigned_read(coap_client: None, tmp_path: Path) -> None:
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex())
    key_file.chmod(0o600)
    guard = f"; swarm key from {key_file}, reads closed"
    with serving(1, "--key-file", key_file, "--closed-reads", guard=guard) as port:
        out = tmp_path / "state.cbor"
        refused = coap("-m", "get", "-o", out, f"coap://127.0.0.1:{port}/b")
        assert refused.stderr.decode().strip() == UNAUTHORIZED
        assert not out.exists(), "no state for an unsigned read"


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (None, "no such file"),
        ("abc\n", "must hold a swarm key as 64 hex digits (32 bytes), nothing else"),
        (KEY.hex()[:-1] + "g", "must hold a swarm key as 64 hex digits (32 bytes), nothing else"),
    ],
)
def test_a_bad_key_file_is_one_error_line_naming_it(tmp_path: Path, content: str | None, problem: str) -> None:
    key_file = tmp_path / "swarm.key"
    if content is not None:
        key_file.write_text(content)
    process = beaconforage("mote", "serve", "--key-file", key_file, "--seconds", "1")
    assert_one_error_line(process, f"error: --key-file {key_file}: {problem}")


def test_a_swarm_key_other_users_can_read_is_warned_of(tmp_path: Path) -> None:
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY.hex())
    key_file.chmod(0o644)
    process = beaconforage("mote", "serve", "--count", "1", "--bind", "127.0.0.1:0", "--key-file", key_file, "--seconds", "0.2")
    assert process.returncode == 0, process.stderr
    warning = f"warning: --key-file {key_file}: other users can read the swarm key (chmod 600 {key_file})"
    assert process.stderr.splitlines()[0] == warning


def test_closed_reads_without_a_key_is_one_error_line() -> None:
    process = beaconforage("mote", "serve", "--closed-reads", "--seconds", "1")
    assert_one_error_line(process, "error: --closed-reads needs --key-file: only a key can close reads")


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
