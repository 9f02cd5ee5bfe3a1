"""Run one scenario with one seed: all at once (`run`), or step by step (`Simulation`).

Example:
    >>> from beaconforage import Simulation, load_scenario, run
    >>> result = run(load_scenario("scenarios/validation.toml"), seed=1)
    >>> print(result.summary())  # doctest: +SKIP
    pellets delivered 17, beacons deployed 26, 3200 steps, 0.05 s, 512k robot-steps/s
    >>> result.save("validation.parquet")  # doctest: +SKIP
    >>> sim = Simulation("scenarios/validation.toml", seed=1)
    >>> sim.step(800)
    800
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from pydantic import BaseModel, ConfigDict, field_validator
from pydantic_core import PydanticCustomError

from beaconforage.checkpoint import Checkpointer, Checkpoints, Mark, Phase, check_fork
from beaconforage.errors import CheckpointError
from beaconforage.files import csv_bytes, format_by_extension, parquet_bytes, write_atomically
from beaconforage.scenario import Override, Scenario, load_scenario, scenario_from

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd

    from beaconforage import _core

__all__ = ["OUTPUT_FORMATS", "PHEROMONES", "Faults", "Network", "Observer", "RunResult", "Simulation", "output_format", "run"]

PHEROMONES = ("foraging", "ferrying", "wandering")
"""The pheromones a beacon holds (SPEC section 3)."""

_U64_MAX = 2**64 - 1

OUTPUT_FORMATS: dict[str, str] = {".csv": "csv", ".parquet": "parquet"}
"""Measurement file formats by file extension."""


class Faults(BaseModel):
    """The radio's faults between robots and motes (forage-mote's `radio::Faults`), drawn
    from the run's seed.

    Attributes:
        loss: Probability that a datagram is lost, from 0 up to (not including) 1.
        duplication: Probability that a datagram that got through arrives twice.
        max_delay_ms: Longest delay of a datagram (uniform from 0), so datagrams overtake
            each other; on the radio's own clock, which costs the simulation no steps.
    """

    # The binding checks these again (`Faults::checked` in Rust), for any caller of `_core`;
    # these come first, to name the option that was wrong.
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    loss: float = 0.0
    duplication: float = 0.0
    max_delay_ms: int = 0

    @field_validator("loss")
    @classmethod
    def _loss(cls, loss: float) -> float:
        if not 0.0 <= loss < 1.0:
            raise PydanticCustomError("probability", "a probability from 0 up to (not including) 1")
        return loss

    @field_validator("duplication")
    @classmethod
    def _duplication(cls, duplication: float) -> float:
        if not 0.0 <= duplication <= 1.0:
            raise PydanticCustomError("probability", "a probability from 0 to 1")
        return duplication

    @field_validator("max_delay_ms")
    @classmethod
    def _max_delay_ms(cls, max_delay_ms: int) -> int:
        from beaconforage._core import EXCHANGE_LIFETIME_MS

        if not 0 <= max_delay_ms <= EXCHANGE_LIFETIME_MS:
            # Later copies would pass the motes' duplicate tables as new requests.
            raise PydanticCustomError(
                "delay", "milliseconds from 0 to the exchange lifetime, {lifetime}", {"lifetime": EXCHANGE_LIFETIME_MS}
            )
        return max_delay_ms


class Network(BaseModel):
    """Beacons on the network (hardware in the loop): each beacon's memory in a mote on a
    UDP socket of this machine, each robot's controller talking CoAP to them through a
    radio with seeded faults (docs/protocol.md, crates/forage-hil, whose `NetworkOptions`
    this is).

    Attributes:
        faults: The radio's faults.
        double_send: Send every datagram twice, as the paper's robots do.
        key: The swarm key (32 bytes; docs/protocol.md section 9): the motes check tags
            and every robot signs its requests.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    faults: Faults = Faults()
    double_send: bool = False
    key: bytes | None = None

    @field_validator("key")
    @classmethod
    def _key(cls, key: bytes | None) -> bytes | None:
        # Checked again by the binding (`swarm_key` in Rust), as the faults are.
        if key is not None and len(key) != 32:
            raise PydanticCustomError("key", "a swarm key is 32 bytes, not {length}", {"length": len(key)})
        return key

    def to_core(self) -> dict[str, Any]:
        """The dict `beaconforage._core.Simulation` takes."""
        return self.model_dump()


