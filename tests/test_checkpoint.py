"""Checkpoint, resume and fork (`run --checkpoint-every`, `--resume`, `--fork`; D52)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import time
from pathlib import Path

import beaconforage as bf
import pytest
from beaconforage.checkpoint import Checkpointer
from beaconforage.errors import CheckpointError
from conftest import REPO, assert_one_error_line, beaconforage, command

pytestmark = pytest.mark.core


def strip(step: int, width: float) -> str:
    return f'events=[{{kind="strip_removal", step={step}, width={width}}}]'


def test_the_documented_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "docs" / "checkpoints.md").read_text(), re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/checkpoints.md", "exec"), {})
    assert (tmp_path / "hour1.checkpoint.json").is_file()


def test_a_resumed_run_is_the_run_never_stopped() -> None:
    scenario = bf.load_scenario("validation", {"steps": "2400"})
    sim = bf.Simulation(scenario, seed=2)
    sim.step(1000)
    checkpoints = bf.Checkpoints.from_document(json.loads(sim.checkpoint().to_json()), "memory")
    resumed = bf.Simulation.resume(checkpoints)
    assert resumed.now == 1000 and resumed.state_digest() == sim.state_digest()
    sim.step(10_000)
    resumed.step(10_000)
    assert resumed.measurements.equals(bf.run(scenario, 2).measurements)
    assert resumed.state_digest() == sim.state_digest()


def test_the_digest_tells_states_apart() -> None:
    a, b = bf.Simulation("validation", seed=1), bf.Simulation("validation", seed=1)
    assert a.state_digest() == b.state_digest()
    a.step(50), b.step(50)
    assert a.state_digest() == b.state_digest()
    b.step(1)
    assert a.state_digest() != b.state_digest(), "one step later"
    c = bf.Simulation("validation", seed=2)
    c.step(50)
    assert c.state_digest() != a.state_digest(), "another seed"
    a.amend({"p_occlude": "0.5"})
    assert a.state_digest() != bf.Simulation.resume(b.checkpoint(), 51).state_digest()


def test_a_fork_that_acts_later_is_the_run_started_with_its_settings(tmp_path: Path) -> None:
    scenario = bf.load_scenario("defaults", {"steps": "6400", "robots.count": "30"})
    sim = bf.Simulation(scenario, seed=5)
    sim.step(3200)
    fork = bf.Simulation.fork(sim.checkpoint(), [bf.Override.parse(strip(3201, 30))])
    fork.step(6400)
    changed = bf.load_scenario("defaults", {"steps": "6400", "robots.count": "30", "events": strip(3201, 30)[7:]})
    fresh = bf.run(changed, 5).measurements
    assert fork.measurements.equals(fresh)
    assert fresh["beacons_removed"].iloc[-1] > 0, "the strip removed beacons: the fork did something"
    assert [p.start for p in fork.phases] == [0, 3200]


def test_an_amended_run_checkpoints_its_change_too() -> None:
    sim = bf.Simulation(bf.load_scenario("validation", {"steps": "3000"}), seed=3)
    sim.step(700)
    sim.amend({"p_occlude": "0.4", "world.lost_sight_wait": "3"})
    sim.step(600)
    checkpoints = sim.checkpoint()
    assert [p.start for p in checkpoints.phases] == [0, 700]
    resumed = bf.Simulation.resume(checkpoints)
    assert resumed.scenario.probabilities.p_occlude == 0.4
    assert resumed.state_digest() == sim.state_digest()
    sim.step(5000), resumed.step(5000)
    assert resumed.measurements.equals(sim.measurements)


@pytest.mark.parametrize(
    "changes, expected",
    [
        ({"robots.count": "3"}, "robots.count = 3: a fork cannot change it (it is fixed when the run is set up)"),
        ({"p_follow": "0.2"}, "probabilities.p_follow = 0.2: a fork cannot change it (the controllers' parameters"),
        ({"controller.reward": "2"}, "controller.reward = 2.0: a fork cannot change it (the controllers' parameters"),
        ({"steps": "400"}, "steps = 400: the fork is at step 500 already"),
        ({"events": '[{kind="strip_removal", step=100, width=5}]'}, "the events up to step 500 have happened already"),
    ],
)
def test_a_fork_refuses_what_a_running_simulation_cannot_take(changes: dict[str, str], expected: str) -> None:
    sim = bf.Simulation("validation", seed=1)
    sim.step(500)
    before = sim.state_digest()
    with pytest.raises(ValueError, match=re.escape(expected)):
        sim.amend(changes)
    assert sim.state_digest() == before and len(sim.phases) == 1, "a refused change changes nothing"


def test_a_killed_run_resumes_to_the_same_bytes(tmp_path: Path) -> None:
    args = ["run", "defaults", "--seed", "3", "--steps", "150000", "--checkpoint-every", "10000"]
    whole = beaconforage(*args, "--out", tmp_path / "whole.csv")
    assert whole.returncode == 0, whole.stderr
    checkpoints = tmp_path / "killed.checkpoint.json"
    process = subprocess.Popen(
        [*command(), *args, "--out", str(tmp_path / "killed.csv"), "--checkpoint", str(checkpoints)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and process.poll() is None:
        if checkpoints.exists() and len(json.loads(checkpoints.read_bytes())["marks"]) >= 2:
            break
        time.sleep(0.01)
    process.send_signal(signal.SIGKILL)
    process.wait()
    marks = json.loads(checkpoints.read_bytes())["marks"]
    assert 2 <= len(marks) < 15, f"killed between checkpoints, not after the run: {len(marks)} marks"
    assert not (tmp_path / "killed.csv").exists(), "a killed run writes no measurements"
    resumed = beaconforage("run", "--resume", checkpoints, "--out", tmp_path / "killed.csv")
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "killed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert f"checkpoints in {checkpoints}: 15, the last at step 150000" in resumed.stderr


def test_a_resumed_recording_and_a_resumed_fork_are_the_whole_ones(tmp_path: Path) -> None:
    run = ["run", "validation", "--seed", "4", "--checkpoint-every", "800", "--record-every", "50"]
    assert beaconforage(*run, "--out", tmp_path / "a.csv", "--record", tmp_path / "a.rec").returncode == 0
    parent = tmp_path / "a.checkpoint.json"
    document = json.loads(parent.read_bytes())
    assert [m["step"] for m in document["marks"]] == [800, 1600, 2400, 3200]
    cut = tmp_path / "cut.checkpoint.json"
    cut.write_text(json.dumps({**document, "marks": document["marks"][:2]}))
    resumed = beaconforage("run", "--resume", cut, "--out", tmp_path / "b.csv", "--record", tmp_path / "b.rec", "--record-every", "50")
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "b.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
    assert (tmp_path / "b.rec").read_bytes() == (tmp_path / "a.rec").read_bytes()

    fork = ["run", "--fork", parent, "--at", "1600", "--set", "p_occlude=0.2", "--checkpoint-every", "400"]
    whole = beaconforage(*fork, "--checkpoint", tmp_path / "f.checkpoint.json", "--out", tmp_path / "f.csv")
    assert whole.returncode == 0, whole.stderr
    assert (tmp_path / "f.csv").read_bytes() != (tmp_path / "a.csv").read_bytes(), "the fork changed the run"
    forked = json.loads((tmp_path / "f.checkpoint.json").read_bytes())
    assert [p["start"] for p in forked["phases"]] == [0, 1600]
    assert [m["step"] for m in forked["marks"]] == [800, 1600, 2000, 2400, 2800, 3200]
    assert forked["marks"][:2] == document["marks"][:2], "the fork shares the parent's past"
    cut.write_text(json.dumps({**forked, "marks": forked["marks"][:3]}))
    again = beaconforage("run", "--resume", cut, "--out", tmp_path / "g.csv")
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "g.csv").read_bytes() == (tmp_path / "f.csv").read_bytes()


def test_a_checkpoint_that_the_replay_does_not_meet_stops_the_run(tmp_path: Path) -> None:
    assert beaconforage("run", "validation", "--checkpoint-every", "1000", "--checkpoint", tmp_path / "c.json").returncode == 0
    document = json.loads((tmp_path / "c.json").read_bytes())
    document["marks"][1]["digest"] = "0" * 64
    (tmp_path / "c.json").write_text(json.dumps(document))
    result = beaconforage("run", "--resume", tmp_path / "c.json", "--out", tmp_path / "out.csv")
    assert_one_error_line(result)
    assert "the replay reached another state at step 2000 than the one checkpointed" in result.stderr
    assert not (tmp_path / "out.csv").exists()
    with pytest.raises(CheckpointError, match="another state at step 2000"):
        bf.Simulation.resume(bf.Checkpoints.load(tmp_path / "c.json"))


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: "not json", "not a checkpoint file (not JSON)"),
        (lambda d: {**d, "format": "x"}, 'not a checkpoint file (no "format": "beaconforage checkpoints")'),
        (lambda d: {**d, "version": 7}, "version: 7; this beaconforage reads version 1"),
        (lambda d: {**d, "seed": -1}, "seed: -1: an integer from 0 to 2**64 - 1"),
        (lambda d: {**d, "marks": [{"step": 5, "digest": "xyz"}]}, "marks[0].digest: 'xyz': 64 lowercase hex digits"),
        (lambda d: {**d, "marks": d["marks"][::-1]}, "marks[1].step: 3000: a step after the mark before"),
        (lambda d: {**d, "phases": []}, "phases: a list of at least one {start, scenario}"),
        (
            lambda d: {**d, "phases": [{"start": 0, "scenario": {**d["phases"][0]["scenario"], "steps": -4}}]},
            "phases[0].scenario",
        ),
    ],
)
def test_a_bad_checkpoint_file_is_named_with_what_is_wrong_where(tmp_path: Path, edit, expected: str) -> None:  # type: ignore[no-untyped-def]
    good = tmp_path / "good.json"
    assert beaconforage("run", "validation", "--checkpoint-every", "1000", "--checkpoint", good).returncode == 0
    bad = tmp_path / "bad.json"
    edited = edit(json.loads(good.read_bytes()))
    bad.write_text(edited if isinstance(edited, str) else json.dumps(edited))
    result = beaconforage("run", "--resume", bad)
    assert_one_error_line(result)
    assert f"{bad}: " in result.stderr and expected in result.stderr, result.stderr


@pytest.mark.parametrize(
    "args, expected",
    [
        ([], "nothing to run: give one of SCENARIO, --resume FILE, --fork FILE"),
        (["validation", "--resume", "{c}"], "SCENARIO and --resume: give one of"),
        (["--resume", "{c}", "--seed", "2"], "--seed 2: a resumed or forked run keeps its checkpoint's seed (1)"),
        (["--resume", "{c}", "--set", "p_occlude=0.2"], "--set p_occlude=0.2: --resume continues the run unchanged"),
        (["--fork", "{c}", "--at", "1500"], "no checkpoint at step 1500 (there are at steps 1000, 2000, 3000, 3200)"),
        (["--fork", "{c}", "--set", "robots.count=2"], "at step 3200: robots.count = 2: a fork cannot change it"),
        (["--fork", "{c}", "--at", "1000", "--checkpoint-every", "10"], "name the fork's own file with --checkpoint FILE"),
        (["--fork", "{c}", "--at", "1000", "--checkpoint-every", "10", "--checkpoint", "{c}"], "that is"),
        (["validation", "--at", "5"], "--at 5: only with --fork"),
        (["validation", "--checkpoint", "x.json"], "--checkpoint x.json: only with --checkpoint-every"),
        (["validation", "--checkpoint-every", "10", "--beacons-on-network"], "checkpoints replay a run in process"),
    ],
)
def test_checkpoint_mistakes_print_one_error_line(tmp_path: Path, args: list[str], expected: str) -> None:
    c = tmp_path / "c.json"
    first = beaconforage("run", "validation", "--checkpoint-every", "1000", "--checkpoint", c)
    assert first.returncode == 0, first.stderr
    assert [m["step"] for m in json.loads(c.read_bytes())["marks"]] == [1000, 2000, 3000, 3200]
    result = beaconforage("run", *[a.replace("{c}", str(c)) for a in args], cwd=tmp_path)
    assert_one_error_line(result)
    assert expected in result.stderr, result.stderr


def test_an_existing_checkpoint_file_is_replaced_only_with_force(tmp_path: Path) -> None:
    args = ["run", "validation", "--checkpoint-every", "1000", "--out", tmp_path / "v.csv"]
    assert beaconforage(*args).returncode == 0
    assert (tmp_path / "v.checkpoint.json").is_file(), "written beside --out"
    again = beaconforage(*args, "--force")
    assert again.returncode == 0, again.stderr
    (tmp_path / "v.csv").unlink()
    refused = beaconforage(*args)
    assert_one_error_line(
        refused, f"error: --checkpoint {tmp_path / 'v.checkpoint.json'}: the file exists (--force overwrites it)"
    )


def test_a_checkpoint_taken_right_after_a_change_resumes() -> None:
    sim = bf.Simulation("validation", seed=3)
    sim.step(700)
    sim.amend({"p_occlude": "0.4"})
    checkpoints = sim.checkpoint()
    resumed = bf.Simulation.resume(checkpoints)
    assert resumed.state_digest() == sim.state_digest() and resumed.scenario.probabilities.p_occlude == 0.4
    forked = bf.Simulation.fork(checkpoints, {"p_unreliable": "0.1"})
    again = bf.Simulation.resume(forked.checkpoint())
    assert again.state_digest() == forked.state_digest()
    assert [p.start for p in again.phases] == [0, 700]
    at_zero = bf.Simulation("validation", seed=3).checkpoint()
    assert bf.Checkpoints.from_document(json.loads(at_zero.to_json()), "memory").marks[0].step == 0


def test_a_fork_at_the_end_runs_on_as_a_longer_run_would(tmp_path: Path) -> None:
    parent = tmp_path / "v.json"
    assert beaconforage("run", "validation", "--checkpoint-every", "1600", "--checkpoint", parent).returncode == 0
    args = ["--record-every", "400"]
    fork = beaconforage("run", "--fork", parent, "--set", "steps=4800", "--out", tmp_path / "f.csv", "--record", tmp_path / "f.rec", *args)
    assert fork.returncode == 0, fork.stderr
    fresh = beaconforage("run", "validation", "--steps", "4800", "--out", tmp_path / "n.csv", "--record", tmp_path / "n.rec", *args)
    assert fresh.returncode == 0, fresh.stderr
    assert (tmp_path / "f.csv").read_bytes() == (tmp_path / "n.csv").read_bytes()
    assert (tmp_path / "f.rec").read_bytes() == (tmp_path / "n.rec").read_bytes()
    seen: list[tuple[int, int]] = []
    plan, mark = bf.Checkpoints.load(parent).fork({"steps": "4800"})
    result = bf.run(plan.phases[0].scenario, plan.seed, lambda done, total: seen.append((done, total)),
                    checkpointer=Checkpointer(plan, replay_to=mark.step))
    assert result.steps == 4800 and seen[-1] == (4800, 4800) and {total for _, total in seen} == {4800}


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: {**d, "marks": []}, "no checkpoint taken yet"),
        (lambda d: {**d, "marks": [{"step": 10**6, "digest": "0" * 64}]}, "marks[0].step: 1000000: a step after the mark before, and not after the run's end"),
        (lambda d: {**d, "marks": [{"step": 2**70, "digest": "0" * 64}]}, "marks[0].step"),
        (lambda d: {**d, "marks": ["x"]}, "marks[0]: 'x': a table {step, digest}"),
        (lambda d: {**d, "phases": ["x"]}, "phases[0]: 'x': a table {start, scenario}"),
        (lambda d: {**d, "phases": d["phases"] + [{"start": 5000, "scenario": d["phases"][0]["scenario"]}]}, "phases[1].start: 5000"),
        (
            lambda d: {**d, "phases": d["phases"] + [{"start": 100, "scenario": {**d["phases"][0]["scenario"], "seed_never": 1}}]},
            "phases[1].scenario",
        ),
    ],
)
def test_an_inconsistent_checkpoint_file_is_refused(tmp_path: Path, edit, expected: str) -> None:  # type: ignore[no-untyped-def]
    good = tmp_path / "good.json"
    assert beaconforage("run", "validation", "--checkpoint-every", "1000", "--checkpoint", good).returncode == 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(edit(json.loads(good.read_bytes()))))
    for command_line in (["--resume", bad], ["--fork", bad, "--set", "p_occlude=0.3"]):
        result = beaconforage("run", *command_line)
        assert_one_error_line(result)
        assert f"{bad}: " in result.stderr and expected in result.stderr, result.stderr


def test_resume_and_its_checkpoint_file_by_any_name(tmp_path: Path) -> None:
    c = tmp_path / "c.json"
    assert beaconforage("run", "validation", "--checkpoint-every", "1000", "--checkpoint", c).returncode == 0
    same = beaconforage("run", "--resume", c, "--checkpoint", tmp_path / "." / "c.json")
    assert same.returncode == 0, same.stderr
    by_hand = tmp_path / "hand.json"
    sim = bf.Simulation("validation", seed=1)
    sim.step(500)
    sim.checkpoint().save(by_hand)
    refused = beaconforage("run", "--resume", by_hand, "--checkpoint", tmp_path / "other.json")
    assert_one_error_line(refused)
    assert "holds no interval between checkpoints; give --checkpoint-every K" in refused.stderr
    assert beaconforage("run", "--resume", by_hand).returncode == 0, "no interval, no new checkpoints: still a run"
    clash = beaconforage("run", "validation", "--checkpoint-every", "10", "--checkpoint", tmp_path / "x", "--record", tmp_path / "x")
    assert_one_error_line(clash)
    assert f"--record {tmp_path / 'x'} and --checkpoint {tmp_path / 'x'}: two of them are the same file" in clash.stderr
    missing = beaconforage("run", "validation", "--checkpoint-every", "10", "--out", tmp_path / "nodir" / "x.csv")
    assert_one_error_line(missing, f"error: --out {tmp_path / 'nodir' / 'x.csv'}: {tmp_path / 'nodir'} does not exist")
