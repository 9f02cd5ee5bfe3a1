"""Scenario files: load, validate, fill in the paper's defaults.

A scenario is everything a run needs besides its seed. It is written as a TOML file whose
tables mirror the Rust type `forage_sim::scenario::Scenario` one to one; every key may be
left out and then takes the paper's simulation default (SPEC section 5, the paper's
section 6). A few defaults are derived from other values (the landmark radius, the disuse
period, gamma, the detour distance); they stay `None` until the model validator resolves
them, so the dict handed to Rust is always complete.

Example:
    >>> from beaconforage.scenario import load_scenario
    >>> scenario = load_scenario("scenarios/validation.toml", {"robots.count": "16"})
    >>> scenario.robots.count
    16
    >>> scenario.nest[0].radius  # D20: 3 x robot radius
    6.0
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_serializer, model_validator

from beaconforage.diagnostics import constraint, format_value, translate
from beaconforage.errors import ScenarioError
from beaconforage.overrides import MAX_TOML_NESTING, Override, Schema, apply_override, nesting, parse_value, resolve_key

__all__ = [
    "SCENARIO_KEYS",
    "BeaconSpec",
    "ControllerSpec",
    "FieldSpec",
    "LandmarkSpec",
    "Override",
    "PlacedBeacon",
    "ProbabilitySpec",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "StripRemoval",
    "WorldSpec",
    "load_scenario",
    "memory_estimate",
    "memory_limit",
    "read_toml",
    "scenario_from",
]

# Rust stores these as u32 / u64; values beyond them would fail inside the binding with
# a less helpful message, so they are refused here.
_U32_MAX = 2**32 - 1
_U64_MAX = 2**64 - 1

Probability = Annotated[float, Field(ge=0.0, le=1.0)]


class _Table(BaseModel):
    """Common configuration: strict types, no unknown keys, no inf or nan."""

    # strict: a TOML string "8" is not the integer 8, and 8.0 is not a count.
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


Point = Annotated[list[float], Field(min_length=2, max_length=2)]


class WallSpec(_Table):
    """A wall inside the field: a polyline through `points`, which robots collide with
    (D53). Closed, it is a solid polygon.

    Attributes:
        points: Its corners in order, each `[x, y]`: two for a straight wall.
        closed: The last corner joins the first: a polygon whose inside is solid.
    """

    points: list[Point] = Field(min_length=2)
    closed: bool = False


class FieldSpec(_Table):
    """The rectangular field; walls run along its border, and any in `walls` inside it.

    Attributes:
        width: Extent along x.
        height: Extent along y.
        walls: Walls inside the field (none in the paper's).
        walls_block_sight: The walls hide the beacons behind them (D53).
    """

    width: float = Field(100.0, gt=0)
    height: float = Field(100.0, gt=0)
    walls: list[WallSpec] = Field(default_factory=list)
    walls_block_sight: bool = True


class LandmarkSpec(_Table):
    """The nest or the food source: an immobile disk that is also a beacon (D20).

    Attributes:
        x: Centre, x (in a scenario: 10 for the nest, 90 for the food by default).
        y: Centre, y (likewise).
        radius: Disk radius; None means 3 x the robot radius (D20).
        foraging: Initial FORAGING pheromone of the landmark's beacon.
        ferrying: Initial FERRYING pheromone of the landmark's beacon.
    """

    x: float
    y: float
    radius: float | None = Field(None, gt=0)
    foraging: float = Field(0.0, ge=0)
    ferrying: float = Field(0.0, ge=0)


class RobotSpec(_Table):
    """The robots: disks with differential drive.

    Attributes:
        count: Number of robots.
        radius: Disk radius.
        forward_speed: Units per step.
        rotation_speed: Radians per step.
        max_beacons_held: Beacons a robot can carry at once (1 in the paper).
        release: `together` (all around the nest at step 0) or `staggered` (one at a
            time, each when the previous is half-way through its first survey).
        start_spacing: Distance between start places around the nest, in robot
            diameters (D29).
    """

    count: int = Field(100, ge=1, le=_U32_MAX)
    radius: float = Field(0.5, gt=0)
    forward_speed: float = Field(0.2, gt=0)
    rotation_speed: float = Field(1.0, gt=0, le=2 * math.pi)  # a full turn a step at most
    max_beacons_held: int = Field(1, ge=1, le=_U32_MAX)
    release: Literal["together", "staggered"] = "staggered"  # D46
    start_spacing: float = Field(2.0, ge=1)


class PlacedBeacon(_Table):
    """A beacon the experimenter put in the field before the run.

    Attributes:
        x: Position, x.
        y: Position, y.
        status: `deployed` (part of the network) or `inactive` (lying there for robots
            to pick up).
        foraging: Initial FORAGING pheromone.
        ferrying: Initial FERRYING pheromone.
    """

    x: float
    y: float
    status: Literal["deployed", "inactive"]
    foraging: float = Field(0.0, ge=0)
    ferrying: float = Field(0.0, ge=0)


class BeaconSpec(_Table):
    """The beacon supply and the beacons' own behaviour.

    Attributes:
        total: Regular beacons in all (nest and food not counted); those not placed
            start in the nest's dispenser.
        range: Distance within which a robot sees a beacon and beacons are connected.
        interaction_distance: Distance within which a robot can interact with a beacon
            (from its edge).
        decay: Per-step pheromone decay factor (D1).
        disuse_period: Steps without an update after which a beacon reports itself
            disused; None means 3 x deploy distance / forward speed (D22).
        placed: Beacons in the field at step 0.
    """

    total: int = Field(160, ge=0, le=_U32_MAX)
    range: float = Field(20.0, gt=0)
    interaction_distance: float = Field(2.0, gt=0)
    decay: float = Field(0.99, gt=0, le=1)
    disuse_period: int | None = Field(None, ge=1, le=_U64_MAX)
    placed: list[PlacedBeacon] = Field(default_factory=list)


class ControllerSpec(_Table):
    """The controller's constants (SPEC sections 3 and 5).

    Attributes:
        reward: REWARD (D17).
        gamma: gamma of Equation 1; None means the same as `beacons.decay` (D6).
        epsilon: Foraging and ferrying values below this become 0.
        explore_countdown: EXPLORE_COUNTDOWN (D16).
        deploy_fraction: Deploy distance as a fraction of beacon range (D11).
        deploy_min_spacing: A newly seen beacon this close to the deploy spot (as a
            fraction of range) fails the deployment (D12, revised: "very close" is 0.1 x
            range; its first reading was 0.5).
    """

    reward: float = Field(1.0, gt=0)
    gamma: float | None = Field(None, gt=0, le=1)
    epsilon: float = Field(1e-9, ge=0)
    explore_countdown: int = Field(1, ge=0, le=_U32_MAX)
    deploy_fraction: float = Field(0.9, gt=0, le=1)
    deploy_min_spacing: float = Field(0.1, ge=0, le=1)


class ProbabilitySpec(_Table):
    """Every probability of the paper, controller and simulated realities alike.

    Attributes:
        p_follow: Follow the gradient to the next beacon.
        p_explore: Start an exploration countdown.
        p_acquire: Pick up an inactive beacon (or one from the nest's dispenser).
        p_return: Return a carried beacon to the dispenser on arrival with food.
        p_deploy: Deploy a carried beacon although neighbours are in sight.
        p_optimize: Move the current beacon to the midpoint of its neighbours.
        p_remove: Remove a redundant or unused beacon.
        p_give_up: Give up travelling after bumping into a robot.
        p_occlude: Another robot next to a beacon hides it.
        p_unreliable: A beacon fails to answer, or a pheromone update fails.
    """

    p_follow: Probability = 0.9
    p_explore: Probability = 0.05
    p_acquire: Probability = 0.75
    p_return: Probability = 0.5
    p_deploy: Probability = 0.25
    p_optimize: Probability = 0.0
    p_remove: Probability = 0.0
    p_give_up: Probability = 0.05
    p_occlude: Probability = 0.01
    p_unreliable: Probability = 0.0


class WorldSpec(_Table):
    """How the simulated bodies behave where the paper leaves it to the simulator.

    Attributes:
        sight_check_interval: Steps between sight checks of a travel target (D21).
        lost_sight_wait: Steps a robot waits for a lost target to reappear (D9, D21).
        panic_max_steps: Steps after which a panic spiral gives up (D13).
        detour_distance: Distance driven sideways to go around a robot after a bump;
            None means 2 x the robot radius (D25).
        arrive_on_beacon: GoTo ends on a regular beacon (true) or at interaction
            distance from it (D28).
        occlusion_in_travel: D21's first reading: a travelling robot's sight checks
            draw occlusion and unreliability again (false: they only check that the
            target is still in the field within range, as revised).
        occlusion_per_robot: D14: each robot next to a beacon hides it with P_occlude
            (true), or one draw per look hides it when any robot is next to it.
        walk_gives_up: D30's first reading: a deploy walk or MoveBeacon's carry ends
            when the robot gives up after a bump (P_give_up), as GoTo does (false:
            robots on the way are gone around, as revised).
        walk_max_steps: Steps after which a walk that has not arrived ends (D51).
    """

    sight_check_interval: int = Field(10, ge=1, le=_U64_MAX)
    lost_sight_wait: int = Field(10, ge=0, le=_U64_MAX)
    panic_max_steps: int = Field(1000, ge=1, le=_U64_MAX)
    detour_distance: float | None = Field(None, gt=0)
    arrive_on_beacon: bool = True
    occlusion_in_travel: bool = False
    occlusion_per_robot: bool = True
    walk_gives_up: bool = False
    walk_max_steps: int = Field(1000, ge=1, le=_U64_MAX)


class ExchangeSpec(_Table):
    """Mote-to-mote exchange (D56, beyond the paper: its future work). Deployed beacons
    broadcast their pheromones; the deployed beacons in range take Equation 1 from them
    without a reward, so the network runs value iteration by itself.

    Attributes:
        period: Steps between two broadcasts of one mote, its rate; 0 for none (the
            paper's scenarios).
        range: How far a broadcast carries; None means beacons.range.
        loss: Probability that a mote in range misses a broadcast.
        budget: Broadcasts a mote can afford in a run (its battery): its cost; 0 for
            no limit.
    """

    period: int = Field(0, ge=0, le=_U64_MAX)
    range: float | None = Field(None, gt=0)
    loss: Probability = 0.0
    budget: int = Field(0, ge=0, le=_U64_MAX)


class StripRemoval(_Table):
    """At `step`, remove every beacon in a vertical strip centred on the field (D19).

    Robots inside the strip are pushed to its nearer border.

    Attributes:
        kind: Always `strip_removal`.
        step: When the strip is cleared.
        width: Width of the strip, from 0 to the field's width.
    """

    kind: Literal["strip_removal"]
    step: int = Field(ge=1, le=_U64_MAX)  # D35: applied at the end of step `step`
    width: float = Field(ge=0)


class FoodMove(_Table):
    """At `step`, the food source `food` is carried to (`x`, `y`) (D54, beyond the paper).

    Its beacon goes with it, memory and all; robots it would cover are pushed aside.

    Attributes:
        kind: Always `food_move`.
        step: When the food moves.
        food: Which food source: its index among the scenario's (0 for the only one).
        x: Where it goes, x.
        y: Where it goes, y.
    """

    kind: Literal["food_move"]
    step: int = Field(ge=1, le=_U64_MAX)  # D35: applied at the end of step `step`
    food: int = Field(0, ge=0, le=_U32_MAX)
    x: float
    y: float


# A new event kind is one more class in this union.
EventSpec = Annotated[StripRemoval | FoodMove, Field(discriminator="kind")]


_NEST_AT = {"x": 10.0, "y": 10.0}
_FOOD_AT = {"x": 90.0, "y": 90.0}


class Scenario(_Table):
    """One run's full description; with a seed it determines the run completely.

    Every field defaults to the paper's simulation defaults (SPEC section 5, the paper's
    section 6), so `Scenario()` is the defaults scenario and `Scenario(robots={"count": 8})`
    differs from it in one value. Derived defaults are resolved on validation.

    Attributes:
        name: A short name, used in reports.
        steps: Number of timesteps to simulate (3,200 steps are an hour).
        measure_every: Measurement interval in steps (800 = 15 minutes).
        field: The field.
        nest: The nest (`[nest]`), or several nests (`[[nest]]`); read them as `nests`.
        food: The food source, or several (`[[food]]`); read them as `foods`.
        robots: The robots.
        beacons: The beacons.
        controller: The controller's constants.
        probabilities: The probabilities.
        world: The simulated bodies.
        exchange: Mote-to-mote exchange (off).
        events: Scheduled events.

    Example:
        >>> scenario = Scenario(robots={"count": 8})
        >>> scenario.beacons.disuse_period  # D22: round(3 x 0.9 x 20 / 0.2)
        270
    """

    name: str = Field("defaults", min_length=1)
    steps: int = Field(38_400, ge=1, le=_U64_MAX)
    measure_every: int = Field(800, ge=1, le=_U64_MAX)
    field: FieldSpec = Field(default_factory=FieldSpec)
    # One landmark or several: a table or a list of them, kept as a list here and written
    # back as it was given (one as a table), so that the paper's scenarios keep their hashes.
    nest: list[LandmarkSpec] = Field(default_factory=lambda: [LandmarkSpec(**_NEST_AT)], min_length=1)
    food: list[LandmarkSpec] = Field(default_factory=lambda: [LandmarkSpec(**_FOOD_AT)], min_length=1)
    robots: RobotSpec = Field(default_factory=RobotSpec)
    beacons: BeaconSpec = Field(default_factory=BeaconSpec)
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    probabilities: ProbabilitySpec = Field(default_factory=ProbabilitySpec)
    world: WorldSpec = Field(default_factory=WorldSpec)
    exchange: ExchangeSpec = Field(default_factory=ExchangeSpec)
    events: list[EventSpec] = Field(default_factory=list)

    @model_validator(mode="before")
    @classmethod
    def _default_landmark_positions(cls, data: Any) -> Any:
        # Nest and food share a model but not a default position; fill it in here so
        # that `[nest]` with only `radius` keeps the paper's (10, 10). Several landmarks
        # (`[[nest]]`) each give their place.
        if isinstance(data, dict):
            data = dict(data)
            for name, position in (("nest", _NEST_AT), ("food", _FOOD_AT)):
                if isinstance(data.get(name), dict):
                    data[name] = [{**position, **data[name]}]
        return data

    @field_serializer("nest", "food")
    def _one_as_a_table(self, landmarks: list[LandmarkSpec]) -> Any:
        dumped = [landmark.model_dump() for landmark in landmarks]
        return dumped[0] if len(dumped) == 1 else dumped

    @property
    def nests(self) -> list[LandmarkSpec]:
        """The nests (one in the paper's world)."""
        return self.nest

    @property
    def foods(self) -> list[LandmarkSpec]:
        """The food sources (one in the paper's world)."""
        return self.food

    def landmarks(self) -> list[tuple[str, LandmarkSpec]]:
        """Every nest and food source with its key as errors name it: `nest` for the only
        one, `nest[1]` for the second of several."""
        return [
            (name if len(group) == 1 else f"{name}[{i}]", landmark)
            for name, group in (("nest", self.nest), ("food", self.food))
            for i, landmark in enumerate(group)
        ]

    @model_validator(mode="after")
    def _resolve_derived_defaults(self) -> Self:
        # Copies, not in-place edits: a nested model passed in by a caller may be shared.
        radius = self.robots.radius
        for name in ("nest", "food"):  # D20
            resolved = [landmark.model_copy(update={"radius": landmark.radius or 3.0 * radius}) for landmark in getattr(self, name)]
            setattr(self, name, resolved)
        if self.beacons.disuse_period is None:  # D22
            travel = 3.0 * self.controller.deploy_fraction * self.beacons.range
            period = travel / self.robots.forward_speed
            # Half up, like Rust's f64::round (Python's round() would go half to even).
            resolved = min(max(1, math.floor(period + 0.5)), _U64_MAX)
            self.beacons = self.beacons.model_copy(update={"disuse_period": resolved})
        if self.controller.gamma is None:  # D6
            self.controller = self.controller.model_copy(update={"gamma": self.beacons.decay})
        if self.world.detour_distance is None:  # D25
            self.world = self.world.model_copy(update={"detour_distance": 2.0 * radius})
        if self.exchange.range is None:  # D56: motes reach as far as robots see them
            self.exchange = self.exchange.model_copy(update={"range": self.beacons.range})
        return self

    @model_validator(mode="after")
    def _check_geometry_and_events(self) -> Self:
        width, height = self.field.width, self.field.height
        speed, reach = self.robots.forward_speed, self.beacons.range
        if speed > reach:
            raise constraint(
                "robots.forward_speed",
                format_value(speed),
                f"more than beacons.range = {reach:g}: one step would pass everything a robot can see",
            )
        landmarks = self.landmarks()
        for key, landmark in landmarks:
            _check_inside(f"{key}.x", landmark.x, width, "field.width")
            _check_inside(f"{key}.y", landmark.y, height, "field.height")
        for later, (key, landmark) in enumerate(landmarks):
            for other_key, other in landmarks[:later]:
                _check_apart(key, landmark, other_key, other)
        _check_walls(self)
        placed = self.beacons.placed
        if len(placed) > self.beacons.total:
            raise constraint(
                "beacons.placed",
                f"{len(placed)} beacons",
                f"more than beacons.total = {self.beacons.total}",
            )
        radius = self.robots.radius
        for index, beacon in enumerate(placed):
            _check_inside(f"beacons.placed[{index}].x", beacon.x, width, "field.width")
            _check_inside(f"beacons.placed[{index}].y", beacon.y, height, "field.height")
            # A robot drives onto a beacon it goes to (D28): it must fit there.
            gap = min(beacon.x, width - beacon.x, beacon.y, height - beacon.y)
            if gap < radius:
                raise constraint(
                    f"beacons.placed[{index}]",
                    f"({beacon.x:g}, {beacon.y:g})",
                    f"closer to a wall than robots.radius = {radius:g}: no robot can reach it",
                )
            for name, landmark in landmarks:
                assert landmark.radius is not None  # resolved above
                if math.hypot(beacon.x - landmark.x, beacon.y - landmark.y) < landmark.radius + radius:
                    raise constraint(
                        f"beacons.placed[{index}]",
                        f"({beacon.x:g}, {beacon.y:g})",
                        f"inside the {name}'s disk (plus robots.radius): no robot can reach it",
                    )
        for index, event in enumerate(self.events):
            if isinstance(event, StripRemoval) and event.width > width:
                raise constraint(
                    f"events[{index}].width",
                    format_value(event.width),
                    f"wider than field.width = {width:g}",
                )
            if event.step > self.steps:
                raise constraint(
                    f"events[{index}].step",
                    format_value(event.step),
                    f"after the last step ({self.steps})",
                )
        self._check_food_moves()
        return self

    def _check_food_moves(self) -> None:
        """Each food source moves to a place in the field where it could stand then: in the
        order the simulator moves them (by step, then as listed), each clear of the walls and
        of the other landmarks where they are by then."""
        landmarks = self.landmarks()
        nests = len(self.nest)
        moves = sorted((event.step, index, event) for index, event in enumerate(self.events) if isinstance(event, FoodMove))
        for _, index, event in moves:
            key = f"events[{index}]"
            if event.food >= len(self.food):
                raise constraint(f"{key}.food", format_value(event.food), f"there are {len(self.food)} food sources (0 to {len(self.food) - 1})")
            _check_inside(f"{key}.x", event.x, self.field.width, "field.width")
            _check_inside(f"{key}.y", event.y, self.field.height, "field.height")
            moving = nests + event.food
            moved = landmarks[moving][1].model_copy(update={"x": event.x, "y": event.y})
            for other, (other_key, landmark) in enumerate(landmarks):
                if other != moving:
                    _check_apart(key, moved, other_key, landmark)
            _check_clear_of_walls(self, key, moved, moved.radius)
            landmarks[moving] = (landmarks[moving][0], moved)

    @model_validator(mode="after")
    def _check_memory(self) -> Self:
        needs = memory_estimate(self)
        limit = memory_limit()
        total = sum(needs.values())
        if total > limit.bytes:
            largest = max(needs, key=needs.__getitem__)
            key, value, keys = _RESPONSIBLE[largest](self)
            raise constraint(
                key,
                value,
                f"the run would need about {_bytes(total)} of memory ({largest} {_bytes(needs[largest])}; "
                f"set by {', '.join(keys)}), more than the limit of {_bytes(limit.bytes)} ({limit.source})",
                keys,
            )
        return self

    def to_core(self) -> dict[str, Any]:
        """The complete plain dict `beaconforage._core.Simulation` expects."""
        return self.model_dump(mode="json")

    def scenario_hash(self) -> str:
        """The sha256 (hex) of the resolved scenario's canonical JSON.

        Two scenarios with the same hash run identically for the same seed, however their
        files were written (key order, omitted defaults, overrides).
        """
        canonical = json.dumps(
            self.to_core(), sort_keys=True, separators=(",", ":"), allow_nan=False
        )
        return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


# --- memory ---------------------------------------------------------------------------

# What the simulator allocates, in bytes, measured on its data structures
# (tests/test_scenario.py holds the estimate against a real run's memory).
_BYTES_PER_ROBOT = 2_500  # body, controller coroutine, mailbox, buffers
_BYTES_PER_BEACON = 110
_BYTES_PER_GRID_CELL = 24  # one empty Vec per cell of the robot and beacon grids (D29's places too)
_BYTES_PER_START_PLACE = 40  # a candidate place of D29's lattice, while it is sorted


def memory_estimate(scenario: Scenario) -> dict[str, float]:
    """What a run of `scenario` will allocate, in bytes, by what allocates it: the robots,
    the beacons, the robot grid (cells of two radii plus a step), the beacon grid (cells
    of one range) and the lattice of start places around the nest (D29)."""
    width, height = scenario.field.width, scenario.field.height
    robots = scenario.robots
    reach = 2 * robots.radius + robots.forward_speed
    spacing = 2 * robots.radius * robots.start_spacing
    cells = lambda size: math.ceil(width / size) * math.ceil(height / size)  # noqa: E731
    return {
        "robots": robots.count * _BYTES_PER_ROBOT,
        "beacons": (scenario.beacons.total + len(scenario.landmarks())) * _BYTES_PER_BEACON,
        "the robot grid": cells(reach) * _BYTES_PER_GRID_CELL,
        "the beacon grid": cells(scenario.beacons.range) * _BYTES_PER_GRID_CELL,
        "the start places": width * height / (spacing * spacing * math.sqrt(3) / 2) * _BYTES_PER_START_PLACE,
    }


@dataclasses.dataclass(frozen=True)
class MemoryLimit:
    """The most memory a run may need, and where the figure came from."""

    bytes: float
    source: str


MEMORY_LIMIT_VARIABLE = "BEACONFORAGE_MEMORY_LIMIT"
"""Environment variable that sets the memory limit: bytes, or with a K, M, G or T suffix."""


def memory_limit() -> MemoryLimit:
    """`BEACONFORAGE_MEMORY_LIMIT` if set, else half of this machine's memory.

    Raises:
        ScenarioError: If the variable is not a size.
    """
    text = os.environ.get(MEMORY_LIMIT_VARIABLE, "").strip()
    if text:
        units = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
        number, unit = (text[:-1], units[text[-1].upper()]) if text[-1].upper() in units else (text, 1)
        try:
            value = float(number) * unit
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or value <= 0:
            raise ScenarioError("environment", "not a size (bytes, or with K, M, G or T)", MEMORY_LIMIT_VARIABLE, text)
        return MemoryLimit(value, f"{MEMORY_LIMIT_VARIABLE}={text}")
    physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    return MemoryLimit(physical / 2, f"half of this machine's; {MEMORY_LIMIT_VARIABLE} changes it")


def _per(size_key: str, size: Callable[[Scenario], float]) -> Callable[[Scenario], tuple[str, str, list[str]]]:
    """The field, per cell of `size`: a grid's or the start lattice's blame."""

    def blame(s: Scenario) -> tuple[str, str, list[str]]:
        shown = f"{s.field.width:g} x {s.field.height:g}, {size_key} = {size(s):g}"
        return "field", shown, ["field.width", "field.height", size_key]

    return blame


_RESPONSIBLE: dict[str, Callable[[Scenario], tuple[str, str, list[str]]]] = {
    "robots": lambda s: ("robots.count", format_value(s.robots.count), ["robots.count"]),
    "beacons": lambda s: ("beacons.total", format_value(s.beacons.total), ["beacons.total"]),
    "the robot grid": _per("robots.radius", lambda s: s.robots.radius),
    "the beacon grid": _per("beacons.range", lambda s: s.beacons.range),
    "the start places": _per("robots.radius", lambda s: s.robots.radius),
}
"""For each part of the estimate: the key to name, the values as shown, and every key
that sets it."""


def _bytes(count: float) -> str:
    """`2.5 TB`, `512 MB`: two or three significant digits and a binary prefix."""
    for power, unit in ((40, "TB"), (30, "GB"), (20, "MB"), (10, "KB")):
        if count >= 2**power:
            return f"{count / 2**power:.3g} {unit}"
    return f"{count:.0f} bytes"


def _check_walls(scenario: Scenario) -> None:
    """The walls lie in the field, each piece of some length, and leave the landmarks
    and the placed beacons where robots can reach them."""
    field = scenario.field
    for index, wall in enumerate(field.walls):
        where = f"field.walls[{index}]"
        if wall.closed and len(wall.points) < 3:
            raise constraint(f"{where}.closed", "true", "a closed wall needs at least 3 points")
        for j, (x, y) in enumerate(wall.points):
            _check_inside(f"{where}.points[{j}][0]", x, field.width, "field.width")
            _check_inside(f"{where}.points[{j}][1]", y, field.height, "field.height")
        for j, (a, b) in enumerate(_wall_pieces(wall)):
            if a == b:
                raise constraint(f"{where}.points[{j}]", format_value(a), "the same point as the next: a wall of no length")
    radius = scenario.robots.radius
    spots = [(name, landmark, landmark.radius) for name, landmark in scenario.landmarks()]
    spots += [(f"beacons.placed[{i}]", beacon, radius) for i, beacon in enumerate(scenario.beacons.placed)]
    for key, spot, clearance in spots:
        _check_clear_of_walls(scenario, key, spot, clearance)


def _check_clear_of_walls(scenario: Scenario, key: str, spot: LandmarkSpec | PlacedBeacon, clearance: float | None) -> None:
    """`spot` lies outside every solid wall and `clearance` from every wall."""
    assert clearance is not None  # resolved before the check
    for index, wall in enumerate(scenario.field.walls):
        near = min(_distance_to_piece((spot.x, spot.y), a, b) for a, b in _wall_pieces(wall))
        solid = wall.closed and _inside_polygon((spot.x, spot.y), wall.points)
        if near < clearance or solid:
            what = "inside" if solid else f"closer than {clearance:g} to"
            raise constraint(key, f"({spot.x:g}, {spot.y:g})", f"{what} field.walls[{index}]: no robot can reach it")


def _wall_pieces(wall: WallSpec) -> list[tuple[list[float], list[float]]]:
    """The straight pieces of a wall, the closing one included."""
    points = wall.points
    pieces = list(itertools.pairwise(points))
    return [*pieces, (points[-1], points[0])] if wall.closed else pieces


def _distance_to_piece(point: tuple[float, float], a: list[float], b: list[float]) -> float:
    (px, py), (ax, ay), (bx, by) = point, a, b
    dx, dy = bx - ax, by - ay
    t = max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)))
    return math.hypot(px - ax - t * dx, py - ay - t * dy)


