"""The `beaconforage run` command and the `run()` API, as a user meets them."""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from beaconforage import load_scenario, run
from conftest import REPO, SCENARIOS, assert_one_error_line, beaconforage
from synthetic_results import MEASUREMENT_COLUMNS

DEFAULTS = SCENARIOS / "defaults.toml"
VALIDATION = SCENARIOS / "validation.toml"

COLUMNS = MEASUREMENT_COLUMNS
SUMMARY = re.compile(
    r"pellets delivered \d+, beacons deployed \d+, \d+ steps, [\d.]+(e-\d+)? s, "
    r"[\d.]+[kMG]? robot-steps/s"
)


# --- mistakes: these fail before any simulation, so they need no Rust extension ---

MISTAKES = [
    (
        ["run", "scenarios/no_such.toml"],
        "error: scenarios/no_such.toml: cannot read: No such file or directory",
    ),
    (
        ["run", VALIDATION, "--set", "p_occlude=1.5"],
        "error: --set p_occlude=1.5: probabilities.p_occlude = 1.5: must be at most 1",
    ),
    (
        ["run", VALIDATION, "--set", "no_such_key=1"],
        "error: --set no_such_key=1: unknown key 'no_such_key'",
    ),
    (
        ["run", VALIDATION, "--set", "x=3"],
        "error: --set x=3: ambiguous key 'x': could be nest.x, food.x",
    ),
    (["run", VALIDATION, "--set", "p_occlude"], "error: --set p_occlude: expected KEY=VALUE"),
    (
        ["run", VALIDATION, "--robots", "0"],
        "error: --robots 0: robots.count = 0: must be at least 1",
    ),
    (["run", VALIDATION, "--steps", "-5"], "error: --steps -5: steps = -5: must be at least 1"),
    (
        ["run", VALIDATION, "--out", "a.txt"],
        "error: a.txt: unknown output format '.txt' (use .csv or .parquet)",
    ),
    (["run", VALIDATION, "--seed", "-1"], "error: --seed -1: out of range (0 to 2**64 - 1)"),
    (["run", VALIDATION, "--robots", "many"], None),
    (
        ["mote", "serve", "--count", "1", "--tick-ms", "99999999999999"],
        "error: Invalid value for '--tick-ms': Input should be less than or equal to 4294967295",
    ),
]


@pytest.mark.parametrize(
    ("args", "expected"), MISTAKES, ids=[" ".join(map(str, a[1:])) for a, _ in MISTAKES]
)
def test_mistake_prints_one_error_line_and_exits_2(args: list[str], expected: str | None) -> None:
    assert_one_error_line(beaconforage(*args), expected)


def test_toml_syntax_error_names_the_line(tmp_path: Path) -> None:
    scenario = tmp_path / "broken.toml"
    scenario.write_text("steps = 800\n[robots\ncount = 8\n")
    process = beaconforage("run", scenario)
    assert process.returncode == 2
    assert process.stderr.startswith(f"error: {scenario}: invalid TOML: ")
    assert "line 2" in process.stderr
    assert len(process.stderr.splitlines()) == 1


# --- runs: these need the Rust extension ---


@pytest.mark.core
def test_same_seed_and_scenario_give_identical_csv_bytes(tmp_path: Path) -> None:
    outputs = []
    for name in ("a.csv", "b.csv"):
        process = beaconforage(
            "run",
            VALIDATION,
            "--robots",
            "8",
            "--seed",
            "1",
            "--steps",
            "800",
            "--out",
            tmp_path / name,
        )
        assert process.returncode == 0, process.stderr
        assert SUMMARY.fullmatch(process.stdout.strip()), process.stdout
        outputs.append((tmp_path / name).read_bytes())
    result = outputs[0]
    expected = outputs[1]
    assert result == expected
    assert result.decode().splitlines()[0] == ",".join(COLUMNS)


@pytest.mark.core
def test_parquet_output_has_the_same_rows_as_csv(tmp_path: Path) -> None:
    for name in ("m.csv", "m.parquet"):
        process = beaconforage(
            "run", VALIDATION, "--seed", "3", "--steps", "1600", "--out", tmp_path / name
        )
        assert process.returncode == 0, process.stderr
    parquet = pd.read_parquet(tmp_path / "m.parquet")
    csv = pd.read_csv(tmp_path / "m.csv")
    assert list(parquet.columns) == COLUMNS
    pd.testing.assert_frame_equal(parquet, csv)


