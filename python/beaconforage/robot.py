"""robot.toml: the configuration of one real robot, validated like a scenario, and the
runtime that drives it (`beaconforage robot --config robot.toml`, docs/robot.md).

The file holds the body (wheel base, speeds, encoder ticks), where the motor board is
(a serial port, or the firmware run in simavr as a bench rig), the camera (a V4L2 device,
a directory of pictures, or rendered on a bench rig; its intrinsics from `beaconforage
camera calibrate`; the tag size), the beacons (their AprilTags, their motes and, on a
bench rig, where they stand), the motes' radio and swarm key, the controller's constants
and probabilities, and the telemetry log. Defaults live here only: the runtime
(`crates/forage-robot`, the program `forage-robot`) receives every value resolved.

Example:
    >>> config = load_robot("robot.toml")  # doctest: +SKIP
    >>> summary = run_robot(config)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from beaconforage.addresses import socket_address
from beaconforage.diagnostics import constraint, format_value, translate
from beaconforage.files import read_key_file
from beaconforage.scenario import ControllerSpec, ProbabilitySpec, ScenarioError, read_toml

__all__ = ["ROBOT_PROGRAM", "RobotConfig", "load_robot", "robot_program", "run_robot", "telemetry_recording"]

ROBOT_PROGRAM = "forage-robot"
"""The runtime's program, built by `make robot` (`cargo build --release -p forage-robot`)."""

# The checkout this module runs from: the firmware and the runtime are built there (`make
# firmware`, `make robot`) and are not package data; an installed wheel finds the runtime on
# the PATH or in $BEACONFORAGE_ROBOT, and a robot.toml names the firmware's files.
_REPOSITORY = Path(__file__).resolve().parents[2]
_U16 = 2**16 - 1
_U32 = 2**32 - 1
Probability = Annotated[float, Field(ge=0.0, le=1.0)]
Metres = Annotated[float, Field(gt=0)]
# TOML arrays of numbers (strict mode takes no tuple from TOML), and paths as strings.
Place = Annotated[list[float], Field(min_length=2, max_length=2)]
Pose = Annotated[list[float], Field(min_length=3, max_length=3)]
Distortion = Annotated[list[float], Field(min_length=5, max_length=5)]
FilePath = Annotated[Path, Field(strict=False)]


def _constraint(key: str, value: Any, reason: str) -> PydanticCustomError:
    """A rule across keys broken, reported at `key` (showing `value` unless None)."""
    return constraint(key, None if value is None else format_value(value), reason)


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class BodySpec(_Table):
    """The robot's body and how its motor programs run (docs/robot.md section 3)."""

    # The bounds are what a board of docs/motor-board.md can be: its speeds are mm/s in an
    # i16 and its watchdog a u16 of milliseconds, and below a mm/s a motor never turns.
    wheel_base: float = Field(0.12, gt=0, le=2.0)
    radius: Metres = 0.08
    ticks_per_m: int = Field(5000, ge=1, le=1_000_000)
    max_speed: float = Field(0.4, ge=0.001, le=5.0)
    drive_speed: float = Field(0.2, ge=0.001, le=5.0)
    turn_speed: float = Field(0.1, ge=0.001, le=5.0)
    watchdog_ms: int = Field(500, ge=50, le=10_000)
    control_hz: float = Field(20.0, ge=1, le=1000)
    interaction_distance: Metres = 0.32
    grip_distance: Metres = 0.12
    travel_leg: Metres = 0.6
    bump_back_off: Metres = 0.15
    lost_sight_s: float = Field(10.0, gt=0, le=3600)
    motion_timeout_s: float = Field(60.0, gt=0, le=3600)
    spiral_spacing: Metres = 0.3
    spiral_legs: int = Field(12, ge=1, le=_U32)

    @model_validator(mode="after")
    def _speeds(self) -> BodySpec:
        for key in ("drive_speed", "turn_speed"):
            if getattr(self, key) > self.max_speed:
                raise _constraint(f"body.{key}", getattr(self, key), f"must be at most body.max_speed ({self.max_speed:g})")
        # The board stops the motors when no command came for watchdog_ms: the loop must
        # send one at least twice in that time.
        if 1 / self.control_hz >= self.watchdog_ms / 2000:
            raise _constraint(
                "body.control_hz", self.control_hz, f"must exceed 2000 / body.watchdog_ms ({2000 / self.watchdog_ms:g}): the board's watchdog would stop the motors"
            )
        return self