def _inside_polygon(point: tuple[float, float], polygon: list[list[float]]) -> bool:
    """Even-odd rule, as the simulator's `walls::inside`."""
    x, y = point
    inside = False
    for (ax, ay), (bx, by) in zip(polygon, polygon[1:] + polygon[:1], strict=True):
        if (ay > y) != (by > y) and x < ax + (y - ay) / (by - ay) * (bx - ax):
            inside = not inside
    return inside


def _check_apart(key: str, landmark: LandmarkSpec, other_key: str, other: LandmarkSpec) -> None:
    """Two landmarks' disks may touch, never overlap."""
    assert landmark.radius is not None and other.radius is not None  # resolved before the check
    distance = math.hypot(landmark.x - other.x, landmark.y - other.y)
    if distance < landmark.radius + other.radius:
        whose = "the nest's" if other_key == "nest" else "the food's" if other_key == "food" else f"{other_key}'s"
        raise constraint(
            key,
            f"({landmark.x:g}, {landmark.y:g})",
            f"disk overlaps {whose} (centres {distance:g} apart, radii {landmark.radius:g} + {other.radius:g})",
        )


def _check_inside(key: str, value: float, limit: float, limit_key: str) -> None:
    if not 0.0 <= value <= limit:
        reason = f"outside the field (0 to {limit_key} = {limit:g})"
        raise constraint(key, format_value(value), reason)


