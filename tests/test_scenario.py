"""Scenario files: validation messages, derived defaults, the paper's two scenarios."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from beaconforage import Override, Scenario, ScenarioError, load_scenario
from beaconforage.scenario import read_toml
from conftest import SCENARIOS

DEFAULTS = SCENARIOS / "defaults.toml"
VALIDATION = SCENARIOS / "validation.toml"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "x.toml"
    path.write_text(text, encoding="utf-8")
    return path


def error_of(path: Path, overrides: dict[str, str] | None = None) -> str:
    with pytest.raises(ScenarioError) as caught:
        load_scenario(path, overrides)
    return str(caught.value)


PLACED = 'status = "deployed", foraging = 0.0, ferrying = 0.0'

# (TOML text of a file that is otherwise all defaults, expected "key = value: reason")
BAD_FILES = [
    ('colour = "red"', 'colour = "red": unknown key'),
    ("[robots]\ncuont = 3", "robots.cuont = 3: unknown key (did you mean count?)"),
    (
        "[wrold]\nlost_sight_wait = 3",
        "wrold = {lost_sight_wait = 3}: unknown key (did you mean world?)",
    ),
    ('[robots]\ncount = "8"', 'robots.count = "8": must be an integer'),
    ("steps = 800.0", "steps = 800.0: must be an integer"),
    ("[field]\nwidth = true", "field.width = true: must be a number"),
    ("robots = 3", "robots = 3: must be a table"),
    ("name = 7", "name = 7: must be a string"),
    ('name = ""', 'name = "": must not be empty'),
    ('[beacons]\nobstacles = false', "beacons.obstacles = false: unknown key"),
    ("[beacons]\nplaced = {x = 1.0}", "beacons.placed = {x = 1.0}: must be a list"),
    ("[probabilities]\np_occlude = 1.5", "probabilities.p_occlude = 1.5: must be at most 1"),
    ("[probabilities]\np_follow = -0.1", "probabilities.p_follow = -0.1: must be at least 0"),
    ("[probabilities]\np_give_up = nan", "probabilities.p_give_up = nan: must be a finite number"),
    ("[beacons]\ndecay = 0.0", "beacons.decay = 0.0: must be positive"),
    ("[beacons]\ndecay = 1.01", "beacons.decay = 1.01: must be at most 1"),
    ("[controller]\ngamma = 0.0", "controller.gamma = 0.0: must be positive"),
    ("[controller]\ngamma = 2.0", "controller.gamma = 2.0: must be at most 1"),
    ("[field]\nwidth = 0.0", "field.width = 0.0: must be positive"),
    ("[field]\nheight = -5.0", "field.height = -5.0: must be positive"),
    ("[nest]\nradius = 0.0", "nest.radius = 0.0: must be positive"),
    ("[robots]\nradius = 0.0", "robots.radius = 0.0: must be positive"),
    ("[robots]\nforward_speed = 0.0", "robots.forward_speed = 0.0: must be positive"),
    ("[robots]\nrotation_speed = -1.0", "robots.rotation_speed = -1.0: must be positive"),
    ("[robots]\ncount = 0", "robots.count = 0: must be at least 1"),
    ("[robots]\nmax_beacons_held = 0", "robots.max_beacons_held = 0: must be at least 1"),
    (
        '[robots]\nrelease = "sometimes"',
        "robots.release = \"sometimes\": must be one of 'together' or 'staggered'",
    ),
    ("[beacons]\ntotal = -1", "beacons.total = -1: must be at least 0"),
    ("[beacons]\nrange = 0.0", "beacons.range = 0.0: must be positive"),
    (
        "[beacons]\ninteraction_distance = 0.0",
        "beacons.interaction_distance = 0.0: must be positive",
    ),
    ("[beacons]\ndisuse_period = 0", "beacons.disuse_period = 0: must be at least 1"),
    ("steps = 0", "steps = 0: must be at least 1"),
    ("measure_every = -800", "measure_every = -800: must be at least 1"),
    ("[controller]\nreward = 0.0", "controller.reward = 0.0: must be positive"),
    ("[controller]\nepsilon = -1e-9", "controller.epsilon = -1e-09: must be at least 0"),
    (
        "[controller]\nexplore_countdown = -1",
        "controller.explore_countdown = -1: must be at least 0",
    ),
    ("[controller]\ndeploy_fraction = 0.0", "controller.deploy_fraction = 0.0: must be positive"),
    ("[controller]\ndeploy_fraction = 1.5", "controller.deploy_fraction = 1.5: must be at most 1"),
    (
        "[controller]\ndeploy_min_spacing = 1.5",
        "controller.deploy_min_spacing = 1.5: must be at most 1",
    ),
    (
        "[controller]\ndeploy_min_spacing = -0.5",
        "controller.deploy_min_spacing = -0.5: must be at least 0",
    ),
    ("[world]\nsight_check_interval = 0", "world.sight_check_interval = 0: must be at least 1"),
    ("[world]\npanic_max_steps = 0", "world.panic_max_steps = 0: must be at least 1"),
    ("[world]\ndetour_distance = 0.0", "world.detour_distance = 0.0: must be positive"),
    ("[nest]\nx = 120.0\ny = 10.0", "nest.x = 120.0: outside the field (0 to field.width = 100)"),
    ("[food]\nx = 90.0\ny = -1.0", "food.y = -1.0: outside the field (0 to field.height = 100)"),
    ('[beacons]\nplaced = [{y = 5.0, status = "inactive"}]', "beacons.placed[0].x: missing key"),
    ("[food]\nx = 11.0\ny = 10.0", "food = (11, 10): disk overlaps the nest's"),
    (
        f"[beacons]\nplaced = [{{x = 150.0, y = 5.0, {PLACED}}}]",
        "beacons.placed[0].x = 150.0: outside the field (0 to field.width = 100)",
    ),
    (
        f"[beacons]\ntotal = 1\nplaced = [{{x = 5.0, y = 5.0, {PLACED}}}, {{x = 6.0, y = 5.0, {PLACED}}}]",
        "beacons.placed = 2 beacons: more than beacons.total = 1",
    ),
    ("[beacons]\nplaced = [{x = 5.0, y = 5.0}]", "beacons.placed[0].status: missing key"),
    (
        '[beacons]\nplaced = [{x = 5.0, y = 5.0, status = "lost"}]',
        "beacons.placed[0].status = \"lost\": must be one of 'deployed' or 'inactive'",
    ),
    (
        '[[events]]\nkind = "strip_removal"\nstep = 100\nwidth = 150.0',
        "events[0].width = 150.0: wider than field.width = 100",
    ),
    (
        '[[events]]\nkind = "strip_removal"\nstep = 100\nwidth = -1.0',
        "events[0].width = -1.0: must be at least 0",
    ),
    (
        '[[events]]\nkind = "strip_removal"\nstep = 40000\nwidth = 20.0',
        "events[0].step = 40000: after the last step (38400)",
    ),
    (
        '[[events]]\nkind = "strip_removal"\nstep = 100\nwidth = 20.0\ncolour = 1',
        "events[0].colour = 1: unknown key (known: kind, step, width)",
    ),
    (
        '[[events]]\nkind = "flood"\nstep = 100',
        "events[0].kind = \"flood\": unknown event kind (known: 'strip_removal', 'food_move')",
    ),
    ("[[events]]\nstep = 100", "events[0].kind: missing key"),
    (
        "[robots]\nforward_speed = 1e300",
        "robots.forward_speed = 1e+300: more than beacons.range = 20: one step would pass everything a robot can see",
    ),
    ("[robots]\nrotation_speed = 7.0", "robots.rotation_speed = 7.0: must be at most 6.28319"),
    # Mote-to-mote exchange (D56).
    ("[exchange]\nloss = 1.5", "exchange.loss = 1.5: must be at most 1"),
    ("[exchange]\nrange = 0.0", "exchange.range = 0.0: must be positive"),
    ("[exchange]\nperiod = -1", "exchange.period = -1: must be at least 0"),
    ("[exchange]\nperiod = 10\nrate = 2", "exchange.rate = 2: unknown key"),
    # Several nests and food sources (D55), and a food source that moves (D54).
    ("[[nest]]\nx = 10.0\ny = 10.0\n[[nest]]\ny = 50.0", "nest[1].x: missing key"),
    ("[[nest]]\nx = 10.0\ny = 10.0\n[[nest]]\nx = 11.0\ny = 11.0", "nest[1] = (11, 11): disk overlaps nest[0]'s"),
    ("[[food]]\nx = 90.0\ny = 90.0\n[[food]]\nx = 10.0\ny = 11.0", "food[1] = (10, 11): disk overlaps the nest's"),
    ("[[nest]]\nx = 10.0\ny = 10.0\n[[nest]]\nx = 10.0\ny = 101.0", "nest[1].y = 101.0: outside the field"),
    ("nest = []", "nest = []: must not be empty"),
    (
        '[[events]]\nkind = "food_move"\nstep = 100\nfood = 1\nx = 50.0\ny = 50.0',
        "events[0].food = 1: there are 1 food sources (0 to 0)",
    ),
    ('[[events]]\nkind = "food_move"\nstep = 100\nx = 150.0\ny = 50.0', "events[0].x = 150.0: outside the field"),
    ('[[events]]\nkind = "food_move"\nstep = 100\nx = 11.0\ny = 10.0', "events[0] = (11, 10): disk overlaps the nest's"),
    ('[[events]]\nkind = "food_move"\nstep = 100\ny = 10.0', "events[0].x: missing key"),
    (
        '[field]\nwalls = [{points = [[40.0, 60.0], [60.0, 40.0]]}]\n[[events]]\nkind = "food_move"\nstep = 100\nx = 50.0\ny = 50.0',
        "events[0] = (50, 50): closer than 1.5 to field.walls[0]: no robot can reach it",
    ),
    ("a = " + "[" * 10_000 + "]" * 10_000, "invalid TOML: values nested too deeply"),
    # Headers and dotted keys of any depth parse without recursion; copying them did not.
    ("[" + ".".join(["k"] * 5000) + "]", "invalid TOML: values nested too deeply (more than 64 levels)"),
    (".".join(["k"] * 900) + " = 1", "invalid TOML: values nested too deeply (more than 64 levels)"),
    # 65 levels (64 tables and an array), one past the limit; 64 are read (below).
    (".".join(["k"] * 64) + " = [1]", "invalid TOML: values nested too deeply (more than 64 levels)"),
]


def test_tables_nested_as_deep_as_the_limit_are_read(tmp_path: Path) -> None:
    data = read_toml(write(tmp_path, ".".join(["k"] * 63) + " = [1]"))
    for _ in range(63):
        data = data["k"]
    assert data == [1]


def test_an_override_nested_too_deeply_is_text_not_a_crash() -> None:
    deep = "{" + ".".join(["k"] * 3000) + " = 1}"
    message = error_of(SCENARIOS / "defaults.toml", {"world": deep})
    assert message.startswith(f"--set world={deep}: "), message[:200]
    assert "\n" not in message


@pytest.mark.parametrize(("text", "expected"), BAD_FILES, ids=[e for _, e in BAD_FILES])
def test_bad_file_is_refused_in_one_line_naming_file_key_and_value(
    tmp_path: Path, text: str, expected: str
) -> None:
    path = write(tmp_path, text)
    message = error_of(path)
    assert message.startswith(f"{path}: {expected}"), message
    assert "\n" not in message


# (overrides on defaults.toml, the whole expected message)
BAD_OVERRIDES = [
    (
        {"p_occlude": "1.5"},
        "--set p_occlude=1.5: probabilities.p_occlude = 1.5: must be at most 1",
    ),
    (
        {"probabilities.p_occlude": "1.5"},
        "--set probabilities.p_occlude=1.5: probabilities.p_occlude = 1.5: must be at most 1",
    ),
    ({"no_such_key": "1"}, "--set no_such_key=1: unknown key 'no_such_key'"),
    (
        {"probabilities.p_ocklude": "0.1"},
        (
            "--set probabilities.p_ocklude=0.1: unknown key 'probabilities.p_ocklude' "
            "(did you mean probabilities.p_occlude?)"
        ),
    ),
    ({"x": "3"}, "--set x=3: ambiguous key 'x': could be nest.x, food.x"),
    (
        {"radius": "1"},
        "--set radius=1: ambiguous key 'radius': could be nest.radius, food.radius, robots.radius",
    ),
    ({"count": "many"}, '--set count=many: robots.count = "many": must be an integer'),
    (
        {"nest.x": "500"},
        "--set nest.x=500: nest.x = 500.0: outside the field (0 to field.width = 100)",
    ),
    (
        {"release": "later"},
        "--set release=later: robots.release = \"later\": must be one of 'together' or 'staggered'",
    ),
]


@pytest.mark.parametrize(
    ("overrides", "expected"), BAD_OVERRIDES, ids=[e for _, e in BAD_OVERRIDES]
)
def test_bad_override_is_refused_naming_the_override(
    overrides: dict[str, str], expected: str
) -> None:
    result = error_of(DEFAULTS, overrides)
    assert result == expected


def test_override_without_equals_sign_is_refused() -> None:
    with pytest.raises(ScenarioError) as caught:
        Override.parse("p_occlude")
    assert str(caught.value) == "--set p_occlude: expected KEY=VALUE"


def test_missing_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    result = error_of(path)
    expected = f"{path}: cannot read: No such file or directory"
    assert result == expected


def test_toml_syntax_error_names_the_line(tmp_path: Path) -> None:
    path = write(tmp_path, "steps = 10\nrobots = [\n[field]\n")
    result = error_of(path)
    assert result.startswith(f"{path}: invalid TOML: "), result
    assert "line 3" in result


def test_several_problems_report_the_first_and_count_the_rest(tmp_path: Path) -> None:
    path = write(tmp_path, "[probabilities]\np_follow = 2.0\np_explore = 2.0\np_acquire = 2.0\n")
    result = error_of(path)
    expected = f"{path}: probabilities.p_follow = 2.0: must be at most 1 (and 2 more problems)"
    assert result == expected


def test_defaults_file_is_the_model_defaults() -> None:
    result = load_scenario(DEFAULTS).to_core()
    expected = Scenario().to_core()
    assert result == expected


def test_defaults_file_writes_every_key_of_the_model() -> None:
    # A new parameter must be written (and so explained) in defaults.toml: derived keys as
    # comments under their table, `# key = value  # why`; events, none by default, end it.
    text = DEFAULTS.read_text()
    tables, events = text.split("\n# No events", 1)
    written = tomllib.loads(re.sub(r"(?m)^# (\w+ = .*#)", r"\1", tables))

    def keys(table: dict[str, object], prefix: str = "") -> set[str]:
        found: set[str] = set()
        for key, value in table.items():
            found |= keys(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key}
        return found

    assert keys(Scenario().model_dump()) == keys(written) | {"events"}
    assert "# [[events]]" in events


def test_defaults_resolve_derived_values() -> None:
    scenario = load_scenario(DEFAULTS)
    result = (
        scenario.nests[0].radius,
        scenario.foods[0].radius,
        scenario.beacons.disuse_period,
        scenario.controller.gamma,
        scenario.world.detour_distance,
    )
    expected = (1.5, 1.5, 270, 0.99, 1.0)
    assert result == expected


def test_validation_resolves_landmark_radius_from_robot_radius() -> None:
    scenario = load_scenario(VALIDATION)
    result = (scenario.nests[0].radius, scenario.foods[0].radius, scenario.world.detour_distance)
    expected = (6.0, 6.0, 4.0)
    assert result == expected


def test_disuse_period_rounds_half_up() -> None:
    # D22 for the validation field: 3 x 0.9 x 15 / 0.2 = 202.5.
    result = load_scenario(VALIDATION).beacons.disuse_period
    expected = 203
    assert result == expected


def test_derived_defaults_follow_overrides() -> None:
    scenario = load_scenario(DEFAULTS, {"robots.radius": "1.0", "beacons.decay": "0.95"})
    result = (scenario.nests[0].radius, scenario.world.detour_distance, scenario.controller.gamma)
    expected = (3.0, 2.0, 0.95)
    assert result == expected


def test_partial_landmark_table_keeps_the_default_position(tmp_path: Path) -> None:
    scenario = load_scenario(write(tmp_path, "[nest]\nradius = 2.0\n[food]\ny = 80.0\n"))
    result = (
        (scenario.nests[0].x, scenario.nests[0].y, scenario.nests[0].radius),
        (scenario.foods[0].x, scenario.foods[0].y, scenario.foods[0].radius),
    )
    expected = ((10.0, 10.0, 2.0), (90.0, 80.0, 1.5))
    assert result == expected


def test_explicit_value_beats_derived_default(tmp_path: Path) -> None:
    path = write(tmp_path, "[nest]\nx = 10.0\ny = 10.0\nradius = 4.0\n[controller]\ngamma = 0.5\n")
    scenario = load_scenario(path, {"robots.radius": "1.0"})
    result = (scenario.nests[0].radius, scenario.foods[0].radius, scenario.controller.gamma)
    expected = (4.0, 3.0, 0.5)
    assert result == expected


def test_override_beats_file_and_later_override_beats_earlier() -> None:
    base = load_scenario(VALIDATION).probabilities.p_occlude
    once = load_scenario(VALIDATION, {"p_occlude": "0.5"}).probabilities.p_occlude
    twice = load_scenario(
        VALIDATION,
        [Override("p_occlude", "0.1"), Override("probabilities.p_occlude", "0.2")],
    ).probabilities.p_occlude
    result = (base, once, twice)
    expected = (0.25, 0.5, 0.2)
    assert result == expected


def test_override_values_are_toml_values_or_plain_strings() -> None:
    scenario = load_scenario(
        DEFAULTS,
        {"name": "fast run", "count": "8", "release": '"staggered"', "steps": "1_600"},
    )
    result = (scenario.name, scenario.robots.count, scenario.robots.release, scenario.steps)
    expected = ("fast run", 8, "staggered", 1600)
    assert result == expected


def test_override_can_add_an_event() -> None:
    scenario = load_scenario(
        DEFAULTS, {"events": '[{kind = "strip_removal", step = 12800, width = 40.0}]'}
    )
    result = scenario.to_core()["events"]
    expected = [{"kind": "strip_removal", "step": 12800, "width": 40.0}]
    assert result == expected


def test_to_core_is_complete() -> None:
    def nones(value: object, key: str = "") -> list[str]:
        if isinstance(value, dict):
            return [found for k, v in value.items() for found in nones(v, f"{key}.{k}")]
        if isinstance(value, list):
            return [found for i, v in enumerate(value) for found in nones(v, f"{key}[{i}]")]
        return [key] if value is None else []

    core = load_scenario(VALIDATION).to_core()
    result = (nones(core), sorted(core))
    expected = (
        [],
        sorted(
            [
                "name",
                "steps",
                "measure_every",
                "field",
                "nest",
                "food",
                "robots",
                "beacons",
                "controller",
                "probabilities",
                "world",
                "exchange",
                "events",
            ]
        ),
    )
    assert result == expected


def test_scenario_hash_ignores_how_the_file_is_written(tmp_path: Path) -> None:
    reordered = write(tmp_path, "[probabilities]\np_occlude = 0.01\n[robots]\ncount = 100\n")
    result = load_scenario(reordered).scenario_hash()
    expected = load_scenario(DEFAULTS).scenario_hash()
    assert result == expected
    assert len(result) == 64


def test_scenario_hash_changes_with_any_value() -> None:
    result = load_scenario(DEFAULTS, {"p_occlude": "0.3"}).scenario_hash()
    unexpected = load_scenario(DEFAULTS).scenario_hash()
    assert result != unexpected


# --- validation.toml: SPEC section 5 (the paper's 5.1) and D15 ---

TRAIL = [(0, 0), (0, 1), (1, 1), (1, 2), (2, 2), (2, 3), (3, 3), (3, 4), (3, 5), (3, 6)]


def grid_point(col: int, row: int) -> tuple[float, float]:
    return 7 + col * 43 / 3, 7 + row * 88 / 6


def test_validation_places_the_26_regular_grid_beacons() -> None:
    placed = load_scenario(VALIDATION).beacons.placed
    result = sorted((round(b.x, 6), round(b.y, 6), b.status) for b in placed)
    expected = sorted(
        (round(x, 6), round(y, 6), "deployed")
        for col in range(4)
        for row in range(7)
        if (col, row) not in [(0, 0), (3, 6)]
        for x, y in [grid_point(col, row)]
    )
    assert len(result) == 26
    assert result == expected


def test_validation_trail_carries_reward_times_gamma_to_the_hops() -> None:
    scenario = load_scenario(VALIDATION)
    hops = {grid_point(*point): k for k, point in enumerate(TRAIL)}
    for beacon in scenario.beacons.placed:
        k = next(
            (
                k
                for (x, y), k in hops.items()
                if math.isclose(x, beacon.x, abs_tol=1e-6)
                and math.isclose(y, beacon.y, abs_tol=1e-6)
            ),
            None,
        )
        result = (beacon.foraging, beacon.ferrying)
        expected = (0.0, 0.0) if k is None else (0.99**k, 0.99 ** (9 - k))
        assert result == pytest.approx(expected, rel=1e-9), (beacon.x, beacon.y)
    landmarks = (
        scenario.foods[0].foraging,
        scenario.foods[0].ferrying,
        scenario.nests[0].foraging,
        scenario.nests[0].ferrying,
    )
    assert landmarks == pytest.approx((1.0, 0.99**9, 0.99**9, 1.0), rel=1e-9)


def test_validation_follows_section_5_1() -> None:
    s = load_scenario(VALIDATION)
    result = (
        s.name,
        s.steps,
        s.measure_every,
        (s.field.width, s.field.height),
        (s.nests[0].x, s.nests[0].y),
        (s.foods[0].x, s.foods[0].y),
        (
            s.robots.count,
            s.robots.radius,
            s.robots.forward_speed,
            s.robots.rotation_speed,
            s.robots.max_beacons_held,
            s.robots.release,
        ),
        (s.beacons.range, s.beacons.interaction_distance, s.beacons.total),
        s.controller.explore_countdown,
        s.probabilities.model_dump(),
    )
    expected = (
        "validation",
        3200,
        800,
        (65.0, 100.0),
        (50.0, 95.0),
        (7.0, 7.0),
        (8, 2.0, 0.2, 1.0, 1, "staggered"),
        (15.0, 2.0, 26),
        1,
        {
            "p_follow": 0.95,
            "p_explore": 0.05,
            "p_acquire": 0.0,
            "p_return": 0.0,
            "p_deploy": 0.0,
            "p_optimize": 0.0,
            "p_remove": 0.0,
            "p_give_up": 0.5,
            "p_occlude": 0.25,
            "p_unreliable": 0.0,
        },
    )
    assert result == expected


def test_a_file_with_a_utf8_byte_order_mark_loads(tmp_path: Path) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf[robots]\ncount = 8\n")
    assert load_scenario(path).robots.count == 8


# --- sizes the machine cannot hold are refused before anything is allocated (issue 11, D1) ---

TOO_BIG = [
    ({"robots.count": "1000000000"}, "--set robots.count=1000000000: robots.count = 1000000000: the run would need about 2.27 TB"),
    ({"beacons.total": "1000000000"}, "--set beacons.total=1000000000: beacons.total = 1000000000: the run would need about 102 GB"),
    ({"field.width": "1e12", "field.height": "1e12"}, "--set field.height=1e12: field = 1e+12 x 1e+12, robots.radius = 0.5:"),
    ({"robots.radius": "0.001"}, "--set robots.radius=0.001: field = 100 x 100, robots.radius = 0.001:"),
]


@pytest.mark.parametrize(("overrides", "expected"), TOO_BIG, ids=["robots", "beacons", "field", "radius"])
def test_a_scenario_too_big_for_the_memory_limit_is_refused_naming_its_keys(
    monkeypatch: pytest.MonkeyPatch, overrides: dict[str, str], expected: str
) -> None:
    monkeypatch.setenv("BEACONFORAGE_MEMORY_LIMIT", "16G")
    with pytest.raises(ScenarioError) as raised:
        load_scenario(SCENARIOS / "defaults.toml", overrides)
    assert str(raised.value).startswith(expected), str(raised.value)
    assert str(raised.value).endswith("more than the limit of 16 GB (BEACONFORAGE_MEMORY_LIMIT=16G)")


def test_the_memory_limit_is_the_environment_s_when_set(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BEACONFORAGE_MEMORY_LIMIT", "100K")
    with pytest.raises(ScenarioError, match=r"about 540 KB of memory .* more than the limit of 100 KB"):
        load_scenario(SCENARIOS / "defaults.toml")
    monkeypatch.setenv("BEACONFORAGE_MEMORY_LIMIT", "lots")
    with pytest.raises(ScenarioError) as raised:
        load_scenario(SCENARIOS / "defaults.toml")
    assert str(raised.value) == "environment: BEACONFORAGE_MEMORY_LIMIT = lots: not a size (bytes, or with K, M, G or T)"
    monkeypatch.delenv("BEACONFORAGE_MEMORY_LIMIT")
    assert load_scenario(SCENARIOS / "defaults.toml").robots.count == 100, "half of this machine's memory holds the defaults"


@pytest.mark.core
@pytest.mark.parametrize(
    "overrides",
    [{"field.width": "3000", "field.height": "3000", "robots.count": "1"}, {"robots.count": "20000", "field.width": "1000", "field.height": "1000"}],
    ids=["large-field", "many-robots"],
)
def test_the_memory_estimate_is_within_a_factor_of_two_of_what_a_run_takes(overrides: dict[str, str]) -> None:
    from beaconforage.scenario import memory_estimate

    scenario = load_scenario(SCENARIOS / "defaults.toml", {**overrides, "food.x": "20", "food.y": "20", "steps": "2"})
    # In a process of its own: in pytest's, the allocator hands out again what earlier tests
    # freed, and the resident size grows by less than the run takes.
    measure = (
        "import json, sys\n"
        "from pathlib import Path\n"
        "import beaconforage._core as core\n"
        "def resident():\n"
        "    line = next(l for l in Path('/proc/self/status').read_text().splitlines() if l.startswith('VmRSS'))\n"
        "    return int(line.split()[1]) * 1024\n"
        "scenario = json.loads(sys.stdin.read())\n"
        "before = resident()\n"
        "simulation = core.Simulation(scenario, 1)\n"
        "simulation.advance(2)\n"
        "print(resident() - before)\n"
    )
    done = subprocess.run([sys.executable, "-c", measure], input=json.dumps(scenario.to_core()), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    taken = int(done.stdout)
    estimated = sum(memory_estimate(scenario).values())
    assert taken / 2 <= estimated <= taken * 2, f"estimated {estimated / 2**20:.0f} MB, took {taken / 2**20:.0f} MB"


def test_several_nests_are_a_list_and_one_is_written_as_the_table_it_always_was(tmp_path: Path) -> None:
    two = load_scenario(write(tmp_path, "[[nest]]\nx = 10.0\ny = 10.0\n[[nest]]\nx = 90.0\ny = 10.0"))
    assert [(n.x, n.y, n.radius) for n in two.nests] == [(10.0, 10.0, 1.5), (90.0, 10.0, 1.5)]
    assert two.to_core()["nest"] == [n.model_dump() for n in two.nests]
    assert [key for key, _ in two.landmarks()] == ["nest[0]", "nest[1]", "food"]
    # One `[[nest]]` is the paper's `[nest]`: the same resolved scenario, the same hash.
    one = load_scenario(write(tmp_path, "[[nest]]\nx = 10.0\ny = 10.0"))
    assert one.to_core()["nest"] == load_scenario(DEFAULTS).to_core()["nest"]
    assert one.scenario_hash() == load_scenario(write(tmp_path, "[nest]\nx = 10.0\ny = 10.0")).scenario_hash()


def test_an_override_reaches_one_of_several_nests_by_its_index(tmp_path: Path) -> None:
    path = write(tmp_path, "[[nest]]\nx = 10.0\ny = 10.0\n[[nest]]\nx = 90.0\ny = 10.0")
    moved = load_scenario(path, {"nest.1.y": "50.0"})
    assert [(n.x, n.y) for n in moved.nests] == [(10.0, 10.0), (90.0, 50.0)]
    assert error_of(path, {"nest.x": "5.0"}) == "--set nest.x=5.0: nest.x: nest is a list: name an item by its index (nest.0.x)"
    # The paper's one nest still takes `nest.x`.
    assert load_scenario(DEFAULTS, {"nest.x": "20.0"}).nests[0].x == 20.0


def test_a_food_move_event_resolves_with_the_only_food_by_default() -> None:
    scenario = load_scenario(DEFAULTS, {"events": '[{kind = "food_move", step = 100, x = 90.0, y = 10.0}]'})
    assert scenario.to_core()["events"] == [{"kind": "food_move", "step": 100, "food": 0, "x": 90.0, "y": 10.0}]


@pytest.mark.core
@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_and_runs(path: Path) -> None:
    from beaconforage import run

    scenario = load_scenario(path)
    assert scenario.name == path.stem
    result = run(scenario, seed=1)
    assert result.measurements["step"].iloc[-1] == scenario.steps and result.measurements["pellets_delivered"].iloc[-1] > 0


def test_exchange_is_off_and_reaches_as_far_as_robots_see_unless_given() -> None:
    defaults = load_scenario(DEFAULTS)
    assert defaults.exchange.period == 0 and defaults.exchange.range == defaults.beacons.range
    assert load_scenario(DEFAULTS, {"beacons.range": "15"}).exchange.range == 15.0
    assert load_scenario(DEFAULTS, {"beacons.range": "15", "exchange.range": "30"}).exchange.range == 30.0


TWO_FOODS = "[[food]]\nx = 90.0\ny = 90.0\n[[food]]\nx = 50.0\ny = 90.0\n"


def test_food_moves_are_checked_where_the_foods_are_by_then(tmp_path: Path) -> None:
    def move(step: int, food: int, x: float, y: float) -> str:
        return f'[[events]]\nkind = "food_move"\nstep = {step}\nfood = {food}\nx = {x}\ny = {y}\n'

    # Food 1 goes to (20, 50) first; food 0 may not follow it there later...
    onto = write(tmp_path, TWO_FOODS + move(200, 0, 20.0, 50.0) + move(100, 1, 20.0, 50.0))
    assert error_of(onto).startswith(f"{onto}: events[0] = (20, 50): disk overlaps food[1]'s"), error_of(onto)
    # ...but may take the place food 1 has left.
    left = load_scenario(write(tmp_path, TWO_FOODS + move(100, 1, 20.0, 50.0) + move(200, 0, 50.0, 90.0)))
    assert [event.x for event in left.events] == [20.0, 50.0]


def test_the_one_nest_is_item_0_of_the_nests(tmp_path: Path) -> None:
    assert load_scenario(DEFAULTS, {"nest.0.x": "20.0"}).nests[0].x == 20.0
    assert error_of(DEFAULTS, {"nest.1.x": "20.0"}) == (
        "--set nest.1.x=20.0: nest.1: nest is one table: item 1 is not there (several are [[nest]] tables)"
    )