@pytest.mark.core
def test_short_defaults_run_conserves_beacons(tmp_path: Path) -> None:
    out = tmp_path / "defaults.csv"
    process = beaconforage("run", DEFAULTS, "--steps", "1600", "--out", out)
    assert process.returncode == 0, process.stderr
    rows = pd.read_csv(out)
    result = (
        rows.beacons_in_field
        + rows.beacons_carried
        + rows.beacons_in_dispenser
        + rows.beacons_removed
    ).tolist()
    expected = [160] * len(rows)
    assert result == expected
    assert rows.step.iloc[-1] == 1600


@pytest.mark.core
def test_a_defaults_run_counts_what_the_algorithm_did_in_each_window(tmp_path: Path) -> None:
    out = tmp_path / "x.csv"
    process = beaconforage("run", DEFAULTS, "--seed", "3", "--out", out)
    assert process.returncode == 0, process.stderr
    frame = pd.read_csv(out)
    assert list(frame.columns) == COLUMNS
    total = frame.sum()
    failures = ["deploy_failed_robot_on_spot", "deploy_failed_wall", "deploy_failed_too_long", "deploy_failed_spot_check"]
    assert total["deploys"] + total[failures].sum() <= total["deploy_tries"] <= total["deploys"] + total[failures].sum() + 100
    assert total["deploy_failed_gave_up"] == 0, "D30 revised: a deploy walk never gives up"
    assert total["deploys"] == frame["beacons_deployed"].iloc[-1], "no removal: every deploy stays"
    assert total["goto_arrived"] > 10 * total["pellets_window"] > 0
    assert (frame[["time_in_nest", "time_surveying", "time_travelling", "time_waiting_for_sight", "time_walking",
                   "time_spiralling"]].sum(axis=1) == 100 * 800).all(), "every robot-step is booked once"


@pytest.mark.core
def test_failed_run_leaves_no_output_file(tmp_path: Path) -> None:
    # 10,000 robots released together cannot all stand in a 100 x 100 field.
    process = beaconforage(
        "run", DEFAULTS, "--robots", "10000", "--set", "release=together", "--out", tmp_path / "a.csv"
    )
    assert process.returncode == 2
    assert len(process.stderr.splitlines()) == 1, process.stderr
    assert process.stderr.startswith("error: ")
    result = sorted(path.name for path in tmp_path.iterdir())
    expected: list[str] = []
    assert result == expected


@pytest.mark.core
def test_failed_run_keeps_an_existing_output_file(tmp_path: Path) -> None:
    out = tmp_path / "a.csv"
    out.write_text("earlier results\n")
    process = beaconforage("run", DEFAULTS, "--robots", "10000", "--set", "release=together", "--out", out)
    assert process.returncode == 2
    result = sorted(path.name for path in tmp_path.iterdir()), out.read_text()
    expected = (["a.csv"], "earlier results\n")
    assert result == expected


@pytest.mark.core
def test_robots_option_wins_over_set_of_the_same_key(tmp_path: Path) -> None:
    out = tmp_path / "a.csv"
    process = beaconforage(
        "run",
        VALIDATION,
        "--set",
        "robots.count=2",
        "--robots",
        "4",
        "--steps",
        "800",
        "--out",
        out,
    )
    assert process.returncode == 0, process.stderr
    result = pd.read_csv(out).robots_released.iloc[-1]
    expected = 4
    assert result == expected


@pytest.mark.core
def test_run_api_returns_measurements_and_reports_progress() -> None:
    scenario = load_scenario(VALIDATION, {"steps": "1000"})
    calls: list[tuple[int, int]] = []
    result = run(scenario, seed=1, progress=lambda done, total: calls.append((done, total)))
    assert list(result.measurements.columns) == COLUMNS
    assert result.steps == 1000
    assert result.measurements.step.iloc[-1] == 1000
    assert all(step % 800 == 0 for step in result.measurements.step.iloc[:-1])
    assert calls[-1] == (1000, 1000)
    assert [done for done, _ in calls] == sorted({done for done, _ in calls})
    assert SUMMARY.fullmatch(result.summary()), result.summary()
    assert result.robot_steps_per_second > 0


