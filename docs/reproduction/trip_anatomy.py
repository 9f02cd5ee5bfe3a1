"""Where a trip's time goes at 0% occlusion: the anatomy behind the throughput ceiling.

Runs the simulation defaults at P_occlude = 0 for some seeds and sets, per leg between the
nest and the food, the steps the robots took beside what the trail itself would take:
the network's shortest path and the gradient a robot follows at the last step, in units
and in hops; the GoTos per leg, arrived and failed; and the shares of the time. Then the
same with one thing changed at a time: no leaving the trail by choice (P_follow = 1,
P_explore = 0), no giving up after bumps, GoTo ending short of a beacon (D28 off), and
fewer robots, to measure what each costs. These counterfactual runs are diagnostics of
the model, not readings of the paper.

    .venv/bin/python docs/reproduction/trip_anatomy.py --seeds 20 > docs/reproduction/trip-anatomy.md
"""

from __future__ import annotations

import argparse
import heapq
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

import beaconforage._core as core
from beaconforage import load_scenario
from beaconforage.activity import run_totals, straight_trip_steps

DEFAULTS = Path(__file__).resolve().parents[2] / "scenarios" / "defaults.toml"

VARIANTS = [
    ("the defaults, P_occlude = 0", {}),
    ("P_follow = 1, P_explore = 0", {"p_follow": "1", "p_explore": "0"}),
    ("P_give_up = 0", {"p_give_up": "0"}),
    ("GoTo stops at interaction distance (D28 off)", {"arrive_on_beacon": "false"}),
    ("50 robots", {"robots.count": "50"}),
    ("25 robots", {"robots.count": "25"}),
]


def trail(snapshot: dict, scenario: dict) -> dict[str, float]:
    """The deployed network at the snapshot: its shortest nest-food path, and the paths
    a robot following the foraging (from the nest) and ferrying (from the food) gradient
    takes, in units between landmark edges and in hops."""
    beacons = snapshot["beacons"]
    reach = scenario["beacons"]["range"]
    radius = {0: scenario["nest"]["radius"], 1: scenario["food"]["radius"]}
    network = [i for i in range(len(beacons["x"])) if beacons["place"][i] == 0 and beacons["deployed"][i]]
    at = {i: (beacons["x"][i], beacons["y"][i]) for i in network}

    def linked(i: int, j: int) -> bool:  # within range edge to edge, as a robot sees it
        return math.dist(at[i], at[j]) - radius.get(i, 0.0) - radius.get(j, 0.0) <= reach

    neighbours = {i: [j for j in network if j != i and linked(i, j)] for i in network}
    shortest, queue = {0: 0.0}, [(0.0, 0)]
    hops = {0: 0}
    while queue:
        length, here = heapq.heappop(queue)
        if length > shortest[here]:
            continue
        for there in neighbours[here]:
            candidate = length + math.dist(at[here], at[there])
            if candidate < shortest.get(there, math.inf):
                shortest[there], hops[there] = candidate, hops[here] + 1
                heapq.heappush(queue, (candidate, there))

    def follow(start: int, goal: int, gradient: str) -> tuple[float, int]:
        here, length, steps = start, 0.0, 0
        while here != goal and steps < 100:
            best = max(neighbours[here], key=lambda b: beacons[gradient][b], default=None)
            if best is None or (here != start and beacons[gradient][best] <= beacons[gradient][here]):
                return math.nan, steps
            length, here, steps = length + math.dist(at[here], at[best]), best, steps + 1
        return length, steps

    edges = radius[0] + radius[1]
    to_food, hops_to_food = follow(0, 1, "foraging")
    to_nest, hops_to_nest = follow(1, 0, "ferrying")
    return {
        "shortest": shortest.get(1, math.nan) - edges,
        "shortest_hops": hops.get(1, math.nan),
        "gradient": (to_food + to_nest) / 2 - edges,
        "gradient_hops": (hops_to_food + hops_to_nest) / 2,
    }


def anatomy(overrides: dict[str, str], seeds: Sequence[int]) -> dict[str, float]:
    """Per-leg figures pooled over the seeds' last six hours, when the trail stands; trail
    figures at the last step."""
    scenario = load_scenario(DEFAULTS, {"p_occlude": "0", **overrides})
    totals, trails = [], []
    for seed in seeds:
        simulation = core.Simulation(scenario.to_core(), seed)
        simulation.advance(scenario.steps)
        frame = pd.DataFrame(simulation.measurements()).assign(treatment=0, label="run", replicate=seed)
        totals.append(run_totals(frame[frame["step"] > scenario.steps // 2]))
        trails.append(trail(simulation.snapshot(), scenario.to_core()))
    t = pd.concat(totals).drop(columns=["label"]).sum()
    legs = max(t["pellets_picked_up"] + t["pellets_window"], 1)
    robot_steps = t["time_in_nest"] + t["time_surveying"] + t["time_travelling"] + t["time_waiting_for_sight"] \
        + t["time_walking"] + t["time_spiralling"]
    failed = t["goto_lost_sight"] + t["goto_gave_up"] + t["goto_target_gone"]
    speed = scenario.robots.forward_speed
    mean = {key: _mean([tr[key] for tr in trails]) for key in trails[0]}
    return {
        "pellets per run, last 6 hours": t["pellets_window"] / len(seeds),
        "pellets per robot, last 6 hours": t["pellets_window"] / len(seeds) / scenario.robots.count,
        "steps per leg": (t["trip_steps_to_food"] + t["trip_steps_to_nest"]) / legs,
        "steps of the straight leg": straight_trip_steps(scenario.to_core()),
        "steps of the shortest network path": mean["shortest"] / speed,
        "steps of the gradient path": mean["gradient"] / speed,
        "hops of the gradient path": mean["gradient_hops"],
        "GoTos arrived per leg": t["goto_arrived"] / legs,
        "GoTos failed per leg": failed / legs,
        "of them, gave up after a bump": t["goto_gave_up"] / legs,
        "surveying, share of time": t["time_surveying"] / robot_steps,
        "travelling, share of time": t["time_travelling"] / robot_steps,
        "bumping, share of time": t["time_bumping"] / robot_steps,
        "at the nest or the food, share of time": (t["time_at_nest"] + t["time_at_food"]) / robot_steps,
    }


def _mean(values: list[float]) -> float:
    found = [v for v in values if not math.isnan(v)]
    return float(np.mean(found)) if found else math.nan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="runs per variant (seeds 1 to N)")
    seeds = list(range(1, parser.parse_args().seeds + 1))
    results = [(name, anatomy(overrides, seeds)) for name, overrides in VARIANTS]
    rows = list(results[0][1])
    print(f"Trip anatomy, simulation defaults at P_occlude = 0, seeds 1-{len(seeds)} per column, hours 6 to 12 "
          "(`docs/reproduction/trip_anatomy.py`). A leg is a trip from the nest to the food or back; the "
          "paths are the network's at hour 12, between the landmarks' interaction zones, at forward speed.\n")
    print("| | " + " | ".join(name for name, _ in results) + " |")
    print("| --- |" + " --- |" * len(results))
    for row in rows:
        cells = [figures[row] for _, figures in results]
        text = ["-" if math.isnan(c) else f"{c:.1%}" if "share" in row else f"{c:,.1f}" if c < 100 else f"{c:,.0f}"
                for c in cells]
        print(f"| {row} | " + " | ".join(text) + " |")


if __name__ == "__main__":
    main()