class SimulatorSpec(_Table):
    """board-sim running the firmware: a bench rig (`make firmware` builds both)."""

    board_sim: FilePath = _REPOSITORY / "firmware" / "build" / "board-sim"
    firmware: FilePath = _REPOSITORY / "firmware" / "build" / "motor-board.elf"
    start: Pose = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    beacon_in_jaws: bool = False


class BoardSpec(_Table):
    """Where the motor board is: `port`, or `simulator`."""

    port: str | None = None
    simulator: SimulatorSpec | None = None
    boot_s: float = Field(3.0, gt=0, le=600)

    @model_validator(mode="after")
    def _one(self) -> BoardSpec:
        if (self.port is None) == (self.simulator is None):
            raise _constraint("board", None, "give exactly one of board.port and board.simulator")
        return self


class CameraSpec(_Table):
    """The camera: one source of frames, the intrinsics of `camera calibrate`, the tags."""

    device: FilePath | None = None
    directory: FilePath | None = None
    rendered: bool = False
    width: int = Field(ge=1, le=_U32)
    height: int = Field(ge=1, le=_U32)
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    distortion: Distortion = Field(default_factory=lambda: [0.0] * 5)
    tag_size: Metres = 0.1
    forward: float = Field(0.05, ge=0)
    threads: int = Field(2, ge=1, le=64)

    @model_validator(mode="after")
    def _one_source(self) -> CameraSpec:
        if (self.device is not None) + (self.directory is not None) + self.rendered != 1:
            raise _constraint("camera", None, "give exactly one of camera.device, camera.directory and camera.rendered = true")
        return self


class BeaconEntry(_Table):
    """One beacon: its id (its mote's), kind, the AprilTags it wears and its mote."""

    beacon: int = Field(ge=0, le=_U32)
    kind: Literal["nest", "food", "regular"]
    tags: list[Annotated[int, Field(ge=0, le=586)]] = Field(min_length=1)
    mote: str
    at: Place | None = None

    @field_validator("mote")
    @classmethod
    def _address(cls, mote: str) -> str:
        return _socket_address(mote, "mote")


class MotesSpec(_Table):
    """The beacon motes' radio (docs/protocol.md; defaults of RFC 7252 and the paper)."""

    tick_ms: int = Field(1125, ge=1, le=_U32)
    ack_timeout_ms: int = Field(2000, ge=1, le=_U32)
    max_retransmit: int = Field(4, ge=0, le=20)
    double_send: bool = True
    lease: int = Field(270, ge=1, le=2**63)
    key_file: FilePath | None = None
    bind: str = "0.0.0.0:0"

    @field_validator("bind")
    @classmethod
    def _address(cls, bind: str) -> str:
        return _socket_address(bind, "bind")


class RobotControllerSpec(ControllerSpec):
    """The scenario's `[controller]`, with the beacon range in metres and the dispenser."""

    gamma: float | None = Field(0.99, gt=0, le=1)
    beacon_range: Metres = 3.2
    dispenser: list[Annotated[int, Field(ge=0, le=_U32)]] = Field(default_factory=list)


