"""Run one scenario with one seed and collect its measurements.

Example:
    >>> from beaconforage import load_scenario, run
    >>> result = run(load_scenario("scenarios/validation.toml"), seed=1)
    >>> print(result.summary())  # doctest: +SKIP
    pellets delivered 17, beacons deployed 26, 3200 steps, 0.05 s, 512k robot-steps/s
    >>> result.save("validation.parquet")  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from beaconforage.files import csv_bytes, format_by_extension, parquet_bytes, write_atomically
from beaconforage.scenario import Scenario

if TYPE_CHECKING:
    import pandas as pd

    from beaconforage.record import Recorder

__all__ = ["OUTPUT_FORMATS", "Network", "RunResult", "output_format", "run"]

_U64_MAX = 2**64 - 1

OUTPUT_FORMATS: dict[str, str] = {".csv": "csv", ".parquet": "parquet"}
"""Measurement file formats by file extension."""


@dataclasses.dataclass(frozen=True)
class Network:
    """Beacons on the network (hardware in the loop): each beacon's memory in a mote on a
    UDP socket of this machine, each robot's controller talking CoAP to them through a
    radio with these seeded faults (docs/protocol.md, crates/forage-hil).

    Attributes:
        loss: Probability that a datagram is lost, from 0 up to (not including) 1.
        duplication: Probability that a datagram that got through arrives twice.
        max_delay_ms: Longest delay of a datagram (uniform from 0), so datagrams overtake
            each other; on the radio's own clock, which costs the simulation no steps.
        double_send: Send every datagram twice, as the paper's robots do.
        key: The swarm key (32 bytes; docs/protocol.md section 9): the motes check tags
            and every robot signs its requests.
    """

    loss: float = 0.0
    duplication: float = 0.0
    max_delay_ms: int = 0
    double_send: bool = False
    key: bytes | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"--loss {self.loss}: a probability from 0 up to (not including) 1")
        if not 0.0 <= self.duplication <= 1.0:
            raise ValueError(f"--duplication {self.duplication}: a probability from 0 to 1")
        from beaconforage._core import EXCHANGE_LIFETIME_MS

        if not 0 <= self.max_delay_ms <= EXCHANGE_LIFETIME_MS:
            # Later copies would pass the motes' duplicate tables as new requests.
            raise ValueError(
                f"--delay {self.max_delay_ms}: milliseconds from 0 to the exchange lifetime, {EXCHANGE_LIFETIME_MS}"
            )
        if self.key is not None and len(self.key) != 32:
            raise ValueError(f"a swarm key is 32 bytes, not {len(self.key)}")

    def to_core(self) -> dict[str, float | int | bool | bytes | None]:
        """The dict `beaconforage._core.Simulation` takes."""
        return dataclasses.asdict(self)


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
    """

    scenario: Scenario
    seed: int
    table: dict[str, list[int]]
    steps: int
    wall_time: float
    setup_time: float = 0.0
    network: dict[str, int] | None = None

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
            line += (
                f"; {n['motes']} motes on UDP; {n['exchanges']} exchanges, {n['no_replies']} unanswered; "
                f"{n['datagrams']} datagrams sent, {n['radio_lost']} lost by the radio; "
                f"{n['leases_lost']} leases lost"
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
    recorder: Recorder | None = None,
    network: Network | None = None,
) -> RunResult:
    """Simulate `scenario` with `seed`; the result depends on nothing else.

    Args:
        scenario: A validated scenario (`load_scenario` or `Scenario(...)`).
        seed: Any integer from 0 to 2**64 - 1.
        progress: Called as `progress(steps_done, steps_total)` after each chunk of
            about 1% of the run.
        recorder: Takes a frame every `recorder.every` steps, at step 0 and at the last
            step (`beaconforage.record`); it only reads the run, so the measurements are
            the same with or without it.
        network: Put the beacons on the network (`Network`). Without faults the run is
            the in-process run, measurement for measurement.

    Returns:
        The measurements and timings.

    Raises:
        ValueError: If the seed is out of range or the simulator cannot set the scenario
            up (e.g. the robots do not fit in the field); the message is one line.
        OSError: If the motes' sockets cannot be had (with `network`).
        ModuleNotFoundError: If the Rust extension was not built (`make build`).
    """
    if not 0 <= seed <= _U64_MAX:
        raise ValueError(f"seed {seed} is out of range (0 to 2**64 - 1)")
    import beaconforage._core as _core  # here, so that scenario work needs no compiled code

    total = scenario.steps
    chunk = max(1, total // 100)  # about 1%: progress and Ctrl-C stay responsive
    started = time.perf_counter()
    simulation = _core.Simulation(scenario.to_core(), seed, None if network is None else network.to_core())
    setup_time = time.perf_counter() - started
    if recorder is not None:
        recorder.observe(simulation)
    while not simulation.finished:
        if recorder is None:
            simulation.advance(chunk)
        else:
            simulation.advance(min(chunk, recorder.steps_to_next(simulation.step)))
            recorder.observe(simulation)
        if progress is not None:
            progress(simulation.step, total)
    wall_time = time.perf_counter() - started
    columns = simulation.measurements()
    table = {name: list(columns[name]) for name in _core.MEASUREMENT_COLUMNS}
    return RunResult(scenario, seed, table, simulation.step, wall_time, setup_time, simulation.network_stats())


def _si(value: float) -> str:
    """`4.57M`, `512k`, `950`: three significant digits and a metric prefix."""
    for factor, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if value >= factor:
            return f"{value / factor:.3g}{prefix}"
    return f"{value:.3g}"
