"""`beaconforage mote conform`: the conformance test for motes passes against our own host,
and fails, in the section whose rule is broken, against a mote that breaks one."""

from __future__ import annotations

import re
import selectors
import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from beaconforage.conform import mac_input, sign
from conftest import assert_one_error_line, beaconforage, loopback_multicast_missing, serving

pytestmark = pytest.mark.core

SECTIONS = ["2", "3", "3.3", "3.4", "3.5", "3.6", "3.7", "3.8", "3.7, 3.9", "3.9", "3.10", "5", "9"]


def verdicts(stdout: str) -> dict[str, str]:
    """Section number -> PASS or FAIL, from the command's output."""
    found = {}
    for line in stdout.splitlines():
        match = re.match(r"(PASS|FAIL)  (\S+(?:, \S+)?)\s{2,}", line)
        if match:
            found[match.group(2).strip()] = match.group(1)
    return found


def test_the_tag_of_section_9_6_example() -> None:
    request = bytes.fromhex("410212347ab162046c6f636b113cffa2070708183c")
    assert mac_input(request).hex() == "410212347a0006000b000162000b00046c6f636b000c00013ca2070708183c"
    signed = sign(request, bytes(range(32)))
    assert signed.hex() == "410212347ab162046c6f636b113ce8fcd0b74a150d6757c3faffa2070708183c"


def test_our_host_conforms_with_multicast() -> None:
    missing = loopback_multicast_missing()
    if missing is not None:
        pytest.skip(missing)
    with serving(1) as port:
        result = beaconforage("mote", "conform", f"coap://127.0.0.1:{port}", "--group", f"224.0.1.187:{port + 1}")
    assert result.returncode == 0, result.stdout + result.stderr
    assert verdicts(result.stdout) == dict.fromkeys([*SECTIONS, "4"], "PASS"), result.stdout
    assert result.stdout.rstrip().endswith("14 sections: 14 passed, 0 failed")


def test_our_keyed_host_conforms_with_open_and_closed_reads(tmp_path: Path) -> None:
    key = tmp_path / "swarm.key"
    key.write_text(bytes(range(32)).hex() + "\n")
    key.chmod(0o600)
    with serving(1, "--key-file", key, guard=f"; swarm key from {key}, reads open") as port:
        result = beaconforage("mote", "conform", f"coap://127.0.0.1:{port}", "--key-file", key)
        unkeyed = beaconforage("mote", "conform", f"coap://127.0.0.1:{port}")
    assert result.returncode == 0, result.stdout + result.stderr
    assert verdicts(result.stdout) == dict.fromkeys(SECTIONS, "PASS")
    assert_one_error_line(unkeyed, f"error: coap://127.0.0.1:{port}: the mote wants a swarm-key tag on writes: give --key-file")
    with serving(1, "--key-file", key, "--closed-reads", guard=f"; swarm key from {key}, reads closed") as port:
        closed = beaconforage("mote", "conform", f"coap://127.0.0.1:{port}", "--key-file", key, "--closed-reads")
    assert closed.returncode == 0, closed.stdout + closed.stderr
    assert verdicts(closed.stdout) == dict.fromkeys(SECTIONS, "PASS")


@contextmanager
def relay(port: int, to_mote: Callable[[bytes], bytes], to_robot: Callable[[bytes], bytes]) -> Iterator[int]:
    """A UDP relay in front of the mote on `port` that changes what passes through it, so
    that the mote behind it breaks a rule; yields the relay's port."""
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(("127.0.0.1", 0))
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.connect(("127.0.0.1", port))
    stop = threading.Event()
    robot: list[tuple[str, int]] = []

    def serve() -> None:
        with selectors.DefaultSelector() as selector:
            selector.register(front, selectors.EVENT_READ)
            selector.register(back, selectors.EVENT_READ)
            while not stop.is_set():
                for key, _ in selector.select(0.05):
                    if key.fileobj is front:
                        data, sender = front.recvfrom(2048)
                        robot[:] = [sender]
                        back.send(to_mote(data))
                    elif robot:
                        front.sendto(to_robot(back.recv(2048)), robot[0])

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield front.getsockname()[1]
    finally:
        stop.set()
        thread.join(5)
        front.close()
        back.close()