class Observer(Protocol):
    """What watches a run as it steps, reading it and changing nothing (a
    `beaconforage.record.Recorder`, say)."""

    def steps_to_next(self, step: int) -> int:
        """Steps from `step` to the next one it wants to see."""
        ...

    def observe(self, simulation: _core.Simulation) -> None:
        """Look at the simulation, at the step it has reached."""
        ...


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What one run produced.

    Attributes:
        scenario: The scenario that was run.
        seed: The seed it was run with.
        table: The measurements as columns: name -> one int per measurement (every
            `measure_every` steps and at the last step), names as
            `beaconforage._core.MEASUREMENT_COLUMNS`. `measurements` is the same as a
            DataFrame.
        steps: Steps simulated.
        wall_time: Seconds the run took (setting up and stepping).
        setup_time: Of `wall_time`, the seconds spent setting the run up.
        network: What went over the network (`_core.Simulation.network_stats`), for a
            run with its beacons on the network; None otherwise.
        radio: What went over the beacons' radio in process (`_core.Simulation.radio_stats`):
            the robots' calls and the motes' broadcasts, the cost of exchange (D56).
    """

    scenario: Scenario
    seed: int
    table: dict[str, list[int]]
    steps: int
    wall_time: float
    setup_time: float = 0.0
    network: dict[str, Any] | None = None
    radio: dict[str, int] = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, simulation: Simulation, wall_time: float, setup_time: float) -> RunResult:
        """What `simulation` has measured so far, with these timings."""
        import beaconforage._core as _core

        columns = simulation.core.measurements()
        table = {name: list(columns[name]) for name in _core.MEASUREMENT_COLUMNS}
        return cls(
            simulation.scenario, simulation.seed, table, simulation.now, wall_time, setup_time,
            simulation.core.network_stats(), simulation.core.radio_stats(),
        )

    @functools.cached_property
    def measurements(self) -> pd.DataFrame:
        """The measurements, one row each, every column int64 (pandas is loaded here, not
        by a run: a command that prints a summary does without it)."""
        import numpy as np
        import pandas as pd

        return pd.DataFrame({name: np.asarray(values, dtype=np.int64) for name, values in self.table.items()})

    @property
    def robot_steps_per_second(self) -> float:
        """Simulation speed: robots x steps per wall-clock second."""
        return self.scenario.robots.count * self.steps / max(self.wall_time, 1e-9)

    def summary(self) -> str:
        """One line: pellets, beacons deployed, steps, time and speed."""
        pellets = self.table["pellets_delivered"][-1] if self.table["step"] else 0
        deployed = self.table["beacons_deployed"][-1] if self.table["step"] else 0
        line = (
            f"pellets delivered {pellets}, beacons deployed {deployed}, {self.steps} steps, "
            f"{self.wall_time:.3g} s, {_si(self.robot_steps_per_second)} robot-steps/s"
        )
        if self.network is not None:
            n = self.network
            links = n["links"]
            line += (
                f"; {n['motes']} motes on UDP; {links['exchanges']} exchanges, {links['no_replies']} unanswered; "
                f"{n['radio']['sent']} datagrams on the radio (robots' and motes'), {n['radio']['lost']} lost; "
                f"{links['leases_lost']} leases lost"
            )
        return line

    def save(self, path: str | Path) -> None:
        """Write the measurements to a `.csv` or `.parquet` file, atomically.

        The data go to a temporary file beside `path` that replaces it only once complete,
        so an error or an interrupt never leaves a partial file. The bytes depend only on
        the measurements (no timestamps), so equal runs give equal files.

        Raises:
            ValueError: If the extension is neither `.csv` nor `.parquet`.
            OSError: If the file cannot be written.
        """
        path = Path(path)
        kind = output_format(path)
        if not path.parent.is_dir():
            raise FileNotFoundError(f"{path}: directory {path.parent} does not exist")
        write_atomically(path, csv_bytes(self.table) if kind == "csv" else parquet_bytes(self.table))


class Simulation:
    """One run of `scenario` with `seed`, to step and look at from a notebook or a script:
    the object `run` steps. Looking changes nothing: a run is the same looked at or not.

    Args:
        scenario: A scenario (`load_scenario`), or the path of a scenario file.
        seed: Any integer from 0 to 2**64 - 1.
        network: Put the beacons on the network (see `run`).

    Raises:
        ValueError: If the seed is out of range or the simulator cannot set the scenario
            up; ScenarioError for a scenario file that is not valid.

    Example (docs/stepping.md has more):
        >>> sim = Simulation("scenarios/validation.toml", seed=1)
        >>> sim.step(800), len(sim.robots)
        (800, 8)
    """

    def __init__(self, scenario: Scenario | str | Path, seed: int = 1, network: Network | None = None) -> None:
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        if not 0 <= seed <= _U64_MAX:
            raise ValueError(f"seed {seed} is out of range (0 to 2**64 - 1)")
        import beaconforage._core as _core  # here, so that scenario work needs no compiled code

        self.scenario = scenario
        self.seed = seed
        self.core = _core.Simulation(scenario.to_core(), seed, None if network is None else network.to_core())
        """The compiled simulation itself (`beaconforage._core.Simulation`)."""
        self.phases: list[Phase] = [Phase(0, scenario)]
        """The scenario in force from step 0 on, then each `amend`'s, with its step."""
        self._digest_before_change = ""
        self._layout: dict[str, Any] | None = None

    @classmethod
    def resume(cls, checkpoints: Checkpoints, at: int | None = None) -> Simulation:
        """The run of `checkpoints`, replayed to its mark at step `at` (default: the last),
        checked against every mark on the way, and with a phase starting there in force
        (see `beaconforage.checkpoint`).

        Raises:
            ValueError: If there is no mark at `at`.
            CheckpointError: If the replay reaches another state than a mark's.
        """
        mark = checkpoints.mark(at)
        simulation = cls(checkpoints.phases[0].scenario, checkpoints.seed)
        _step_along(simulation, mark.step, Checkpointer(checkpoints, replay_to=mark.step))
        return simulation

    @classmethod
    def fork(
        cls, checkpoints: Checkpoints, changes: Mapping[str, str] | Sequence[Override], at: int | None = None
    ) -> Simulation:
        """The run of `checkpoints` resumed at its mark at `at` (default: the last) under
        changed settings (`Checkpoints.fork`): the same swarm from there on.

        Raises:
            ValueError: If there is no mark at `at` or a change is one a fork cannot make.
            ScenarioError: If an override is malformed or a value invalid.
            CheckpointError: If the replay reaches another state than a mark's.
        """
        plan, mark = checkpoints.fork(changes, at)
        return cls.resume(plan, mark.step)

    def amend(self, changes: Scenario | Mapping[str, str] | Sequence[Override]) -> None:
        """From now on, run under a changed scenario: `changes` as overrides of the
        scenario in force (as `load_scenario` takes them), or the whole new scenario. Only
        what the world decides from step to step may change (`checkpoint.check_fork`).

        Raises:
            ScenarioError: If an override is malformed or a value invalid.
            ValueError: If a change is not one a running simulation can take; it names the key.
        """
        if isinstance(changes, Scenario):
            scenario = changes
        else:
            scenario = scenario_from(self.scenario.to_core(), f"the scenario in force at step {self.now}", changes)
        check_fork(self.scenario, scenario, self.now)
        if self.now > 0 and self.phases[-1].start != self.now:
            # A checkpoint is the state before its step's change (D52): keep that state's digest.
            self._digest_before_change = self.state_digest()
        self.core.amend(scenario.to_core())
        self.scenario = scenario
        if self.phases[-1].start == self.now:
            self.phases[-1] = Phase(self.now, scenario)
        else:
            self.phases.append(Phase(self.now, scenario))

    def state_digest(self) -> str:
        """A digest (64 hex digits) of the whole state outside the controllers' coroutines:
        equal for equal runs at equal steps, on any machine."""
        return self.core.state_digest()

    def checkpoint(self) -> Checkpoints:
        """Checkpoints of this run with one mark, now: `Simulation.resume` replays them."""
        changed_now = self.now > 0 and self.phases[-1].start == self.now
        digest = self._digest_before_change if changed_now else self.state_digest()
        return Checkpoints(self.seed, tuple(self.phases), (Mark(self.now, digest),))

    @property
    def now(self) -> int:
        """Steps done so far."""
        return self.core.step

    @property
    def finished(self) -> bool:
        """Whether all the scenario's steps are done."""
        return self.core.finished

    def step(self, steps: int = 1) -> int:
        """Run `steps` more steps (never past the scenario's end); return the step reached.
        Ctrl-C stops it within a fraction of a second.

        Raises:
            ValueError: For a negative `steps`.
        """
        if steps < 0:
            raise ValueError(f"steps {steps}: cannot step backwards")
        self.core.advance(steps)
        return self.core.step

    @property
    def layout(self) -> dict[str, Any]:
        """The field and its landmarks, and the names of the snapshot codes
        (`beaconforage._core.Simulation.layout`)."""
        if self._layout is None:
            self._layout = self.core.layout()
        return self._layout

    @property
    def robots(self) -> pd.DataFrame:
        """The robots now, one row each (index: robot id): `x`, `y`, `heading` (radians),
        `released`, `ferrying`, `food`, `beacons_carried`, `c`, `p`, `n` (beacon ids, -1
        for none) and `program` (the motor program's name)."""
        import pandas as pd

        robots = pd.DataFrame(_lists(self.core.snapshot()["robots"]))
        robots["program"] = pd.Categorical.from_codes(robots["program"], self.layout["programs"])
        robots.index.name = "robot"
        return robots

    @property
    def beacons(self) -> pd.DataFrame:
        """The beacons now, one row each (index: beacon id; 0 is the nest, 1 the food):
        `kind` (nest, food, beacon), `x`, `y`, `place` (its name), `deployed`, `lock` (the
        robot holding it, -1 for none), `disused` and the pheromones `foraging`,
        `ferrying` and `wandering`."""
        import pandas as pd

        beacons = pd.DataFrame(_lists(self.core.snapshot()["beacons"])).set_index("id")
        beacons["kind"] = pd.Categorical.from_codes(beacons["kind"], ["nest", "food", "beacon"])
        beacons["place"] = pd.Categorical.from_codes(beacons["place"], self.layout["places"])
        beacons.index.name = "beacon"
        return beacons

    @property
    def measurements(self) -> pd.DataFrame:
        """The measurement rows taken so far (as `RunResult.measurements`)."""
        return RunResult.of(self, 0.0, 0.0).measurements

    @property
    def counters(self) -> pd.Series:
        """What the robots did from step 0 to now, summed over robots: the controllers'
        counters and the world's time use (`docs/results-format.md` names them)."""
        import pandas as pd

        return pd.Series(self.core.snapshot()["activity"], index=self.layout["activity"], name=self.now, dtype="int64")

    def pheromone_field(self, kind: str, resolution: float = 1.0) -> np.ndarray:
        """The pheromone `kind` over the field as the beacons hold it, sampled at the centres
        of square cells of side `resolution`: each point takes the value of the nearest
        deployed beacon in range of it (what a robot standing there would read first), NaN
        where none is. Shape (rows, columns), row 0 at y = 0.

        Raises:
            ValueError: For an unknown pheromone or a resolution that is not a positive
                number small enough for a grid of at most 16 million points.
        """
        import numpy as np

        from beaconforage.snapshots import landmark_radii

        if kind not in PHEROMONES:
            raise ValueError(f"pheromone {kind!r}: unknown (use {', '.join(PHEROMONES)})")
        layout = self.layout
        width, height = layout["width"], layout["height"]
        if not (isinstance(resolution, (int, float)) and resolution > 0 and math.isfinite(resolution)):
            raise ValueError(f"resolution {resolution!r}: a positive number of field units")
        columns, rows = math.ceil(width / resolution), math.ceil(height / resolution)
        if columns * rows > 16_000_000:
            raise ValueError(f"resolution {resolution!r}: {columns} x {rows} points, more than 16 million")
        beacons = _lists(self.core.snapshot()["beacons"])
        place_field = layout["places"].index("field")
        shown = [i for i in range(len(beacons["id"])) if beacons["deployed"][i] and beacons["place"][i] == place_field]
        bx, by = np.array([beacons["x"][i] for i in shown]), np.array([beacons["y"][i] for i in shown])
        values = np.array([beacons[kind][i] for i in shown], dtype=np.float64)
        # Range counts from a landmark's edge (D20), from a regular beacon's centre.
        edges = landmark_radii(layout)
        radii = np.array([edges[beacons["id"][i]] if beacons["id"][i] < len(edges) else 0.0 for i in shown])
        field = np.full((rows, columns), np.nan)
        if not shown:
            return field
        xs = (np.arange(columns) + 0.5) * resolution
        for row in range(rows):  # a row at a time: memory stays (columns x beacons)
            y = (row + 0.5) * resolution
            gaps = np.hypot(xs[:, None] - bx[None, :], y - by[None, :]) - radii[None, :]
            nearest = gaps.argmin(axis=1)
            reached = gaps[np.arange(columns), nearest] <= layout["beacon_range"]
            field[row, reached] = values[nearest[reached]]
        return field


