"""The `beaconforage` command.

    beaconforage run SCENARIO [--robots N] [--seed S] [--steps T] [--set KEY=VALUE ...]
                              [--out FILE.csv|FILE.parquet] [--record FILE [--record-every K]] [--force]
                              [--checkpoint-every K [--checkpoint FILE]]
                              [--beacons-on-network [--loss P] [--duplication P] [--delay MS]
                                                    [--double-send] [--key-file PATH]]
    beaconforage run --resume FILE [--out ...] [--record ...] [--checkpoint-every K] [--checkpoint FILE]
    beaconforage run --fork FILE [--at STEP] [--steps T] [--set KEY=VALUE ...] [--out ...]
                                 [--record ...] [--checkpoint-every K --checkpoint NEW]
    beaconforage view SCENARIO [--seed S] [--set KEY=VALUE ...] [--host H] [--port P]
                               [--speed STEPS] [--no-browser]
    beaconforage view --replay FILE [--host H] [--port P] [--speed STEPS] [--no-browser]
    beaconforage render SCENARIO|FILE --out run.mp4|run.gif|frame.png [--every K] [--step N]
                                      [--seed S] [--set KEY=VALUE ...] [--pheromone NAME ...] [--force]
    beaconforage sweep EXPERIMENT [--runs N] [--workers N] [--scheduler ADDRESS] [--slurm]
                                  [--reading READING] [--out DIR]
    beaconforage sweep SCENARIO --vary KEY=V1,V2,... [--vary ...] [--runs N] [--workers N] [--out DIR]
    beaconforage report DIR... [--out DIR]
    beaconforage reproduce [--runs N] [--workers N] [--scheduler ADDRESS]
                           [--readings all|NAME,...] [--out DIR]
    beaconforage bench [--repeat N] [--quick]
    beaconforage robot --config ROBOT.toml [--seconds S] [--iterations N] [--record FILE.bfrec] [--check] [--force]
    beaconforage camera calibrate PICTURE... [--board COLUMNSxROWS] [--square SIZE] [--out FILE] [--force]
    beaconforage mote serve --count N [--bind ADDR] [--seconds S] [--tick-ms MS]
                            [--key-file PATH [--closed-reads]]
                            [--group ADDR:PORT | --no-group] [--state FILE]
    beaconforage mote conform coap://HOST[:PORT] [--key-file PATH [--closed-reads]] [--group ADDR:PORT] [--timeout S]
    beaconforage mote campaign [--robots N] [--beacons N] [--rounds N] [--loss P]
                               [--duplication P] [--delay MS] [--double-send] [--seed S]

A user's mistake (a missing file, bad TOML, an invalid value, a bad `--set`, an unknown
output extension, a scenario the simulator cannot set up, a file that is no recording, a
port in use, a key file that holds no key, a state file that holds no epoch)
prints one line `error: ...` on stderr and exits with status 2.
"""

# No `from __future__ import annotations` here, unlike the package's other modules: typer
# reads every command's annotations at each start, and as strings each one is compiled
# by `eval`, a sixth of a short `run`'s instructions (benches/RESULTS.md).

import dataclasses
import itertools
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from ipaddress import IPv4Address, IPv6Address
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

from beaconforage.errors import CheckpointError, ResultsError, SweepError
from beaconforage.files import read_key_file
from beaconforage.run import Network, output_format, run
from beaconforage.scenario import Override, Scenario, ScenarioError, load_scenario

if TYPE_CHECKING:
    from beaconforage.checkpoint import Checkpointer
    from beaconforage.experiment import Experiment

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


# Options that several commands take, written once.
ForceOption = Annotated[bool, typer.Option("--force", help="Overwrite an existing output file (never an input).")]
SeedOption = Annotated[int, typer.Option("--seed", help="Random seed (0 to 2**64 - 1).")]
SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="KEY=VALUE",
        help="Override any key (dotted, or a bare name like p_occlude); repeatable.",
        show_default=False,
    ),
]


def _key_file_option(what: str) -> Any:
    """`--key-file`, with what the key does in the command that takes it."""
    return typer.Option("--key-file", metavar="PATH", help=f"The swarm key, a file of 64 hex digits: {what}", show_default=False)


ClosedReadsOption = Annotated[bool, typer.Option("--closed-reads", help="With --key-file: reads need the tag too.")]


