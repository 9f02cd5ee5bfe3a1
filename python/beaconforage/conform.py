"""A conformance test for beacon motes: does a mote of anyone's making speak
docs/protocol.md? `beaconforage mote conform coap://ADDRESS` runs it.

It talks to the mote over UDP from one socket, builds and parses every datagram with
aiocoap's message codec and every payload with cbor2, libraries this project did not
write, so that it checks the protocol document rather than our own implementation of
it. Each section of the document is one group of checks; a group passes when all its
checks do, and stops at the first that does not, saying what was expected and what came.

It changes the mote's state (pheromones, status, lock) and puts back the status it
found: run it on a mote set aside for testing, not on one in a swarm at work.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import hmac
import random
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["Outcome", "Suite", "conform", "mac_input", "sign"]

TAG_OPTION = 65001
"""The swarm-key tag's option (section 9.1)."""
CBOR = 60
CODE_NAMES = {
    "2.01": "Created", "2.02": "Deleted", "2.03": "Valid", "2.04": "Changed", "2.05": "Content", "4.00": "Bad Request",
    "4.01": "Unauthorized", "4.02": "Bad Option", "4.04": "Not Found", "4.05": "Method Not Allowed",
    "4.09": "Conflict", "4.12": "Precondition Failed", "4.15": "Unsupported Content-Format",
}
"""The response codes of section 7, by the names it gives them."""
ROBOT_A, ROBOT_B = 4_000_001, 4_000_002
"""The robot ids the suite locks with: far from any swarm's."""


class NotConforming(Exception):
    """One check failed: what was expected and what came."""


@dataclasses.dataclass(frozen=True)
class Outcome:
    """A section's result: `failure` is None when every check passed."""

    section: str
    title: str
    checks: int
    failure: str | None

    @property
    def passed(self) -> bool:
        return self.failure is None


def mac_input(datagram: bytes) -> bytes:
    """The MAC input of a request (section 9.2), from the datagram as aiocoap parses it:
    header byte, code, message id, token, payload length, every option but the tag by
    ascending number (in message order within a number), then the payload."""
    from aiocoap import Message

    message = Message.decode(datagram)
    parts = [datagram[:4], message.token, len(message.payload).to_bytes(2, "big")]
    for option in message.opt.option_list():  # sorted by number, stable within one
        if int(option.number) != TAG_OPTION:
            value = option.encode()
            parts += [int(option.number).to_bytes(2, "big"), len(value).to_bytes(2, "big"), value]
    return b"".join(parts) + message.payload


def sign(datagram: bytes, key: bytes) -> bytes:
    """The request with its swarm-key tag added (section 9.1): HMAC-SHA-256's first 8 bytes."""
    message = _outgoing(datagram)
    _option(message, TAG_OPTION, hmac.new(key, mac_input(datagram), hashlib.sha256).digest()[:8])
    return message.encode()


def _outgoing(datagram: bytes) -> Any:
    """A datagram as a message to send again, changed (aiocoap encodes only those)."""
    from aiocoap import Message

    parsed = Message.decode(datagram)
    message = Message(code=parsed.code, payload=parsed.payload)
    message.mtype, message.mid, message.token = parsed.mtype, parsed.mid, parsed.token
    for option in parsed.opt.option_list():
        message.opt.add_option(option)
    return message


@dataclasses.dataclass
class Reply:
    """An answer as it came: its bytes and aiocoap's reading of them."""

    raw: bytes
    message: Any

    @property
    def code(self) -> str:
        """The code as section 7 names it (`4.09 Conflict`); other codes as aiocoap does."""
        number = f"{int(self.message.code) >> 5}.{int(self.message.code) & 31:02d}"
        return f"{number} {CODE_NAMES[number]}" if number in CODE_NAMES else str(self.message.code)

    @property
    def payload(self) -> Any:
        import cbor2

        return cbor2.loads(self.message.payload)

    @property
    def etag(self) -> bytes | None:
        tags = self.message.opt.etags
        return tags[0] if tags else None


