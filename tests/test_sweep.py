"""Sweeps: seeds, results store, resuming after kill -9, Dask, and experiment files."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
from beaconforage.errors import ResultsError
from beaconforage.experiment import PAPER_READINGS, load_experiment, load_reading, replicate_seed
from beaconforage.results import load_results
from beaconforage.scenario import ScenarioError
from beaconforage.sweep import SweepError, run_sweep
from conftest import SCENARIOS, assert_one_error_line, beaconforage

EXPERIMENTS = SCENARIOS / "experiments"


def small_experiment(directory: Path, values: str = "[2, 4]", runs: int = 3, steps: int = 800) -> Path:
    """A two-treatment experiment on the validation field, quick to run."""
    path = directory / "small.toml"
    path.write_text(
        f"""
name = "small"
scenario = "{SCENARIOS / 'validation.toml'}"
runs = {runs}
metric = "pellets_delivered"

[set]
steps = {steps}
measure_every = 400

[[factors]]
name = "robots"
keys = ["robots.count"]
values = {values}
"""
    )
    return path


def without_wall_time(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=["wall_time"]).reset_index(drop=True)


# --- experiment files ---------------------------------------------------------------------


@pytest.mark.parametrize("path", sorted(EXPERIMENTS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_experiment_of_the_paper_loads(path: Path) -> None:
    experiment = load_experiment(path)
    assert experiment.runs == 100
    assert len(experiment.treatments()) >= 5


def test_removal_crosses_occlusion_with_removal_and_optimization() -> None:
    experiment = load_experiment(EXPERIMENTS / "removal.toml")
    treatments = experiment.treatments()
    result = [(t.scenario.probabilities.p_occlude, t.scenario.probabilities.p_optimize, t.scenario.probabilities.p_remove) for t in treatments[:4]]
    expected = [(0.0, 0.0, 0.0), (0.0, 0.25, 0.25), (0.0, 0.5, 0.5), (0.1, 0.0, 0.0)]
    assert result == expected
    assert len(treatments) == 18


def test_strip_removal_sets_the_width_of_its_event() -> None:
    treatments = load_experiment(EXPERIMENTS / "strip-removal.toml").treatments()
    result = [(t.scenario.events[0].step, t.scenario.events[0].width) for t in treatments]
    expected = [(12800, 0.0), (12800, 20.0), (12800, 40.0), (12800, 60.0), (12800, 80.0)]
    assert result == expected


BAD_EXPERIMENTS = [
    ("runs = 0", "runs = 0: must be at least 1"),
    ('metric = "speed"', "metric"),
    ("no_such_key = 1", "no_such_key"),
    ('factors = [{ name = "x", keys = ["probabilities.p_occlude"], values = [1.5] }]', "must be at most 1"),
    ('factors = [{ name = "x", keys = ["no.such.key"], values = [1] }]', "unknown key"),
    ('scenario = "missing.toml"', "no such scenario file"),
    ("runz = 3", "runz = 3: unknown key (did you mean runs?)"),
    ("colour = 3", "colour = 3: unknown key (known: name, description, figure, scenario, runs, metric, set, factors)"),
    ('factors = [{ name = "x", keys = ["robots.count"], values = [2, 4, 2] }]', "factors[0].values = [2, 4, 2]: 2 appears twice"),
]


@pytest.mark.parametrize(("line", "message"), BAD_EXPERIMENTS)
def test_a_bad_experiment_file_is_refused_with_file_key_and_value(tmp_path: Path, line: str, message: str) -> None:
    key = line.split(" = ")[0]
    text = small_experiment(tmp_path).read_text()
    lines = [entry for entry in text.splitlines() if not entry.startswith(f"{key} =")]
    if key == "factors":
        lines = lines[: lines.index("[[factors]]")]
    path = tmp_path / "bad.toml"
    path.write_text("\n".join([line, *lines]) + "\n")
    with pytest.raises(ScenarioError) as raised:
        load_experiment(path)
    assert str(raised.value).startswith(str(path)), str(raised.value)
    assert message in str(raised.value)


# --- readings -------------------------------------------------------------------------------

READINGS = EXPERIMENTS / "readings"


@pytest.mark.parametrize("path", sorted(READINGS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_reading_runs_each_of_its_experiments(path: Path) -> None:
    reading = load_reading(path)
    assert reading.name == path.stem
    for name in reading.experiments:
        under = load_experiment(EXPERIMENTS / f"{name}.toml", reading=path)
        plain = load_experiment(EXPERIMENTS / f"{name}.toml")
        assert under.fingerprint() != plain.fingerprint(), f"{path.stem} changes nothing in {name}"
        assert [t.values for t in under.treatments()] == [t.values for t in plain.treatments()]


def test_paper_readings_lists_every_reading_file() -> None:
    assert sorted(PAPER_READINGS) == sorted(path.stem for path in READINGS.glob("*.toml"))


def test_a_reading_sets_its_keys_on_top_of_the_experiment_and_keeps_its_seeds() -> None:
    experiment = load_experiment(EXPERIMENTS / "occlusion.toml", reading="d21-first")
    assert experiment.reading is not None and experiment.reading.decision == "D21"
    scenarios = [t.scenario for t in experiment.treatments()]
    assert all(s.world.occlusion_in_travel for s in scenarios)
    assert [s.probabilities.p_occlude for s in scenarios] == [0.0, 0.1, 0.3, 0.7, 0.9, 1.0]
    # Seeds come from (experiment, treatment, replicate): the same under every reading.
    assert experiment.name == "occlusion"


def test_a_reading_may_not_set_a_key_the_experiment_varies(tmp_path: Path) -> None:
    path = tmp_path / "bad-reading.toml"
    path.write_text(
        'name = "bad"\ndecision = "D14"\nlabel = "x"\nexperiments = ["occlusion"]\n'
        '[set]\n"probabilities.p_occlude" = 0.5\n'
    )
    with pytest.raises(ScenarioError) as raised:
        load_experiment(EXPERIMENTS / "occlusion.toml", reading=path)
    assert str(raised.value) == f"{path}: set.probabilities.p_occlude: experiment occlusion varies this key itself"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('name = "x"\ndecision = "twelve"\nlabel = "x"\nexperiments = ["occlusion"]\n[set]\nsteps = 1\n', "decision"),
        ('name = "x"\ndecision = "D12"\nlabel = "x"\nexperiments = ["occlusion"]\n[set]\nno_such_key = 1\n', "unknown key"),
        ('name = "x"\ndecision = "D12"\nlabel = "x"\nexperiments = ["occlusion"]\n', "set: missing key"),
    ],
)
def test_a_bad_reading_file_is_refused_with_file_key_and_value(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "reading.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as raised:
        load_experiment(EXPERIMENTS / "occlusion.toml", reading=path)
    assert str(raised.value).startswith(str(path)) and message in str(raised.value), str(raised.value)


def test_an_unknown_reading_is_refused_in_one_line() -> None:
    with pytest.raises(ScenarioError, match=r"d99-none: no such file, nor one of that name in readings/ \(d12-first, "):
        load_experiment(EXPERIMENTS / "occlusion.toml", reading="d99-none")


@pytest.mark.core
def test_a_results_directory_of_one_reading_refuses_another(tmp_path: Path) -> None:
    reading = tmp_path / "d12.toml"
    reading.write_text(
        'name = "spacing"\ndecision = "D12"\nlabel = "wide"\nexperiments = ["small"]\n'
        '[set]\n"controller.deploy_min_spacing" = 0.5\n'
    )
    run_sweep(load_experiment(small_experiment(tmp_path, runs=1), reading=reading), tmp_path / "out", workers=1)
    manifest, _ = load_results(tmp_path / "out")
    assert (manifest["reading"]["name"], manifest["reading"]["set"]) == ("spacing", {"controller.deploy_min_spacing": 0.5})
    with pytest.raises(SweepError, match="under reading 'spacing', not 'none'"):
        run_sweep(load_experiment(small_experiment(tmp_path, runs=1)), tmp_path / "out", workers=1)


# --- seeds --------------------------------------------------------------------------------


def test_seeds_depend_on_experiment_treatment_and_replicate_only() -> None:
    seeds = {replicate_seed("occlusion", {"p_occlude": p}, r) for p in (0.0, 0.1) for r in range(50)}
    assert len(seeds) == 100, "seeds collide"
    assert replicate_seed("occlusion", {"p_occlude": 0.1}, 7) == replicate_seed("occlusion", {"p_occlude": 0.1}, 7)
    assert replicate_seed("occlusion", {"p_occlude": 0.1}, 7) != replicate_seed("removal", {"p_occlude": 0.1}, 7)
    assert all(0 <= seed < 2**63 for seed in seeds)


# --- the store ------------------------------------------------------------------------------


@pytest.mark.core
def test_sweep_writes_one_row_per_treatment_replicate_and_time(tmp_path: Path) -> None:
    experiment = load_experiment(small_experiment(tmp_path))
    table = run_sweep(experiment, tmp_path / "out", workers=1)
    result = table.groupby(["treatment", "replicate"]).step.apply(list).tolist()
    expected = [[400, 800]] * 6
    assert result == expected
    manifest, stored = load_results(tmp_path / "out")
    assert manifest["hash"] == experiment.fingerprint()
    assert [t["label"] for t in manifest["treatments"]] == ["robots=2", "robots=4"]
    assert set(stored.robots) == {2.0, 4.0}


@pytest.mark.core
def test_changed_experiment_is_refused_when_resuming(tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=1)
    run_sweep(load_experiment(path), tmp_path / "out", workers=1)
    small_experiment(tmp_path, values="[2, 8]", runs=1)
    with pytest.raises(SweepError, match="different version of"):
        run_sweep(load_experiment(path), tmp_path / "out", workers=1)
    process = beaconforage("sweep", path, "--out", tmp_path / "out", "--workers", "1")
    assert process.returncode == 2
    assert process.stderr.startswith("error: ") and len(process.stderr.splitlines()) == 1


@pytest.mark.core
@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        ("truncate", "unreadable run file"),
        ("copy another", "holds treatment 0, replicate 0, not what its name says"),
    ],
)
def test_a_resumed_sweep_refuses_a_damaged_run_file_rather_than_count_it(tmp_path: Path, damage: str, reason: str) -> None:
    path = small_experiment(tmp_path, runs=2, steps=400)
    out = tmp_path / "out"
    run_sweep(load_experiment(path), out, workers=1)
    runs = out / "runs"
    victim = runs / "t001-r0001.parquet"
    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[:500])
    else:
        victim.write_bytes((runs / "t000-r0000.parquet").read_bytes())
    with pytest.raises(ResultsError, match=re.escape(f"{victim}: {reason}")):
        run_sweep(load_experiment(path), out, workers=1, load=False)
    process = beaconforage("sweep", path, "--out", out, "--workers", "1")
    assert_one_error_line(process)
    assert process.stderr.startswith(f"error: {victim}: {reason}"), process.stderr


@pytest.mark.parametrize("where", ["a file", "runs a file", "unwritable"])
def test_a_sweep_into_a_place_it_cannot_use_says_so(tmp_path: Path, where: str) -> None:
    path = small_experiment(tmp_path, runs=1)
    out, expected = {
        "a file": (tmp_path / "f", f"error: {tmp_path / 'f'}: is a file, not a directory; use another --out"),
        "runs a file": (tmp_path / "d", f"error: {tmp_path / 'd' / 'runs'}: is a file, not a directory; use another --out"),
        # Not even root makes files in /sys.
        "unwritable": (Path("/sys/beaconforage-results"), "error: /sys/beaconforage-results: cannot make this directory: "),
    }[where]
    if where == "a file":
        out.write_text("")
    elif where == "runs a file":
        out.mkdir()
        (out / "runs").write_text("")
    process = beaconforage("sweep", path, "--out", out, "--workers", "1")
    assert_one_error_line(process)
    assert process.stderr.startswith(expected), process.stderr


@pytest.mark.parametrize("address", ["notanaddress", "tcp://localhost"])
def test_a_malformed_scheduler_address_is_named(tmp_path: Path, address: str) -> None:
    pytest.importorskip("distributed")
    process = beaconforage("sweep", small_experiment(tmp_path, runs=1), "--out", tmp_path / "out", "--scheduler", address)
    assert_one_error_line(process)
    assert process.stderr.startswith(f"error: --scheduler {address}: not an address like tcp://host:8786 ("), process.stderr


@pytest.mark.core
def test_a_sweep_with_fewer_runs_counts_only_its_own(tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=2, steps=400)
    run_sweep(load_experiment(path), tmp_path / "out", workers=1)
    fewer = beaconforage("sweep", path, "--out", tmp_path / "out", "--workers", "1", "--runs", "1")
    assert fewer.returncode == 0, fewer.stderr
    pattern = rf"small: 2 runs in {re.escape(str(tmp_path / 'out'))} \(2 found done, 0 run now, [\d.]+ s\)\n"
    assert re.fullmatch(pattern, fewer.stdout), fewer.stdout


@pytest.mark.core
def test_more_runs_extend_a_sweep_without_redoing_any(tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=2)
    run_sweep(load_experiment(path), tmp_path / "out", workers=1)
    first = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "out" / "runs").iterdir()}
    run_sweep(load_experiment(path, runs=3), tmp_path / "out", workers=1)
    after = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "out" / "runs").iterdir()}
    assert {name: after[name] for name in first} == first, "a finished run was redone"
    assert len(after) == 6


@pytest.mark.core
def test_killed_sweep_resumes_without_redoing_losing_or_duplicating_runs(tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=12, steps=3200)
    out = tmp_path / "killed"
    command = [str(Path(sys.executable).with_name("beaconforage")), "sweep", str(path), "--out", str(out), "--workers", "2"]
    process = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list((out / "runs").glob("*.parquet"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)  # the sweep and its workers, mid-run
    process.wait()
    assert_resumes_whole(path, out, tmp_path, lambda: beaconforage("sweep", path, "--out", out, "--workers", "2"))


def assert_resumes_whole(path: Path, out: Path, tmp_path: Path, resume: Callable[[], subprocess.CompletedProcess[str]]) -> None:
    """The sweep of `path` killed in `out` with some runs done: `resume` finishes it, and
    the table is the uninterrupted sweep's, every run once."""
    done_before = sorted(p.name for p in (out / "runs").glob("*.parquet"))
    assert 3 <= len(done_before) < 24, f"kill came too late to test anything: {len(done_before)} runs done"
    resumed = resume()
    assert resumed.returncode == 0, resumed.stderr
    files = sorted(p.name for p in (out / "runs").iterdir())
    assert files == sorted(f"t{t:03d}-r{r:04d}.parquet" for t in range(2) for r in range(12)), "missing or stray files"
    _, table = load_results(out)
    assert not table.duplicated(["treatment", "replicate", "step"]).any()
    uninterrupted = run_sweep(load_experiment(path), tmp_path / "whole", workers=1)
    pd.testing.assert_frame_equal(without_wall_time(table), without_wall_time(uninterrupted))


