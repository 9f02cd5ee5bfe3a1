"""The viewer's web server: static page files and one WebSocket per open page.

Each page gets its own run (a fresh `Simulation` of the scenario, or its own place in a
recording) that the server advances at the page's chosen speed, sending one frame (the
compact JSON of `Frame.to_message`) per tick. The page steers only through what a script
could do with the public API: start a run with a scenario and a seed, advance it, read
its snapshots. Restarting with a new seed takes the viewer's own counter (the current
seed + 1), never anything from the model's random streams.

Messages from the page (JSON): `play`, `pause`, `step` (one step, or one frame of a
recording), `speed` (`value` steps per second), `restart` (`seed`: a number, or null for
the next seed; `probabilities`: name to value as typed), and `seek` (`step`, recordings
only). To the page: `hello` (everything that stays fixed for a run: layout, style, seed,
probabilities; sent again after each restart), `frame`, `state` and `error`.

Only the viewer's own page may talk to it (`Guard`): HTTP requests must name a loopback
host (no DNS rebinding), a WebSocket's Origin must be the page's own, a viewer bound
beyond loopback wants the session token of the address it printed, and at most
`MAX_PAGES` pages watch at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import secrets
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from beaconforage.record import Recording
from beaconforage.run import PHEROMONES
from beaconforage.scenario import Override, ProbabilitySpec, Scenario, ScenarioError, named_file, read_toml, scenario_from
from beaconforage.snapshots import STEPS_PER_HOUR, Frame, layout_message
from beaconforage.style import STYLE

__all__ = ["SPEEDS", "LiveSource", "ReplaySource", "Source", "make_app", "serve"]

STATIC = Path(__file__).with_name("static")

SPEEDS = (1, 3, 10, 30, 100, 300, 1000, 3000, 10000)
"""Speeds the page offers, in steps per second (3,200 steps are an hour of robot time)."""

DEFAULT_SPEED = 100
"""Steps per second when a page opens: a minute of watching shows about 1 h 50 min."""

FRAMES_PER_SECOND = 30
"""Ticks per second of a playing run; each sends one frame when the run moved."""

RESTART_NOTE = (
    "Changing a probability restarts the run from step 0 with the new values "
    "(same seed); the scenario's checks apply."
)

_log = logging.getLogger(__name__)


class Source(Protocol):
    """What a page watches: a live run or a recording."""

    layout: dict[str, Any]
    """The field and landmarks (`Simulation.layout()`, JSON-ready)."""

    def fresh(self) -> Source:
        """The same thing from its start, for another page."""

    def hello(self) -> dict[str, Any]:
        """What the page needs before the first frame."""

    @property
    def step(self) -> int:
        """The step shown now."""

    @property
    def finished(self) -> bool:
        """Whether there is nothing more to play."""

    def advance(self, steps: int) -> None:
        """Move on by `steps` simulated steps."""

    def step_once(self) -> None:
        """Move on by the smallest amount: one step, or one recorded frame."""

    def frame(self) -> Frame:
        """The world now."""


class LiveSource:
    """A run of a scenario file that the page can restart with other values.

    Args:
        path: The scenario file.
        overrides: `--set` overrides, applied first, every time the scenario is loaded.
        seed: The run's seed.
        probabilities: Values set from the page (name to value as typed), applied after
            `overrides` through the same validation as `--set`.

    Raises:
        ScenarioError: If the scenario (with the overrides) is invalid.
        ValueError: If the simulator cannot set it up.
    """

    def __init__(
        self,
        path: str | Path,
        overrides: Sequence[Override],
        seed: int,
        probabilities: dict[str, str] | None = None,
        data: dict[str, Any] | None = None,
    ) -> None:
        import beaconforage._core as core

        self.path = named_file(path)
        self.overrides = list(overrides)
        self.probabilities = dict(probabilities or {})
        self.seed = seed
        # The file is read once, at start: a page opened later needs it no more.
        self.data = read_toml(self.path) if data is None else data
        self.scenario: Scenario = scenario_from(self.data, str(self.path), self.overrides + self._page_overrides())
        try:
            self.simulation = core.Simulation(self.scenario.to_core(), seed)
        except ValueError as error:
            raise ScenarioError(str(path), str(error)) from None
        self.layout = layout_message(self.simulation.layout())

    @classmethod
    def start(cls, path: str | Path, overrides: Sequence[Override], seed: int) -> LiveSource:
        """The run `beaconforage view SCENARIO` shows first."""
        return cls(path, overrides, seed)

    def _page_overrides(self) -> list[Override]:
        known = ProbabilitySpec.model_fields
        changes = []
        for name, value in self.probabilities.items():
            if name not in known:
                raise ScenarioError(f"page: {name}", f"unknown probability (known: {', '.join(known)})")
            changes.append(Override(f"probabilities.{name}", str(value).strip(), f"page: {name} = {value}"))
        return changes

    def fresh(self) -> LiveSource:
        return LiveSource(self.path, self.overrides, self.seed, self.probabilities, self.data)

    def restarted(self, seed: int | None, probabilities: dict[str, str] | None) -> LiveSource:
        """A new run: `seed` (None: the next one) and these probabilities.

        Raises:
            ScenarioError: If a value is invalid; nothing changes then.
        """
        next_seed = self.seed + 1 if seed is None else seed
        if not 0 <= next_seed <= 2**64 - 1:
            raise ScenarioError("page: seed", f"{next_seed} is out of range (0 to 2**64 - 1)")
        values = self.probabilities if probabilities is None else {**self.probabilities, **probabilities}
        return LiveSource(self.path, self.overrides, next_seed, values, self.data)

    def hello(self) -> dict[str, Any]:
        return {
            "mode": "live",
            "name": self.scenario.name,
            "source": str(self.path),
            "seed": self.seed,
            "total_steps": self.simulation.total_steps,
            "robots": self.scenario.robots.count,
            "probabilities": self.scenario.probabilities.model_dump(),
            "note": RESTART_NOTE,
        }

    @property
    def step(self) -> int:
        return self.simulation.step

    @property
    def finished(self) -> bool:
        return self.simulation.finished

    def advance(self, steps: int) -> None:
        self.simulation.advance(steps)

    def step_once(self) -> None:
        self.simulation.advance(1)

    def frame(self) -> Frame:
        return Frame.from_snapshot(self.simulation.snapshot())


class ReplaySource:
    """A recording played back; `seek` jumps to any step.

    Args:
        recording: A recording read with `beaconforage.record.read_recording`.
    """

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self.layout = recording.layout
        self.index = 0
        self.cursor = float(recording.steps[0])  # in steps: slow speeds move between frames

    def fresh(self) -> ReplaySource:
        return ReplaySource(self.recording)

    def hello(self) -> dict[str, Any]:
        recording = self.recording
        return {
            "mode": "replay",
            "name": recording.scenario.get("name", "recording"),
            "source": str(recording.path),
            "seed": recording.seed,
            "total_steps": int(recording.steps[-1]),
            "robots": len(recording.robots["x"][0]),
            "probabilities": recording.scenario.get("probabilities", {}),
            "every": recording.every,
            "series": {
                "steps": recording.steps.tolist(),
                "pellets": recording.pellets_delivered.tolist(),
            },
        }

    @property
    def step(self) -> int:
        return int(self.recording.steps[self.index])

    @property
    def finished(self) -> bool:
        return self.index >= len(self.recording) - 1

    def advance(self, steps: int) -> None:
        self.cursor += steps
        self.index = self.recording.index_at(math.floor(self.cursor))

    def step_once(self) -> None:
        self.index = min(self.index + 1, len(self.recording) - 1)
        self.cursor = float(self.recording.steps[self.index])

    def seek(self, step: int) -> None:
        """Show the last frame taken at or before `step`."""
        self.index = self.recording.index_at(step)
        self.cursor = float(self.recording.steps[self.index])

    def frame(self) -> Frame:
        return self.recording.frame(self.index)


class _Page:
    """One open page: its source, whether it plays, and how fast."""

    def __init__(self, source: Source, socket: web.WebSocketResponse, speed: float) -> None:
        self.source = source
        self.socket = socket
        self.speed = speed
        self.playing = True

    async def send(self, message: dict[str, Any]) -> None:
        if not self.socket.closed:
            await self.socket.send_str(json.dumps(message, separators=(",", ":"), allow_nan=False))

    async def send_hello(self) -> None:
        hello = {
            "type": "hello",
            **self.source.hello(),
            "layout": self.source.layout,
            "style": STYLE,
            "pheromones": list(PHEROMONES),
            "steps_per_hour": STEPS_PER_HOUR,
            "speeds": list(SPEEDS),
        }
        await self.send(hello)
        await self.send_state()
        await self.send_frame()

    async def send_frame(self) -> None:
        await self.send({"type": "frame", **self.source.frame().to_message()})

    async def send_state(self) -> None:
        await self.send(
            {"type": "state", "playing": self.playing, "speed": self.speed, "finished": self.source.finished}
        )

    async def play(self) -> None:
        """Advance at `speed` steps per second while playing, a frame per tick."""
        loop = asyncio.get_running_loop()
        interval = 1.0 / FRAMES_PER_SECOND
        owed = 0.0  # steps due but not yet taken (speeds below the tick rate)
        deadline = loop.time()
        while not self.socket.closed:
            deadline = max(deadline + interval, loop.time())  # after a stall, no catching up
            await asyncio.sleep(deadline - loop.time())
            if not self.playing:
                owed = 0.0
                continue
            if self.source.finished:
                self.playing = False
                await self.send_state()
                continue
            owed += self.speed * interval
            steps = int(owed)
            if steps:
                owed -= steps
                self.source.advance(steps)
                await self.send_frame()

    async def handle(self, message: dict[str, Any]) -> None:
        kind = message.get("type")
        if kind == "play":
            self.playing = not self.source.finished
        elif kind == "pause":
            self.playing = False
        elif kind == "step":
            self.playing = False
            if not self.source.finished:
                self.source.step_once()
            await self.send_frame()
        elif kind == "speed":
            value = float(_number(message, "value"))
            if not 0 < value <= max(SPEEDS):
                raise ValueError(f"speed {value:g}: must be from 1 to {max(SPEEDS)} steps per second")
            self.speed = value
        elif kind == "seek" and isinstance(self.source, ReplaySource):
            self.source.seek(_integer(message, "step"))
            await self.send_frame()
        elif kind == "restart" and isinstance(self.source, LiveSource):
            probabilities = message.get("probabilities")
            if probabilities is not None and not isinstance(probabilities, dict):
                raise ValueError("probabilities must be an object")
            seed = None if message.get("seed") is None else _integer(message, "seed")
            self.source = self.source.restarted(seed, {str(k): str(v) for k, v in (probabilities or {}).items()})
            self.playing = True
            await self.send_hello()
            return
        elif kind == "restart" and isinstance(self.source, ReplaySource):
            self.source = self.source.fresh()
            await self.send_hello()
            return
        else:
            raise ValueError(f"unknown message {kind!r}")
        await self.send_state()


def _decode(text: str) -> dict[str, Any]:
    """A page's message: a JSON object with a `type`.

    Raises:
        ValueError: For anything else, saying what was wrong.
    """
    try:
        message = json.loads(text)
    except RecursionError:
        raise ValueError("a message nested too deeply") from None
    except ValueError as error:
        raise ValueError(f"a message that is not JSON ({error})") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise ValueError('a message must be a JSON object with a "type"')
    return message


def _number(message: dict[str, Any], key: str) -> float:
    value = message.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, not {json.dumps(value)[:40]}")
    return value


def _integer(message: dict[str, Any], key: str) -> int:
    value = message.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{key} must be an integer, not {json.dumps(value)[:40]}")
    return value


def _report_crash(player: asyncio.Task[None]) -> None:
    """A playing loop that died of a bug is logged, not lost with its task."""
    if not player.cancelled() and (error := player.exception()) is not None:
        _log.error("the viewer stopped playing a page", exc_info=error)


LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
"""Host names a page on this machine reaches a loopback-bound viewer by."""

MAX_PAGES = 8
"""Pages watching at once; each runs its own simulation."""


@dataclasses.dataclass(frozen=True)
class Guard:
    """Who may talk to the viewer (its own page only, never another web page).

    Attributes:
        hosts: Host names the HTTP requests may name (against DNS rebinding); None when
            the token guards instead (a viewer bound beyond loopback).
        token: A per-session secret every request must carry (`?token=`), or None.
        max_pages: Pages connected at once.
    """

    hosts: frozenset[str] | None = LOOPBACK_NAMES
    token: str | None = None
    max_pages: int = MAX_PAGES

    @classmethod
    def for_host(cls, host: str) -> Guard:
        """Loopback names for a loopback viewer; a fresh token for one bound beyond it."""
        if host in LOOPBACK_NAMES or host.startswith("127."):
            return cls()
        return cls(hosts=None, token=secrets.token_urlsafe(18))

    def refusal(self, request: web.Request) -> str | None:
        """Why `request` is refused, or None."""
        if self.hosts is not None and (request.url.host or "") not in self.hosts:
            return f"unknown host {request.host!r}: open the viewer at the address it printed"
        if self.token is not None and not secrets.compare_digest(request.query.get("token", ""), self.token):
            return "missing or wrong token: open the viewer at the address it printed"
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{request.scheme}://{request.host}":
            return f"a page from {origin} may not use this viewer"
        return None


def make_app(source: Source, speed: float = DEFAULT_SPEED, guard: Guard = Guard()) -> web.Application:
    """The aiohttp application: the page at `/`, its files under `/static/`, `/ws`.

    Every page that connects to `/ws` watches `source.fresh()`. `guard` refuses requests
    from anything but the viewer's own page, and pages past its limit.
    """
    pages: set[_Page] = set()

    @web.middleware
    async def guarded(request: web.Request, handler: Any) -> web.StreamResponse:
        if not request.path.startswith("/static/") and (reason := guard.refusal(request)) is not None:
            return web.Response(status=403, text=reason + "\n")
        return await handler(request)

    async def index(_request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def websocket(request: web.Request) -> web.StreamResponse:
        if len(pages) >= guard.max_pages:
            return web.Response(status=503, text=f"{guard.max_pages} pages are watching already: close one\n")
        socket = web.WebSocketResponse(heartbeat=30, max_msg_size=1 << 20)
        await socket.prepare(request)
        page = _Page(source.fresh(), socket, speed)
        pages.add(page)
        await page.send_hello()
        player = asyncio.create_task(page.play())
        player.add_done_callback(_report_crash)
        try:
            async for message in socket:
                if message.type != WSMsgType.TEXT:
                    continue
                try:
                    await page.handle(_decode(message.data))
                except (ScenarioError, ValueError, KeyError, TypeError) as error:
                    await page.send({"type": "error", "message": str(error) or type(error).__name__})
        finally:
            pages.discard(page)
            player.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):  # a crash was logged
                await player
        return socket

    app = web.Application(middlewares=[guarded])
    app.router.add_get("/", index)
    app.router.add_get("/ws", websocket)
    app.router.add_static("/static/", STATIC, append_version=False)
    return app


async def _serve(
    source: Source, host: str, port: int, speed: float, on_ready: Any, stop: asyncio.Event | None
) -> None:
    guard = Guard.for_host(host)
    runner = web.AppRunner(make_app(source, speed, guard), access_log=None, handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    bound_host, bound_port = runner.addresses[0][:2]
    shown = f"[{bound_host}]" if ":" in bound_host else bound_host
    on_ready(f"http://{shown}:{bound_port}/" + (f"?token={guard.token}" if guard.token else ""))
    try:
        await (stop.wait() if stop is not None else asyncio.Event().wait())
    finally:
        await runner.cleanup()


def serve(
    source: Source,
    host: str = "127.0.0.1",
    port: int = 0,
    speed: float = DEFAULT_SPEED,
    on_ready: Any = print,
    stop: asyncio.Event | None = None,
) -> None:
    """Serve the viewer until interrupted (Ctrl-C) or until `stop` is set.

    Args:
        source: What the pages watch (`LiveSource` or `ReplaySource`).
        host: The address to listen on; the default accepts only this machine.
        port: The port; 0 picks a free one.
        speed: Steps per second when a page opens.
        on_ready: Called with the page's URL once the server listens.
        stop: Set it (from the loop's thread) to stop the server.
    """
    asyncio.run(_serve(source, host, port, speed, on_ready, stop))
