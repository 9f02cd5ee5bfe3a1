"""Recordings: `run --record`, the file format and reading it back."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from beaconforage import load_scenario, run
from beaconforage.record import FORMAT, Recorder, RecordingError, is_recording, read_recording
from beaconforage.snapshots import BEACON_FIELDS, ROBOT_FIELDS, STEPS_PER_HOUR, Frame
from conftest import SCENARIOS, beaconforage

VALIDATION = SCENARIOS / "validation.toml"


def test_steps_per_hour_is_the_figures_time_scale() -> None:
    from beaconforage.figures import STEPS_PER_HOUR as FIGURES_STEPS_PER_HOUR

    assert STEPS_PER_HOUR == FIGURES_STEPS_PER_HOUR


@pytest.mark.core
def test_recording_round_trip_gives_back_the_snapshots(tmp_path: Path) -> None:
    import beaconforage._core as core

    scenario = load_scenario(VALIDATION, {"steps": "205"})
    recorder = Recorder(scenario, seed=4, every=50)
    result = run(scenario, 4, recorder=recorder)
    recorder.save(tmp_path / "run.bfrec")
    recording = read_recording(tmp_path / "run.bfrec")

    assert recording.steps.tolist() == [0, 50, 100, 150, 200, 205]
    assert recording.seed == 4 and recording.every == 50
    assert recording.scenario == scenario.to_core()
    assert recording.pellets_delivered[-1] == result.measurements.pellets_delivered.iloc[-1]
    # Each frame is what an independent run of the same scenario and seed shows then.
    simulation = core.Simulation(scenario.to_core(), 4)
    assert recording.layout == json.loads(json.dumps(simulation.layout()))
    for index, step in enumerate(recording.steps.tolist()):
        simulation.advance(step - simulation.step)
        expected = Frame.from_snapshot(simulation.snapshot())
        result_frame = recording.frame(index)
        assert result_frame.step == step
        for group, fields in (("robots", ROBOT_FIELDS), ("beacons", BEACON_FIELDS)):
            for name in fields:
                np.testing.assert_array_equal(
                    getattr(result_frame, group)[name], getattr(expected, group)[name], err_msg=f"{group}.{name} at {step}"
                )


@pytest.mark.core
def test_frames_and_the_stub_name_every_column_the_snapshot_has() -> None:
    # The snapshot's columns are written in Rust (snapshot.rs); frames keep them by the
    # names of ROBOT_FIELDS and BEACON_FIELDS, so a column added there alone would be lost.
    import beaconforage._core as core

    snapshot = core.Simulation(load_scenario(VALIDATION).to_core(), 1).snapshot()
    assert set(snapshot["robots"]) == set(ROBOT_FIELDS)
    assert set(snapshot["beacons"]) == set(BEACON_FIELDS) | {"id"}  # a beacon's id is its index
    stub = (Path(core.__file__).parent / "_core.pyi").read_text()
    docs = stub[stub.index("def snapshot(") :].split('"""', 2)[1]  # its docstring alone
    for name in set(snapshot["robots"]) | set(snapshot["beacons"]):
        assert f"`{name}`" in docs, f"_core.pyi's Simulation.snapshot does not name the field {name}"


@pytest.mark.core
def test_recording_changes_nothing_in_the_run() -> None:
    scenario = load_scenario(SCENARIOS / "defaults.toml", {"steps": "1500"})
    watched = run(scenario, 2, recorder=Recorder(scenario, 2, every=7))
    unwatched = run(scenario, 2)
    assert watched.measurements.equals(unwatched.measurements)


@pytest.mark.core
def test_run_record_writes_identical_bytes_for_the_same_run(tmp_path: Path) -> None:
    for name in ("a.bfrec", "b.bfrec"):
        process = beaconforage(
            "run", VALIDATION, "--steps", "300", "--record", tmp_path / name, "--record-every", "25"
        )
        assert process.returncode == 0, process.stderr
    result = (tmp_path / "a.bfrec").read_bytes()
    expected = (tmp_path / "b.bfrec").read_bytes()
    assert result == expected
    assert is_recording(tmp_path / "a.bfrec")
    assert len(read_recording(tmp_path / "a.bfrec")) == 300 // 25 + 1
    # numpy opens it as it is
    with np.load(tmp_path / "a.bfrec") as arrays:
        assert arrays["robots/x"].shape == (13, 8)


def test_run_record_into_a_missing_directory_fails_before_running(tmp_path: Path) -> None:
    process = beaconforage("run", VALIDATION, "--record", tmp_path / "no" / "run.bfrec")
    assert process.returncode == 2
    assert process.stderr == f"error: --record {tmp_path / 'no' / 'run.bfrec'}: {tmp_path / 'no'} does not exist\n"