def _children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (Linux's /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if entry.name.isdigit() and int(fields[1]) == pid:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    """Running or sleeping: not gone, not a zombie waiting to be reaped."""
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


@pytest.mark.core
@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGTERM], ids=["kill -9", "SIGTERM"])
def test_workers_die_with_their_sweep(tmp_path: Path, stop: signal.Signals) -> None:
    path = small_experiment(tmp_path, runs=40, steps=3200)
    out = tmp_path / "out"
    command = [str(Path(sys.executable).with_name("beaconforage")), "sweep", str(path), "--out", str(out), "--workers", "2"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list((out / "runs").glob("*.parquet")) and time.monotonic() < deadline:
        time.sleep(0.02)
    workers = [pid for pid in _children(process.pid) if "spawn" in (Path("/proc") / str(pid) / "cmdline").read_text()]
    assert len(workers) == 2, f"expected two spawned workers, found {workers}"
    process.send_signal(stop)  # the sweep alone, not its process group
    process.wait()
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [pid for pid in workers if _alive(pid)], "workers outlived their sweep"


@pytest.mark.core
def test_dask_cluster_gives_exactly_the_table_of_one_local_worker(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    experiment = load_experiment(small_experiment(tmp_path))
    local = run_sweep(experiment, tmp_path / "local", workers=1)
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        on_dask = run_sweep(experiment, tmp_path / "dask", client=client)
    pd.testing.assert_frame_equal(without_wall_time(on_dask), without_wall_time(local))
    assert len(local) == 2 * 3 * 2


@pytest.mark.core
def test_sweep_then_report_from_the_command_line(tmp_path: Path) -> None:
    path = small_experiment(tmp_path)
    swept = beaconforage("sweep", path, "--out", tmp_path / "small", "--workers", "2")
    assert swept.returncode == 0, swept.stderr
    assert swept.stdout.startswith("small: 6 runs in ")
    extended = beaconforage("sweep", path, "--out", tmp_path / "small", "--workers", "2", "--runs", "4")
    assert re.fullmatch(rf"small: 8 runs in {tmp_path / 'small'} \(6 found done, 2 run now, [\d.]+ s\)\n", extended.stdout)
    reported = beaconforage("report", tmp_path / "small")
    assert reported.returncode == 0, reported.stderr
    report = tmp_path / "small" / "report"
    html = (report / "report.html").read_text()
    assert "<svg" in html or "data:image/svg+xml" in html, "the figure is not inline"
    assert "ANOVA" in (report / "report.md").read_text()


@pytest.mark.core
def test_a_sweep_from_the_command_line_varies_keys_without_an_experiment_file(tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text((SCENARIOS / "validation.toml").read_text().replace("steps = 3200", "steps = 400"))
    args = ["sweep", scenario, "--vary", "robots.count=2,4", "--vary", "p_occlude=0,0.5", "--runs", "2", "--out", tmp_path / "v"]
    swept = beaconforage(*args, "--workers", "2")
    assert swept.returncode == 0, swept.stderr
    assert swept.stdout.startswith("short-vary-count-p-occlude: 8 runs in ")
    manifest, table = load_results(tmp_path / "v")
    assert [t["label"] for t in manifest["treatments"]] == [
        "count=2, p_occlude=0", "count=2, p_occlude=0.5", "count=4, p_occlude=0", "count=4, p_occlude=0.5",
    ]
    assert [t["scenario"]["robots"]["count"] for t in manifest["treatments"]] == [2, 2, 4, 4]
    # The same command resumes: nothing to run again, the same table.
    again = beaconforage(*args)
    assert re.search(r"\(8 found done, 0 run now, ", again.stdout), again.stdout
    assert load_results(tmp_path / "v")[1].equals(table)
    reported = beaconforage("report", tmp_path / "v")
    assert reported.returncode == 0, reported.stderr
    assert "factor `p_occlude` | p_occlude = 0, 0.5" in (tmp_path / "v" / "report" / "report.md").read_text()


@pytest.mark.parametrize(
    ("vary", "message"),
    [
        (["p_occlude=0,0.1,0"], "error: --vary p_occlude=0,0.1,0: 0 appears twice"),
        (["p_occlude"], "error: --vary p_occlude: give a key and its values, as KEY=V1,V2,..."),
        (["bogus=1,2"], "error: --vary bogus=1,2: unknown key 'bogus'"),
        (["p_occlude=low,high"], "error: --vary p_occlude=low,high: 'low' is not a number"),
        (["p_occlude=0,1", "probabilities.p_occlude=0.5"], "error: --vary probabilities.p_occlude: this key is varied twice"),
    ],
)
def test_a_bad_vary_is_one_line_naming_it(tmp_path: Path, vary: list[str], message: str) -> None:
    args = [arg for text in vary for arg in ("--vary", text)]
    done = beaconforage("sweep", SCENARIOS / "validation.toml", *args, "--out", tmp_path / "v")
    assert done.returncode == 2 and done.stderr == message + "\n", done.stderr
    assert not (tmp_path / "v").exists(), "a refused sweep left a directory"


@pytest.mark.core
def test_sweep_under_a_reading_then_report_it_beside_the_defaults(tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=2)
    reading = tmp_path / "wide.toml"
    reading.write_text(
        'name = "wide"\ndecision = "D12"\nlabel = "wide spacing"\ndescription = "Half a range."\n'
        'experiments = ["small"]\n[set]\n"controller.deploy_min_spacing" = 0.5\n'
    )
    for extra in ([], ["--reading", reading]):
        swept = beaconforage("sweep", path, "--workers", "1", *extra, cwd=tmp_path)
        assert swept.returncode == 0, swept.stderr
    defaults, under = tmp_path / "results" / "small", tmp_path / "results" / "readings" / "wide" / "small"
    assert load_results(under)[0]["reading"]["name"] == "wide"
    reported = beaconforage("report", defaults, under, "--out", tmp_path / "report")
    assert reported.returncode == 0, reported.stderr
    text = (tmp_path / "report" / "report.md").read_text()
    assert "## Sensitivity: each finding under each reading" in text
    assert "| wide | D12 | Half a range. | small |" in text
    alone = beaconforage("report", under)
    assert alone.returncode == 0, alone.stderr
    assert "## small, reading wide" in (under / "report" / "report.md").read_text()


def test_report_of_a_directory_without_results_is_one_clear_error(tmp_path: Path) -> None:
    process = beaconforage("report", tmp_path)
    assert process.returncode == 2
    assert process.stderr == f"error: {tmp_path}: no experiment.json here, so not a sweep's results directory\n"


def test_slurm_cluster_takes_dask_jobqueue_configuration() -> None:
    dask = pytest.importorskip("dask")
    pytest.importorskip("dask_jobqueue")
    from beaconforage.sweep import slurm_cluster

    settings = {
        "jobqueue.slurm.cores": 2,
        "jobqueue.slurm.memory": "4GB",
        "jobqueue.slurm.queue": "short",
        # The test's scheduler listens on loopback only; a real one must reach the nodes.
        "jobqueue.slurm.scheduler-options": {"host": "127.0.0.1", "dashboard_address": None},
    }
    with dask.config.set(settings):
        cluster = slurm_cluster()
        try:
            script = cluster.job_script()
        finally:
            cluster.close()
    assert "#SBATCH -p short" in script
    assert "#SBATCH --cpus-per-task=2" in script
    assert "tcp://127.0.0.1:" in script, "workers would not find the scheduler"


def test_slurm_without_configuration_is_one_clear_error() -> None:
    dask = pytest.importorskip("dask")
    pytest.importorskip("dask_jobqueue")
    from beaconforage.sweep import slurm_cluster

    settings = {"jobqueue.slurm.cores": None, "jobqueue.slurm.memory": None,
                "jobqueue.slurm.scheduler-options": {"host": "127.0.0.1", "dashboard_address": None}}
    with dask.config.set(settings), pytest.raises(SweepError, match=r"jobqueue\.yaml"):
        slurm_cluster()


# --- one sweep at a time into a directory (issue 11, D8) ----------------------------------


def test_a_second_sweep_into_a_directory_in_use_is_refused(tmp_path: Path) -> None:
    import os

    from beaconforage.sweep import _only_sweep

    experiment = load_experiment(small_experiment(tmp_path, runs=1))
    with _only_sweep(tmp_path / "out"), pytest.raises(SweepError) as raised:
        run_sweep(experiment, tmp_path / "out", workers=1)
    expected = f"{tmp_path / 'out'}: another sweep (process {os.getpid()}) is running into it; wait for it, or use another --out"
    assert str(raised.value) == expected


@pytest.mark.core
def test_a_sweep_with_fewer_runs_keeps_the_runs_planned(tmp_path: Path) -> None:
    path = small_experiment(tmp_path, runs=2)
    run_sweep(load_experiment(path), tmp_path / "out", workers=1)
    table = run_sweep(load_experiment(path, runs=1), tmp_path / "out", workers=1)
    manifest, _ = load_results(tmp_path / "out")
    assert manifest["runs"] == 2
    assert table[["treatment", "replicate"]].drop_duplicates().shape[0] == 4, "the runs found stay in the table"