@app.command("run")
def run_command(
    scenario: Annotated[
        Path | None,
        typer.Argument(
            metavar="SCENARIO",
            help="A scenario TOML file, or a packaged one by name (defaults, validation); not with --resume or --fork.",
            show_default=False,
        ),
    ] = None,
    robots: Annotated[
        int | None, typer.Option("--robots", help="Override robots.count.", show_default=False)
    ] = None,
    # Not SeedOption: with no --seed, a resumed or forked run keeps its checkpoint's seed.
    seed: Annotated[
        int | None, typer.Option("--seed", help="Random seed (0 to 2**64 - 1); default 1.", show_default=False)
    ] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", help="Override steps.", show_default=False)
    ] = None,
    settings: SetOption = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Write the measurements to FILE.csv or FILE.parquet.", show_default=False
        ),
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option(
            "--record",
            metavar="FILE",
            help="Save the run's snapshots to FILE, for `view --replay` and `render`.",
            show_default=False,
        ),
    ] = None,
    record_every: Annotated[
        int, typer.Option("--record-every", metavar="K", min=1, help="Steps between recorded snapshots.")
    ] = 10,
    beacons_on_network: Annotated[
        bool,
        typer.Option(
            "--beacons-on-network",
            help="Keep every beacon's memory in a mote on a UDP socket of this machine; robots talk CoAP to them.",
        ),
    ] = False,
    loss: Annotated[float, typer.Option("--loss", metavar="P", help="With --beacons-on-network: datagram loss.")] = 0.0,
    duplication: Annotated[
        float, typer.Option("--duplication", metavar="P", help="With --beacons-on-network: datagram duplication.")
    ] = 0.0,
    delay: Annotated[
        int, typer.Option("--delay", metavar="MS", help="With --beacons-on-network: longest datagram delay.")
    ] = 0,
    double_send: Annotated[
        bool, typer.Option("--double-send", help="With --beacons-on-network: send every datagram twice.")
    ] = False,
    key_file: Annotated[
        Path | None, _key_file_option("with --beacons-on-network, motes check tags and robots sign (docs/protocol.md section 9).")
    ] = None,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(
            "--checkpoint-every",
            metavar="K",
            min=1,
            help="Checkpoint the run every K steps (for --resume and --fork).",
            show_default=False,
        ),
    ] = None,
    checkpoint: Annotated[
        Path | None,
        typer.Option(
            "--checkpoint",
            metavar="FILE",
            help="Where --checkpoint-every writes (default NAME-seedS.checkpoint.json, or beside --out).",
            show_default=False,
        ),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            "--resume",
            metavar="FILE",
            help="Continue the run of a checkpoint file from its last checkpoint.",
            show_default=False,
        ),
    ] = None,
    fork: Annotated[
        Path | None,
        typer.Option(
            "--fork",
            metavar="FILE",
            help="Continue the run of a checkpoint file with the --set changes (p_occlude, events, world.*, ...).",
            show_default=False,
        ),
    ] = None,
    at: Annotated[
        int | None,
        typer.Option("--at", metavar="STEP", help="With --fork: the checkpoint to fork at (default the last).", show_default=False),
    ] = None,
    force: ForceOption = False,
) -> None:
    """Run one scenario with one seed; print a one-line summary."""
    with _user_errors():
        if seed is not None:
            _check_seed(seed)
        inputs = [path for path in (scenario, key_file, resume, fork) if path is not None]
        if beacons_on_network and (checkpoint_every is not None or resume is not None or fork is not None):
            raise ValueError("--beacons-on-network: checkpoints replay a run in process; they are not taken of this one")
        for option, path in (("--out", out), ("--record", record)):
            if path is not None:
                _new_output(option, path, inputs, force)
        plan = _run_plan(scenario, seed, _overrides(settings, robots, steps), resume, fork, at, checkpoint_every, checkpoint, out, force)
        outputs = {option: path for option, path in (("--out", out), ("--record", record), ("--checkpoint", plan.path)) if path is not None}
        if len({path.resolve() for path in outputs.values()}) < len(outputs):
            raise ValueError(f"{' and '.join(f'{o} {p}' for o, p in outputs.items())}: two of them are the same file")
        key = read_key_file(key_file, "--key-file") if key_file is not None else None
        network = _network(loss, duplication, delay, double_send, key)
        if not beacons_on_network and network != Network():
            raise ValueError("--loss, --duplication, --delay, --double-send and --key-file need --beacons-on-network")
        if out is not None:
            output_format(out)  # refuse a bad extension before a long run, not after
        recorder = None
        if record is not None:
            from beaconforage.record import Recorder

            recorder = Recorder(plan.final, plan.seed, record_every)
        with _progress(plan.final.name, "steps") as progress:
            try:
                result = run(plan.first, plan.seed, progress, recorder, network if beacons_on_network else None, plan.checkpointer)
            except ValueError as error:  # the core refused the set-up: name the file too
                raise ScenarioError(str(plan.source), str(error)) from None
        if out is not None:
            result.save(out)
        if recorder is not None and record is not None:
            recorder.save(record)
    typer.echo(result.summary())
    if plan.checkpointer is not None and plan.path is not None:
        marks = plan.checkpointer.checkpoints.marks
        last = f"the last at step {marks[-1].step}" if marks else "none taken"
        typer.echo(f"checkpoints in {plan.path}: {len(marks)}, {last}", err=True)


@dataclasses.dataclass(frozen=True)
class _RunPlan:
    """What `run` runs: set up with `first` and `seed`, taken along by `checkpointer`
    (replaying, forking, checkpointing) to the end of `final`."""

    source: Path
    first: Scenario
    final: Scenario
    seed: int
    checkpointer: "Checkpointer | None" = None
    path: Path | None = None