@pytest.mark.core
def test_run_api_save_refuses_unknown_extension(tmp_path: Path) -> None:
    result = run(load_scenario(VALIDATION, {"steps": "100"}), seed=1)
    with pytest.raises(ValueError, match=r"unknown output format '\.json'"):
        result.save(tmp_path / "m.json")
    assert list(tmp_path.iterdir()) == []


# --- nothing overwrites what it should not; files are known by their content (issue 11) ---


def test_record_never_overwrites_the_scenario_it_runs(tmp_path: Path) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_bytes(VALIDATION.read_bytes())
    for option in ("--record", "--out"):
        target = scenario if option == "--record" else tmp_path / "s.csv"
        if option == "--out":
            target.symlink_to(scenario)  # another name for the same file
        process = beaconforage("run", scenario, "--steps", "10", option, target, "--force")
        expected = f"error: {option} {target}: that is {scenario}, an input of this command; it is never overwritten\n"
        assert (process.returncode, process.stderr) == (2, expected)
    assert scenario.read_bytes() == VALIDATION.read_bytes(), "the scenario was changed"


@pytest.mark.core
def test_an_existing_output_is_replaced_only_with_force(tmp_path: Path) -> None:
    out = tmp_path / "m.csv"
    out.write_text("keep me\n")
    refused = beaconforage("run", VALIDATION, "--steps", "10", "--out", out)
    assert (refused.returncode, refused.stderr) == (2, f"error: --out {out}: the file exists (--force overwrites it)\n")
    assert out.read_text() == "keep me\n"
    forced = beaconforage("run", VALIDATION, "--steps", "10", "--out", out, "--force")
    assert forced.returncode == 0, forced.stderr
    assert out.read_text().startswith("step,pellets_delivered,")


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated"], ids=["empty", "truncated"])
@pytest.mark.parametrize(("command", "wanted"), [("run", "a scenario to run"), ("view", "a scenario to run live")])
def test_a_recording_is_never_run_as_a_scenario(tmp_path: Path, content: bytes, command: str, wanted: str) -> None:
    recording = tmp_path / "run.bfrec"
    recording.write_bytes(content)
    process = beaconforage(command, recording, *(["--no-browser"] if command == "view" else []))
    expected = f"error: {recording}: this is a recording, not {wanted}: use view --replay {recording} or render {recording}\n"
    assert (process.returncode, process.stderr) == (2, expected)


# --- Ctrl-C stops a run of any length (issue 11, D3) -----------------------------------------


@pytest.mark.core
def test_ctrl_c_stops_a_run_of_any_length_at_once(tmp_path: Path) -> None:
    import signal
    import subprocess
    import time

    from conftest import command

    endless = tmp_path / "endless.toml"
    endless.write_text("steps = 9223372036854775807\n")  # the core would take centuries
    process = subprocess.Popen([*command(), "run", str(endless)], stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)  # well into the first chunk of steps
    process.send_signal(signal.SIGINT)
    started = time.monotonic()
    _, stderr = process.communicate(timeout=10)
    stopped = time.monotonic() - started
    assert (process.returncode, stderr) == (130, "error: interrupted\n")
    assert stopped < 5, f"the run took {stopped:.1f} s to stop (the benchmark's target is 0.5 s)"


@pytest.mark.core
def test_a_panic_in_the_simulator_reaches_python_as_a_runtime_error() -> None:
    import beaconforage._core as core

    # Past validation (which refuses it for the memory it needs), straight to the core.
    scenario = load_scenario(DEFAULTS).to_core()
    scenario["field"] = {**scenario["field"], "width": 1e12, "height": 1e12}
    with pytest.raises(RuntimeError, match=r"^the simulator failed \(capacity overflow at .*\); this is a bug"):
        core.Simulation(scenario, 1)


