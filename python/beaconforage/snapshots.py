"""What a view sees of a run: frames taken from the core's snapshots.

A `Frame` is one `Simulation.snapshot()` as numpy columns with fixed dtypes; the browser
viewer sends it as a compact message (`Frame.to_message`), a recording stacks frames into
arrays (`beaconforage.record`) and `beaconforage.render` draws one. Taking frames only
reads the run (`snapshot()` changes nothing), so a run is the same watched or not.

Example:
    >>> import beaconforage._core as core
    >>> from beaconforage import load_scenario
    >>> simulation = core.Simulation(load_scenario("scenarios/validation.toml").to_core(), 1)
    >>> simulation.advance(100)
    >>> frame = Frame.from_snapshot(simulation.snapshot())
    >>> frame.step, len(frame.robots["x"])  # doctest: +SKIP
    (100, 8)
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

__all__ = [
    "BEACON_FIELDS",
    "KIND_FOOD",
    "KIND_NEST",
    "KIND_REGULAR",
    "PLACE_FIELD",
    "ROBOT_FIELDS",
    "STEPS_PER_HOUR",
    "Frame",
    "landmark_radii",
    "layout_message",
]

STEPS_PER_HOUR = 3200
"""The paper's time scale (section 5.1): 800 steps are 15 minutes."""

ROBOT_FIELDS: dict[str, np.dtype[Any]] = {
    "x": np.dtype(np.float32),
    "y": np.dtype(np.float32),
    "heading": np.dtype(np.float32),
    "released": np.dtype(np.bool_),
    "ferrying": np.dtype(np.bool_),
    "food": np.dtype(np.bool_),
    "beacons_carried": np.dtype(np.int32),
    "c": np.dtype(np.int32),
    "p": np.dtype(np.int32),
    "n": np.dtype(np.int32),
    "program": np.dtype(np.uint8),
}
"""The robot columns a frame keeps, with their dtypes (the snapshot's fields, `_core.pyi`)."""

BEACON_FIELDS: dict[str, np.dtype[Any]] = {
    "kind": np.dtype(np.uint8),
    "x": np.dtype(np.float32),
    "y": np.dtype(np.float32),
    "place": np.dtype(np.uint8),
    "deployed": np.dtype(np.bool_),
    "lock": np.dtype(np.int32),
    "disused": np.dtype(np.bool_),
    "foraging": np.dtype(np.float32),
    "ferrying": np.dtype(np.float32),
    "wandering": np.dtype(np.float32),
}
"""The beacon columns a frame keeps; a beacon's id is its index (0 nest, 1 food)."""

KIND_NEST, KIND_FOOD, KIND_REGULAR = 0, 1, 2
PLACE_FIELD = 0
"""`place` code of a beacon lying in the field (`layout()["places"][0]`)."""

# Decimals kept in messages: 0.01 units is a fiftieth of a robot's radius.
_POSITION_DECIMALS = 2
_HEADING_DECIMALS = 2
_PHEROMONE_DIGITS = 4  # significant digits: pheromones span many orders of magnitude


@dataclasses.dataclass(frozen=True)
class Frame:
    """The world at one step, as columns.

    Attributes:
        step: Steps done when the frame was taken.
        pellets_delivered: Pellets delivered to the nest so far.
        robots: One array per `ROBOT_FIELDS` name, one entry per robot.
        beacons: One array per `BEACON_FIELDS` name, indexed by beacon id.
        activity: What the robots did so far, one count per name in the layout's
            `activity` (empty for recordings made before the counters).
    """

    step: int
    pellets_delivered: int
    robots: dict[str, np.ndarray]
    beacons: dict[str, np.ndarray]
    activity: np.ndarray

    @classmethod
    def from_snapshot(cls, snapshot: dict[str, Any]) -> Frame:
        """A frame from `Simulation.snapshot()`."""
        return cls(
            step=int(snapshot["step"]),
            pellets_delivered=int(snapshot["pellets_delivered"]),
            robots=_columns(snapshot["robots"], ROBOT_FIELDS),
            beacons=_columns(snapshot["beacons"], BEACON_FIELDS),
            activity=np.asarray(snapshot["activity"], dtype=np.int64),
        )

    @property
    def in_field(self) -> np.ndarray:
        """Which beacons lie in the field (not carried, in the dispenser or removed)."""
        return self.beacons["place"] == PLACE_FIELD

    def to_message(self) -> dict[str, Any]:
        """The frame as a small JSON-ready dict for the browser viewer.

        Column-wise, so each key appears once per frame; positions and headings keep two
        decimals, pheromones four significant digits, booleans become 0 and 1.
        """
        return {
            "step": self.step,
            "pellets": self.pellets_delivered,
            "robots": {name: _compact(name, values) for name, values in self.robots.items()},
            "beacons": {name: _compact(name, values) for name, values in self.beacons.items()},
            "activity": self.activity.tolist(),
        }


def layout_message(layout: dict[str, Any]) -> dict[str, Any]:
    """`Simulation.layout()` as plain JSON-ready values (tuples, nested ones too, become lists)."""
    plain: dict[str, Any] = json.loads(json.dumps(layout))
    return plain


def landmark_radii(layout: dict[str, Any]) -> list[float]:
    """The radius of each landmark, by beacon id: the nests', then the foods' (D20)."""
    return [radius for _, _, radius in [*layout["nests"], *layout["foods"]]]


def _columns(table: dict[str, Any], fields: dict[str, np.dtype[Any]]) -> dict[str, np.ndarray]:
    columns = {}
    for name, dtype in fields.items():
        values = table[name]
        # Small integer codes arrive as bytes (one byte per entry).
        columns[name] = (
            np.frombuffer(values, dtype=np.uint8).astype(dtype)
            if isinstance(values, bytes | bytearray)
            else np.asarray(values, dtype=dtype)
        )
    return columns


def _compact(name: str, values: np.ndarray) -> list[Any]:
    if values.dtype == np.bool_:
        return values.astype(np.uint8).tolist()
    if values.dtype.kind != "f":
        return values.tolist()
    wide = values.astype(np.float64)
    if name in ("x", "y"):
        return np.round(wide, _POSITION_DECIMALS).tolist()
    if name == "heading":
        return np.round(wide, _HEADING_DECIMALS).tolist()
    return [float(f"{value:.{_PHEROMONE_DIGITS}g}") for value in wide.tolist()]
