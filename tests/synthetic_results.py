"""Hand-made sweep results in the layout of docs/results-format.md, for the report tests."""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
from beaconforage.experiment import replicate_seed

BASE_COLUMNS = [
    "step", "pellets_delivered", "pellets_window", "beacons_deployed", "beacons_inactive_in_field",
    "beacons_in_field", "beacons_carried", "beacons_in_dispenser", "beacons_removed", "robots_released",
    "robots_foraging", "robots_ferrying", "loop_iterations",
]
"""The measurement columns of results made before the counters (version 0.1 of the format)."""

MEASUREMENT_COLUMNS = [
    *BASE_COLUMNS,
    # where the robots' time went in the window (robot-steps), and their trips
    "time_in_nest", "time_surveying", "time_travelling", "time_waiting_for_sight", "time_walking",
    "time_spiralling", "time_bumping", "time_at_nest", "time_at_food", "pellets_picked_up",
    "trip_steps_to_food", "trip_steps_to_nest",
    # the algorithm's own counters in the window (issue 9)
    "acquired_from_dispenser", "acquired_in_field", "acquire_failed", "beacons_returned",
    "deploy_tries", "deploys", "deploy_failed_robot_on_spot", "deploy_failed_wall", "deploy_failed_gave_up",
    "deploy_failed_too_long", "deploy_failed_spot_check",
    "can_move_ok", *(f"can_move_unmet_{condition}" for condition in range(6)), "move_locks_refused", "moves",
    "can_remove_ok", *(f"can_remove_unmet_{condition}" for condition in range(6)), "removes", "removes_taken_along",
    "goto_arrived", "goto_lost_sight", "goto_gave_up", "goto_target_gone",
    "panics_found_network", "panics_gave_up",
]
"""Every measurement column, in the simulator's order (docs/results-format.md)."""

# (treatment values by factor name, replicate, step) -> pellets in that window
Window = Callable[[dict[str, float], int, int], int]
# (treatment values, replicate, step) -> counts of other window columns in that window
Activity = Callable[[dict[str, float], int, int], dict[str, int]]


def write_results(
    directory: Path,
    name: str,
    factors: Sequence[tuple[str, str, Sequence[float]]],
    window: Window,
    runs: int = 3,
    steps: int = 3200,
    measure_every: int = 800,
    metric: str = "pellets_window",
    extra: dict[str, Any] | None = None,
    activity: Activity | None = None,
) -> Path:
    """Write experiment.json and one Parquet file per run; return `directory`.

    Args:
        factors: (name, label, values) per factor; treatments are their cross product,
            the last factor varying fastest.
        window: Pellets delivered in the window ending at a step.
        extra: More top-level manifest fields.
        activity: The counters and time use of each window; without it the runs have only
            the columns of results made before the counters.
    """
    treatments = []
    for index, levels in enumerate(itertools.product(*(values for _, _, values in factors))):
        values = {factor_name: float(level) for (factor_name, _, _), level in zip(factors, levels)}
        label = ", ".join(f"{factor_label}={level:g}" for (_, factor_label, _), level in zip(factors, levels))
        treatments.append({"index": index, "label": label, "values": values, "scenario_hash": f"hash{index}"})
    manifest = {
        "name": name,
        "description": f"A synthetic {name} experiment.",
        "figure": "Figure 0",
        "metric": metric,
        "runs": runs,
        "steps": steps,
        "measure_every": measure_every,
        "hash": "0" * 64,
        "version": "0.1.0",
        "factors": [
            {"name": factor_name, "label": label, "keys": [f"probabilities.{factor_name}"], "values": list(values)}
            for factor_name, label, values in factors
        ],
        "treatments": treatments,
        **(extra or {}),
    }
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "experiment.json").write_text(json.dumps(manifest, indent=2), encoding="utf-8")
    (directory / "runs").mkdir(exist_ok=True)
    for treatment in treatments:
        for replicate in range(runs):
            _write_run(directory, name, treatment, replicate, window, steps, measure_every, activity)
    return directory


def strip_window(values: dict[str, float], replicate: int, step: int) -> int:
    """A strip removal at step 12,800 from 30 pellets a window: down to 5 for longer the wider
    the strip, then back to 30, 29, 28, 27 for widths 0, 20, 40, 60 (+-1 by replicate)."""
    width = values["strip_width"]
    if step <= 12800:
        return 30 + replicate - 1
    dip_until = 12800 + 800 * (1 + int(width) // 20)  # wider strips stay down longer
    if step <= dip_until:
        return 5
    return {0.0: 30, 20.0: 29, 40.0: 28, 60.0: 27}[width] + replicate - 1


def _write_run(
    directory: Path,
    name: str,
    treatment: dict[str, Any],
    replicate: int,
    window: Window,
    steps: int,
    every: int,
    activity: Activity | None,
) -> None:
    measured = list(range(every, steps + 1, every))
    windows = [window(treatment["values"], replicate, step) for step in measured]
    delivered = list(itertools.accumulate(windows))
    rows = len(measured)
    names = BASE_COLUMNS if activity is None else MEASUREMENT_COLUMNS
    measurements = {column: [0] * rows for column in names}
    if activity is not None:
        for row, step in enumerate(measured):
            for column, count in activity(treatment["values"], replicate, step).items():
                measurements[column][row] = count
    measurements.update(
        step=measured,
        pellets_window=windows,
        pellets_delivered=delivered,
        robots_released=[8] * rows,
        loop_iterations=[12 * step * 8 // 800 for step in measured],  # 800 steps per 12 iterations
    )
    columns: dict[str, Any] = {
        "experiment": pa.array([name] * rows, pa.string()),
        "treatment": pa.array([treatment["index"]] * rows, pa.int64()),
        "label": pa.array([treatment["label"]] * rows, pa.string()),
        **{factor: pa.array([value] * rows, pa.float64()) for factor, value in treatment["values"].items()},
        "replicate": pa.array([replicate] * rows, pa.int64()),
        "seed": pa.array([replicate_seed(name, treatment["values"], replicate)] * rows, pa.int64()),
        **{column: pa.array(measurements[column], pa.int64()) for column in names},
        "scenario_hash": pa.array([treatment["scenario_hash"]] * rows, pa.string()),
        "version": pa.array(["0.1.0"] * rows, pa.string()),
        "wall_time": pa.array([0.5] * rows, pa.float64()),
    }
    path = directory / "runs" / f"t{treatment['index']:03d}-r{replicate:04d}.parquet"
    pq.write_table(pa.table(columns), path)