def _lists(table: dict[str, Any]) -> dict[str, list[Any]]:
    """A snapshot's columns as lists (the core gives one-byte codes as bytes)."""
    return {name: list(values) for name, values in table.items()}


def output_format(path: str | Path) -> str:
    """The format (`csv` or `parquet`) for a measurements file, from its extension.

    Raises:
        ValueError: For any other extension.
    """
    return format_by_extension(path, OUTPUT_FORMATS, "output")


def run(
    scenario: Scenario,
    seed: int,
    progress: Callable[[int, int], None] | None = None,
    recorder: Observer | None = None,
    network: Network | None = None,
    checkpointer: Checkpointer | None = None,
) -> RunResult:
    """Simulate `scenario` with `seed`; the result depends on nothing else.

    Args:
        scenario: A validated scenario (`load_scenario` or `Scenario(...)`).
        seed: Any integer from 0 to 2**64 - 1.
        progress: Called as `progress(steps_done, steps_total)` after each chunk of
            about 1% of the run.
        recorder: Watches the run (`Observer`): a `beaconforage.record.Recorder` takes a
            frame every `every` steps, at step 0 and at the last step. It only reads the
            run, so the measurements are the same with or without it.
        network: Put the beacons on the network (`Network`). Without faults the run is
            the in-process run, measurement for measurement.
        checkpointer: Marks the run every so many steps, and replays it to a checkpoint
            and on (`beaconforage.checkpoint`); the measurements are those of the run
            taken in one go.

    Returns:
        The measurements and timings.

    Raises:
        ValueError: If the seed is out of range or the simulator cannot set the scenario
            up (e.g. the robots do not fit in the field); the message is one line.
        OSError: If the motes' sockets cannot be had (with `network`).
        CheckpointError: If a replay does not meet its checkpoint.
        ModuleNotFoundError: If the Rust extension was not built (`make build`).
    """
    started = time.perf_counter()
    simulation = Simulation(scenario, seed, network)
    setup_time = time.perf_counter() - started
    if recorder is not None:
        recorder.observe(simulation.core)
    _step_along(simulation, _U64_MAX, checkpointer, recorder, progress)
    return RunResult.of(simulation, time.perf_counter() - started, setup_time)


