"""What the robots did: the algorithm's own counters and the robots' time use, per run and
per treatment, from the measurement series (docs/results-format.md).

Each measurement row counts the counters and the time use of its window, since the row
before; the other columns are the state at the row's step. A run's totals are its windows
summed and its state at the last step; a treatment's figures are means over its runs, or,
for shares and steps per trip, pooled over its runs.

Example:
    >>> from beaconforage.activity import run_totals
    >>> totals = run_totals(frame)  # doctest: +SKIP
    >>> totals.groupby("label")["deploys"].mean()  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import pandas as pd

from beaconforage.text import number, share

__all__ = [
    "ACTIVITY_TABLES",
    "STATE_COLUMNS",
    "ActivityTable",
    "Column",
    "missing",
    "run_totals",
    "straight_trip_steps",
    "window_columns",
]

STATE_COLUMNS = (
    "step",
    "pellets_delivered",
    "beacons_deployed",
    "beacons_inactive_in_field",
    "beacons_in_field",
    "beacons_carried",
    "beacons_in_dispenser",
    "beacons_removed",
    "robots_released",
    "robots_foraging",
    "robots_ferrying",
    "loop_iterations",
)
"""Measurement columns that hold the state at the row's step; every other measurement
column counts its window (`_core.MEASUREMENT_WINDOW_COLUMNS`, which a test holds this
against). Written out here so that reading results needs no compiled code."""

# Columns a sweep adds to the measurements (sweep.run_task).
_RUN_COLUMNS = ("experiment", "treatment", "label", "replicate", "seed", "scenario_hash", "version", "wall_time")

_TIME = (
    "time_in_nest",
    "time_surveying",
    "time_travelling",
    "time_waiting_for_sight",
    "time_walking",
    "time_spiralling",
)
"""The time-use columns that book every robot-step exactly once."""


def window_columns(frame: pd.DataFrame, factors: Sequence[str] = ()) -> list[str]:
    """The columns of `frame` that count their window (pellets_window, the time use, the
    counters), in the frame's order."""
    skip = set(STATE_COLUMNS) | set(_RUN_COLUMNS) | set(factors)
    return [c for c in frame.columns if c not in skip and pd.api.types.is_integer_dtype(frame[c])]


def run_totals(frame: pd.DataFrame, factors: Sequence[str] = ()) -> pd.DataFrame:
    """One row per run (treatment, replicate): its windows summed, its state at its last
    step, in treatment order."""
    keys = ["treatment", "label", "replicate"]
    ordered = frame.sort_values([*keys, "step"], kind="stable")
    grouped = ordered.groupby(keys, sort=False)
    windows = grouped[window_columns(frame, factors)].sum()
    states = grouped[[c for c in STATE_COLUMNS if c in frame.columns]].last()
    totals = windows.join(states).reset_index()
    return totals.sort_values(["treatment", "replicate"], kind="stable").reset_index(drop=True)


@dataclasses.dataclass(frozen=True)
class Column:
    """One column of an activity table.

    Attributes:
        header: What the table calls it.
        value: A treatment's run totals -> the figure shown.
        format: How the figure is written.
    """

    header: str
    value: Callable[[pd.DataFrame], float]
    format: Callable[[float], str]


@dataclasses.dataclass(frozen=True)
class ActivityTable:
    """A table of the report's "what the robots did": one row per treatment.

    Attributes:
        title: The table's heading.
        text: What it shows, in a sentence or two.
        columns: Its columns, after the treatment's.
        needs: The measurement columns it reads (results without them skip it).
    """

    title: str
    text: str
    columns: tuple[Column, ...]
    needs: tuple[str, ...]

    def rows(self, totals: pd.DataFrame) -> list[list[str]]:
        """One row per treatment, in treatment order: its label, then each column."""
        rows = []
        for label, runs in totals.groupby("label", sort=False):
            rows.append([str(label), *(column.format(column.value(runs)) for column in self.columns)])
        return rows


def _mean(column: str) -> Callable[[pd.DataFrame], float]:
    return lambda runs: float(runs[column].mean())


def _pooled(numerator: str | Sequence[str], denominator: str | Sequence[str]) -> Callable[[pd.DataFrame], float]:
    """Sum of `numerator` over the runs divided by the sum of `denominator` (NaN for 0)."""
    top = [numerator] if isinstance(numerator, str) else list(numerator)
    bottom = [denominator] if isinstance(denominator, str) else list(denominator)

    def value(runs: pd.DataFrame) -> float:
        below = float(runs[bottom].to_numpy().sum())
        return float(runs[top].to_numpy().sum()) / below if below > 0 else math.nan

    return value


def _counts(pairs: Sequence[tuple[str, str]]) -> tuple[Column, ...]:
    return tuple(Column(header, _mean(column), number) for header, column in pairs)


def _condition_columns(check: str) -> tuple[Column, ...]:
    names = [f"{check}_ok", *(f"{check}_unmet_{k}" for k in range(6))]
    shares = tuple(
        Column(header, _pooled(name, names), share)
        for header, name in zip(["held", "(0) landmark", "(1)", "(2)", "(3)", "(4)", "(5)"], names)
    )
    return (Column("checks", lambda runs: float(runs[names].to_numpy().sum(axis=1).mean()), number), *shares)


