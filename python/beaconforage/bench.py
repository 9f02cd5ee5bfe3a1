"""Benchmarks of the simulator: the workloads behind the speed figures in benches/RESULTS.md.

Each workload is a scenario from `scenarios/` with overrides, run a few times; the figure
is the median wall time, setup included, with the setup's share beside it. `scaling` keeps
the density of robots and beacons fixed while the field grows from 100 to 25,600 robots,
so its nanoseconds per robot-step show whether the spatial index and the setup do their
job (they should stay flat). The Rust benchmarks (`benches/*.rs`) run the same workloads
from `benches/scenarios/`, which `write_rust_scenarios` writes.

`time_run_files` adds what a sweep spends on each run's file, beside the run: encoding
it, and writing it atomically and synced.

Example:
    >>> from beaconforage.bench import run_benchmarks
    >>> rows = run_benchmarks(repeat=1, quick=True)  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import resource
import statistics
from collections.abc import Callable
from pathlib import Path

from beaconforage.run import run
from beaconforage.scenario import SCENARIOS, load_scenario

__all__ = ["RUST_SCENARIOS", "WORKLOADS", "BenchRow", "RunFileCost", "run_benchmarks", "rust_scenario", "time_run_files", "to_markdown"]

REPO = Path(__file__).resolve().parents[2]  # the checkout: benches/ is not in the package



@dataclasses.dataclass(frozen=True)
class Workload:
    """A named scenario with overrides; `key` names its file in `benches/scenarios/`."""

    name: str
    key: str
    scenario: str
    overrides: dict[str, str]
    seed: int = 3


def _scaled(robots: int, steps: int) -> Workload:
    """The defaults at their density (100 robots and 160 beacons per 100 x 100), scaled."""
    side = 100.0 * math.sqrt(robots / 100)
    overrides = {
        "robots.count": str(robots),
        "beacons.total": str(robots * 160 // 100),
        "field.width": str(side),
        "field.height": str(side),
        "nest.x": str(0.1 * side),
        "nest.y": str(0.1 * side),
        "food.x": str(0.9 * side),
        "food.y": str(0.9 * side),
        "steps": str(steps),
        # Every robot in the field from step 0: a staggered release would leave most of a
        # large swarm waiting in the nest, and waiting robots cost nothing.
        "robots.release": "together",
    }
    return Workload(f"scaling, {robots} robots", f"scaling-{robots}", "defaults.toml", overrides)


WORKLOADS: list[Workload] = [
    Workload("defaults", "defaults", "defaults.toml", {}),
    Workload("validation", "validation", "validation.toml", {}, seed=1),
    Workload("validation, 64 robots", "validation-64", "validation.toml", {"robots.count": "64"}, seed=1),
    # Most of `reproduce`'s runs see much occlusion; the defaults' P_occlude is 0.01.
    Workload("occlusion, P_occlude 0.7", "occlusion-0.7", "defaults.toml", {"probabilities.p_occlude": "0.7"}),
    *(_scaled(robots, 3200) for robots in (100, 400, 1600, 6400, 25_600)),
]

RUST_SCENARIOS: dict[str, Workload] = {workload.key: workload for workload in WORKLOADS}
"""The workloads by file stem of `benches/scenarios/NAME.json`, which the Rust benchmarks read
(and the Rust tests, `forage_sim::fixtures`)."""


@dataclasses.dataclass(frozen=True)
class BenchRow:
    """One workload's figures over the repeats. Speeds come from the best run: on a shared
    or virtual machine a run is sometimes a third slower for reasons outside it, and the
    best is what the code can do (the median is there to show the spread)."""

    name: str
    robots: int
    steps: int
    best_seconds: float
    median_seconds: float
    setup_seconds: float
    robot_steps_per_second: float
    nanoseconds_per_robot_step: float
    pellets_delivered: int


def run_benchmarks(
    repeat: int = 3, quick: bool = False, progress: Callable[[str], None] | None = None
) -> list[BenchRow]:
    """Run every workload `repeat` times; `quick` cuts each run to a tenth of its steps."""
    rows = []
    for workload in WORKLOADS:
        if progress is not None:
            progress(workload.name)
        scenario = load_scenario(SCENARIOS / workload.scenario, workload.overrides)
        if quick:
            steps = str(max(1, scenario.steps // 10))
            scenario = load_scenario(SCENARIOS / workload.scenario, workload.overrides | {"steps": steps})
        results = [run(scenario, workload.seed) for _ in range(repeat)]
        seconds = min(r.wall_time for r in results)
        robot_steps = scenario.robots.count * scenario.steps
        rows.append(
            BenchRow(
                name=workload.name,
                robots=scenario.robots.count,
                steps=scenario.steps,
                best_seconds=seconds,
                median_seconds=statistics.median(r.wall_time for r in results),
                setup_seconds=min(r.setup_time for r in results),
                robot_steps_per_second=robot_steps / seconds,
                nanoseconds_per_robot_step=seconds * 1e9 / robot_steps,
                pellets_delivered=results[0].table["pellets_delivered"][-1],
            )
        )
    return rows


@dataclasses.dataclass(frozen=True)
class RunFileCost:
    """What a sweep spends on each run's file, beside the run (issue 10's goal: at most
    1 ms a run): encoding it, in the worker (`sweep.run_file`), and writing it atomically
    and synced, in the sweep (`sweep.store`). Best and median of `files` of each."""

    experiment: str
    rows: int
    columns: int
    size: int
    files: int
    encode_best: float
    encode_median: float
    write_best: float
    write_median: float

    def summary(self) -> str:
        """One line of the figures, in milliseconds."""
        return (
            f"a sweep's run file ({self.experiment}, {self.rows} rows x {self.columns} columns, "
            f"{self.size / 1024:.0f} KiB), best and median of {self.files}: encoded in "
            f"{self.encode_best * 1e3:.2f} and {self.encode_median * 1e3:.2f} ms, written in "
            f"{self.write_best * 1e3:.2f} and {self.write_median * 1e3:.2f} ms"
        )


def time_run_files(files: int = 200, experiment_name: str = "occlusion", where: Path | None = None) -> RunFileCost:
    """Run the first replicate of `experiment_name` once, then encode its run file and
    store it `files` times (as replicates 0 to files - 1) into a temporary directory in
    `where` (default: the current directory, where `reproduce` writes its results: /tmp
    may be a RAM disk, where a sync costs nothing)."""
    import tempfile
    import time

    import pyarrow.parquet as pq

    from beaconforage.experiment import experiment_path, load_experiment
    from beaconforage.results import RUNS
    from beaconforage.sweep import pending_tasks, run_file, store

    if files < 1:
        raise ValueError(f"files = {files}: time at least one run file")
    experiment = load_experiment(experiment_path(experiment_name), runs=1)
    with tempfile.TemporaryDirectory(prefix=".beaconforage-bench-", dir=where or Path.cwd()) as directory:
        out = Path(directory)
        (out / RUNS).mkdir()
        task = pending_tasks(experiment, out)[0]
        result = run(task.scenario, task.seed)
        encodes, writes = [], []
        for replicate in range(files):
            replica = dataclasses.replace(task, replicate=replicate)
            started = time.perf_counter()
            data = run_file(replica, result)
            encoded = time.perf_counter()
            store(out, replica, data)
            encodes.append(encoded - started)
            writes.append(time.perf_counter() - encoded)
        shape = pq.read_metadata(out / RUNS / task.file_name)
    return RunFileCost(
        experiment_name, shape.num_rows, shape.num_columns, len(data), files,
        min(encodes), statistics.median(encodes), min(writes), statistics.median(writes),
    )


def rust_scenario(name: str) -> str:
    """The JSON the Rust benchmarks read for `name`: the scenario as the core takes it.

    Refresh the files after a change of `scenarios/` or of the workloads:
    `python -c "from beaconforage.bench import write_rust_scenarios; write_rust_scenarios()"`.
    """
    import json

    workload = RUST_SCENARIOS[name]
    return json.dumps(load_scenario(SCENARIOS / workload.scenario, workload.overrides).to_core(), indent=1) + "\n"


def write_rust_scenarios() -> None:
    """Write every `benches/scenarios/NAME.json` (see `rust_scenario`)."""
    for name in RUST_SCENARIOS:
        (REPO / "benches" / "scenarios" / f"{name}.json").write_text(rust_scenario(name))


def extension_build() -> str:
    """How the extension was built, which moves every figure: optimised by profile or not."""
    from beaconforage._core import PROFILE_OPTIMISED

    if PROFILE_OPTIMISED:
        return "the extension optimised by profile (make build)"
    return "the extension not optimised by profile, slower than make build's (benches/RESULTS.md)"


def peak_memory_mib() -> float:
    """Peak resident memory of this process so far, in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def to_markdown(rows: list[BenchRow]) -> str:
    """The rows as a Markdown table, as benches/RESULTS.md keeps them."""
    lines = [
        "| workload | robots | steps | best wall time | median | of it setup | robot-steps/s | ns per robot-step | pellets |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        share = row.setup_seconds / row.best_seconds if row.best_seconds > 0 else 0.0
        lines.append(
            f"| {row.name} | {row.robots:,} | {row.steps:,} | {row.best_seconds:.3f} s | {row.median_seconds:.3f} s | {share:.1%} | "
            f"{row.robot_steps_per_second / 1e6:.2f} M | {row.nanoseconds_per_robot_step:.0f} | "
            f"{row.pellets_delivered} |"
        )
    return "\n".join(lines)