def _step_along(
    simulation: Simulation,
    until: int,
    checkpointer: Checkpointer | None = None,
    recorder: Observer | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Step `simulation` to step `until` or its end, in chunks of about 1% (progress and
    Ctrl-C stay responsive), stopping wherever `checkpointer` or `recorder` has something
    to do. The checkpointer looks first, so that a fork's scenario is in force when the
    recorder sees the step.

    Raises:
        CheckpointError: If the run ends before `until` with a checkpointer to replay it.
    """
    total = (checkpointer.final if checkpointer is not None else simulation.scenario).steps
    chunk = max(1, total // 100)
    observers = [observer for observer in (checkpointer, recorder) if observer is not None]
    while simulation.now < until and not simulation.finished:
        simulation.step(min([chunk, until - simulation.now] + [o.steps_to_next(simulation.now) for o in observers]))
        if checkpointer is not None:
            checkpointer.observe(simulation)
        if recorder is not None:
            recorder.observe(simulation.core)
        if progress is not None:
            progress(simulation.now, total)
    if checkpointer is not None and until != _U64_MAX and simulation.now != until:
        raise CheckpointError(f"{checkpointer.source}: the run ended at step {simulation.now}, before step {until}")


def _si(value: float) -> str:
    """`4.57M`, `512k`, `950`: three significant digits and a metric prefix."""
    for factor, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if value >= factor:
            return f"{value / factor:.3g}{prefix}"
    return f"{value:.3g}"