def _run_plan(
    scenario: Path | None,
    seed: int | None,
    overrides: list[Override],
    resume: Path | None,
    fork: Path | None,
    at: int | None,
    every: int | None,
    checkpoint: Path | None,
    out: Path | None,
    force: bool,
) -> _RunPlan:
    """A fresh run of SCENARIO, or one resumed or forked from a checkpoint file."""
    from beaconforage.checkpoint import CHECKPOINT_SUFFIX, Checkpointer, Checkpoints, Phase

    given = [name for name, value in (("SCENARIO", scenario), ("--resume", resume), ("--fork", fork)) if value is not None]
    if len(given) != 1:
        raise ValueError(f"{' and '.join(given) if given else 'nothing to run'}: give one of SCENARIO, --resume FILE, --fork FILE")
    if at is not None and fork is None:
        raise ValueError(f"--at {at}: only with --fork")
    if checkpoint is not None and every is None and resume is None:
        raise ValueError(f"--checkpoint {checkpoint}: only with --checkpoint-every (or --resume)")
    if scenario is not None:
        _refuse_recording(scenario, "a scenario to run")
        loaded = load_scenario(scenario, overrides)
        seed = 1 if seed is None else seed
        if every is None:
            return _RunPlan(scenario, loaded, loaded, seed)
        path = checkpoint or (
            out.with_name(out.stem + CHECKPOINT_SUFFIX) if out is not None else Path(f"{loaded.name}-seed{seed}{CHECKPOINT_SUFFIX}")
        )
        _new_output("--checkpoint", path, [scenario], force)
        checkpointer = Checkpointer(Checkpoints(seed, (Phase(0, loaded),)), path, every)
        return _RunPlan(scenario, loaded, loaded, seed, checkpointer, path)
    source = resume or fork
    assert source is not None
    _refuse_recording(source, "a checkpoint file")
    parent = Checkpoints.load(source)
    if seed is not None:
        raise ValueError(f"--seed {seed}: a resumed or forked run keeps its checkpoint's seed ({parent.seed})")
    if resume is not None and overrides:
        raise ValueError(f"{overrides[0].source}: --resume continues the run unchanged; --fork {resume} changes it")
    try:
        mark = parent.mark(at)
    except ValueError as error:
        raise ValueError(f"{source}: {error}") from None
    if resume is not None:
        plan = parent
        every = every or parent.every
        path = (checkpoint or resume) if every is not None else checkpoint
    else:
        try:
            plan, _ = parent.fork(overrides, mark.step)
        except ValueError as error:
            raise ValueError(f"--fork {fork} at step {mark.step}: {error}") from None
        if every is not None and checkpoint is None:
            raise ValueError(f"--checkpoint-every {every} with --fork: name the fork's own file with --checkpoint FILE")
        path = checkpoint
    if path is not None and every is None:
        raise ValueError(f"--checkpoint {path}: {source} holds no interval between checkpoints; give --checkpoint-every K")
    if path is not None and not (resume is not None and path.exists() and path.resolve() == resume.resolve()):
        _new_output("--checkpoint", path, [source], force)
    checkpointer = Checkpointer(plan, path, every, replay_to=mark.step, source=str(source))
    return _RunPlan(source, plan.phases[0].scenario, plan.scenario, parent.seed, checkpointer, path)


def _new_output(option: str, path: Path, inputs: Sequence[Path], force: bool) -> None:
    """`path` may be written as the output of `option` (see `_check_output`), in a directory
    that exists and takes new files (`_check_directory`)."""
    _check_output(option, path, inputs, force)
    _check_directory(option, path)


def _overrides(settings: list[str] | None, robots: int | None = None, steps: int | None = None) -> list[Override]:
    """`--set` overrides, then `--robots` and `--steps`, which so win over a `--set`."""
    overrides = [Override.parse(text) for text in settings or []]
    if robots is not None:
        overrides.append(Override("robots.count", str(robots), f"--robots {robots}"))
    if steps is not None:
        overrides.append(Override("steps", str(steps), f"--steps {steps}"))
    return overrides


def _check_directory(option: str, path: Path) -> None:
    """`path`'s directory exists and takes new files: tried with a nameless one, so that a
    run whose output is refused (no permission, a read-only file system) is refused before
    it runs, and writes none of its other outputs."""
    import tempfile

    directory = path.parent
    if not directory.is_dir():
        raise ValueError(f"{option} {path}: {directory} {'is not a directory' if directory.exists() else 'does not exist'}")
    try:
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as error:
        raise ValueError(f"{option} {path}: cannot write in {directory}: {error.strerror or error}") from None


def _check_output(option: str, path: Path, inputs: Sequence[Path], force: bool) -> None:
    """An output may replace an existing file only with --force, and never an input or
    anything but a plain file."""
    if not path.exists():
        return
    for given in inputs:
        if given.exists() and path.samefile(given):
            raise ValueError(f"{option} {path}: that is {given}, an input of this command; it is never overwritten")
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a directory")
    # Outputs are renamed into place: with --force, root would replace /dev/null itself.
    if not path.is_file():
        raise ValueError(f"{option} {path}: not a plain file (a device, a pipe or a socket); outputs replace only files")
    if not force:
        raise ValueError(f"{option} {path}: the file exists (--force overwrites it)")


def _refuse_recording(path: Path, wanted: str) -> None:
    """A recording given where a scenario is wanted: say which command takes it."""
    from beaconforage.files import looks_like_recording

    if looks_like_recording(path):
        raise ValueError(f"{path}: this is a recording, not {wanted}: use view --replay {path} or render {path}")


def _check_seed(seed: int) -> None:
    if not 0 <= seed <= 2**64 - 1:
        raise ValueError(f"--seed {seed}: out of range (0 to 2**64 - 1)")


