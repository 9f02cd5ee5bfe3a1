"""The stepping API (`beaconforage.Simulation`): the notebook's view of a run."""

from __future__ import annotations

import re

import beaconforage as bf
import numpy as np
import pytest
from conftest import REPO, SCENARIOS

pytestmark = pytest.mark.core

VALIDATION = SCENARIOS / "validation.toml"


def test_the_documented_example_runs() -> None:
    text = (REPO / "docs" / "stepping.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "docs/stepping.md has no example"
    for block in blocks:
        exec(compile(block, "docs/stepping.md", "exec"), {})


def test_a_stepped_run_is_the_run_the_command_makes() -> None:
    scenario = bf.load_scenario(VALIDATION, {"steps": "1000"})
    sim = bf.Simulation(scenario, seed=4)
    assert sim.now == 0 and not sim.finished
    assert [sim.step(300), sim.step(0), sim.step(10_000)] == [300, 300, 1000]
    assert sim.finished
    assert sim.measurements.equals(bf.run(scenario, 4).measurements)


def test_robots_and_beacons_are_tables_of_the_world_now() -> None:
    sim = bf.Simulation(VALIDATION, seed=1)
    sim.step(10)  # robots leave the nest every 4 steps
    robots, beacons = sim.robots, sim.beacons
    assert len(robots) == 8 and list(robots.index) == list(range(8))
    assert set(robots["program"].cat.categories) == set(sim.layout["programs"])
    assert robots["released"].any() and not robots["released"].all(), "staggered: some out, some waiting"
    assert list(beacons["kind"][:3]) == ["nest", "food", "beacon"]
    width, height = sim.layout["width"], sim.layout["height"]
    out = robots[robots.released]
    assert ((out.x > 0) & (out.x < width) & (out.y > 0) & (out.y < height)).all()
    looked_twice = sim.robots
    assert looked_twice.equals(robots), "looking changed the run"


def test_counters_are_the_measurements_windows_summed() -> None:
    scenario = bf.load_scenario(VALIDATION, {"steps": "1600"})
    sim = bf.Simulation(scenario, seed=2)
    sim.step(1600)
    windows = sim.measurements[list(sim.counters.index)].sum()
    assert (sim.counters == windows).all()
    assert sim.counters["goto_arrived"] > 0


def test_the_pheromone_field_is_the_nearest_deployed_beacon_in_range() -> None:
    sim = bf.Simulation(VALIDATION, seed=1)  # 26 beacons placed, with their gradient
    field = sim.pheromone_field("foraging", resolution=5.0)
    width, height = sim.layout["width"], sim.layout["height"]
    assert field.shape == (int(np.ceil(height / 5)), int(np.ceil(width / 5)))
    beacons = sim.beacons
    deployed = beacons[(beacons.place == "field") & beacons.deployed]
    # At the cell centre (2.5, 2.5) the nearest beacon is the food at (7, 7), whose edge is
    # within range: the cell holds the food's value.
    distances = np.hypot(deployed.x - 2.5, deployed.y - 2.5)
    assert distances.idxmin() == 1
    assert field[0, 0] == deployed.loc[1, "foraging"]
    assert np.nanmax(field) == deployed.foraging.max()
    assert not np.isnan(field).any(), "the validation grid covers its whole field"


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda sim: sim.pheromone_field("scent"), "pheromone 'scent': unknown (use foraging, ferrying, wandering)"),
        (lambda sim: sim.pheromone_field("foraging", 0), "resolution 0: a positive number of field units"),
        (lambda sim: sim.pheromone_field("foraging", 1e-4), "resolution 0.0001: 650000 x 1000000 points, more than 16 million"),
        (lambda sim: sim.step(-1), "steps -1: cannot step backwards"),
    ],
)
def test_a_bad_call_says_what_is_wrong(call, message: str) -> None:
    with pytest.raises(ValueError) as raised:
        call(bf.Simulation(VALIDATION, seed=1))
    assert str(raised.value) == message


def test_a_seed_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match=r"seed -1 is out of range"):
        bf.Simulation(VALIDATION, seed=-1)