class RobotProbabilities(_Table):
    """The scenario's probabilities a robot draws (the simulated realities are real here)."""

    p_follow: Probability = ProbabilitySpec.model_fields["p_follow"].default
    p_explore: Probability = ProbabilitySpec.model_fields["p_explore"].default
    p_acquire: Probability = ProbabilitySpec.model_fields["p_acquire"].default
    p_return: Probability = ProbabilitySpec.model_fields["p_return"].default
    p_deploy: Probability = ProbabilitySpec.model_fields["p_deploy"].default
    p_optimize: Probability = ProbabilitySpec.model_fields["p_optimize"].default
    p_remove: Probability = ProbabilitySpec.model_fields["p_remove"].default
    p_give_up: Probability = ProbabilitySpec.model_fields["p_give_up"].default


class TelemetrySpec(_Table):
    log: FilePath = Path("robot-telemetry.jsonl")


class RobotConfig(_Table):
    """A validated robot.toml. Relative paths are taken from the file's folder."""

    name: str = "robot"
    robot_id: int = Field(1, ge=0, le=_U32)
    seed: int = Field(1, ge=0, le=2**64 - 1)
    body: BodySpec = Field(default_factory=BodySpec)
    board: BoardSpec
    camera: CameraSpec
    beacons: list[BeaconEntry] = Field(min_length=1)
    motes: MotesSpec = Field(default_factory=MotesSpec)
    controller: RobotControllerSpec = Field(default_factory=RobotControllerSpec)
    probabilities: RobotProbabilities = Field(default_factory=RobotProbabilities)
    telemetry: TelemetrySpec = Field(default_factory=TelemetrySpec)

    @model_validator(mode="after")
    def _consistent(self) -> RobotConfig:
        ids = [entry.beacon for entry in self.beacons]
        for i, entry in enumerate(self.beacons):
            if ids.index(entry.beacon) != i:
                raise _constraint(f"beacons[{i}].beacon", entry.beacon, "another beacon has this id")
            for tag in entry.tags:
                owners = [j for j, other in enumerate(self.beacons) if tag in other.tags]
                if owners[0] != i or entry.tags.count(tag) > 1:
                    raise _constraint(f"beacons[{i}].tags", entry.tags, f"tag {tag} is worn by another beacon too")
            if self.camera.rendered and entry.at is None:
                raise _constraint(f"beacons[{i}].at", None, "a rendered camera needs every beacon's place (at = [x, y])")
        motes = [entry.mote for entry in self.beacons]
        for i, entry in enumerate(self.beacons):
            if motes.index(entry.mote) != i:
                raise _constraint(f"beacons[{i}].mote", entry.mote, f"beacons[{motes.index(entry.mote)}] has this mote's address too")
            if _address_family(entry.mote) != _address_family(self.motes.bind):
                raise _constraint(f"beacons[{i}].mote", entry.mote, f"motes.bind ({self.motes.bind}) is of the other IP version")
        for kind in ("nest", "food"):
            if sum(entry.kind == kind for entry in self.beacons) > 1:
                raise _constraint("beacons", kind, f"at most one {kind} beacon")
        for i, beacon in enumerate(self.controller.dispenser):
            if beacon not in ids:
                raise _constraint(f"controller.dispenser[{i}]", beacon, "no beacon of beacons has this id")
        if self.camera.rendered and self.board.simulator is None:
            raise _constraint("camera.rendered", True, "a rendered camera needs board.simulator (a bench rig)")
        return self

    def resolved(self, seconds: float | None = None, iterations: int | None = None) -> dict[str, Any]:
        """What the runtime receives (`crates/forage-robot/src/config.rs`): every value,
        paths absolute, the swarm key read, to stop after `seconds` or `iterations` of
        the controller's loop (None: never)."""
        data = self.model_dump(mode="json")
        camera = data["camera"]
        source: Any = "rendered" if self.camera.rendered else None
        if self.camera.device is not None:
            source = {"device": camera["device"]}
        elif self.camera.directory is not None:
            source = {"directory": camera["directory"]}
        for key in ("device", "directory", "rendered"):
            del camera[key]
        camera["source"] = source
        camera["lens"] = {key: camera.pop(key) for key in ("width", "height", "fx", "fy", "cx", "cy", "distortion")}
        key_file = data["motes"].pop("key_file")
        data["motes"]["key"] = None if key_file is None else read_key_file(Path(key_file), "motes.key_file").hex()
        # The runtime reads the scenario's own [controller] and probabilities (forage-sim's
        # ControllerSpec and ProbabilitySpec); the world's occlusion and silent motes are
        # the real world's here, never drawn.
        controller = data["controller"]
        data["controller"] = {"constants": controller, "beacon_range": controller.pop("beacon_range"), "dispenser": controller.pop("dispenser")}
        data["probabilities"] |= {"p_occlude": 0.0, "p_unreliable": 0.0}
        data["seconds"] = seconds
        data["iterations"] = iterations
        return data