@app.command("view")
def view_command(
    scenario: Annotated[
        Path | None,
        typer.Argument(
            metavar="SCENARIO", help="A scenario TOML file to run live, or a packaged one by name.", show_default=False
        ),
    ] = None,
    replay: Annotated[
        Path | None,
        typer.Option("--replay", metavar="FILE", help="Play back a recording (`run --record`).", show_default=False),
    ] = None,
    seed: SeedOption = 1,
    settings: SetOption = None,
    host: Annotated[str, typer.Option("--host", help="Address to listen on (the default: this machine only).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="Port; 0 picks a free one.")] = 0,
    speed: Annotated[
        int, typer.Option("--speed", min=1, help="Steps per second when a page opens (3,200 steps are an hour).")
    ] = 100,
    no_browser: Annotated[bool, typer.Option("--no-browser", help="Do not open a browser; just print the URL.")] = False,
) -> None:
    """Watch a run live in the browser, or play a recording back."""
    from beaconforage.record import read_recording
    from beaconforage.viewer.server import SPEEDS, LiveSource, ReplaySource, serve

    with _user_errors():
        if (scenario is None) == (replay is None):
            raise ValueError("give either a SCENARIO to run or --replay FILE, not both or neither")
        _check_seed(seed)
        if speed > max(SPEEDS):
            raise ValueError(f"--speed {speed}: must be at most {max(SPEEDS)} steps per second")
        if replay is not None:
            if settings:
                raise ValueError("--set changes a scenario: it cannot change a recording (--replay)")
            source: LiveSource | ReplaySource = ReplaySource(read_recording(replay))
        else:
            assert scenario is not None
            _refuse_recording(scenario, "a scenario to run live")
            source = LiveSource.start(scenario, _overrides(settings), seed)

        def ready(url: str) -> None:
            typer.echo(f"beaconforage viewer at {url} (Ctrl-C stops it)")
            sys.stdout.flush()
            if not no_browser and _has_browser():
                import webbrowser

                webbrowser.open(url)

        try:
            serve(source, host, port, speed, ready)
        except KeyboardInterrupt:
            typer.echo("viewer stopped", err=True)


def _has_browser() -> bool:
    """Whether a graphical browser can be opened: not on a Linux box without a display,
    where `webbrowser` would start a text browser in this terminal."""
    import os

    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


@app.command("render")
def render_command(
    source: Annotated[
        Path,
        typer.Argument(
            metavar="SCENARIO|FILE", help="A scenario TOML file (or a packaged one by name), or a recording.", show_default=False
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="run.mp4, run.gif (every K steps) or frame.png (one frame).", show_default=False)
    ],
    every: Annotated[
        int | None,
        typer.Option(
            "--every", metavar="K", min=1,
            help="Steps between video frames (default: 100 for a scenario, every recorded frame for a recording).",
            show_default=False,
        ),
    ] = None,
    step: Annotated[
        int | None,
        typer.Option("--step", min=0, help="For a .png: the frame at this step (default: the last).", show_default=False),
    ] = None,
    seed: SeedOption = 1,
    settings: SetOption = None,
    steps: Annotated[
        int | None, typer.Option("--steps", help="Override steps (a scenario only).", show_default=False)
    ] = None,
    pheromones: Annotated[
        list[str] | None,
        typer.Option(
            "--pheromone", metavar="NAME", help="Draw a heat layer: foraging, ferrying or wandering; repeatable.",
            show_default=False,
        ),
    ] = None,
    fps: Annotated[int, typer.Option("--fps", min=1, max=120, help="Frames per second of a video.")] = 20,
    width: Annotated[int, typer.Option("--width", min=160, max=4096, help="Picture width in pixels.")] = 800,
    force: ForceOption = False,
) -> None:
    """Draw a run or a recording without a browser: a PNG frame, a GIF or an MP4."""
    from beaconforage.record import looks_like_recording, read_recording
    from beaconforage.render import output_kind, render_recording, render_scenario
    from beaconforage.run import PHEROMONES

    with _user_errors():
        # Mistakes in the options fail before any work.
        kind = output_kind(out)
        _new_output("--out", out, [source], force)
        _check_seed(seed)
        if step is not None and kind != "png":
            raise ValueError(f"--step {step} picks one picture: use it with a .png --out")
        for name in pheromones or []:
            if name not in PHEROMONES:
                raise ValueError(f"--pheromone {name}: unknown pheromone (use {', '.join(PHEROMONES)})")
        options = {"pheromones": pheromones or [], "fps": fps, "width": width}
        if looks_like_recording(source):
            if settings or steps is not None:
                raise ValueError(f"{source} is a recording: --set and --steps change scenarios only")
            recording = read_recording(source)
            with _progress(str(source), "frames") as progress:
                count = render_recording(recording, out, every, step, progress, **options)
        else:
            loaded = load_scenario(source, _overrides(settings, steps=steps))
            if step is not None and step > loaded.steps:
                raise ValueError(f"--step {step}: after the last step ({loaded.steps})")
            with _progress(loaded.name, "steps") as progress:
                try:
                    count = render_scenario(loaded, seed, out, every or 100, step, progress, **options)
                except ValueError as error:  # the core refused the set-up: name the file too
                    raise ScenarioError(str(source), str(error)) from None
    typer.echo(f"{out}: {count} frame{'s' if count != 1 else ''}")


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
            metavar="EXPERIMENT|SCENARIO",
            help="An experiment file, or the name of one in scenarios/experiments; with --vary, a scenario file.",
            show_default=False,
        ),
    ],
    vary: Annotated[
        list[str] | None,
        typer.Option(
            "--vary",
            metavar="KEY=V1,V2,...",
            help="Vary a key of the scenario over these values, without an experiment file; repeatable "
            "(treatments are the cross product).",
            show_default=False,
        ),
    ] = None,
    runs: RunsOption = None,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    slurm: Annotated[
        bool, typer.Option("--slurm", help="Start a Dask cluster on SLURM with dask-jobqueue.")
    ] = False,
    reading: Annotated[
        str | None,
        typer.Option(
            "--reading",
            metavar="READING",
            help="Run under another reading of a decision: a file, or a name in scenarios/experiments/readings.",
            show_default=False,
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Results directory (default: results/NAME, or results/readings/READING/NAME).", show_default=False
        ),
    ] = None,
) -> None:
    """Run every treatment x replicate of an experiment; resumes where a killed sweep stopped.

    `sweep scenarios/defaults.toml --vary p_occlude=0,0.1,0.3 --runs 20` makes the experiment
    on the spot: the same store, resumption and report as an experiment file's."""
    from beaconforage.experiment import experiment_path, load_experiment, vary_experiment
    from beaconforage.sweep import dask_client, run_sweep

    with _user_errors():
        if vary:
            if reading is not None:
                raise ValueError("--reading applies to the paper's experiment files, not to --vary")
            _refuse_recording(Path(experiment), "a scenario to vary")
            loaded = vary_experiment(experiment, vary, 100 if runs is None else runs)
        else:
            loaded = load_experiment(experiment_path(experiment), runs, reading)
        directory = out or _results_directory(Path("results"), loaded)
        client = dask_client(scheduler, slurm, workers) if scheduler or slurm else None
        started = time.perf_counter()
        counts: list[int] = []  # (found done, total): the sweep's first progress

        with _progress(loaded.name, "runs") as show:

            def progress(done: int, total: int) -> None:
                if not counts:
                    counts.extend((done, total))
                show(done, total)

            run_sweep(loaded, directory, workers, client, progress, load=False)
        seconds = time.perf_counter() - started
    found, total = counts
    resumed = f"{found} found done, {total - found} run now, " if found else ""
    typer.echo(f"{loaded.name}: {total} runs in {directory} ({resumed}{seconds:.1f} s)")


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
    """Statistics (ANOVA, Tukey HSD), the paper's figures and a report beside the paper's findings.

    Results of readings (`sweep --reading`) given beside the defaults' go into a table of each
    finding under each reading; given alone, they get the full report.
    """
    from beaconforage.report import build_report
    from beaconforage.results import load_manifest

    with _user_errors():
        readings = [d for d in results if load_manifest(d).get("reading")]
        defaults = [d for d in results if d not in readings] or readings
        readings = [d for d in readings if d not in defaults]
        written = build_report(defaults if len(defaults) > 1 else defaults[0], out, readings=readings)
    typer.echo(f"report: {written}")


