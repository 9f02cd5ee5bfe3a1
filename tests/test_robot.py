"""`beaconforage robot`: robot.toml validated like a scenario, and the robot in a box: the
runtime (`forage-robot`), the motor board's firmware in simavr (board-sim), a camera fed
with frames rendered from the body's true pose, and the beacons as motes of
`beaconforage mote serve`, all joined as on a real robot (docs/robot.md)."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import cbor2
import pytest
from aiocoap import GET
from beaconforage.record import read_recording
from beaconforage.robot import load_robot
from beaconforage.scenario import ScenarioError
from conftest import REPO, beaconforage, command, serving
from test_mote_aiocoap import Client

pytestmark = pytest.mark.core

FIRMWARE = REPO / "firmware" / "build"
NEST, FOOD, PLACED = (0.45, 0.0), (30.0, 30.0), (0.3, 1.6)
START = (-0.1, -0.1, 0.5)  # the body's pose in the world: odometry counts from it
INTERACTION = 0.32  # body.interaction_distance's default


def robot_toml(motes: list[str], extra: str = "", places: tuple[tuple[float, float], ...] = (NEST, FOOD, PLACED)) -> str:
    """A bench rig in front of a nest, with a placed beacon to its left and the food far
    out of sight; the controller's random choices that would wander off are switched off
    (p_explore, p_acquire, p_deploy, p_give_up), so its path is the paper's: to the nest,
    to the only neighbour (by WANDERING), and back."""
    beacons = "".join(
        f'[[beacons]]\nbeacon = {i}\nkind = "{kind}"\ntags = [{i}]\nmote = "{mote}"\nat = [{at[0]}, {at[1]}]\n'
        for i, (kind, mote, at) in enumerate(zip(("nest", "food", "regular"), motes, places, strict=True))
    )
    return f"""name = "box"
[board]
simulator = {{ start = [{START[0]}, {START[1]}, {START[2]}] }}
[camera]
rendered = true
width = 640
height = 480
fx = 600.0
fy = 600.0
cx = 320.0
cy = 240.0
[body]
turn_speed = 0.2
drive_speed = 0.3
[motes]
tick_ms = 100
ack_timeout_ms = 200
[probabilities]
p_explore = 0.0
p_acquire = 0.0
p_deploy = 0.0
p_give_up = 0.0
[telemetry]
log = "telemetry.jsonl"
{extra}
{beacons}"""


def test_the_robot_in_a_box_leaves_the_nest_visits_a_beacon_writes_it_and_comes_back(tmp_path: Path) -> None:
    with serving(3, "--tick-ms", "100", seconds=240) as base:
        motes = [f"127.0.0.1:{base + i}" for i in range(3)]
        config = tmp_path / "robot.toml"
        config.write_text(robot_toml(motes))
        done = beaconforage("robot", "--config", config, "--iterations", "3", "--seconds", "150", "--record", tmp_path / "box.bfrec")
        assert done.returncode == 0, done.stdout + done.stderr
        client = Client()
        placed = cbor2.loads(client.request(GET, f"coap://{motes[2]}/b").payload)
        nest = cbor2.loads(client.request(GET, f"coap://{motes[0]}/b").payload)
    assert "3 loop iterations" in done.stdout and "(0 unanswered)" in done.stdout, done.stdout
    frames = [json.loads(line) for line in (tmp_path / "telemetry.jsonl").read_text().splitlines()]

    # The controller's current beacon: the nest, the placed beacon, the nest again.
    visits: list[int] = []
    for frame in frames:
        c = frame["robot"]["c"]
        if c != -1 and (not visits or visits[-1] != c):
            visits.append(c)
    assert visits == [0, 2, 0]

    # The body truly went there and back (board-sim's pose, not the robot's estimate).
    truth = [frame["truth"] for frame in frames]
    assert min(math.dist(pose[:2], PLACED) for pose in truth) <= INTERACTION
    assert math.dist(truth[-1][:2], NEST) <= INTERACTION + 0.1
    # Odometry from the encoders, in the frame of the start, kept up with the body.
    last = frames[-1]["robot"]
    assert math.dist(in_world(last["x"], last["y"]), truth[-1][:2]) < 0.05, (last, truth[-1])
    assert abs(math.remainder(START[2] + last["heading"] - truth[-1][2], math.tau)) < 0.05

    # Its writes are in the motes: each beacon's FERRYING from the nest's reward (D5),
    # passed on by Equation 1, and WANDERING counted down (docs/protocol.md 3.4).
    assert nest[4] > 0 and nest[5] < 0, nest
    assert placed[4] > 0 and placed[5] < 0 and placed[6] >= 1, placed

    # The telemetry plays back as a recording of one robot and the three beacons.
    recording = read_recording(tmp_path / "box.bfrec")
    assert len(recording) == len(frames)
    assert recording.robots["x"].shape == (len(frames), 1) and recording.beacons["kind"].shape == (len(frames), 3)
    steps = [frame["step"] for frame in frames]
    assert list(recording.steps) == steps and all(b > a for a, b in itertools.pairwise(steps))
    # Drawn where the telemetry put it, moved into the recording's field by one offset.
    shift = recording.robots["x"][0, 0] - frames[0]["robot"]["x"], recording.robots["y"][0, 0] - frames[0]["robot"]["y"]
    for frame, x, y in zip(frames, recording.robots["x"][:, 0], recording.robots["y"][:, 0], strict=True):
        assert (x - shift[0], y - shift[1]) == pytest.approx((frame["robot"]["x"], frame["robot"]["y"]), abs=1e-5)  # float32


def in_world(x: float, y: float) -> tuple[float, float]:
    """A point in the frame of the start, in the world's."""
    sx, sy, heading = START
    return sx + math.cos(heading) * x - math.sin(heading) * y, sy + math.sin(heading) * x + math.cos(heading) * y


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


