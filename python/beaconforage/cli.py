"""The `beaconforage` command.

    beaconforage run SCENARIO [--robots N] [--seed S] [--steps T] [--set KEY=VALUE ...]
                              [--out FILE.csv|FILE.parquet]
    beaconforage sweep EXPERIMENT [--runs N] [--workers N] [--scheduler ADDRESS] [--slurm]
                                  [--out DIR]
    beaconforage report DIR... [--out DIR]
    beaconforage reproduce [--runs N] [--workers N] [--scheduler ADDRESS] [--out DIR]
    beaconforage bench [--repeat N] [--quick]

A user's mistake (a missing file, bad TOML, an invalid value, a bad `--set`, an unknown
output extension, a scenario the simulator cannot set up) prints one line `error: ...`
on stderr and exits with status 2.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from beaconforage.experiment import experiment_path, load_experiment
from beaconforage.run import output_format, run
from beaconforage.scenario import Override, ScenarioError, load_scenario
from beaconforage.results import ResultsError
from beaconforage.sweep import SweepError

try:  # typer vendors click from 0.2x on; older releases raise click's own exceptions
    from typer import TyperException as _UsageError
except ImportError:  # pragma: no cover
    from click import ClickException as _UsageError  # type: ignore[assignment,no-redef]

__all__ = ["app", "main"]

USAGE_ERROR = 2

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    help="Swarm robot foraging with wireless sensor motes (AAMAS 2015), simulated.",
)


@app.command("run")
def run_command(
    scenario: Annotated[
        Path,
        typer.Argument(metavar="SCENARIO", help="A scenario TOML file.", show_default=False),
    ],
    robots: Annotated[
        int | None, typer.Option("--robots", help="Override robots.count.", show_default=False)
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed (0 to 2**64 - 1).")] = 1,
    steps: Annotated[
        int | None, typer.Option("--steps", help="Override steps.", show_default=False)
    ] = None,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override any key (dotted, or a bare name like p_occlude); repeatable.",
            show_default=False,
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Write the measurements to FILE.csv or FILE.parquet.", show_default=False
        ),
    ] = None,
) -> None:
    """Run one scenario with one seed; print a one-line summary."""
    with _user_errors():
        overrides = [Override.parse(text) for text in settings or []]
        # The dedicated options apply last, so they win over a --set of the same key.
        if robots is not None:
            overrides.append(Override("robots.count", str(robots), f"--robots {robots}"))
        if steps is not None:
            overrides.append(Override("steps", str(steps), f"--steps {steps}"))
        loaded = load_scenario(scenario, overrides)
        if out is not None:
            output_format(out)  # refuse a bad extension before a long run, not after
            if not out.parent.is_dir():
                raise ValueError(f"{out}: directory {out.parent} does not exist")
        with _progress_bar(loaded.name, loaded.steps) as progress:
            try:
                result = run(loaded, seed, progress)
            except ValueError as error:  # the core refused the set-up: name the file too
                raise ScenarioError(str(scenario), str(error)) from None
        if out is not None:
            result.save(out)
    typer.echo(result.summary())


# Options shared by `sweep` and `reproduce`.
RunsOption = Annotated[
    int | None, typer.Option("--runs", min=1, help="Replicates per treatment (the paper: 100).", show_default=False)
]
WorkersOption = Annotated[
    int | None,
    typer.Option(
        "--workers", min=1, help="Local worker processes (default: all cores); SLURM jobs with --slurm.", show_default=False
    ),
]
SchedulerOption = Annotated[
    str | None,
    typer.Option("--scheduler", metavar="ADDRESS", help="Run on this Dask scheduler (tcp://host:port).", show_default=False),
]


@app.command("sweep")
def sweep_command(
    experiment: Annotated[
        str,
        typer.Argument(
            metavar="EXPERIMENT",
            help="An experiment file, or the name of one in scenarios/experiments.",
            show_default=False,
        ),
    ],
    runs: RunsOption = None,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    slurm: Annotated[
        bool, typer.Option("--slurm", help="Start a Dask cluster on SLURM with dask-jobqueue.")
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Results directory (default: results/NAME).", show_default=False),
    ] = None,
) -> None:
    """Run every treatment x replicate of an experiment; resumes where a killed sweep stopped."""
    from beaconforage.sweep import dask_client, run_sweep

    with _user_errors():
        loaded = load_experiment(experiment_path(experiment), runs)
        directory = out or Path("results") / loaded.name
        client = dask_client(scheduler, slurm, workers) if scheduler or slurm else None
        started = time.perf_counter()
        with _sweep_progress(loaded.name) as progress:
            table = run_sweep(loaded, directory, workers, client, progress)
        seconds = time.perf_counter() - started
    count = table[["treatment", "replicate"]].drop_duplicates().shape[0] if len(table) else 0
    typer.echo(f"{loaded.name}: {count} runs in {directory} ({seconds:.1f} s)")


@app.command("report")
def report_command(
    results: Annotated[
        list[Path],
        typer.Argument(metavar="DIR...", help="Results directories of `beaconforage sweep`.", show_default=False),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Report directory (default: DIR/report for one DIR).", show_default=False),
    ] = None,
) -> None:
    """Statistics (ANOVA, Tukey HSD), the paper's figures and a report beside the paper's findings."""
    from beaconforage.report import build_report

    with _user_errors():
        written = build_report(results if len(results) > 1 else results[0], out)
    typer.echo(f"report: {written}")


@app.command("reproduce")
def reproduce_command(
    runs: RunsOption = None,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    out: Annotated[Path, typer.Option("--out", help="Results directory.")] = Path("results"),
) -> None:
    """Every experiment of the paper, then one report of them all."""
    from beaconforage.experiment import PAPER_EXPERIMENTS
    from beaconforage.report import build_report
    from beaconforage.sweep import dask_client, run_sweep

    with _user_errors():
        experiments = [load_experiment(experiment_path(name), runs) for name in PAPER_EXPERIMENTS]
        client = dask_client(scheduler) if scheduler else None
        started = time.perf_counter()
        directories = []
        for experiment in experiments:
            directory = out / experiment.name
            with _sweep_progress(experiment.name) as progress:
                run_sweep(experiment, directory, workers, client, progress)
            typer.echo(f"{experiment.name}: done ({time.perf_counter() - started:.0f} s so far)", err=True)
            directories.append(directory)
        written = build_report(directories, out / "report")
    typer.echo(f"reproduced {len(experiments)} experiments in {time.perf_counter() - started:.0f} s; report: {written}")


@app.command("bench")
def bench_command(
    repeat: Annotated[int, typer.Option("--repeat", min=1, help="Runs per workload.")] = 3,
    quick: Annotated[
        bool, typer.Option("--quick", help="A tenth of the steps, for a smoke test.")
    ] = False,
) -> None:
    """Time the simulator on the workloads of benches/RESULTS.md; print a Markdown table."""
    from beaconforage.bench import peak_memory_mib, run_benchmarks, to_markdown

    with _user_errors():
        rows = run_benchmarks(repeat, quick, lambda name: typer.echo(f"running {name}", err=True))
    typer.echo(to_markdown(rows))
    typer.echo(f"\npeak resident memory {peak_memory_mib():.0f} MiB")


@contextmanager
def _user_errors() -> Iterator[None]:
    """Turn the errors a user can cause into `error: ...` and exit status 2."""
    try:
        yield
    except (ScenarioError, SweepError, ResultsError, ValueError, OSError) as error:
        _fail(str(error) or type(error).__name__)
    except ModuleNotFoundError as error:
        if error.name != "beaconforage._core":
            raise
        _fail("the Rust extension beaconforage._core is not built (run `make build`)")
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        raise typer.Exit(130) from None


def _fail(message: str) -> NoReturn:
    typer.echo("error: " + " ".join(message.split()), err=True)
    raise typer.Exit(USAGE_ERROR)


@contextmanager
def _sweep_progress(name: str) -> Iterator[Callable[[int, int], None] | None]:
    """Runs done, runs per second and time left, on stderr when it is a terminal."""
    if not sys.stderr.isatty():
        yield None
        return
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(name, total=None, rate="")
        started, first = time.perf_counter(), None

        def update(done: int, total: int) -> None:
            nonlocal first
            first = done if first is None else first
            elapsed = time.perf_counter() - started
            rate = (done - first) / elapsed if elapsed > 0 else 0.0
            bar.update(task, completed=done, total=total, rate=f"{rate:.2f} runs/s")

        yield update


@contextmanager
def _progress_bar(name: str, total: int) -> Iterator[Callable[[int, int], None] | None]:
    """A rich progress bar on stderr when it is a terminal; otherwise nothing."""
    if not sys.stderr.isatty():
        yield None
        return
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("steps"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(name, total=total)
        yield lambda done, _total: bar.update(task, completed=done)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `beaconforage` script; returns the exit status.

    Args:
        argv: The arguments after the program name; None reads `sys.argv`.

    Typer's own usage errors (an unknown option, `--robots abc`) are shortened to the
    same one-line `error: ...` as every other mistake.
    """
    try:
        status = app(args=list(argv) if argv is not None else None, standalone_mode=False)
    except _UsageError as error:
        message = error.format_message() if hasattr(error, "format_message") else str(error)
        if message:  # empty when the help was shown for want of arguments
            typer.echo("error: " + " ".join(message.split()), err=True)
        status = getattr(error, "exit_code", USAGE_ERROR)
    except typer.Abort:
        typer.echo("error: interrupted", err=True)
        status = 130
    return status if isinstance(status, int) else 0