def _socket_address(text: str, what: str) -> str:
    """`text` if it is `a.b.c.d:port` or `[v6]:port`, as Rust's SocketAddr reads them."""
    if socket_address(text) is None:
        raise PydanticCustomError("address", f"not an IP:PORT {what} address (like 192.168.1.20:5683 or [fd00::20]:5683)")
    return text


def _address_family(text: str) -> int | None:
    """4 or 6 for a socket address of that IP version, None for anything else."""
    address = socket_address(text)
    return None if address is None else address[0].version


def load_robot(path: str | Path) -> RobotConfig:
    """Read and validate a robot.toml; relative paths in it are from its folder.

    Raises:
        ScenarioError: One line naming the file, the key and the value at fault.
    """
    source = str(path)
    data = read_toml(path)
    try:
        config = RobotConfig.model_validate(data)
    except ValidationError as error:
        first, *rest = error.errors(include_url=False)
        raise translate(first, data, source, {}, len(rest), RobotConfig) from None
    folder = Path(path).resolve().parent
    anchored = {}
    for table, key in (("camera", "device"), ("camera", "directory"), ("motes", "key_file"), ("telemetry", "log")):
        value = getattr(getattr(config, table), key)
        if value is not None:
            anchored[(table, key)] = folder / value
    if config.board.simulator is not None:
        for key in ("board_sim", "firmware"):
            full = folder / getattr(config.board.simulator, key)
            if not full.is_file():
                raise ScenarioError(source, "no such file (`make firmware` builds it)", f"board.simulator.{key}", _path(full))
            setattr(config.board.simulator, key, full)
    for (table, key), full in anchored.items():
        setattr(getattr(config, table), key, full)
    for key, wanted in (("device", Path.exists), ("directory", Path.is_dir)):
        value = getattr(config.camera, key)
        if value is not None and not wanted(value):
            raise ScenarioError(source, f"no such {'device' if key == 'device' else 'folder'}", f"camera.{key}", _path(value))
    if config.board.port is not None and not Path(config.board.port).exists():
        raise ScenarioError(source, "no such serial port (is the board plugged in?)", "board.port", _path(config.board.port))
    if config.motes.key_file is not None:
        try:
            read_key_file(config.motes.key_file, "the swarm key")
        except ValueError as error:
            raise ScenarioError(source, str(error).removeprefix(f"the swarm key {config.motes.key_file}: "), "motes.key_file", _path(config.motes.key_file)) from None
    log = config.telemetry.log
    if not log.parent.is_dir():
        raise ScenarioError(source, f"directory {log.parent} does not exist", "telemetry.log", _path(log))
    inputs = [Path(path), config.motes.key_file, *(getattr(config.board.simulator, key) for key in ("board_sim", "firmware") if config.board.simulator)]
    for given in inputs:
        if given is not None and log.exists() and given.exists() and log.samefile(given):
            raise ScenarioError(source, f"that is {given}, an input of the robot; it is never overwritten", "telemetry.log", _path(log))
    return config


def _path(path: str | Path) -> str:
    """A path as an error message shows it: whole, in quotes."""
    return format_value(str(path), limit=len(str(path)) + 2)