def _results_directory(out: Path, experiment: "Experiment") -> Path:
    """`out/NAME` for the defaults, `out/readings/READING/NAME` under a reading."""
    if experiment.reading is None:
        return out / experiment.name
    return out / "readings" / experiment.reading.name / experiment.name


@app.command("reproduce")
def reproduce_command(
    runs: RunsOption = None,
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    readings: Annotated[
        str | None,
        typer.Option(
            "--readings",
            metavar="all|NAME,...",
            help="Also run the experiments each of these readings can change, and compare the "
            "findings across readings (the sensitivity study).",
            show_default=False,
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Results directory.")] = Path("results"),
) -> None:
    """Every experiment of the paper, then one report of them all."""
    from beaconforage.experiment import (
        PAPER_EXPERIMENTS,
        PAPER_READINGS,
        experiment_path,
        load_experiment,
        load_reading,
        reading_path,
    )
    from beaconforage.report import build_report
    from beaconforage.sweep import dask_client, local_workers, run_sweep

    with _user_errors():
        experiments = [load_experiment(experiment_path(name), runs) for name in PAPER_EXPERIMENTS]
        names = PAPER_READINGS if readings == "all" else [n.strip() for n in (readings or "").split(",") if n.strip()]
        variants = []
        for name in names:
            reading = load_reading(reading_path(name))
            variants += [load_experiment(experiment_path(e), runs, reading.source) for e in reading.experiments]
        client = dask_client(scheduler) if scheduler else None
        started = time.perf_counter()
        directories: dict[str | None, list[Path]] = {}
        # One set of workers for every sweep: each starts (and imports) once.
        with local_workers(1 if client is not None else workers) as pool:
            for experiment in experiments + variants:
                directory = _results_directory(out, experiment)
                reading_name = None if experiment.reading is None else experiment.reading.name
                title = experiment.name if reading_name is None else f"{reading_name}/{experiment.name}"
                with _progress(title, "runs") as progress:
                    run_sweep(experiment, directory, workers, client, progress, pool, load=False)
                typer.echo(f"{title}: done ({time.perf_counter() - started:.0f} s so far)", err=True)
                directories.setdefault(reading_name, []).append(directory)
        defaults = directories.pop(None)
        for reading_name, reading_directories in directories.items():
            build_report(reading_directories, out / "readings" / reading_name / "report")
        written = build_report(defaults, out / "report", readings=[d for ds in directories.values() for d in ds])
    count = len(experiments) + len(variants)
    typer.echo(f"reproduced {count} experiments in {time.perf_counter() - started:.0f} s; report: {written}")


@app.command("bench")
def bench_command(
    repeat: Annotated[int, typer.Option("--repeat", min=1, help="Runs per workload.")] = 3,
    quick: Annotated[
        bool, typer.Option("--quick", help="A tenth of the steps, for a smoke test.")
    ] = False,
) -> None:
    """Time the simulator on the workloads of benches/RESULTS.md; print a Markdown table,
    then what a sweep spends on each run's file (written in a temporary directory here)."""
    from beaconforage.bench import extension_build, peak_memory_mib, run_benchmarks, time_run_files, to_markdown

    with _user_errors():
        rows = run_benchmarks(repeat, quick, lambda name: typer.echo(f"running {name}", err=True))
        peak = peak_memory_mib()  # of the runs alone, before pyarrow and the run files
        typer.echo("running a sweep's run files", err=True)
        files = time_run_files(20 if quick else 200)
    typer.echo(to_markdown(rows))
    typer.echo(f"\npeak resident memory {peak:.0f} MiB; {extension_build()}")
    typer.echo(files.summary())


mote_app = typer.Typer(
    no_args_is_help=True,
    help="Virtual beacon motes that speak the beacon protocol (docs/protocol.md) over UDP.",
)
app.add_typer(mote_app, name="mote")


camera_app = typer.Typer(no_args_is_help=True, help="The robot's camera: calibration (docs/camera.md).")
app.add_typer(camera_app, name="camera")


@camera_app.command("calibrate")
def camera_calibrate_command(
    pictures: Annotated[list[Path], typer.Argument(metavar="PICTURE...", help="Pictures of the chessboard (PNG, JPEG, PGM).", show_default=False)],
    board: Annotated[str, typer.Option("--board", metavar="COLUMNSxROWS", help="Inner corners of the chessboard, e.g. 9x6.")] = "9x6",
    square: Annotated[float, typer.Option("--square", metavar="SIZE", help="Side of one square (any unit).")] = 25.0,
    out: Annotated[
        Path | None, typer.Option("--out", metavar="FILE", help="Also write the \\[camera] table to FILE.", show_default=False)
    ] = None,
    force: ForceOption = False,
) -> None:
    r"""Compute the camera's intrinsics from pictures of a chessboard; print them as a \[camera] table."""
    with _user_errors():
        columns, _, rows = board.lower().partition("x")
        if not (columns.isdigit() and rows.isdigit()):
            raise ValueError(f"--board {board}: inner corners as COLUMNSxROWS, e.g. 9x6")
        if out is not None:
            _new_output("--out", out, pictures, force)
        for picture in pictures:
            if not picture.is_file():
                raise ValueError(f"{picture}: no such file")
        from beaconforage.calibrate import calibrate
        from beaconforage.files import write_atomically

        calibration = calibrate(pictures, int(columns), int(rows), square)
        if out is not None:
            write_atomically(out, calibration.toml().encode())
    typer.echo(calibration.toml(), nl=False)


@app.command("robot")
def robot_command(
    config: Annotated[Path, typer.Option("--config", metavar="ROBOT.toml", help="The robot's configuration (docs/robot.md).")],
    seconds: Annotated[
        float | None, typer.Option("--seconds", min=0, help="Stop after this long (default: until Ctrl-C).", show_default=False)
    ] = None,
    iterations: Annotated[
        int | None,
        typer.Option("--iterations", min=1, help="Stop after this many iterations of the controller's loop.", show_default=False),
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option("--record", metavar="FILE.bfrec", help="Also turn the telemetry into a recording for view --replay.", show_default=False),
    ] = None,
    check: Annotated[bool, typer.Option("--check", help="Validate ROBOT.toml and stop.")] = False,
    force: ForceOption = False,
) -> None:
    """Run the paper's controller on a robot (or a bench rig) as ROBOT.toml describes it."""
    with _user_errors():
        from beaconforage.robot import load_robot, robot_program, run_robot, telemetry_recording

        robot = load_robot(config)
        # The runtime writes the log anew: an earlier robot's goes only with --force.
        _check_output("telemetry.log", robot.telemetry.log, [config], force)
        if record is not None:
            _new_output("--record", record, [config, robot.telemetry.log], force)
        board = robot.board.port or f"board-sim {robot.board.simulator.firmware if robot.board.simulator else ''}"
        camera = robot.camera.device or robot.camera.directory or "rendered"
        typer.echo(f"{robot.name}: board {board}, camera {camera}, {len(robot.beacons)} beacons; telemetry to {robot.telemetry.log}")
        if check:
            return
        typer.echo(run_robot(robot, seconds, iterations, robot_program()))
        if record is not None:
            frames = telemetry_recording(robot, record)
            typer.echo(f"{frames} frames recorded in {record}")


@mote_app.command("serve")
def mote_serve_command(
    count: Annotated[int, typer.Option("--count", min=1, max=65536, help="Number of motes (beacon ids 0..N-1).")] = 1,
    bind: Annotated[
        str,
        typer.Option("--bind", metavar="ADDR", help="HOST:PORT of mote 0; mote i gets PORT + i (port 0: free ports)."),
    ] = "127.0.0.1:5683",
    group: Annotated[
        str | None,
        typer.Option(
            "--group",
            metavar="ADDR:PORT",
            help="The multicast group for discovery, joined on the interface of --bind "
            "(default: 224.0.1.187:5683, none with an IPv6 --bind).",
            show_default=False,
        ),
    ] = None,
    no_group: Annotated[bool, typer.Option("--no-group", help="Join no multicast group: unicast only.")] = False,
    state: Annotated[
        Path | None,
        typer.Option(
            "--state",
            metavar="FILE",
            help="Keep the epoch of the fencing tokens in FILE, so that a restart never reissues a token.",
            show_default=False,
        ),
    ] = None,
    seconds: Annotated[
        float | None,
        typer.Option("--seconds", min=0, help="Stop after this long (default: until Ctrl-C).", show_default=False),
    ] = None,
    tick_ms: Annotated[
        int, typer.Option("--tick-ms", min=1, max=2**32 - 1, help="One beacon tick in milliseconds.")
    ] = 1125,
    key_file: Annotated[Path | None, _key_file_option("writes and locks then need its tag (docs/protocol.md section 9).")] = None,
    closed_reads: ClosedReadsOption = False,
) -> None:
    """Serve N beacon motes on consecutive UDP ports (0 the nest, 1 the food, the rest regular)."""
    from beaconforage._core import serve_motes  # ModuleNotFoundError is a user error (make build)

    def ready(addresses: list[str], joined: str | None, epoch: int | None) -> None:
        for beacon, address in enumerate(addresses):
            typer.echo(f"beacon {beacon} at coap://{address}/b")  # Rust writes IPv6 as [::1]:port
        if joined is None:
            typer.echo("no multicast group: reach the motes by unicast")
        else:
            interface = addresses[0].rsplit(":", 1)[0]
            typer.echo(f"multicast group {joined} joined on {interface}")
        if epoch is None:
            typer.echo("fencing tokens start at 1 again at every start (no --state)")
        else:
            typer.echo(f"fencing tokens from {epoch << 32 | 1} (epoch {epoch}, kept in {state})")
        until = f"for {seconds:g} s" if seconds is not None else "until Ctrl-C"
        guard = "" if key_file is None else f"; swarm key from {key_file}, reads {'closed' if closed_reads else 'open'}"
        typer.echo(f"serving {len(addresses)} mote{'' if len(addresses) == 1 else 's'} {until}{guard}")
        sys.stdout.flush()

    with _user_errors():
        key = _swarm_key(key_file, closed_reads)
        address = _socket_address("--bind", bind, "127.0.0.1:5683")
        joined = _mote_group(group, no_group, address[0])
        try:
            serve_motes(count, address, ready, seconds, tick_ms, key, not closed_reads, group=joined, state=state)
        except KeyboardInterrupt:
            typer.echo("motes stopped", err=True)


@mote_app.command("conform")
def mote_conform_command(
    address: Annotated[
        str, typer.Argument(metavar="coap://HOST[:PORT]", help="The mote to check (port 5683 if none is given).", show_default=False)
    ],
    key_file: Annotated[Path | None, _key_file_option("the mote's, to sign the checks' requests (section 9).")] = None,
    closed_reads: ClosedReadsOption = False,
    group: Annotated[
        str | None,
        typer.Option("--group", metavar="ADDR:PORT", help="Also check discovery by multicast on this group (section 4).", show_default=False),
    ] = None,
    timeout: Annotated[
        float, typer.Option("--timeout", min=0.05, max=60, help="Seconds to wait for an answer before sending again.")
    ] = 2.0,
) -> None:
    """Check a mote of anyone's making against docs/protocol.md, section by section.

    Prints PASS or FAIL per section, and exits 1 if any failed. It changes the mote's
    pheromones, status and lock (and puts back the status it found): use a mote set aside
    for testing."""
    with _user_errors():
        host, port = _coap_address(address)
        group_address = _group_address(group) if group is not None else None
        key = _swarm_key(key_file, closed_reads)
        from beaconforage.conform import conform

        results = conform(host, port, key, not closed_reads, group_address, timeout)
        first = next(results)  # the mote probed: an unreachable one is an error before any output
        typer.echo(f"conformance of coap://{address.split('://', 1)[-1]} to docs/protocol.md, version 1")
        outcomes = []
        for outcome in itertools.chain([first], results):
            outcomes.append(outcome)
            verdict = "PASS" if outcome.passed else "FAIL"
            detail = f"({outcome.checks} checks)" if outcome.passed else f"at check {outcome.checks}: {outcome.failure}"
            typer.echo(f"{verdict}  {outcome.section:<9} {outcome.title} {detail}")
    failed = sum(not outcome.passed for outcome in outcomes)
    typer.echo(f"{len(outcomes)} sections: {len(outcomes) - failed} passed, {failed} failed")
    if failed:
        raise typer.Exit(1)


def _coap_address(text: str) -> tuple[str, int]:
    """`coap://HOST[:PORT][/...]` as (host, port); IPv6 hosts in brackets."""
    import urllib.parse

    parsed = urllib.parse.urlsplit(text)
    try:
        port = parsed.port
    except ValueError:
        port = -1
    if parsed.scheme != "coap" or not parsed.hostname or port == -1:
        raise ValueError(f"{text}: not a mote's address (coap://HOST[:PORT], e.g. coap://127.0.0.1:5683)")
    return parsed.hostname, port or 5683


def _group_address(text: str) -> tuple[str, int]:
    """`ADDR:PORT` (`[V6]:PORT`) of a multicast group."""
    from beaconforage.addresses import socket_address

    address = socket_address(text)
    if address is None or not address[0].is_multicast or address[1] == 0:
        raise ValueError(f"--group {text}: a multicast ADDR:PORT, e.g. 224.0.1.187:5683")
    return str(address[0]), address[1]


_NETWORK_OPTIONS: dict[tuple[int | str, ...], str] = {("faults", "loss"): "--loss", ("faults", "duplication"): "--duplication", ("faults", "max_delay_ms"): "--delay"}
"""The command-line option of each field of `Network` given on the command line."""


def _network(loss: float, duplication: float, delay: int, double_send: bool = False, key: bytes | None = None) -> Network:
    """The network options of a command's flags; a value refused names its flag."""
    from pydantic import ValidationError

    faults = {"loss": loss, "duplication": duplication, "max_delay_ms": delay}
    try:
        return Network.model_validate({"faults": faults, "double_send": double_send, "key": key})
    except ValidationError as error:
        first = error.errors()[0]
        option = _NETWORK_OPTIONS.get(tuple(first["loc"]))  # a key's length: read_key_file checked it
        raise ValueError(f"{option} {first['input']}: {first['msg']}" if option else first["msg"]) from None


def _socket_address(option: str, text: str, example: str) -> tuple[IPv4Address | IPv6Address, int]:
    """An address and port given as `HOST:PORT`, `[IPV6]:PORT` or a bare address (port 5683)."""
    from ipaddress import ip_address

    from beaconforage.addresses import COAP_PORT, socket_address

    try:
        if "%" not in text:  # a scope id, which Rust's addresses do not take
            return ip_address(text), COAP_PORT
    except ValueError:
        pass
    address = socket_address(text)
    if address is None:
        raise ValueError(f"{option} {text}: not an address like {example}")
    return address


def _swarm_key(key_file: Path | None, closed_reads: bool) -> bytes | None:
    """The key of `--key-file`, or None; `--closed-reads` without one is refused."""
    if key_file is None:
        if closed_reads:
            raise ValueError("--closed-reads needs --key-file: only a key can close reads")
        return None
    return read_key_file(key_file, "--key-file")


def _mote_group(group: str | None, no_group: bool, bind: IPv4Address | IPv6Address) -> tuple[IPv4Address, int] | None:
    """The multicast group of `mote serve`: --group's, none with --no-group, else the
    all-CoAP-nodes group for an IPv4 --bind and none for IPv6."""
    from beaconforage._core import ALL_COAP_NODES

    if no_group and group is not None:
        raise ValueError("--group and --no-group exclude each other")
    if no_group or (group is None and bind.version == 6):
        return None
    address, port = _socket_address("--group", group or ALL_COAP_NODES, "224.0.1.187:5683")
    if not isinstance(address, IPv4Address):
        raise ValueError(f"--group {group}: not an IPv4 address like 224.0.1.187:5683")
    return address, port


_CAMPAIGN_CHECKS = {
    "double_holders": "two robots believing they hold one lock",
    "false_holders": "a robot believing it holds a lock the beacon gave elsewhere",
    "writes_applied_twice": "pheromone writes applied twice",
    "acknowledged_writes_lost": "acknowledged pheromone writes never applied",
    "beacons_miscounted": "beacons whose pheromones miscount the writes applied",
}


@mote_app.command("campaign")
def mote_campaign_command(
    robots: Annotated[int, typer.Option("--robots", min=1, max=10_000, help="Robots contending.")] = 8,
    beacons: Annotated[int, typer.Option("--beacons", min=1, max=100_000, help="Beacons they contend for.")] = 3,
    rounds: Annotated[
        int, typer.Option("--rounds", min=1, max=10**12, help="Stop after this many granted locks.")
    ] = 10_000,
    # The faults of `run` again, with a faulty radio as the default where `run`'s is perfect.
    loss: Annotated[float, typer.Option("--loss", metavar="P", help="Datagram loss.")] = 0.4,
    duplication: Annotated[float, typer.Option("--duplication", metavar="P", help="Datagram duplication.")] = 0.2,
    delay: Annotated[int, typer.Option("--delay", metavar="MS", min=0, help="Longest datagram delay.")] = 40,
    double_send: Annotated[bool, typer.Option("--double-send", help="Send every datagram twice.")] = False,
    seed: SeedOption = 1,
) -> None:
    """Robots contend for beacons over a faulty radio; check every promise of the protocol.

    Exits 1 if one was broken.
    """
    from beaconforage._core import run_campaign

    with _user_errors():
        _check_seed(seed)
        faults = _network(loss, duplication, delay).faults  # the same checks and messages as `run`
        started = time.perf_counter()
        figures = run_campaign(robots, beacons, rounds, faults.model_dump(), double_send, seed)
        wall_time = time.perf_counter() - started
    typer.echo(
        f"{figures['locks_granted']:,} locks granted of {figures['lock_requests']:,} requests "
        f"({figures['locks_refused']:,} refused: held), {robots} robots on {beacons} beacons, "
        f"{wall_time:.2f} s ({figures['virtual_ms'] / 1000:,.0f} s of radio time)"
    )
    radio, links = figures["radio"], figures["links"]
    typer.echo(
        f"radio: {radio['sent']:,} datagrams, {radio['lost']:,} lost, "
        f"{radio['duplicated']:,} duplicated; {links['exchanges']:,} exchanges, "
        f"{links['no_replies']:,} unanswered, longest robot step {figures['longest_step_ms']:,} ms"
    )
    typer.echo(
        f"writes: {figures['writes_acknowledged']:,} acknowledged, {figures['writes_applied']:,} applied, "
        f"{figures['writes_refused']:,} refused as stale; leases: {links['renewals']:,} renewed, "
        f"{links['leases_lost']:,} lost"
    )
    for key, what in _CAMPAIGN_CHECKS.items():
        typer.echo(f"{figures[key]:>8,}  {what}")
    if not figures["holds"]:
        raise typer.Exit(1)


@contextmanager
def _user_errors() -> Iterator[None]:
    """Turn the errors a user can cause into `error: ...` and exit status 2."""
    try:
        yield
    except (ScenarioError, SweepError, ResultsError, CheckpointError, ValueError, OSError) as error:  # a RecordingError is a ValueError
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


LOG_EVERY = 10.0
"""Seconds between progress lines when stderr is not a terminal (a log file)."""


@contextmanager
def _progress(name: str, unit: str) -> Iterator[Callable[[int, int], None]]:
    """Progress as `update(done, total)`: a rich bar on stderr when it is a terminal, and a
    line every `LOG_EVERY` seconds otherwise, so a log shows a long command going on. The
    rate and time left count only what this command did (a resumed sweep's first `done`
    is what it found already done)."""
    started, first = time.perf_counter(), None

    def rate(done: int) -> float:
        elapsed = time.perf_counter() - started
        return (done - (first or 0)) / elapsed if elapsed > 0 else 0.0

    if not sys.stderr.isatty():
        logged, printed = started, False

        def log(done: int, total: int) -> None:
            nonlocal first, logged, printed
            first = done if first is None else first
            now = time.perf_counter()
            # The last line too, once a line was printed: a short command prints none.
            if now - logged < LOG_EVERY and not (printed and done >= total):
                return
            logged, printed = now, True
            speed = rate(done)
            left = f", about {_duration((total - done) / speed)} left" if speed > 0 and done < total else ""
            print(f"{name}: {done:,} of {total:,} {unit}, {_duration(now - started)}{left}", file=sys.stderr, flush=True)

        yield log
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(unit),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(name, total=None, rate="")

        def update(done: int, total: int) -> None:
            nonlocal first
            first = done if first is None else first
            bar.update(task, completed=done, total=total, rate=f"{rate(done):.3g} {unit}/s")

        yield update


def _duration(seconds: float) -> str:
    """`42 s`, `3 min`, `2.5 h`."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `beaconforage` script; returns the exit status.

    Args:
        argv: The arguments after the program name; None reads `sys.argv`.

    Typer's own usage errors (an unknown option, `--robots abc`) are shortened to the
    same one-line `error: ...` as every other mistake.
    """
    # SIGTERM ends a command as Ctrl-C does, so that what it holds (temporary files, half
    # an output, worker processes) is cleaned up on the way out.
    previous = signal.signal(signal.SIGTERM, _interrupt)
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
    finally:
        signal.signal(signal.SIGTERM, previous)
    return status if isinstance(status, int) else 0


def _interrupt(_signal: int, _frame: object) -> NoReturn:
    raise KeyboardInterrupt