@pytest.mark.core
def test_an_output_that_cannot_be_written_is_named_not_its_temporary_file() -> None:
    # Not even root makes files in /sys. The command refuses it before the run...
    process = beaconforage("run", VALIDATION, "--steps", "10", "--out", "/sys/x.csv")
    # (Permission denied, or a read-only file system where /sys is mounted so.)
    assert_one_error_line(process)
    assert process.stderr.startswith("error: --out /sys/x.csv: cannot write in /sys: "), process.stderr
    # ...and a save that fails names the file, not the temporary one beside it.
    result = run(load_scenario(VALIDATION, {"steps": "10"}), seed=1)
    with pytest.raises(OSError, match=r"^/sys/x\.csv: cannot write: "):
        result.save("/sys/x.csv")


@pytest.mark.core
@pytest.mark.parametrize(
    ("refused", "message"),
    [
        (["--record", "/sys/a.bfrec"], "error: --record /sys/a.bfrec: cannot write in /sys: "),
        (["--checkpoint-every", "50", "--checkpoint", "/sys/a.json"], "error: --checkpoint /sys/a.json: cannot write in /sys: "),
    ],
)
def test_a_run_with_an_output_it_cannot_write_writes_none_of_them(tmp_path: Path, refused: list[str], message: str) -> None:
    process = beaconforage("run", VALIDATION, "--steps", "200", "--out", tmp_path / "a.csv", *refused)
    assert_one_error_line(process)
    assert process.stderr.startswith(message), process.stderr
    assert list(tmp_path.iterdir()) == [], "the refused run wrote its --out all the same"


def test_an_output_that_is_no_plain_file_is_never_replaced(tmp_path: Path) -> None:
    # A pipe here stands for /dev/null, which an output renamed into place would replace.
    pipe = tmp_path / "pipe.csv"
    os.mkfifo(pipe)
    process = beaconforage("run", VALIDATION, "--steps", "10", "--out", pipe, "--force")
    assert_one_error_line(process, f"error: --out {pipe}: not a plain file (a device, a pipe or a socket); outputs replace only files")
    assert stat.S_ISFIFO(pipe.stat().st_mode), "the pipe was replaced"
    with pytest.raises(OSError, match="not a plain file"):
        run(load_scenario(VALIDATION, {"steps": "10"}), seed=1).save(pipe)
    assert stat.S_ISFIFO(pipe.stat().st_mode), "the pipe was replaced"


def test_an_output_under_a_file_is_named_as_such(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("")
    process = beaconforage("run", VALIDATION, "--steps", "10", "--out", tmp_path / "f" / "a.csv")
    assert_one_error_line(process, f"error: --out {tmp_path / 'f' / 'a.csv'}: {tmp_path / 'f'} is not a directory")


def test_progress_off_a_terminal_is_a_line_every_few_seconds(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from beaconforage import cli

    monkeypatch.setattr(cli, "LOG_EVERY", 0.0)
    with cli._progress("occlusion", "runs") as update:
        update(100, 600)  # a resumed sweep: 100 found done
        update(350, 600)
        update(600, 600)
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(",")[0] for line in lines] == ["occlusion: 100 of 600 runs"] + [
        "occlusion: 350 of 600 runs", "occlusion: 600 of 600 runs"
    ]
    assert "left" in lines[1] and "left" not in lines[2]

    monkeypatch.setattr(cli, "LOG_EVERY", 3600.0)
    with cli._progress("quick", "steps") as update:
        update(800, 800)
    assert capsys.readouterr().err == "", "a command shorter than LOG_EVERY prints no progress"


HEAVY_MODULES = ("pandas", "numpy", "matplotlib", "dask", "distributed", "rich.progress")


@pytest.mark.parametrize("out", [None, "run.csv"])
def test_a_run_loads_no_heavy_library(tmp_path: Path, out: str | None) -> None:
    # A run prints a summary or writes CSV: it needs none of the libraries of tables, figures
    # or clusters, whose imports would cost more than the run (issue 10's process time).
    args = ["run", str(SCENARIOS / "validation.toml"), "--steps", "50"] + (["--out", str(tmp_path / out)] if out else [])
    probe = (
        "import sys; from beaconforage.cli import main\n"
        f"sys.argv = ['beaconforage', *{args!r}]\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        f"print(sorted(m for m in {HEAVY_MODULES!r} if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "[]", result.stdout