def _zip(path: Path, entries: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return path


def test_reading_what_is_not_a_recording_says_why(tmp_path: Path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    cases = [
        (tmp_path / "missing.bfrec", "cannot read: No such file or directory"),
        (text, "not a beaconforage recording (not a zip file)"),
        (_zip(tmp_path / "other.zip", {"a.txt": b"x"}), "not a beaconforage recording (no header.json)"),
        (
            _zip(tmp_path / "foreign.zip", {"header.json": b'{"format": "something-else"}'}),
            "not a beaconforage recording (header format is not 'beaconforage-recording')",
        ),
        (
            _zip(tmp_path / "newer.zip", {"header.json": json.dumps({"format": FORMAT, "version": 99}).encode()}),
            "recording format version 99 is newer than this beaconforage reads (3)",
        ),
        (_zip(tmp_path / "broken.zip", {"header.json": b"{"}), "damaged recording"),
    ]
    for path, reason in cases:
        with pytest.raises(RecordingError) as caught:
            read_recording(path)
        message = str(caught.value)
        assert message.startswith(f"{path}: {reason}"), message
        assert "\n" not in message
        assert not is_recording(path) or path.name in ("foreign.zip", "newer.zip", "broken.zip")


@pytest.mark.core
def test_a_recording_keeps_what_the_robots_did_at_each_frame(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "defaults.toml", {"steps": "1600"})
    recorder = Recorder(scenario, seed=3, every=800)
    result = run(scenario, 3, recorder=recorder)
    recorder.save(tmp_path / "run.bfrec")
    recording = read_recording(tmp_path / "run.bfrec")
    names = recording.layout["activity"]
    last = dict(zip(names, recording.frame(len(recording) - 1).activity.tolist()))
    windows = result.measurements[names].sum()
    assert last == windows.to_dict(), "the last frame's counts are the measurement windows summed"
    assert recording.frame(0).activity.sum() == 0, "nothing done at step 0"


def test_a_version_1_recording_reads_without_counters_and_with_its_one_nest_and_food(tmp_path: Path) -> None:
    path = tmp_path / "old.bfrec"
    with zipfile.ZipFile(path, "w") as archive:
        header = {"format": "beaconforage-recording", "version": 1, "seed": 1, "every": 10, "frames": 1,
                  "scenario": {}, "layout": {"width": 100.0, "nest": [10.0, 10.0, 1.5], "food": [90.0, 90.0, 1.5]}}
        archive.writestr("header.json", json.dumps(header))
        arrays = {"step": np.array([0]), "pellets_delivered": np.array([0])}
        arrays |= {f"robots/{name}": np.zeros((1, 2), dtype) for name, dtype in ROBOT_FIELDS.items()}
        arrays |= {f"beacons/{name}": np.zeros((1, 3), dtype) for name, dtype in BEACON_FIELDS.items()}
        for name, array in arrays.items():
            data = io.BytesIO()
            np.save(data, array)
            archive.writestr(f"{name}.npy", data.getvalue())
    recording = read_recording(path)
    assert recording.activity.shape == (1, 0)
    assert recording.frame(0).activity.size == 0
    # Before version 3, one nest and one food, in a field without walls.
    assert recording.layout == {
        "width": 100.0, "nests": [[10.0, 10.0, 1.5]], "foods": [[90.0, 90.0, 1.5]], "walls": [], "solid_walls": []
    }


@pytest.mark.core
def test_a_long_recording_costs_no_more_memory_than_the_run_written_or_read(tmp_path: Path) -> None:
    import subprocess
    import sys

    def peak(*extra: str) -> int:
        code = (
            "import resource, sys\n"
            "from beaconforage.cli import main\n"
            f"status = main(['run', {str(SCENARIOS / 'defaults.toml')!r}, '--steps', '6400', *{list(extra)!r}])\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
        )
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        return int(done.stderr.split()[-1]) * 1024

    plain = peak()
    recording = peak("--record", str(tmp_path / "run.bfrec"), "--record-every", "1")
    assert read_recording(tmp_path / "run.bfrec").steps[-1] == 6400
    # 6,401 frames of 100 robots and 162 beacons held in memory took about 70 MB.
    assert recording - plain < 30 * 2**20, f"recording took {(recording - plain) / 2**20:.0f} MB more"

    # Reading it back maps the frames from disk: drawing the last one reads that one.
    code = (
        "import resource, sys\n"
        "from beaconforage.record import read_recording\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        f"recording = read_recording({str(tmp_path / 'run.bfrec')!r})\n"
        "frame = recording.frame(len(recording) - 1)\n"
        "assert frame.step == 6400\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before, file=sys.stderr)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    read = int(done.stderr.split()[-1]) * 1024
    assert read < 30 * 2**20, f"reading the recording took {read / 2**20:.0f} MB"