def robot_program() -> str:
    """The runtime's program: `$BEACONFORAGE_ROBOT`, on the PATH, or built in this checkout.

    Raises:
        ValueError: If it is nowhere, saying how to build it.
    """
    named = os.environ.get("BEACONFORAGE_ROBOT")
    for candidate in (named, shutil.which(ROBOT_PROGRAM), _REPOSITORY / "target" / "release" / ROBOT_PROGRAM):
        if candidate is not None and Path(candidate).is_file():
            return str(candidate)
    raise ValueError(f"the robot runtime {ROBOT_PROGRAM} is not built (run `make robot`, or set BEACONFORAGE_ROBOT)")


def run_robot(
    config: RobotConfig, seconds: float | None = None, iterations: int | None = None, program: str | None = None
) -> str:
    """Run the robot until Ctrl-C (or for `seconds`, or `iterations` of the controller's
    loop) with the runtime `program` (default: `robot_program()`); the runtime's closing
    line. Ctrl-C reaches the runtime too, which
    stops the motors and closes its log; then this returns as after `seconds`.

    Raises:
        ValueError: If the runtime is not built or the robot stopped on an error (the
            message is the runtime's, naming the part that failed).
    """
    program = program or robot_program()
    resolved = config.resolved(seconds, iterations)
    with tempfile.NamedTemporaryFile("w", suffix=".json", prefix="robot-", delete=False) as handle:
        json.dump(resolved, handle)
    try:
        with subprocess.Popen([program, handle.name], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as child:
            # SIGTERM is passed on, so that the runtime stops the motors; Ctrl-C reaches it
            # with this process's group, and again here in case it was sent to this process alone.
            previous = signal.signal(signal.SIGTERM, lambda *_: child.send_signal(signal.SIGTERM))
            try:
                out, err = child.communicate()
            except KeyboardInterrupt:
                child.send_signal(signal.SIGINT)
                out, err = child.communicate()
            finally:
                signal.signal(signal.SIGTERM, previous)
    finally:
        os.unlink(handle.name)
    if child.returncode != 0:
        raise ValueError(_failure(err) or f"{program} exited with {child.returncode}")
    return out.strip()


def _failure(stderr: str) -> str | None:
    """The runtime's own last word on why it stopped (a `forage-robot: ` line), else the
    last line of what it wrote (a Rust panic's message comes before its note on backtraces)."""
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    own = [line for line in lines if line.startswith(f"{ROBOT_PROGRAM}: ")]
    if own:
        return own[-1].removeprefix(f"{ROBOT_PROGRAM}: ")
    panics = [line for line in lines if "panicked at" in line]
    if panics:
        at = lines.index(panics[-1])
        return " ".join(lines[at : at + 2])
    return lines[-1] if lines else None


def kind_of(config: RobotConfig, beacon: int) -> str:
    """The kind of the configuration's beacon `beacon`."""
    return next(entry.kind for entry in config.beacons if entry.beacon == beacon)


def telemetry_recording(config: RobotConfig, out: str | Path) -> int:
    """Turn the robot's telemetry log into a recording that `beaconforage view --replay`
    and `render` play (one robot; the beacons it saw, where it saw them); the frames.

    Raises:
        ValueError: If the log holds no frame.
    """
    import numpy as np

    from beaconforage._core import PLACES, PROGRAMS
    from beaconforage.record import Recorder
    from beaconforage.snapshots import BEACON_FIELDS, KIND_FOOD, KIND_NEST, KIND_REGULAR, PLACE_FIELD, ROBOT_FIELDS, Frame

    path = config.telemetry.log
    frames = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    if not frames:
        raise ValueError(f"telemetry log {path}: no frames (did the robot start?)")
    kinds = {"nest": KIND_NEST, "food": KIND_FOOD, "regular": KIND_REGULAR}
    # A recording's beacon is its index, the landmarks first (the nest, then the food):
    # the robot's beacon ids are renumbered so, its c, p and n with them.
    ids = sorted((entry.beacon for entry in config.beacons), key=lambda b: (kinds[kind_of(config, b)], b))
    index_of = {beacon: index for index, beacon in enumerate(ids)} | {-1: -1}
    places = [(b["x"], b["y"]) for f in frames for b in f["beacons"]] + [(f["robot"]["x"], f["robot"]["y"]) for f in frames]
    margin = 4 * config.body.radius
    x0, y0 = min(p[0] for p in places) - margin, min(p[1] for p in places) - margin
    width = max(p[0] for p in places) - x0 + margin
    height = max(p[1] for p in places) - y0 + margin
    # A landmark stands where it was first seen, also in the frames before that.
    first_seen: dict[int, dict[str, Any]] = {}
    for frame in reversed(frames):
        first_seen.update((beacon["id"], beacon) for beacon in frame["beacons"])
    last: dict[int, dict[str, Any]] = {}
    recorder = Recorder(config.model_dump(mode="json"), config.seed, every=1)
    for frame in frames:
        last.update((beacon["id"], beacon) for beacon in frame["beacons"])
        robot = frame["robot"]
        robots = {
            "x": [robot["x"] - x0], "y": [robot["y"] - y0], "heading": [robot["heading"]], "released": [True],
            "ferrying": [robot["ferrying"]], "food": [robot["food"]], "beacons_carried": [robot["beacons_carried"]],
            "c": [index_of[robot["c"]]], "p": [index_of[robot["p"]]], "n": [index_of[robot["n"]]],
            "program": [PROGRAMS.index(robot["program"])],
        }  # fmt: skip
        beacons: dict[str, list[Any]] = {name: [] for name in BEACON_FIELDS}
        for beacon in ids:
            seen = last.get(beacon)
            kind = kind_of(config, beacon)
            drawn = seen or (first_seen.get(beacon) if kind != "regular" else None)
            beacons["kind"].append(kinds[kind])
            beacons["x"].append(drawn["x"] - x0 if drawn else 0.0)
            beacons["y"].append(drawn["y"] - y0 if drawn else 0.0)
            # A beacon not seen yet is drawn nowhere, as a removed one.
            beacons["place"].append(PLACE_FIELD if seen else PLACES.index("removed"))
            beacons["deployed"].append(bool(seen and seen["deployed"]))
            beacons["lock"].append(seen["lock"] if seen and seen["lock"] is not None else -1)
            beacons["disused"].append(bool(seen and seen["disused"]))
            for name in ("foraging", "ferrying", "wandering"):
                beacons[name].append(seen[name] if seen and seen[name] is not None else 0.0)
        recorder.add(
            Frame(
                step=frame["step"],
                pellets_delivered=frame["pellets_delivered"],
                robots={name: np.asarray(robots[name], dtype=dtype) for name, dtype in ROBOT_FIELDS.items()},
                beacons={name: np.asarray(beacons[name], dtype=dtype) for name, dtype in BEACON_FIELDS.items()},
                activity=np.zeros(0, dtype=np.int64),
            )
        )
    def disks(kind: str) -> list[list[float]]:
        at = {beacon: (seen["x"] - x0, seen["y"] - y0) for beacon, seen in first_seen.items()}
        return [[*at.get(beacon, (0.0, 0.0)), 3 * config.body.radius] for beacon in ids if kind_of(config, beacon) == kind]

    recorder.layout = {
        "width": width, "height": height, "robot_radius": config.body.radius,
        "beacon_range": config.controller.beacon_range, "interaction_distance": config.body.interaction_distance,
        "nests": disks("nest"), "foods": disks("food"), "walls": [], "solid_walls": [], "activity": [],
        "programs": list(PROGRAMS), "places": list(PLACES),
    }  # fmt: skip
    recorder.save(out)
    return len(frames)