def test_a_mote_that_applies_duplicates_again_fails_section_5() -> None:
    # The relay gives every datagram a fresh message id, and the answers theirs back: the
    # mote behind it takes each retransmission and double send for a new request.
    originals: dict[bytes, bytes] = {}
    counter = iter(range(1, 1 << 30))

    def fresh_id(data: bytes) -> bytes:
        if len(data) < 4:
            return data
        new = (next(counter) % 0x10000).to_bytes(2, "big")
        originals[new] = data[2:4]
        return data[:2] + new + data[4:]

    def original_id(data: bytes) -> bytes:
        return data[:2] + originals.get(data[2:4], data[2:4]) + data[4:]

    with serving(1) as port, relay(port, fresh_id, original_id) as front:
        result = beaconforage("mote", "conform", f"coap://127.0.0.1:{front}")
    assert result.returncode == 1, result.stdout + result.stderr
    assert verdicts(result.stdout) == {section: "FAIL" if section == "5" else "PASS" for section in SECTIONS}, result.stdout
    assert "the first answer again, byte for byte, to its duplicate" in result.stdout
    assert result.stdout.rstrip().endswith("13 sections: 12 passed, 1 failed")


def test_a_mote_that_says_changed_for_an_offer_that_beat_nothing_fails_section_3_10() -> None:
    def valid_as_changed(data: bytes) -> bytes:
        return data[:1] + b"\x44" + data[2:] if len(data) > 1 and data[1] == 0x43 else data  # 2.03 -> 2.04

    with serving(1) as port, relay(port, lambda data: data, valid_as_changed) as front:
        result = beaconforage("mote", "conform", f"coap://127.0.0.1:{front}")
    assert result.returncode == 1
    assert verdicts(result.stdout) == {s: "FAIL" if s == "3.10" else "PASS" for s in SECTIONS}, result.stdout
    assert "expected 2.03 Valid for POST /b/offer of half the beacon's own values, got 2.04" in result.stdout


def test_a_mote_that_answers_a_held_lock_with_5_03_fails_the_lock_sections() -> None:
    def conflict_as_unavailable(data: bytes) -> bytes:
        return data[:1] + b"\xa3" + data[2:] if len(data) > 1 and data[1] == 0x89 else data  # 4.09 -> 5.03

    with serving(1) as port, relay(port, lambda data: data, conflict_as_unavailable) as front:
        result = beaconforage("mote", "conform", f"coap://127.0.0.1:{front}")
    assert result.returncode == 1
    failing = {"3.7", "3.7, 3.9"}
    assert verdicts(result.stdout) == {s: "FAIL" if s in failing else "PASS" for s in SECTIONS}, result.stdout
    assert "expected 4.09 Conflict for another robot's lock request, got 5.03" in result.stdout


@pytest.mark.parametrize(
    "args, expected",
    [
        (["http://127.0.0.1"], "error: http://127.0.0.1: not a mote's address (coap://HOST[:PORT], e.g. coap://127.0.0.1:5683)"),
        (["coap://127.0.0.1:1", "--timeout", "0.1"], "error: coap://127.0.0.1:1: no answer to GET /b within 0.4 s"),
        (["coap://127.0.0.1", "--closed-reads"], "error: --closed-reads needs --key-file: only a key can close reads"),
        (["coap://127.0.0.1", "--group", "10.0.0.1:5683"], "error: --group 10.0.0.1:5683: a multicast ADDR:PORT, e.g. 224.0.1.187:5683"),
    ],
)
def test_conform_mistakes_print_one_error_line(args: list[str], expected: str) -> None:
    assert_one_error_line(beaconforage("mote", "conform", *args), expected)