MOTES = ["127.0.0.1:5683", "127.0.0.1:5684", "127.0.0.1:5685"]
SIMULATOR = f"simulator = {{ start = [{START[0]}, {START[1]}, {START[2]}] }}"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("[body]\nturn_speed = 0.2", "[body]\nturn_speed = 0.5"), "body.turn_speed = 0.5: must be at most body.max_speed (0.4)"),
        (("rendered = true", "rendered = true\ndevice = '/dev/null'"), "camera: give exactly one of camera.device"),
        (('tags = [2]', 'tags = [0]'), "beacons[2].tags = [0]: tag 0 is worn by another beacon too"),
        (('mote = "127.0.0.1:5685"', 'mote = "beacon-2:5683"'), 'beacons[2].mote = "beacon-2:5683": not an IP:PORT mote address'),
        (("p_give_up = 0.0", "p_give_up = 1.5"), "probabilities.p_give_up = 1.5: must be at most 1"),
        (("[telemetry]", "[telemetry]\nevery = 3"), "telemetry.every = 3: unknown key"),
        ((SIMULATOR, 'port = "/dev/no-such-board"'), "camera.rendered = true: a rendered camera needs board.simulator"),
        (("rendered = true", 'directory = "no-frames"'), 'camera.directory = "{folder}/no-frames": no such folder'),
        ((SIMULATOR, "simulator = { start = [0.0, 0.0] }"), "board.simulator.start = [0.0, 0.0]"),
        (('mote = "127.0.0.1:5685"', 'mote = "127.0.0.1:5684"'), 'beacons[2].mote = "127.0.0.1:5684": beacons[1] has this mote\'s address too'),
        (('mote = "127.0.0.1:5685"', 'mote = "127.0.0.1:+80"'), 'beacons[2].mote = "127.0.0.1:+80": not an IP:PORT mote address'),
        (('mote = "127.0.0.1:5685"', 'mote = "[fe80::1%2]:5683"'), 'beacons[2].mote = "[fe80::1%2]:5683": not an IP:PORT mote address'),
        (('mote = "127.0.0.1:5685"', 'mote = "::1:5683"'), 'beacons[2].mote = "::1:5683": not an IP:PORT mote address'),
        (('mote = "127.0.0.1:5685"', 'mote = "[::1]:5685"'), 'beacons[2].mote = "[::1]:5685": motes.bind (0.0.0.0:0) is of the other IP version'),
        (("[body]\n", "[body]\ncontrol_hz = 3.0\n"), "body.control_hz = 3.0: must exceed 2000 / body.watchdog_ms (4)"),
        (("[body]\n", "[body]\nwatchdog_ms = 20\n"), "body.watchdog_ms = 20: must be at least 50"),
        (("[body]\n", "[body]\nticks_per_m = 10000000\n"), "body.ticks_per_m = 10000000: must be at most 1000000"),
        (("[board]\n", "[board]\nboot_s = inf\n"), "board.boot_s = inf"),
        (('log = "telemetry.jsonl"', 'log = "logs/telemetry.jsonl"'), 'telemetry.log = "{folder}/logs/telemetry.jsonl": directory {folder}/logs does not exist'),
        (('log = "telemetry.jsonl"', 'log = "robot.toml"'), 'telemetry.log = "{folder}/robot.toml": that is {folder}/robot.toml, an input of the robot'),
        (("[motes]\n", '[motes]\nkey_file = "robot.toml"\n'), 'motes.key_file = "{folder}/robot.toml": must hold a swarm key as 64 hex digits'),
        (("[motes]\n", '[motes]\nkey_file = "swarm.key"\n'), 'motes.key_file = "{folder}/swarm.key": no such file'),
    ],
)
def test_a_bad_robot_toml_is_one_line_naming_file_key_and_value(tmp_path: Path, change: tuple[str, str], message: str) -> None:
    text = robot_toml(MOTES)
    assert change[0] in text
    path = write(tmp_path, text.replace(change[0], change[1], 1))
    with pytest.raises(ScenarioError) as raised:
        load_robot(path)
    assert str(raised.value).startswith(f"{path}: {message.format(folder=tmp_path)}"), str(raised.value)
    done = beaconforage("robot", "--config", path, "--check")
    assert done.returncode == 2 and done.stderr == f"error: {raised.value}\n", done.stderr
    assert not (tmp_path / "telemetry.jsonl").exists()