ACTIVITY_TABLES: tuple[ActivityTable, ...] = (
    ActivityTable(
        "Deploys and the beacon supply",
        "Per run, mean over runs: Deploy's tries and how each ended (D12, D30, D51), beacons taken and "
        "given back at the nest, and where the beacons are at the last step.",
        (
            *_counts([
                ("deploy tries", "deploy_tries"),
                ("deployed", "deploys"),
                ("spot check failed", "deploy_failed_spot_check"),
                ("wall or landmark", "deploy_failed_wall"),
                ("robot on spot", "deploy_failed_robot_on_spot"),
                ("gave up", "deploy_failed_gave_up"),
                ("too long", "deploy_failed_too_long"),
                ("from dispenser", "acquired_from_dispenser"),
                ("from field", "acquired_in_field"),
                ("returned", "beacons_returned"),
                ("held at end", "beacons_carried"),
                ("deployed at end", "beacons_deployed"),
                ("in dispenser at end", "beacons_in_dispenser"),
            ]),
        ),
        ("deploy_tries", "deploys", "acquired_from_dispenser"),
    ),
    ActivityTable(
        "CanMoveBeacon and MoveBeacon",
        "Per run, mean over runs: CanMoveBeacon's checks (one per UpdateCurrentBeacon), the share that "
        "held and the share that failed at each condition, its first failing one (0 is D26: c is the "
        "nest or the food); then MoveBeacon's lock refusals and moves done.",
        (
            *_condition_columns("can_move"),
            *_counts([("locks refused", "move_locks_refused"), ("moves", "moves")]),
        ),
        ("can_move_ok", "can_move_unmet_1", "moves"),
    ),
    ActivityTable(
        "CanRemoveBeacon and RemoveBeacon",
        "As above for CanRemoveBeacon, then RemoveBeacon's removals, and those whose beacon the robot took along.",
        (
            *_condition_columns("can_remove"),
            *_counts([("removes", "removes"), ("taken along", "removes_taken_along")]),
        ),
        ("can_remove_ok", "can_remove_unmet_1", "removes"),
    ),
    ActivityTable(
        "GoTo and Panic",
        "Per run, mean over runs: how GoTo ended (D9, D21, D25) and how Panic's spiral ended (D13).",
        (
            *_counts([
                ("GoTo arrived", "goto_arrived"),
                ("lost sight", "goto_lost_sight"),
                ("gave up after a bump", "goto_gave_up"),
                ("target gone", "goto_target_gone"),
            ]),
            Column(
                "failed",
                _pooled(["goto_lost_sight", "goto_gave_up", "goto_target_gone"],
                        ["goto_arrived", "goto_lost_sight", "goto_gave_up", "goto_target_gone"]),
                share,
            ),
            *_counts([("panics found the network", "panics_found_network"), ("panics gave up", "panics_gave_up")]),
        ),
        ("goto_arrived", "panics_gave_up"),
    ),
    ActivityTable(
        "Where the robots' time went",
        "Shares of all robot-steps, pooled over runs: by motor program (they add up to 100%), then the "
        "steps whose move ran into a robot and those within interaction distance of the nest or the food; "
        "then pellets picked up per run and the mean steps of a trip: from leaving the nest to picking "
        "up a pellet, and from there to delivering it.",
        (
            *(
                Column(header, _pooled(name, list(_TIME)), share)
                for header, name in zip(
                    ["surveying", "travelling", "waiting for sight", "walking", "spiralling", "in nest"],
                    ["time_surveying", "time_travelling", "time_waiting_for_sight", "time_walking",
                     "time_spiralling", "time_in_nest"],
                )
            ),
            Column("bumping", _pooled("time_bumping", list(_TIME)), share),
            Column("at nest", _pooled("time_at_nest", list(_TIME)), share),
            Column("at food", _pooled("time_at_food", list(_TIME)), share),
            Column("pellets picked up", _mean("pellets_picked_up"), number),
            Column("steps to food", _pooled("trip_steps_to_food", "pellets_picked_up"), number),
            Column("steps to nest", _pooled("trip_steps_to_nest", "pellets_window"), number),
        ),
        (*_TIME, "time_bumping", "trip_steps_to_food"),
    ),
)
"""The report's "what the robots did" tables, in order."""


def straight_trip_steps(scenario: Mapping[str, Any]) -> float:
    """Steps of one undisturbed leg between the nest and the food (the nearest pair of
    several): the gap between their interaction zones, in a straight line at forward speed
    (no survey, no turn, no detour)."""
    reach = scenario["beacons"]["interaction_distance"]

    def every(landmarks: Any) -> list[Mapping[str, Any]]:
        return landmarks if isinstance(landmarks, list) else [landmarks]  # one is written as a table

    gap = min(
        math.hypot(nest["x"] - food["x"], nest["y"] - food["y"]) - nest["radius"] - food["radius"] - 2 * reach
        for nest in every(scenario["nest"])
        for food in every(scenario["food"])
    )
    return max(gap, 0.0) / scenario["robots"]["forward_speed"]


def missing(frame: pd.DataFrame, table: ActivityTable) -> list[str]:
    """The columns `table` needs that `frame` lacks."""
    return [column for column in table.needs if column not in frame.columns]