# --- overrides and loading ------------------------------------------------------------

# A nest or food source, written as one table (`nest.x`) or as several (`nest.1.x`).
_LANDMARK_PATHS = ("nest", "food")

SCENARIO_KEYS = Schema(
    Scenario,
    one_or_many=_LANDMARK_PATHS,
    # List-valued keys whose items an override may reach by index: `events.0.width`.
    indexed=("beacons.placed", "events", *_LANDMARK_PATHS),
)
"""The keys `--set` (and an experiment's `set`) can reach in a scenario file."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's contents (UTF-8, with or without a byte order mark).

    Raises:
        ScenarioError: If the file cannot be read, is not UTF-8 or not TOML, or nests
            too deeply to parse; one line naming the file.
    """
    source = str(path)
    try:
        text = Path(path).read_bytes().decode("utf-8-sig")  # editors on Windows write a BOM
    except OSError as error:
        raise ScenarioError(source, f"cannot read: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise ScenarioError(source, f"not UTF-8 text: {error.reason} at byte {error.start}") from None
    try:
        data = tomllib.loads(text)
        too_deep = nesting(data) > MAX_TOML_NESTING
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(source, f"invalid TOML: {error}") from None
    except RecursionError:
        too_deep = True
    # tomllib reads a table header or dotted key of any depth without recursing (an inline
    # array only so deep); what copies or validates the tables after it does recurse.
    if too_deep:
        raise ScenarioError(source, f"invalid TOML: values nested too deeply (more than {MAX_TOML_NESTING} levels)")
    return data


SCENARIOS = Path(__file__).resolve().parent / "scenarios"
"""The scenarios that ship with the package (the repository's `scenarios/` links here)."""


def named_file(name_or_path: str | Path, folder: Path = SCENARIOS) -> Path:
    """A file given as a path, or by name (`defaults`, `occlusion`) from `folder` (the
    packaged scenarios): a name has no suffix and is no path that exists.

    Raises:
        ScenarioError: For a name that is no file of `folder` either, listing those.
    """
    path = Path(name_or_path)
    if path.suffix or path.exists():
        return path
    named = folder / f"{name_or_path}.toml"
    if not named.is_file():
        known = ", ".join(sorted(p.stem for p in folder.glob("*.toml")))
        raise ScenarioError(str(name_or_path), f"no such file, nor one of that name in {folder.name}/ ({known})")
    return named


def load_scenario(
    path: str | Path,
    overrides: Mapping[str, str] | Sequence[Override] | None = None,
) -> Scenario:
    """Read, override and validate a scenario file.

    Args:
        path: A TOML scenario file, or the name of one that ships with the package
            (`defaults`, `validation`; see `named_file`).
        overrides: `KEY=VALUE` changes applied in order on top of the file, each key a
            dotted path or an unambiguous bare leaf name, each value a TOML value; as a
            mapping (`{"p_occlude": "0.3"}`) or as `Override`s.

    Returns:
        The validated scenario, derived defaults resolved.

    Raises:
        ScenarioError: If the file cannot be read or parsed, an override is malformed,
            or any value is invalid; its message is one line naming the source.

    Example:
        >>> scenario = load_scenario("scenarios/defaults.toml", {"p_occlude": "0.3"})
        >>> scenario.probabilities.p_occlude
        0.3
    """
    path = named_file(path)
    return scenario_from(read_toml(path), str(path), overrides)


def scenario_from(
    data: Mapping[str, Any],
    source: str,
    overrides: Mapping[str, str] | Sequence[Override] | None = None,
) -> Scenario:
    """Override and validate a scenario file's contents, already read (`read_toml`).

    Args:
        data: The file's tables; they are not changed.
        source: The file, as error messages name it.
        overrides: As for `load_scenario`.

    Raises:
        ScenarioError: As for `load_scenario`.
    """
    data = copy.deepcopy(dict(data))
    if overrides is None:
        changes: list[Override] = []
    elif isinstance(overrides, Mapping):
        changes = [Override(str(key), str(value)) for key, value in overrides.items()]
    else:
        changes = list(overrides)

    sources: dict[tuple[str, ...], str] = {}
    for change in changes:
        key_path = resolve_key(change, SCENARIO_KEYS)
        value = parse_value(change.value) if isinstance(change.value, str) else change.value
        apply_override(data, key_path, value, change.source, SCENARIO_KEYS)
        sources[key_path] = change.source
    return _validate(data, source, sources)


def _validate(
    data: dict[str, Any], source: str, override_sources: Mapping[tuple[str, ...], str]
) -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as error:
        first, *rest = error.errors(include_url=False)
        raise translate(_as_written(first, data), data, source, override_sources, len(rest), Scenario) from None


def _as_written(error: Any, data: Mapping[str, Any]) -> Any:
    """A validation error located as the file writes the key: without the event's kind,
    which pydantic puts in the location, and without the index of a landmark written as
    one table."""
    loc: tuple[str | int, ...] = tuple(error["loc"])
    if len(loc) > 2 and loc[0] == "events" and isinstance(loc[2], str) and loc[2] != "kind":
        loc = loc[:2] + loc[3:]  # pydantic puts the union's tag in the location
    if len(loc) > 1 and loc[0] in _LANDMARK_PATHS and loc[1] == 0 and not isinstance(data.get(str(loc[0])), list):
        loc = loc[:1] + loc[2:]  # a landmark written as one table: no index to show
    return {**error, "loc": loc}

