"""Sweeps: every treatment x replicate of an experiment, on local processes or Dask.

A sweep maps one pure function, `run_task`, over tasks and stores each result as it
arrives (docs/results-format.md): one Parquet file per run, written atomically, so a
sweep killed at any moment and started again runs only what is missing. Seeds come from
(experiment, treatment, replicate), never from the order in which runs happen.

Example:
    >>> from beaconforage.experiment import load_experiment
    >>> from beaconforage.sweep import run_sweep
    >>> experiment = load_experiment("scenarios/experiments/occlusion.toml", runs=2)
    >>> table = run_sweep(experiment, "results/occlusion", workers=2)  # doctest: +SKIP
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import dataclasses
import fcntl
import functools
import json
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from beaconforage.errors import ResultsError, SweepError
from beaconforage.experiment import Experiment, replicate_seed
from beaconforage.files import parquet_bytes, write_atomically
from beaconforage.results import MANIFEST, RUNS, check_runs, load_results
from beaconforage.run import RunResult, run
from beaconforage.scenario import Scenario

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["RunTask", "SweepError", "local_workers", "pending_tasks", "run_file", "run_sweep", "run_task", "store"]


@dataclasses.dataclass(frozen=True)
class RunTask:
    """One replicate of one treatment: everything a worker needs, and nothing else."""

    experiment: str
    treatment: int
    label: str
    values: dict[str, float | int]
    replicate: int
    seed: int
    scenario: Scenario
    scenario_hash: str

    @property
    def file_name(self) -> str:
        """The run's file in `runs/`."""
        return run_file_name(self.treatment, self.replicate)


def run_file_name(treatment: int, replicate: int) -> str:
    """`t003-r0042.parquet`."""
    return f"t{treatment:03d}-r{replicate:04d}.parquet"


def run_task(task: RunTask) -> bytes:
    """Run one replicate (`run.run`, as `beaconforage run` does): its run file (Parquet),
    the measurement rows with the run's metadata. Pure but for `wall_time`. The worker
    encodes it, so the sweep only writes bytes (docs/results-format.md lists the columns)."""
    return run_file(task, run(task.scenario, task.seed))


def run_file(task: RunTask, result: RunResult) -> bytes:
    """The run file of `task`, which ran as `result`: its Parquet bytes."""
    rows = len(result.table["step"])
    return parquet_bytes(
        {
            "experiment": [task.experiment] * rows,
            "treatment": [task.treatment] * rows,
            "label": [task.label] * rows,
            **{name: [float(value)] * rows for name, value in task.values.items()},
            "replicate": [task.replicate] * rows,
            "seed": [task.seed] * rows,
            **result.table,
            "scenario_hash": [task.scenario_hash] * rows,
            "version": [_version()] * rows,
            "wall_time": [result.wall_time] * rows,
            # The run's radio traffic, in all (D56): what exchange costs beside the paper's calls.
            **{f"radio_{name}": [count] * rows for name, count in result.radio.items()},
        }
    )


@functools.cache
def _version() -> str:
    from importlib.metadata import version

    return version("beaconforage")


def manifest_of(experiment: Experiment) -> dict[str, Any]:
    """What `experiment.json` holds (docs/results-format.md)."""
    treatments = experiment.treatments()
    first = treatments[0].scenario
    return {
        "name": experiment.name,
        "description": experiment.description,
        "figure": experiment.figure,
        "metric": experiment.metric,
        "runs": experiment.runs,
        "steps": first.steps,
        "measure_every": first.measure_every,
        "hash": experiment.fingerprint(),
        "version": _version(),
        "factors": [factor.model_dump() for factor in experiment.factors],
        "reading": None if experiment.reading is None else experiment.reading.model_dump(exclude={"source"}),
        "treatments": [
            {
                "index": t.index,
                "label": t.label,
                "values": t.values,
                "scenario_hash": t.scenario.scenario_hash(),
                "scenario": t.scenario.to_core(),
            }
            for t in treatments
        ],
    }