@pytest.mark.core
def test_the_radio_defaults_of_robot_toml_and_mote_serve_are_the_motes_and_the_papers() -> None:
    import inspect

    import beaconforage._core as core
    from beaconforage.cli import mote_serve_command
    from beaconforage.robot import MotesSpec
    from beaconforage.scenario import Scenario

    motes = MotesSpec()
    assert (motes.tick_ms, motes.ack_timeout_ms, motes.max_retransmit) == (
        core.DEFAULT_TICK_MS,
        core.ACK_TIMEOUT_MS,
        core.MAX_RETRANSMIT,
    )
    assert motes.lease == Scenario().beacons.disuse_period  # D50: leases as long as disuse
    assert inspect.signature(mote_serve_command).parameters["tick_ms"].default == core.DEFAULT_TICK_MS


def test_check_resolves_every_value_and_anchors_paths_at_the_file(tmp_path: Path) -> None:
    key = tmp_path / "swarm.key"
    key.write_text("ab" * 32 + "\n")
    key.chmod(0o600)
    path = write(tmp_path, robot_toml(MOTES, '[controller]\ndispenser = [2]\n').replace("[motes]", '[motes]\nkey_file = "swarm.key"'))
    done = beaconforage("robot", "--config", path, "--check")
    assert done.returncode == 0, done.stderr
    resolved = load_robot(path).resolved(seconds=5)
    assert resolved["motes"]["key"] == "ab" * 32 and "key_file" not in resolved["motes"]
    assert resolved["telemetry"]["log"] == str(tmp_path / "telemetry.jsonl")
    assert resolved["camera"]["source"] == "rendered" and resolved["controller"]["dispenser"] == [2]
    assert resolved["controller"]["constants"]["gamma"] == 0.99 and resolved["probabilities"]["p_occlude"] == 0.0
    assert resolved["board"]["simulator"]["board_sim"] == str(FIRMWARE / "board-sim")
    assert resolved["seconds"] == 5 and resolved["iterations"] is None
    assert resolved["probabilities"]["p_follow"] == 0.9  # the scenario's default


