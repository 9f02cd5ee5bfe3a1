"""`beaconforage mote serve` as aiocoap, a Python CoAP library we did not write, meets it:
discovery (by unicast and by multicast), a read, the lock and a pheromone write, per
docs/protocol.md."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator

import cbor2
import pytest
from aiocoap import (
    CHANGED,
    CONFLICT,
    CONTENT,
    CREATED,
    DELETE,
    DELETED,
    GET,
    NON,
    POST,
    PRECONDITION_FAILED,
    PUT,
    Context,
    Message,
)
from aiocoap.numbers import Code, ContentFormat
from aiocoap.util import linkformat
from conftest import MOTE_COUNT, STATE_KEYS

pytestmark = pytest.mark.core

RESOURCES = {"/b", "/b/ph", "/b/lock", "/b/status", "/b/touch", "/b/offer"}  # section 3.3


class Client:
    """aiocoap's client context on an event loop of its own, so that plain tests can make
    one request after another."""

    def __init__(self, bind: tuple[str, int] | None = None) -> None:
        """A client on every address, or on `bind` only (aiocoap binds a client's socket
        through a server context, here one that serves nothing)."""
        self.loop = asyncio.new_event_loop()
        if bind is None:
            self.context = self.loop.run_until_complete(Context.create_client_context())
        else:
            server = Context.create_server_context(None, bind=bind, transports=["udp6"])
            self.context = self.loop.run_until_complete(server)

    def request(self, code: Code, uri: str, body: dict[int, object] | None = None, if_match: bytes | None = None) -> Message:
        """One CON request, with `body` as a CBOR payload; aiocoap would retransmit for up
        to 93 s, so a beacon that does not answer fails the test after 10 s."""
        message = Message(code=code, uri=uri)
        if body is not None:
            message.opt.content_format = ContentFormat.CBOR
            message.payload = cbor2.dumps(body)
        if if_match is not None:
            message.opt.if_match = [if_match]
        return self.loop.run_until_complete(asyncio.wait_for(self.context.request(message).response, 10))

    def close(self) -> None:
        self.loop.run_until_complete(self.context.shutdown())
        self.loop.close()


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    client = Client()
    yield client
    client.close()


@pytest.fixture(scope="module")
def loopback_client() -> Iterator[Client]:
    """A client on 127.0.0.1, whose multicast requests leave by loopback (conftest's `group`)."""
    client = Client(bind=("127.0.0.1", 0))
    yield client
    client.close()


def read_state(client: Client, port: int) -> tuple[dict[int, object], bytes]:
    """`GET /b`: the state and the ETag, which must be the version (key 6), 8 bytes big-endian."""
    response = client.request(GET, f"coap://127.0.0.1:{port}/b")
    assert (response.code, response.opt.content_format) == (CONTENT, ContentFormat.CBOR), response
    state = cbor2.loads(response.payload)
    assert response.opt.etag == state[6].to_bytes(8, "big"), (response.opt.etag, state)
    return state, response.opt.etag


def test_aiocoap_discovers_the_beacon_resource(motes: int, client: Client) -> None:
    base = f"coap://127.0.0.1:{motes}"
    response = client.request(GET, f"{base}/.well-known/core")
    assert (response.code, response.opt.content_format) == (CONTENT, ContentFormat.LINKFORMAT)
    links = linkformat.parse(response.payload.decode())
    assert {link.href for link in links.links} == RESOURCES
    [beacon] = links.links_by_attr_pairs([("rt", "forage.beacon")])
    assert beacon.get_target(response.get_request_uri()) == f"{base}/b"
    assert beacon.ct == ["60"]

    for query in ("rt=forage.beacon", "rt=forage*"):  # the exact type, and a prefix (RFC 6690 4.1)
        filtered = client.request(GET, f"{base}/.well-known/core?{query}")
        assert filtered.code == CONTENT, query
        found = linkformat.parse(filtered.payload.decode()).links_by_attr_pairs([("rt", "forage.beacon")])
        assert [link.href for link in found] == ["/b"], query
    other = client.request(GET, f"{base}/.well-known/core?rt=other")
    assert (other.code, other.payload) == (CONTENT, b"")


def test_aiocoap_reads_a_beacons_state(motes: int, client: Client) -> None:
    for beacon in range(MOTE_COUNT):
        state, etag = read_state(client, motes + beacon)
        assert set(state) >= STATE_KEYS, state
        assert (state[0], state[1], state[2]) == (beacon, min(beacon, 2), 1), "id, kind (nest, food, regular), deployed"
        assert state[12] == 1125 and 7 not in state, state
        assert len(etag) == 8


def test_aiocoap_takes_and_releases_a_lock(motes: int, client: Client) -> None:
    port = motes + 2
    lock = f"coap://127.0.0.1:{port}/b/lock"
    granted = client.request(POST, lock, {7: 7, 8: 60})
    assert (granted.code, granted.opt.content_format) == (CREATED, ContentFormat.CBOR)
    grant = cbor2.loads(granted.payload)
    assert grant[8] == 60 and grant[11] >= 1, grant
    state, etag = read_state(client, port)
    assert state[7] == 7 and granted.opt.etag == etag, "the 2.01's ETag is the locked version"

    refused = client.request(POST, lock, {7: 8, 8: 60})
    assert (refused.code, refused.opt.content_format) == (CONFLICT, ContentFormat.CBOR)
    holder = cbor2.loads(refused.payload)
    assert holder[7] == 7 and 0 < holder[8] <= 60, "who holds it, and the lease left"

    for attempt in ("release", "release again"):  # a retried release is harmless
        released = client.request(DELETE, lock, {11: grant[11]})
        assert released.code == DELETED, attempt
    state, _ = read_state(client, port)
    assert 7 not in state and 8 not in state, state

    taken = client.request(POST, lock, {7: 8, 8: 60})
    assert taken.code == CREATED
    assert cbor2.loads(taken.payload)[11] == grant[11] + 1, "a new acquisition, a new fencing token"
    # Free again, so the module's other tests find every beacon unlocked.
    assert client.request(DELETE, lock, {11: grant[11] + 1}).code == DELETED


def test_aiocoap_writes_pheromones_against_the_etag_it_read(motes: int, client: Client) -> None:
    port = motes + 1
    pheromones = f"coap://127.0.0.1:{port}/b/ph"
    state, etag = read_state(client, port)
    written = client.request(PUT, pheromones, {3: 0.5, 4: 0.25, 5: -2.0}, if_match=etag)
    assert written.code == CHANGED
    assert written.opt.etag == (state[6] + 1).to_bytes(8, "big"), "one write, one version up"

    stale = client.request(PUT, pheromones, {3: 0.0, 4: 0.0, 5: 0.0}, if_match=etag)
    assert (stale.code, stale.opt.etag) == (PRECONDITION_FAILED, written.opt.etag), "4.12 names the current version"
    state, etag = read_state(client, port)
    assert etag == written.opt.etag, "a stale If-Match writes nothing"
    assert 0.4 < state[3] <= 0.5 and 0.2 < state[4] <= 0.25 and state[5] < -1.5, state


def test_aiocoap_discovers_a_beacon_by_multicast_and_reads_it_by_unicast(motes: int, group: str, loopback_client: Client) -> None:
    # aiocoap 0.4 hands back the first answer to a multicast request and drops the others (its
    # token manager stops listening), so it finds one of the beacons; coap-client finds all
    # of them (test_mote.py).
    beacons = {f"coap://127.0.0.1:{motes + i}/b": i for i in range(MOTE_COUNT)}
    found = loopback_client.request(GET, f"coap://{group}/.well-known/core?rt=forage.beacon")
    assert (found.mtype, found.code, found.opt.content_format) == (NON, CONTENT, ContentFormat.LINKFORMAT)
    [link] = linkformat.parse(found.payload.decode()).links
    beacon = link.get_target(found.get_request_uri())
    assert beacon in beacons, "the link resolves against the answering beacon's own address"
    state = cbor2.loads(loopback_client.request(GET, beacon).payload)
    assert state[0] == beacons[beacon], "key 0 names the beacon that answered"

    read = loopback_client.request(GET, f"coap://{group}/b")
    assert (read.mtype, read.code) == (NON, CONTENT)
    assert cbor2.loads(read.payload)[0] == beacons[f"coap://{read.remote.hostinfo}/b"], "a multicast read pairs by key 0"