def prepare(experiment: Experiment, out: Path) -> dict[str, Any]:
    """Create `out` with the experiment's manifest, or check that the one there matches.

    Raises:
        SweepError: If `out` holds another experiment, or a changed one.
    """
    manifest = manifest_of(experiment)
    path = out / MANIFEST
    if path.exists():
        try:
            existing = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            raise SweepError(f"{path}: unreadable manifest ({error}); use another --out") from None
        if existing.get("name") != manifest["name"]:
            raise SweepError(
                f"{out}: holds the results of experiment '{existing.get('name')}', not "
                f"'{manifest['name']}'; use another --out"
            )
        if _reading_name(existing) != _reading_name(manifest):
            raise SweepError(
                f"{out}: holds the results of {manifest['name']} under reading '{_reading_name(existing)}', "
                f"not '{_reading_name(manifest)}'; use another --out"
            )
        if existing.get("hash") != manifest["hash"]:
            raise SweepError(
                f"{out}: the results there were made with a different version of "
                f"{experiment.source} (its factors, values, overrides or base scenario "
                "changed); resuming would mix them. Use another --out, or delete the directory"
            )
        # A sweep with fewer --runs runs fewer; the runs planned (and found) stay.
        manifest["runs"] = max(manifest["runs"], int(existing.get("runs", 0)))
    _make_directory(out / RUNS)
    write_atomically(path, (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode())
    return manifest


def _make_directory(directory: Path) -> None:
    """`directory`, and its parents, made where missing.

    Raises:
        SweepError: If it is a file, or cannot be made (no permission, a read-only file
            system).
    """
    if directory.exists() and not directory.is_dir():
        raise SweepError(f"{directory}: is a file, not a directory; use another --out")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise SweepError(f"{directory}: cannot make this directory: {error.strerror or error}") from None


def _reading_name(manifest: dict[str, Any]) -> str:
    return (manifest.get("reading") or {}).get("name", "none")


_LOCK = ".sweep.lock"


@contextlib.contextmanager
def _only_sweep(out: Path) -> Iterator[None]:
    """Hold `out`'s lock file for a sweep's whole life, so a second sweep into the same
    directory is refused rather than doing the same work (the lock ends with the process)."""
    _make_directory(out)
    try:
        descriptor = os.open(out / _LOCK, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666)  # as open() makes it
    except OSError as error:
        raise SweepError(f"{out}: cannot write in this directory: {error.strerror or error}") from None
    with os.fdopen(descriptor, "a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "unknown"
            raise SweepError(f"{out}: another sweep (process {holder}) is running into it; wait for it, or use another --out") from None
        lock.seek(0)
        lock.truncate()
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        yield


def pending_tasks(experiment: Experiment, out: Path) -> list[RunTask]:
    """The tasks whose result file is not in `out/runs` yet, in (treatment, replicate)
    order."""
    done = {path.name for path in (out / RUNS).glob("*.parquet")}
    tasks = []
    for treatment in experiment.treatments():
        scenario = treatment.scenario
        scenario_hash = scenario.scenario_hash()
        for replicate in range(experiment.runs):
            if run_file_name(treatment.index, replicate) in done:
                continue
            seed = replicate_seed(experiment.name, treatment.values, replicate)
            tasks.append(
                RunTask(experiment.name, treatment.index, treatment.label, treatment.values,
                        replicate, seed, scenario, scenario_hash)
            )
    return tasks


def store(out: Path, task: RunTask, data: bytes) -> None:
    """Write one run's file (`run_task`) to `out/runs`, atomically."""
    write_atomically(out / RUNS / task.file_name, data)


def _remove_leftovers(out: Path) -> None:
    """Temporary files of a sweep that was killed mid-write."""
    for leftover in (out / RUNS).glob(".*.tmp"):
        leftover.unlink(missing_ok=True)


@contextlib.contextmanager
def local_workers(workers: int | None = None) -> Iterator[concurrent.futures.Executor | None]:
    """Worker processes for `run_sweep(..., pool=...)`, started once for any number of
    sweeps (`reproduce` runs one per experiment): each pays Python's start-up and imports
    once. `workers` defaults to all cores; with 1, runs happen in this process (None).
    Workers end with the block, or with this process however it ends."""
    count = workers or os.cpu_count() or 1
    if count == 1:
        yield None
        return
    # spawn: no fork of a process whose progress bar runs a thread.
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        count, mp_context=context, initializer=_die_with_parent, initargs=(os.getpid(),)
    ) as pool:
        yield pool


def _results(tasks: list[RunTask], pool: concurrent.futures.Executor | None) -> Iterator[tuple[RunTask, bytes]]:
    """Each task with its run file as it finishes: on `pool` (local workers, or a Dask
    cluster through `Client.get_executor`), or one after another here."""
    if pool is None:
        for task in tasks:
            yield task, run_task(task)
        return
    futures = {pool.submit(run_task, task): task for task in tasks}
    try:
        for future in concurrent.futures.as_completed(futures):
            yield futures[future], future.result()
    finally:
        for future in futures:
            future.cancel()


def _die_with_parent(parent: int) -> None:
    """A local worker's first act: end when the sweep that started it ends, even by kill -9
    or SIGTERM, rather than live on as an orphan (Linux's parent-death signal)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:  # the sweep died before the signal was asked for
        os._exit(1)


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def dask_client(scheduler: str | None = None, slurm: bool = False, jobs: int | None = None) -> Any:
    """A Dask client: on the scheduler at `scheduler` (`tcp://host:port`), or on a SLURM
    cluster started through dask-jobqueue (its settings from the usual
    `~/.config/dask/jobqueue.yaml`), with `jobs` jobs.

    Raises:
        SweepError: If the scheduler's address is malformed or cannot be reached, or
            dask-jobqueue is missing.
    """
    from distributed import Client

    if slurm:
        cluster = slurm_cluster()
        cluster.scale(jobs=jobs or 1)
        return Client(cluster)
    try:
        return Client(scheduler, timeout="10s")
    except ValueError as error:  # distributed could not parse the address
        raise SweepError(f"--scheduler {scheduler}: not an address like tcp://host:8786 ({error})") from None
    except (OSError, TimeoutError) as error:
        raise SweepError(f"--scheduler {scheduler}: cannot connect ({error})") from None


def slurm_cluster() -> Any:
    """A dask-jobqueue SLURM cluster, configured as dask-jobqueue always is: the `jobqueue:
    slurm:` section of `~/.config/dask/jobqueue.yaml` (queue, cores, memory, walltime,
    account) or DASK_JOBQUEUE__SLURM__* variables. No job is submitted yet.

    Raises:
        SweepError: If dask-jobqueue is missing or its configuration incomplete.
    """
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:
        raise SweepError("--slurm needs dask-jobqueue: pip install dask-jobqueue") from None
    try:
        return SLURMCluster()
    except ValueError as error:
        raise SweepError(
            f"--slurm: {error} (set cores and memory under jobqueue: slurm: in "
            "~/.config/dask/jobqueue.yaml)"
        ) from None


def run_sweep(
    experiment: Experiment,
    out: str | Path,
    workers: int | None = None,
    client: Any = None,
    progress: Callable[[int, int], None] | None = None,
    pool: concurrent.futures.Executor | None = None,
    load: bool = True,
) -> pd.DataFrame | None:
    """Run every missing replicate of `experiment` into `out`; return the whole table.

    Args:
        experiment: From `load_experiment`.
        out: The results directory (created if needed; resumed if it holds this
            experiment).
        workers: Local worker processes (default: all cores); ignored with `client` or
            `pool`.
        client: A `distributed.Client` to run on instead of local processes.
        progress: Called as `progress(done, total)` after each run, counting runs found
            already done.
        pool: Local workers from `local_workers`, to share between sweeps.
        load: False: return None rather than read every run file back (`reproduce`
            reads them once, for its report).

    Raises:
        SweepError: If `out` holds another or a changed experiment, or another sweep is
            running into it.
        ResultsError: If a run file in `out` cannot be read or does not belong to this
            sweep (`results.check_run`).
    """
    out = Path(out)
    with _only_sweep(out):
        if client is not None or pool is not None:
            _sweep(experiment, out, client, pool, progress)
        else:
            with local_workers(workers) as own:
                _sweep(experiment, out, None, own, progress)
    return load_results(out)[1] if load else None


def _sweep(
    experiment: Experiment,
    out: Path,
    client: Any,
    pool: concurrent.futures.Executor | None,
    progress: Callable[[int, int], None] | None,
) -> None:
    manifest = prepare(experiment, out)
    _remove_leftovers(out)
    # A run found done counts only if its file reads and belongs to this sweep: a damaged,
    # renamed or foreign file is refused here, not taken for a run.
    try:
        check_runs(out, manifest)
    except ResultsError as error:
        raise ResultsError(f"{error}; move it out of runs/ (or delete it) and sweep again") from None
    tasks = pending_tasks(experiment, out)
    total = len(experiment.treatments()) * experiment.runs
    done = total - len(tasks)
    if progress is not None:
        progress(done, total)
    results: Iterable[tuple[RunTask, bytes]]
    # Dask's executor runs each task as a task of its own (pure=False: runs are never
    # merged by their arguments' hash), so one loop serves both.
    results = _results(tasks, client.get_executor(pure=False) if client is not None else pool)
    for task, data in results:
        store(out, task, data)
        done += 1
        if progress is not None:
            progress(done, total)