class Suite:
    """The checks, run against the mote at `host`:`port` from one UDP socket.

    Args:
        host, port: The mote's unicast address.
        key: The swarm key (32 bytes), if the mote has one: the suite signs every request.
        open_reads: Whether the mote serves unsigned reads (with a key).
        group: The multicast group (`(address, port)`) the mote answers discovery on, or None.
        timeout: Seconds to wait for an answer before retransmitting (three times), and,
            a quarter of it, for the silence a dropped datagram should give.
    """

    def __init__(
        self,
        host: str,
        port: int,
        key: bytes | None = None,
        open_reads: bool = True,
        group: tuple[str, int] | None = None,
        timeout: float = 2.0,
    ) -> None:
        self.address = (socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][4][0], port)
        self.key, self.open_reads, self.group, self.timeout = key, open_reads, group, timeout
        family = socket.AF_INET6 if ":" in self.address[0] else socket.AF_INET
        self.socket = socket.socket(family, socket.SOCK_DGRAM)
        self.socket.bind(("::" if family == socket.AF_INET6 else "0.0.0.0", 0))
        self.socket.connect(self.address)  # answers from anyone else are not the mote's
        self._mid = random.randrange(0x10000)
        self._checks = 0

    def close(self) -> None:
        self.socket.close()

    # --- building and exchanging datagrams ---------------------------------------------

    def datagram(
        self,
        code: Any,
        path: str = "b",
        payload: Any = None,
        *,
        con: bool = True,
        options: Callable[[Any], None] | None = None,
        signed: bool | None = None,
        raw_payload: bytes | None = None,
    ) -> bytes:
        """A request with a new message id and token; signed when the suite has a key
        (unless `signed` says otherwise)."""
        import cbor2
        from aiocoap import CON, NON, Message

        message = Message(code=code, uri_path=tuple(part for part in path.split("/") if part))
        message.mtype = CON if con else NON
        self._mid = (self._mid + 1) % 0x10000
        message.mid = self._mid
        message.token = random.randbytes(4)
        if payload is not None or raw_payload is not None:
            message.payload = raw_payload if raw_payload is not None else cbor2.dumps(payload)
            message.opt.content_format = CBOR
        if options is not None:
            options(message)
        datagram = message.encode()
        if signed if signed is not None else self.key is not None:
            assert self.key is not None
            datagram = sign(datagram, self.key)
        return datagram

    def send(self, datagram: bytes) -> Reply | None:
        """Send `datagram` (retransmitted after `timeout`, three times, as a CON would be)
        and return the answer that matches its message id and token, or None."""
        from aiocoap import Message

        sent = Message.decode(datagram) if len(datagram) >= 4 and datagram[0] >> 6 == 1 else None
        for _ in range(4):
            self.socket.send(datagram)
            deadline = time.monotonic() + self.timeout
            while (left := deadline - time.monotonic()) > 0:
                self.socket.settimeout(left)
                try:
                    raw = self.socket.recv(2048)
                except (TimeoutError, ConnectionRefusedError):
                    continue
                reply = Reply(raw, Message.decode(raw))
                if sent is None or self._answers(sent, reply.message):
                    return reply
        return None

    def silent(self, datagram: bytes, source: socket.socket | None = None, wait: float | None = None) -> Reply | None:
        """Send `datagram` once and return whatever comes back within `wait` (None: a
        quarter of the timeout), for checks that the mote drops it."""
        from aiocoap import Message

        out = source or self.socket
        out.setblocking(False)  # late answers to earlier requests are not this one's
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
            while out.recv(2048):
                pass
        if source is None:
            out.send(datagram)
        else:
            assert self.group is not None
            out.sendto(datagram, self.group)
        # A datagram that parses as a request is answered by its message id or its token;
        # one that does not (garbage) by anything.
        sent = Message.decode(datagram) if len(datagram) >= 4 and datagram[0] >> 6 == 1 else None
        deadline = time.monotonic() + (self.timeout / 4 if wait is None else wait)
        while (left := deadline - time.monotonic()) > 0:
            out.settimeout(left)
            try:
                raw = out.recv(2048)
            except (TimeoutError, ConnectionRefusedError):
                continue
            reply = Reply(raw, Message.decode(raw))
            if sent is None or reply.message.mid == sent.mid or reply.message.token == sent.token:
                return reply
        return None

    @staticmethod
    def _answers(request: Any, response: Any) -> bool:
        from aiocoap import ACK, CON, RST

        if request.mtype == CON:
            return response.mtype in (ACK, RST) and response.mid == request.mid and response.token == request.token
        return response.token == request.token

    def exchange(self, *args: Any, **kwargs: Any) -> Reply:
        """`datagram(...)` sent and answered; no answer fails the check."""
        datagram = self.datagram(*args, **kwargs)
        reply = self.send(datagram)
        self.check(reply is not None, f"an answer to {_describe(datagram)}", "none")
        assert reply is not None
        return reply

    # --- checks ---------------------------------------------------------------------------

    def check(self, holds: bool, expected: str, got: Any) -> None:
        self._checks += 1
        if not holds:
            raise NotConforming(f"expected {expected}, got {got}")

    def code(self, reply: Reply, expected: str, what: str) -> None:
        self.check(reply.code == expected, f"{expected} for {what}", reply.code)

    def state(self) -> tuple[dict[int, Any], bytes]:
        """`GET /b`'s map and ETag."""
        reply = self.exchange(_code("GET"), signed=self._read_signing)
        self.code(reply, "2.05 Content", "GET /b")
        etag = reply.etag
        self.check(etag is not None, "an ETag on GET /b", "none")
        assert etag is not None
        return reply.payload, etag

    def run(self) -> Iterator[Outcome]:
        """Every section's outcome, in the document's order."""
        sections: list[tuple[str, str, Callable[[], None]]] = [
            ("2", "transport: CON, NON, ping, dropped datagrams, options", self.transport),
            ("3", "resources: unknown paths and methods", self.resources),
            ("3.3", "discovery: /.well-known/core and its rt filter", self.discovery),
            ("3.4", "reads: the whole state and its ETag", self.reads),
            ("3.5", "compare-and-set: PUT /b/ph with If-Match", self.compare_and_set),
            ("3.6", "touch", self.touch),
            ("3.7", "locks: acquire, renew, conflict, lease bounds", self.locks),
            ("3.8", "release: by token only, idempotent", self.release),
            ("3.7, 3.9", "leases and fencing: an ended lease, a new token, an old token refused", self.fencing),
            ("3.9", "status: deploy and retire", self.status),
            ("3.10", "offers: a neighbour's pheromones, the larger of each kept", self.offers),
            ("5", "duplicates: answered from the table, applied once", self.duplicates),
            ("9", "swarm key: tags checked, 4.01 not kept", self.swarm_key),
        ]
        if self.group is not None:
            sections.append(("4", "discovery by multicast", self.multicast))
        state, _ = self.state()
        found_status = state.get(2)
        try:
            for number, title, section in sections:
                self._checks = 0
                try:
                    section()
                    yield Outcome(number, title, self._checks, None)
                except NotConforming as failure:
                    yield Outcome(number, title, self._checks, str(failure))
        finally:
            self._put_back(found_status)

    def _put_back(self, status: Any) -> None:
        """Free the lock the suite may hold and restore the status it found."""
        state, _ = self.state()
        if state.get(7) in (ROBOT_A, ROBOT_B):
            self.send(self.datagram(_code("POST"), "b/lock", {7: state[7], 8: 1}))
        if status in (0, 1):
            self.send(self.datagram(_code("PUT"), "b/status", {2: status}))

    # --- the sections ---------------------------------------------------------------------

    def transport(self) -> None:
        from aiocoap import ACK, NON, RST

        datagram = self.datagram(_code("GET"), signed=self._read_signing)
        reply = self.send(datagram)
        self.check(reply is not None and reply.message.mtype == ACK, "a piggybacked ACK to a CON GET /b", reply and reply.message.mtype)
        assert reply is not None
        self.code(reply, "2.05 Content", "a CON GET /b")
        non = self.datagram(_code("GET"), con=False, signed=self._read_signing)
        reply = self.send(non)
        self.check(reply is not None and reply.message.mtype == NON, "a NON answer to a NON GET /b", reply and reply.message.mtype)
        ping = bytes([0x40, 0, *self._next_mid()])
        reply = self.silent(ping, wait=self.timeout)
        self.check(reply is not None and reply.message.mtype == RST and reply.raw[2:4] == ping[2:4], "a Reset with its message id to a ping", reply and reply.raw.hex())
        for what, dropped in [
            ("garbage", b"\xff\x00not coap"),
            ("an ACK", bytes([0x60, 0x45, *self._next_mid()])),
            ("a Reset", bytes([0x70, 0x00, *self._next_mid()])),
            ("CoAP version 2", bytes([0x80 | 0x01, 0x01, *self._next_mid()])),
            ("a datagram of 1,300 bytes", self.datagram(_code("GET"), options=lambda m: _elective(m, 1290), signed=self._read_signing)),
        ]:
            reply = self.silent(dropped)
            self.check(reply is None, f"no answer to {what}", reply and reply.code)
        reply = self.exchange(_code("GET"), options=lambda m: _option(m, 65003, b"x"), signed=self._read_signing)
        self.code(reply, "4.02 Bad Option", "an unknown critical option (65003)")
        reply = self.exchange(_code("GET"), options=lambda m: _elective(m, 4), signed=self._read_signing)
        self.code(reply, "2.05 Content", "GET /b with an unknown elective option (65000)")
        _, etag = self.state()
        reply = self.exchange(
            _code("PUT"), "b/ph", raw_payload=b"{}", options=lambda m: (_set_format(m, 50), _if_match(m, [etag]))
        )
        self.code(reply, "4.15 Unsupported Content-Format", "PUT /b/ph in JSON (Content-Format 50)")

    def resources(self) -> None:
        self.code(self.exchange(_code("GET"), "nope"), "4.04 Not Found", "GET /nope")
        self.code(self.exchange(_code("DELETE"), "b"), "4.05 Method Not Allowed", "DELETE /b")
        self.code(self.exchange(_code("GET"), "b/lock"), "4.05 Method Not Allowed", "GET /b/lock")
        unknown = bytearray(self.datagram(_code("GET"), signed=False))
        unknown[1] = 0x08  # method code 0.08, which no RFC assigns
        signed = sign(bytes(unknown), self.key) if self.key is not None else bytes(unknown)
        reply = self.send(signed)
        self.check(reply is not None and reply.code.startswith("4.05"), "4.05 for method code 0.08", reply and reply.code)

    def discovery(self) -> None:
        from aiocoap.util import linkformat

        reads = self._read_signing
        reply = self.exchange(_code("GET"), ".well-known/core", signed=reads)
        self.code(reply, "2.05 Content", "GET /.well-known/core")
        self.check(reply.message.opt.content_format == 40, "Content-Format 40 (link format)", reply.message.opt.content_format)
        links = {link.href: link for link in linkformat.parse(reply.message.payload.decode()).links}
        wanted = {"/b", "/b/ph", "/b/lock", "/b/status", "/b/touch", "/b/offer"}
        self.check(set(links) >= wanted, "links to /b, /b/ph, /b/lock, /b/status, /b/touch and /b/offer", sorted(links))
        self.check(links["/b"].rt == ["forage.beacon"], 'rt="forage.beacon" on </b>', links["/b"].rt)
        for query in ("rt=forage.beacon", "rt=forage.*"):
            reply = self.exchange(_code("GET"), ".well-known/core", signed=reads, options=lambda m, q=query: _query(m, q))
            found = [link.href for link in linkformat.parse(reply.message.payload.decode()).links]
            self.check(reply.code == "2.05 Content" and found == ["/b"], f"only </b> for ?{query}", (reply.code, found))
        reply = self.exchange(_code("GET"), ".well-known/core", signed=reads, options=lambda m: _query(m, "rt=none.such"))
        self.check(reply.code == "2.05 Content" and reply.message.payload == b"", "an empty 2.05 for ?rt=none.such", (reply.code, reply.message.payload))
        reply = self.exchange(_code("GET"), ".well-known/core", signed=reads, options=lambda m: _query(m, "if=x"))
        self.code(reply, "4.00 Bad Request", "a query other than rt= (?if=x)")

    def reads(self) -> None:
        state, etag = self.state()
        missing = sorted({0, 1, 2, 3, 4, 5, 6, 9, 10, 12} - set(state))
        self.check(not missing, "keys 0-6, 9, 10 and 12 in GET /b", f"{missing} missing")
        self.check(etag == int(state[6]).to_bytes(8, "big"), "the ETag the version as 8 bytes big-endian", f"{etag.hex()} for version {state[6]}")
        self.check(state[1] in (0, 1, 2) and state[2] in (0, 1), "kind 0-2 and status 0-1", (state[1], state[2]))
        self.check(isinstance(state[10], bool) and isinstance(state[12], int) and state[12] > 0, "disused a bool and tick_ms a positive integer", (state[10], state[12]))
        _, etag_again = self.state()
        self.check(etag_again == etag, "the same ETag for a second read with nothing changed", etag_again.hex())

    def compare_and_set(self) -> None:
        self._free()
        values = {3: 0.5, 4: 0.25, 5: -0.125}
        reply = self.exchange(_code("PUT"), "b/ph", values)
        self.code(reply, "4.00 Bad Request", "PUT /b/ph without If-Match")
        for what, tags in [("an empty If-Match", [b""]), ("two If-Match values", [b"\0" * 8, b"\0" * 8]), ("a 4-byte If-Match", [b"\0" * 4])]:
            reply = self.exchange(_code("PUT"), "b/ph", values, options=lambda m, t=tags: _if_match(m, t))
            self.code(reply, "4.00 Bad Request", f"PUT /b/ph with {what}")
        state, etag = self.state()
        for what, body in [("a missing key", {3: 0.5, 4: 0.25}), ("a payload that is no map", [1, 2, 3])]:
            reply = self.exchange(_code("PUT"), "b/ph", body, options=lambda m: _if_match(m, [etag]))
            self.code(reply, "4.00 Bad Request", f"PUT /b/ph with {what}")
        import cbor2

        reply = self.exchange(_code("PUT"), "b/ph", raw_payload=cbor2.dumps(values) + b"\x00", options=lambda m: _if_match(m, [etag]))
        self.code(reply, "4.00 Bad Request", "PUT /b/ph with bytes after the map")
        reply = self.exchange(_code("PUT"), "b/ph", {**values, 99: "ignored"}, options=lambda m: _if_match(m, [etag]))
        self.code(reply, "2.04 Changed", "PUT /b/ph at the version read (with an unknown key 99)")
        version = state[6] + 1
        self.check(reply.etag == version.to_bytes(8, "big"), f"the new ETag, version {version}", reply.etag and reply.etag.hex())
        after, _ = self.state()
        decayed = all(abs(after[k]) <= abs(v) + 1e-12 and abs(after[k]) >= 0.9 * abs(v) for k, v in values.items())
        self.check(after[6] == version and decayed, f"the values written (decayed by at most a tick or two) at version {version}", {k: after.get(k) for k in (3, 4, 5, 6)})
        reply = self.exchange(_code("PUT"), "b/ph", {3: 9.0, 4: 9.0, 5: 9.0}, options=lambda m: _if_match(m, [etag]))
        self.code(reply, "4.12 Precondition Failed", "PUT /b/ph at a version since changed")
        self.check(reply.etag == version.to_bytes(8, "big"), "the current ETag with 4.12", reply.etag and reply.etag.hex())
        unchanged, _ = self.state()
        self.check(unchanged[6] == version and unchanged[3] <= 0.5, "nothing changed by a refused write", unchanged.get(6))

    def offers(self) -> None:
        self._free()
        self.send(self.datagram(_code("PUT"), "b/status", {2: 1}))  # only a deployed beacon takes offers
        state, etag = self.state()
        reply = self.exchange(_code("POST"), "b/offer", {3: state[3] / 2, 4: state[4] / 2})
        self.code(reply, "2.03 Valid", "POST /b/offer of half the beacon's own values")
        self.check(reply.etag == etag, "the version unchanged by an offer that beats nothing", reply.etag and reply.etag.hex())
        offered = state[3] + 1.0
        reply = self.exchange(_code("POST"), "b/offer", {3: offered, 4: state[4] / 2})
        self.code(reply, "2.04 Changed", "POST /b/offer of a larger foraging")
        version = state[6] + 1
        self.check(reply.etag == version.to_bytes(8, "big"), f"the new ETag, version {version}", reply.etag and reply.etag.hex())
        after, _ = self.state()
        kept = 0.9 * state[4] <= after[4] <= state[4] + 1e-12 and 0.9 * abs(state[5]) <= abs(after[5]) <= abs(state[5]) + 1e-12
        self.check(0.9 * offered <= after[3] <= offered + 1e-12 and kept, "foraging the offer's, ferrying and wandering the beacon's own (decayed by a tick or two)", {k: after.get(k) for k in (3, 4, 5)})
        for what, body in [("no ferrying", {3: 1.0}), ("a wandering", {3: 1.0, 4: 1.0, 5: 1.0}), ("a negative foraging", {3: -1.0, 4: 0.0})]:
            self.code(self.exchange(_code("POST"), "b/offer", body), "4.00 Bad Request", f"POST /b/offer with {what}")
        self.code(self.exchange(_code("GET"), "b/offer"), "4.05 Method Not Allowed", "GET /b/offer")
        self.send(self.datagram(_code("PUT"), "b/status", {2: 0}))
        retired, etag = self.state()
        reply = self.exchange(_code("POST"), "b/offer", {3: retired[3] + 1.0, 4: retired[4] + 1.0})
        self.code(reply, "2.03 Valid", "POST /b/offer to an inactive beacon (out of the network)")
        self.check(reply.etag == etag, "nothing changed by an offer to an inactive beacon", reply.etag and reply.etag.hex())
        self.send(self.datagram(_code("PUT"), "b/status", {2: 1}))

    def touch(self) -> None:
        _, etag = self.state()
        reply = self.exchange(_code("POST"), "b/touch")
        self.code(reply, "2.04 Changed", "POST /b/touch")
        self.check(reply.etag == etag, "the version unchanged by a touch", reply.etag and reply.etag.hex())
        state, _ = self.state()
        self.check(state[9] <= 1 and state[10] is False, "since_last_use 0 (or 1) and not disused after a touch", (state[9], state[10]))

    def locks(self) -> None:
        self._free()
        _, etag = self.state()
        granted = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A, 8: 5})
        self.code(granted, "2.01 Created", "a lock of a free beacon")
        answer = granted.payload
        self.check(answer.get(8) == 5 and isinstance(answer.get(11), int), "{11: fence, 8: 5} with 2.01", answer)
        self.check(granted.etag == (int.from_bytes(etag, "big") + 1).to_bytes(8, "big"), "the version up by one on a lock", granted.etag and granted.etag.hex())
        renewed = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A, 8: 6})
        self.code(renewed, "2.04 Changed", "the holder's renewal")
        self.check(renewed.payload.get(11) == answer[11] and renewed.etag == granted.etag, "the same token and version on a renewal", (renewed.payload, renewed.etag and renewed.etag.hex()))
        conflict = self.exchange(_code("POST"), "b/lock", {7: ROBOT_B, 8: 5})
        self.code(conflict, "4.09 Conflict", "another robot's lock request")
        self.check(conflict.message.opt.content_format == CBOR, "Content-Format 60 on 4.09", conflict.message.opt.content_format)
        who = conflict.payload
        self.check(who.get(7) == ROBOT_A and 0 < who.get(8, 0) <= 6, f"{{7: {ROBOT_A}, 8: lease left <= 6}} with 4.09", who)
        state, _ = self.state()
        self.check(state.get(7) == ROBOT_A and 0 < state.get(8, 0) <= 6, "holder (7) and lease left (8) in GET /b while locked", (state.get(7), state.get(8)))
        zero = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A, 8: 0})
        self.check(zero.code == "2.04 Changed" and zero.payload.get(8) == 1, "a lease of 0 granted as 1", (zero.code, zero.payload))
        huge = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A, 8: 10**9})
        self.check(huge.code == "2.04 Changed" and 1 <= huge.payload.get(8, 0) < 10**9, "a lease of 10^9 shortened to the maximum", (huge.code, huge.payload))
        missing = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A})
        self.code(missing, "4.00 Bad Request", "a lock request without a lease (8)")
        self.exchange(_code("DELETE"), "b/lock", {11: answer[11]})

    def release(self) -> None:
        self._free()
        granted = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A, 8: 20})
        self.code(granted, "2.01 Created", "a lock of a free beacon")
        fence = granted.payload[11]
        wrong = self.exchange(_code("DELETE"), "b/lock", {11: fence + 1000})
        self.code(wrong, "2.02 Deleted", "a release under another token")
        state, etag = self.state()
        self.check(state.get(7) == ROBOT_A, "the lock kept after a release under another token", state.get(7))
        self.code(self.exchange(_code("DELETE"), "b/lock", {}), "4.00 Bad Request", "a release without a token")
        self.code(self.exchange(_code("DELETE"), "b/lock", {11: fence}), "2.02 Deleted", "the holder's release")
        state, after = self.state()
        self.check(7 not in state or state[7] is None, "no holder after the release", state.get(7))
        self.check(int.from_bytes(after, "big") == int.from_bytes(etag, "big") + 1, "the version up by one on a release", after.hex())
        again = self.exchange(_code("DELETE"), "b/lock", {11: fence})
        self.code(again, "2.02 Deleted", "the same release again")
        _, unchanged = self.state()
        self.check(unchanged == after, "nothing changed by a second release", unchanged.hex())

    def fencing(self) -> None:
        self._free()
        tick = self.state()[0][12] / 1000
        first = self.exchange(_code("POST"), "b/lock", {7: ROBOT_A, 8: 1})
        self.code(first, "2.01 Created", "a lock of one tick")
        time.sleep(2.5 * tick)  # the lease ends within a tick or two of the beacon's clock
        second = self.exchange(_code("POST"), "b/lock", {7: ROBOT_B, 8: 30})
        self.code(second, "2.01 Created", "another robot's lock after the first lease ended")
        old, new = first.payload[11], second.payload[11]
        self.check(new > old, "a token greater than any issued before", f"{new} after {old}")
        status = self.state()[0][2]
        for what, body in [("without a token", {2: status}), ("under the ended lease's token", {2: status, 11: old})]:
            reply = self.exchange(_code("PUT"), "b/status", body)
            self.code(reply, "4.09 Conflict", f"a status write to a locked beacon {what}")
            self.check(reply.payload.get(7) == ROBOT_B, f"{{7: {ROBOT_B}, ...}} with 4.09", reply.payload)
        reply = self.exchange(_code("PUT"), "b/status", {2: status, 11: new})
        self.code(reply, "2.04 Changed", "a status write under the current token")
        self.exchange(_code("DELETE"), "b/lock", {11: new})

    def status(self) -> None:
        self._free()
        state, etag = self.state()
        self.code(self.exchange(_code("PUT"), "b/status", {2: 2}), "4.00 Bad Request", "status 2")
        self.code(self.exchange(_code("PUT"), "b/status", {}), "4.00 Bad Request", "a status write without a status")
        stale = (int.from_bytes(etag, "big") + 7).to_bytes(8, "big")
        reply = self.exchange(_code("PUT"), "b/status", {2: 1}, options=lambda m: _if_match(m, [stale]))
        self.code(reply, "4.12 Precondition Failed", "a status write with a stale If-Match")
        reply = self.exchange(_code("PUT"), "b/status", {2: 0}, options=lambda m: _if_match(m, [etag]))
        self.code(reply, "2.04 Changed", "retiring at the version read")
        retired, _ = self.state()
        self.check(retired[2] == 0 and retired[3] == retired[4] == retired[5] == 0, "status 0 and every pheromone 0 after retiring", {k: retired[k] for k in (2, 3, 4, 5)})
        self.check(retired[6] == state[6] + 1, "the version up by one", retired[6])
        self.code(self.exchange(_code("PUT"), "b/status", {2: 1}), "2.04 Changed", "deploying")
        deployed, _ = self.state()
        self.check(deployed[2] == 1 and deployed[9] <= 1, "status 1 and since_last_use 0 (or 1) after deploying", (deployed[2], deployed[9]))

    def duplicates(self) -> None:
        self._free()
        _, etag = self.state()
        datagram = self.datagram(_code("PUT"), "b/ph", {3: 0.1, 4: 0.1, 5: 0.1}, options=lambda m: _if_match(m, [etag]))
        first, second = self.send(datagram), self.send(datagram)
        self.check(first is not None and first.code == "2.04 Changed", "2.04 for a write at the version read", first and first.code)
        assert first is not None
        self.check(second is not None and second.raw == first.raw, "the first answer again, byte for byte, to its duplicate", second and second.code)
        state, _ = self.state()
        self.check(state[6] == int.from_bytes(etag, "big") + 1, "the write applied once", f"version {state[6]} from {int.from_bytes(etag, 'big')}")
        non = self.datagram(_code("POST"), "b/touch", con=False)
        first, second = self.send(non), self.send(non)
        self.check(first is not None and second is not None and first.raw == second.raw, "the same answer to a NON request's duplicate", second and second.code)
        reused = bytearray(self.datagram(_code("GET"), signed=False))
        reused[2:4] = datagram[2:4]  # the write's message id, a new token: a new request
        reply = self.send(sign(bytes(reused), self.key) if self.key is not None and not self.open_reads else bytes(reused))
        self.check(reply is not None and reply.code == "2.05 Content", "a request with a used message id but a new token served anew", reply and reply.code)

    def swarm_key(self) -> None:
        if self.key is None:
            reply = self.send(self.datagram(_code("POST"), "b/touch", signed=False))
            self.check(reply is not None and reply.code == "2.04 Changed", "an unsigned touch served by a beacon without a key", reply and reply.code)
            tagged = self.datagram(_code("POST"), "b/touch", options=lambda m: _option(m, TAG_OPTION, b"\0" * 8))
            reply = self.send(tagged)
            self.check(reply is not None and reply.code == "4.02 Bad Option", "4.02 for a signed request to a beacon without a key", reply and reply.code)
            return
        for what, datagram in [
            ("an unsigned touch", self.datagram(_code("POST"), "b/touch", signed=False)),
            ("a touch with a wrong tag", _flip_tag(self.datagram(_code("POST"), "b/touch"))),
            ("a touch with a 4-byte tag", self.datagram(_code("POST"), "b/touch", signed=False, options=lambda m: _option(m, TAG_OPTION, b"\0" * 4))),
        ]:
            reply = self.send(datagram)
            self.check(reply is not None and reply.code == "4.01 Unauthorized", f"4.01 for {what}", reply and reply.code)
        twice = _outgoing(self.datagram(_code("POST"), "b/touch"))
        _option(twice, TAG_OPTION, twice.opt.get_option(TAG_OPTION)[0].value)
        reply = self.send(twice.encode())
        self.check(reply is not None and reply.code == "4.01 Unauthorized", "4.01 for a touch with two tags", reply and reply.code)
        read = self.send(self.datagram(_code("GET"), signed=False))
        wanted = "2.05 Content" if self.open_reads else "4.01 Unauthorized"
        self.check(read is not None and read.code == wanted, f"{wanted} for an unsigned read (reads {'open' if self.open_reads else 'closed'})", read and read.code)
        unsigned = self.datagram(_code("POST"), "b/touch", signed=False)
        self.check((self.send(unsigned) or Reply(b"", None)).code == "4.01 Unauthorized", "4.01 for an unsigned touch", "another answer")
        reply = self.send(sign(unsigned, self.key))
        self.check(reply is not None and reply.code == "2.04 Changed", "the same message signed served, not answered 4.01 from the table", reply and reply.code)

    def multicast(self) -> None:
        assert self.group is not None
        import cbor2

        family = socket.AF_INET6 if ":" in self.group[0] else socket.AF_INET
        with socket.socket(family, socket.SOCK_DGRAM) as robot:
            robot.bind((self.address[0], 0))  # the mote's interface: there the group is joined
            read = self.datagram(_code("GET"), con=False, signed=self._read_signing)
            reply = self.silent(read, source=robot, wait=1.5)
            own, _ = self.state()
            self.check(reply is not None and reply.code == "2.05 Content", "a 2.05 to a NON GET /b to the group within 1.5 s", reply and reply.code)
            assert reply is not None
            self.check(cbor2.loads(reply.message.payload).get(0) == own[0], f"the state of beacon {own[0]}", cbor2.loads(reply.message.payload).get(0))
            for what, datagram in [
                ("a CON GET /b", self.datagram(_code("GET"), signed=self._read_signing)),
                ("a NON touch", self.datagram(_code("POST"), "b/touch", con=False)),
                ("a discovery of ?rt=none.such", self.datagram(_code("GET"), ".well-known/core", con=False, signed=self._read_signing, options=lambda m: _query(m, "rt=none.such"))),
            ]:
                reply = self.silent(datagram, source=robot, wait=1.0)
                self.check(reply is None, f"no answer to {what} to the group", reply and reply.code)

    def _free(self) -> None:
        """Wait (a few leases at most) until no robot holds the beacon."""
        deadline = time.monotonic() + 30
        while True:
            state, _ = self.state()
            if state.get(7) is None:
                return
            if state[7] in (ROBOT_A, ROBOT_B):
                self.send(self.datagram(_code("POST"), "b/lock", {7: state[7], 8: 1}))
            self.check(time.monotonic() < deadline, "the beacon free within 30 s", f"locked by robot {state[7]}")
            time.sleep(0.2)

    @property
    def _read_signing(self) -> bool | None:
        """How reads go: unsigned while the mote serves them so, else signed as the rest."""
        return False if self.open_reads else None

    def _next_mid(self) -> bytes:
        self._mid = (self._mid + 1) % 0x10000
        return self._mid.to_bytes(2, "big")