def test_a_dispenser_beacon_must_be_one_of_the_beacons(tmp_path: Path) -> None:
    path = write(tmp_path, robot_toml(MOTES, "[controller]\ndispenser = [7]\n"))
    with pytest.raises(ScenarioError, match=r"controller.dispenser\[0\] = 7: no beacon of beacons has this id"):
        load_robot(path)


def test_a_missing_serial_port_is_named(tmp_path: Path) -> None:
    text = robot_toml(MOTES).replace(SIMULATOR, 'port = "/dev/no-such-board"')
    frames = tmp_path / "frames"
    frames.mkdir()
    path = write(tmp_path, text.replace("rendered = true", 'directory = "frames"').replace("at = ", "# at = "))
    with pytest.raises(ScenarioError, match=r'board\.port = "/dev/no-such-board": no such serial port'):
        load_robot(path)


def test_sigterm_stops_the_robot_cleanly_and_it_lets_go_of_the_beacon_it_locked(tmp_path: Path) -> None:
    """At the nest the robot takes the dispenser's beacon (board-sim puts one between its
    jaws) and locks it; SIGTERM then stops it at once, with a closing frame and the lock
    released, rather than the beacon waiting out the lease."""
    places = (NEST, FOOD, (-20.0, 20.0))  # the dispenser's beacon, far out of sight
    with serving(3, "--tick-ms", "100", seconds=120) as base:
        motes = [f"127.0.0.1:{base + i}" for i in range(3)]
        config = write(tmp_path, robot_toml(motes, "[controller]\ndispenser = [2]\n", places))
        text = config.read_text().replace(SIMULATOR, SIMULATOR.replace(" }", ", beacon_in_jaws = true }"))
        config.write_text(text.replace("p_acquire = 0.0", "p_acquire = 1.0"))
        log = tmp_path / "telemetry.jsonl"
        robot = subprocess.Popen(
            [*command(), "robot", "--config", str(config), "--seconds", "90"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            deadline = time.monotonic() + 60
            while not any(frame["robot"]["beacons_carried"] for frame in telemetry(log)):
                assert robot.poll() is None and time.monotonic() < deadline, robot.stderr.read() if robot.stderr else ""
                time.sleep(0.2)
            signalled = time.monotonic()
            robot.send_signal(signal.SIGTERM)
            out, err = robot.communicate(timeout=15)
            stopped = time.monotonic() - signalled
        finally:
            if robot.poll() is None:
                robot.kill()
        payload = cbor2.loads(Client().request(GET, f"coap://{motes[2]}/b").payload)
    assert robot.returncode == 0, err
    assert "box: " in out and "(0 unanswered)" in out, out
    assert stopped < 5, stopped
    frames = telemetry(log)
    assert frames[-1]["robot"]["beacons_carried"] == 1, frames[-1]  # the closing frame, after the signal
    # Locked (the version went up) and released (no holder) by this robot.
    assert 7 not in payload and payload[6] >= 2, payload


def telemetry(log: Path) -> list[dict]:
    """The frames of the log so far (a line still being written is left for later)."""
    if not log.exists():
        return []
    return [json.loads(line) for line in log.read_text().splitlines(keepends=True) if line.endswith("\n")]


def test_a_board_that_never_answers_is_a_clear_error(tmp_path: Path) -> None:
    """A port with nothing behind it (a pseudo-terminal nobody answers on)."""
    controller, terminal = os.openpty()
    try:
        frames = tmp_path / "frames"
        frames.mkdir()
        port = os.ttyname(terminal)
        text = robot_toml(MOTES).replace(SIMULATOR, f'port = "{port}"\nboot_s = 0.3')
        path = write(tmp_path, text.replace("rendered = true", 'directory = "frames"').replace("at = ", "# at = "))
        started = time.monotonic()
        done = beaconforage("robot", "--config", path, "--seconds", "5")
    finally:
        os.close(controller)
        os.close(terminal)
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr == f"error: box: board {port}: the motor board did not answer Hello (6 tries)\n", done.stderr
    assert time.monotonic() - started < 20
