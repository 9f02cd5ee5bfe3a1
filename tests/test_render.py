"""`beaconforage render` and the drawing it shares with the browser viewer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from beaconforage import load_scenario, run
from beaconforage.record import Recorder
from beaconforage.render import every_kth, heat_grid, network_edges, render_recording, render_scenario
from beaconforage.snapshots import Frame
from conftest import SCENARIOS, assert_one_error_line, beaconforage

DEFAULTS = SCENARIOS / "defaults.toml"
VALIDATION = SCENARIOS / "validation.toml"

MAGIC = {".png": b"\x89PNG\r\n\x1a\n", ".gif": b"GIF89a"}


def _frame(xs: list[float], ys: list[float], deployed: list[bool], foraging: list[float]) -> Frame:
    count = len(xs)
    beacons = {
        "kind": np.array([0, 1] + [2] * (count - 2), dtype=np.uint8),
        "x": np.array(xs, dtype=np.float32),
        "y": np.array(ys, dtype=np.float32),
        "place": np.zeros(count, dtype=np.uint8),
        "deployed": np.array(deployed),
        "lock": np.full(count, -1, dtype=np.int32),
        "disused": np.zeros(count, dtype=bool),
        "foraging": np.array(foraging, dtype=np.float32),
        "ferrying": np.zeros(count, dtype=np.float32),
        "wandering": -np.array(foraging, dtype=np.float32),
    }
    return Frame(step=0, pellets_delivered=0, robots={}, beacons=beacons, activity=np.zeros(0, dtype=np.int64))


LAYOUT = {"width": 100.0, "height": 50.0, "beacon_range": 20.0, "robot_radius": 0.5}


def test_network_edges_join_deployed_beacons_within_range() -> None:
    # nest (0), food (1), a deployed beacon 15 from the nest, one inactive, one far away.
    frame = _frame([10, 90, 25, 20, 60], [10, 40, 10, 15, 30], [True, True, True, False, True], [0] * 5)
    result = network_edges(LAYOUT, frame)
    expected = [(0, 2)]
    assert result == expected


def test_heat_is_highest_at_the_strongest_beacon() -> None:
    frame = _frame([10, 90, 50], [10, 40, 25], [True, True, True], [0.5, 2.0, 1.0])
    grid = heat_grid(LAYOUT, frame, "foraging", cells=100)
    assert grid.shape == (50, 100)
    assert grid.max() == pytest.approx(1.0, abs=0.02)  # cell centres sit half a unit off
    row, column = np.unravel_index(grid.argmax(), grid.shape)
    assert column in (89, 90) and row in (39, 40)  # the food at x = 90, y = 40 (row 0 at y = 0)
    assert np.array_equal(heat_grid(LAYOUT, frame, "wandering", cells=100), grid)  # magnitude
    assert not heat_grid(LAYOUT, frame, "ferrying").any()


def test_heat_layers_together_show_the_strongest_at_each_point_never_a_blend() -> None:
    from beaconforage.render import heat_image
    from beaconforage.style import STYLE

    layout = {"width": 100.0, "height": 100.0, "beacon_range": 20.0}
    beacons = {
        "x": np.array([20.0, 80.0]), "y": np.array([50.0, 50.0]), "kind": np.array([2, 2]),
        "place": np.array([0, 0]), "deployed": np.array([True, True]),
        "foraging": np.array([1.0, 0.0]), "ferrying": np.array([0.0, 1.0]), "wandering": np.array([0.0, 0.0]),
    }
    frame = Frame(step=0, pellets_delivered=0, robots={}, beacons=beacons, activity=np.zeros(0))
    rgba = heat_image(layout, frame, ["foraging", "ferrying"])
    to_rgb = lambda hex_: tuple(int(hex_[i : i + 2], 16) / 255 for i in (1, 3, 5))  # noqa: E731
    colours = {tuple(np.round(c, 6)) for c in rgba[..., :3].reshape(-1, 3)}
    assert colours == {tuple(np.round(to_rgb(STYLE["heat"][n]), 6)) for n in ("foraging", "ferrying")}
    row = rgba.shape[0] // 2
    assert tuple(rgba[row, 25, :3]) == to_rgb(STYLE["heat"]["foraging"])  # on the foraging beacon
    assert tuple(rgba[row, 102, :3]) == to_rgb(STYLE["heat"]["ferrying"])  # on the ferrying one
    assert rgba[row, 25, 3] == pytest.approx(STYLE["heat_alpha"], rel=0.05)


def test_every_kth_keeps_multiples_and_the_last() -> None:
    frames = [Frame(step, 0, {}, {}, np.zeros(0, dtype=np.int64)) for step in (0, 10, 20, 30, 40, 45)]
    result = [frame.step for frame in every_kth(frames, 20)]
    expected = [0, 20, 40, 45]
    assert result == expected


@pytest.mark.core
@pytest.mark.parametrize("suffix", [".png", ".gif", ".mp4"])
def test_render_scenario_writes_a_picture(tmp_path: Path, suffix: str) -> None:
    out = tmp_path / f"run{suffix}"
    process = beaconforage("render", VALIDATION, "--steps", "400", "--every", "100", "--out", out, "--pheromone", "foraging")
    assert process.returncode == 0, process.stderr
    frames = 1 if suffix == ".png" else 5
    assert process.stdout == f"{out}: {frames} frame{'s' if frames > 1 else ''}\n"
    data = out.read_bytes()
    assert len(data) > 1000
    if suffix == ".mp4":
        assert data[4:8] == b"ftyp"
    else:
        assert data.startswith(MAGIC[suffix])


@pytest.mark.core
def test_render_recording_png_gif_and_mp4(tmp_path: Path) -> None:
    from beaconforage.record import read_recording
    from PIL import Image

    scenario = load_scenario(DEFAULTS, {"steps": "600"})
    recorder = Recorder(scenario, 1, every=50)
    run(scenario, 1, recorder=recorder)
    recorder.save(tmp_path / "run.bfrec")
    recording = read_recording(tmp_path / "run.bfrec")
    assert render_recording(recording, tmp_path / "last.png", width=480) == 1
    assert render_recording(recording, tmp_path / "at-300.png", step=320, width=480) == 1
    assert render_recording(recording, tmp_path / "run.gif", every=200, width=320) == 4
    assert render_recording(recording, tmp_path / "run.mp4", width=320) == 13
    with Image.open(tmp_path / "last.png") as image:
        assert image.size[0] == 480
        assert image.size[1] % 16 == 0
    with Image.open(tmp_path / "run.gif") as image:
        assert image.n_frames == 4
    assert (tmp_path / "run.mp4").stat().st_size > 1000
    # A later frame differs from an earlier one: robots moved.
    assert (tmp_path / "last.png").read_bytes() != (tmp_path / "at-300.png").read_bytes()


@pytest.mark.core
def test_render_recording_reports_its_progress_frame_by_frame(tmp_path: Path) -> None:
    from beaconforage.record import read_recording

    scenario = load_scenario(SCENARIOS / "validation.toml", {"steps": "300"})
    recorder = Recorder(scenario, seed=1, every=100)
    run(scenario, 1, recorder=recorder)
    recorder.save(tmp_path / "run.bfrec")
    calls: list[tuple[int, int]] = []
    count = render_recording(read_recording(tmp_path / "run.bfrec"), tmp_path / "run.gif", progress=lambda d, t: calls.append((d, t)))
    assert count == 4
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]


@pytest.mark.core
def test_render_scenario_png_at_a_step_is_that_frame(tmp_path: Path) -> None:
    scenario = load_scenario(VALIDATION)
    render_scenario(scenario, 1, tmp_path / "a.png", step=200, width=320)
    shorter = load_scenario(VALIDATION, {"steps": "200"})
    render_scenario(shorter, 1, tmp_path / "b.png", width=320)
    # Same pixels; the title names the scenario and seed only, so the files are equal.
    result = (tmp_path / "a.png").read_bytes()
    expected = (tmp_path / "b.png").read_bytes()
    assert result == expected


MISTAKES = [
    (["render", VALIDATION, "--out", "run.avi"], "error: run.avi: unknown picture format '.avi' (use .png or .gif or .mp4)"),
    (["render", VALIDATION, "--out", "run.mp4", "--step", "10"], "error: --step 10 picks one picture: use it with a .png --out"),
    (["render", VALIDATION, "--out", "a.png", "--step", "999999"], "error: --step 999999: after the last step (3200)"),
    (
        ["render", VALIDATION, "--out", "a.png", "--pheromone", "smell"],
        "error: --pheromone smell: unknown pheromone (use foraging, ferrying, wandering)",
    ),
    (["render", "scenarios/none.toml", "--out", "a.png"], "error: scenarios/none.toml: cannot read: No such file or directory"),
    (["render", VALIDATION, "--out", "no/such/dir/a.png"], "error: --out no/such/dir/a.png: no/such/dir does not exist"),
    (["render", VALIDATION, "--out", "a.png", "--set", "p_follow=2"], None),
    (["view"], "error: give either a SCENARIO to run or --replay FILE, not both or neither"),
    (["view", VALIDATION, "--replay", "x.bfrec"], "error: give either a SCENARIO to run or --replay FILE, not both or neither"),
    (["view", "--replay", "no-such.bfrec"], "error: no-such.bfrec: cannot read: No such file or directory"),
    (["view", "--replay", "README.md"], "error: README.md: not a beaconforage recording (not a zip file)"),
    (["view", VALIDATION, "--set", "p_occlude=1.5"], "error: --set p_occlude=1.5: probabilities.p_occlude = 1.5: must be at most 1"),
    (["view", VALIDATION, "--speed", "100000"], "error: --speed 100000: must be at most 10000 steps per second"),
    (["view", VALIDATION, "--seed", "-3"], "error: --seed -3: out of range (0 to 2**64 - 1)"),
    (["run", VALIDATION, "--record", "a.bfrec", "--record-every", "0"], None),
]


@pytest.mark.parametrize(("args", "expected"), MISTAKES, ids=[" ".join(map(str, a)) for a, _ in MISTAKES])
def test_mistake_prints_one_error_line_and_exits_2(tmp_path: Path, args: list[str], expected: str | None) -> None:
    assert_one_error_line(beaconforage(*args), expected)


@pytest.mark.parametrize(
    ("name", "content", "reason"),
    [
        ("empty.bfrec", b"", "damaged recording: the file is empty"),
        ("cut.bfrec", b"PK\x03\x04" + b"\0" * 40, "damaged recording: not a complete zip file"),
        ("no-suffix", b"PK\x05\x06" + b"\0" * 18, "not a beaconforage recording (no header.json)"),
    ],
)
def test_render_knows_a_recording_by_its_content_and_says_it_is_damaged(tmp_path: Path, name: str, content: bytes, reason: str) -> None:
    source = tmp_path / name
    source.write_bytes(content)
    process = beaconforage("render", source, "--out", tmp_path / "frame.png")
    assert (process.returncode, process.stderr) == (2, f"error: {source}: {reason}\n")
    assert not (tmp_path / "frame.png").exists()


@pytest.mark.core
def test_a_terminated_render_leaves_no_temporary_files(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import time

    from conftest import command

    env = {**os.environ, "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    out = tmp_path / "full.mp4"
    process = subprocess.Popen(
        [*command(), "render", str(SCENARIOS / "defaults.toml"), "--out", str(out), "--every", "100"],
        env=env, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 60
    # Well inside the video: ffmpeg has its output open and frames are going in.
    while not any((tmp_path / "tmp").glob("beaconforage-render-*/video.mp4")) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert any((tmp_path / "tmp").glob("beaconforage-render-*/video.mp4")), "the render never started its video"
    time.sleep(0.5)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=30)
    assert (process.returncode, stderr.splitlines()[-1]) == (130, "error: interrupted")
    assert list((tmp_path / "tmp").iterdir()) == [], "the temporary directory was left behind"
    assert not out.exists(), "half a video was left behind"