def conform(
    host: str, port: int, key: bytes | None = None, open_reads: bool = True, group: tuple[str, int] | None = None, timeout: float = 2.0
) -> Iterator[Outcome]:
    """Run the suite against the mote at `host`:`port`; each section's outcome in turn.

    Raises:
        OSError: If the mote does not answer a first GET /b (or cannot be reached).
    """
    suite = Suite(host, port, key, open_reads, group, timeout)
    try:
        probe = suite.send(suite.datagram(_code("GET"), signed=suite._read_signing))
        if probe is None:
            raise OSError(f"coap://{host}:{port}: no answer to GET /b within {4 * timeout:g} s")
        if probe.code == "4.01 Unauthorized":
            raise OSError(f"coap://{host}:{port}: the mote wants a swarm-key tag even on reads: give --key-file and --closed-reads")
        if key is None:
            touch = suite.send(suite.datagram(_code("POST"), "b/touch"))
            if touch is not None and touch.code == "4.01 Unauthorized":
                raise OSError(f"coap://{host}:{port}: the mote wants a swarm-key tag on writes: give --key-file")
        yield from suite.run()
    finally:
        suite.close()


def _code(name: str) -> Any:
    from aiocoap import numbers

    return getattr(numbers.codes.Code, name)


def _option(message: Any, number: int, value: bytes) -> None:
    from aiocoap import optiontypes

    message.opt.add_option(optiontypes.OpaqueOption(number, value))


def _elective(message: Any, size: int) -> None:
    _option(message, 65000, b"\0" * size)


def _query(message: Any, query: str) -> None:
    message.opt.uri_query = (query,)


def _if_match(message: Any, tags: list[bytes]) -> None:
    message.opt.if_match = tags


def _set_format(message: Any, content_format: int) -> None:
    message.opt.content_format = content_format


def _flip_tag(datagram: bytes) -> bytes:
    message = _outgoing(datagram)
    tag = bytearray(message.opt.get_option(TAG_OPTION)[0].value)
    tag[0] ^= 1
    message.opt.delete_option(TAG_OPTION)
    _option(message, TAG_OPTION, bytes(tag))
    return message.encode()


def _describe(datagram: bytes) -> str:
    from aiocoap import Message

    message = Message.decode(datagram)
    return f"{message.code} /{'/'.join(message.opt.uri_path)}"
