"""The viewer's server as a page talks to it: the WebSocket protocol, in-process."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from aiohttp.test_utils import TestClient, TestServer
from beaconforage import load_scenario
from beaconforage.record import Recorder, read_recording
from beaconforage.snapshots import Frame
from conftest import SCENARIOS

pytestmark = pytest.mark.core

VALIDATION = SCENARIOS / "validation.toml"


class Page:
    """The server side of one open page, seen through its WebSocket."""

    def __init__(self, socket: Any) -> None:
        self.socket = socket

    async def send(self, **message: Any) -> None:
        await self.socket.send_json(message)

    async def receive(self, kind: str, where: Callable[[dict[str, Any]], bool] = lambda _: True) -> dict[str, Any]:
        """The next message of `kind` that satisfies `where` (others are skipped)."""
        async with asyncio.timeout(10):
            while True:
                message = await self.socket.receive_json()
                if message["type"] == kind and where(message):
                    return message

    async def paused_frame(self) -> dict[str, Any]:
        """Pause, then the frame a step shows (after any frame already on its way)."""
        await self.send(type="pause")
        await self.receive("state", lambda state: not state["playing"])
        await self.send(type="step")
        return await self.receive("frame")


def talk(source: Any, conversation: Callable[[Page], Awaitable[None]], speed: float = 1000) -> None:
    from beaconforage.viewer.server import make_app

    async def main() -> None:
        async with TestClient(TestServer(make_app(source, speed), host="127.0.0.1")) as client:
            socket = await client.ws_connect("/ws")
            await conversation(Page(socket))
            await socket.close()

    asyncio.run(main())


def live() -> Any:
    from beaconforage.viewer.server import LiveSource

    return LiveSource.start(VALIDATION, [], seed=1)


def test_hello_then_frames_from_step_0() -> None:
    async def conversation(page: Page) -> None:
        hello = await page.receive("hello")
        assert (hello["mode"], hello["name"], hello["seed"], hello["total_steps"]) == ("live", "validation", 1, 3200)
        assert hello["layout"]["width"] == 65.0 and hello["layout"]["nests"] == [[50.0, 95.0, 6.0]]
        assert hello["probabilities"] == load_scenario(VALIDATION).probabilities.model_dump()
        assert "restarts the run" in hello["note"]
        first = await page.receive("frame")
        assert first["step"] == 0
        later = await page.receive("frame", lambda frame: frame["step"] > 0)
        assert len(later["robots"]["x"]) == 8

    talk(live(), conversation)


def test_a_step_while_paused_moves_exactly_one_step() -> None:
    async def conversation(page: Page) -> None:
        before = await page.paused_frame()
        await page.send(type="step")
        after = await page.receive("frame")
        assert after["step"] == before["step"] + 1

    talk(live(), conversation)


def test_what_the_page_sees_is_the_headless_run() -> None:
    import beaconforage._core as core

    async def conversation(page: Page) -> None:
        await page.receive("frame", lambda frame: frame["step"] >= 300)
        seen = await page.paused_frame()
        simulation = core.Simulation(load_scenario(VALIDATION).to_core(), 1)
        simulation.advance(seen["step"])
        expected = {"type": "frame", **Frame.from_snapshot(simulation.snapshot()).to_message()}
        assert seen == expected

    talk(live(), conversation)


def test_probabilities_restart_the_run_through_the_scenario_checks() -> None:
    async def conversation(page: Page) -> None:
        await page.receive("frame")
        await page.send(type="restart", seed=1, probabilities={"p_follow": "1.5"})
        error = await page.receive("error")
        assert error["message"] == "page: p_follow = 1.5: probabilities.p_follow = 1.5: must be at most 1"
        await page.send(type="restart", seed=1, probabilities={"p_follow": "0.5", "p_acquire": "0"})
        hello = await page.receive("hello")
        assert (hello["seed"], hello["probabilities"]["p_follow"], hello["probabilities"]["p_acquire"]) == (1, 0.5, 0.0)
        assert (await page.receive("frame"))["step"] == 0
        await page.send(type="restart", seed=None)  # a new seed: the viewer's own counter
        hello = await page.receive("hello")
        assert (hello["seed"], hello["probabilities"]["p_follow"]) == (2, 0.5)
        await page.send(type="restart", seed=1, probabilities={"p_nothing": "1"})
        error = await page.receive("error")
        assert error["message"].startswith("page: p_nothing: unknown probability")

    talk(live(), conversation)


def test_unknown_messages_get_an_error_not_a_closed_socket() -> None:
    async def conversation(page: Page) -> None:
        await page.send(type="explode")
        assert (await page.receive("error"))["message"] == "unknown message 'explode'"
        await page.send(type="speed", value=0)
        assert "must be from 1" in (await page.receive("error"))["message"]
        await page.send(type="speed", value=30)
        assert (await page.receive("state", lambda state: state["speed"] == 30))["speed"] == 30

    talk(live(), conversation)


def test_replay_seeks_and_steps_through_the_recorded_frames(tmp_path: Path) -> None:
    from beaconforage import run
    from beaconforage.viewer.server import ReplaySource

    scenario = load_scenario(VALIDATION, {"steps": "500"})
    recorder = Recorder(scenario, 3, every=20)
    run(scenario, 3, recorder=recorder)
    recorder.save(tmp_path / "run.bfrec")
    recording = read_recording(tmp_path / "run.bfrec")

    async def conversation(page: Page) -> None:
        hello = await page.receive("hello")
        assert (hello["mode"], hello["seed"], hello["every"], hello["total_steps"]) == ("replay", 3, 20, 500)
        assert hello["series"]["steps"] == list(range(0, 501, 20))
        await page.send(type="pause")
        await page.send(type="seek", step=250)
        frame = await page.receive("frame", lambda frame: frame["step"] == 240)
        assert frame == {"type": "frame", **recording.frame(12).to_message()}
        await page.send(type="step")
        assert (await page.receive("frame"))["step"] == 260

    talk(ReplaySource(recording), conversation, speed=10)


def test_the_page_and_its_files_are_served() -> None:
    from beaconforage.viewer.server import make_app

    async def main() -> None:
        async with TestClient(TestServer(make_app(live()), host="127.0.0.1")) as client:
            page = await client.get("/")
            assert page.status == 200 and "<canvas id=\"field\">" in await page.text()
            for name in ("viewer.js", "viewer.css"):
                response = await client.get(f"/static/{name}")
                assert response.status == 200, name

    asyncio.run(main())


# --- whatever a page sends, it gets an answer (issue 11, D10) -------------------------------


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("[]", 'a message must be a JSON object with a "type"'),
        ("42", 'a message must be a JSON object with a "type"'),
        ("not json", "a message that is not JSON"),
        ('{"type": "restart", "seed": 1e400}', "seed must be an integer, not Infinity"),
        ('{"type": "speed", "value": "fast"}', 'value must be a finite number, not "fast"'),
        ("[" * 100_000 + "]" * 100_000, "a message nested too deeply"),
    ],
    ids=["list", "number", "not-json", "huge-seed", "speed-text", "deep"],
)
def test_a_bad_message_gets_an_error_and_the_page_goes_on(text: str, reason: str) -> None:
    async def conversation(page: Page) -> None:
        await page.receive("hello")
        await page.socket.send_str(text)
        error = await page.receive("error")
        assert error["message"].startswith(reason), error["message"]
        await page.send(type="step")  # the socket is still open and answers
        await page.receive("frame")

    talk(live(), conversation)


def test_pages_opened_after_the_scenario_file_is_gone_still_run(tmp_path: Path) -> None:
    from beaconforage.viewer.server import LiveSource

    path = tmp_path / "gone.toml"
    path.write_bytes(VALIDATION.read_bytes())
    source = LiveSource.start(path, [], seed=1)
    path.unlink()

    async def conversation(page: Page) -> None:
        hello = await page.receive("hello")
        assert hello["name"] == "validation"
        await page.send(type="restart", probabilities={"p_follow": "0.5"})
        restarted = await page.receive("hello")
        assert restarted["probabilities"]["p_follow"] == 0.5

    talk(source, conversation)


# --- only the viewer's own page may talk to it (issue 11, D9) -------------------------------


def guarded_client(guard: Any, conversation: Callable[[TestClient], Awaitable[None]]) -> None:
    from beaconforage.viewer.server import make_app

    async def main() -> None:
        async with TestClient(TestServer(make_app(live(), 10, guard), host="127.0.0.1")) as client:
            await conversation(client)

    asyncio.run(main())


def test_a_request_naming_another_host_is_refused() -> None:
    from beaconforage.viewer.server import Guard

    async def conversation(client: TestClient) -> None:
        own = await client.get("/")
        rebound = await client.get("/", headers={"Host": "attacker.example"})
        assert (own.status, rebound.status) == (200, 403)
        assert "unknown host 'attacker.example'" in await rebound.text()

    guarded_client(Guard(), conversation)


def test_a_websocket_from_another_origin_is_refused() -> None:
    import aiohttp
    from beaconforage.viewer.server import Guard

    async def conversation(client: TestClient) -> None:
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await client.ws_connect("/ws", headers={"Origin": "http://evil.example"})
        assert refused.value.status == 403
        own = await client.ws_connect("/ws", headers={"Origin": str(client.make_url("")).rstrip("/")})
        assert (await own.receive_json())["type"] == "hello"
        await own.close()

    guarded_client(Guard(), conversation)


def test_a_viewer_beyond_loopback_wants_its_token() -> None:
    from beaconforage.viewer.server import Guard

    guard = Guard.for_host("0.0.0.0")
    assert guard.token and len(guard.token) >= 20 and guard.hosts is None

    async def conversation(client: TestClient) -> None:
        without = await client.get("/", headers={"Host": "viewer.lab.example"})
        wrong = await client.get("/?token=guess")
        right = await client.get(f"/?token={guard.token}", headers={"Host": "viewer.lab.example"})
        assert (without.status, wrong.status, right.status) == (403, 403, 200)

    guarded_client(guard, conversation)


def test_pages_past_the_limit_are_turned_away() -> None:
    import aiohttp
    from beaconforage.viewer.server import Guard

    async def conversation(client: TestClient) -> None:
        pages = [await client.ws_connect("/ws") for _ in range(2)]
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await client.ws_connect("/ws")
        assert refused.value.status == 503
        await pages[0].close()
        await asyncio.sleep(0.1)
        again = await client.ws_connect("/ws")  # a page closed: room for one more
        for page in (again, pages[1]):
            await page.close()

    guarded_client(Guard(max_pages=2), conversation)


def test_the_viewer_loads_no_plotting_library() -> None:
    import subprocess
    import sys

    probe = "import sys, beaconforage.viewer.server; print('matplotlib' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False", "the viewer imports matplotlib (for its colours?)"
