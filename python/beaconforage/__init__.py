"""beaconforage: swarm robot foraging with wireless sensor motes (AAMAS 2015), simulated.

The simulator is written in Rust (`beaconforage._core`); this package loads scenario
files, runs them and returns the measurements as pandas DataFrames.

Example:
    >>> import beaconforage as bf
    >>> scenario = bf.load_scenario("scenarios/validation.toml", {"robots.count": "8"})
    >>> result = bf.run(scenario, seed=1)
    >>> result.measurements["pellets_delivered"].iloc[-1]  # doctest: +SKIP
    >>> sim = bf.Simulation(scenario, seed=1)  # or step it yourself (docs/stepping.md)
    >>> sim.step(800), len(sim.robots)  # doctest: +SKIP
    (800, 8)
"""

from typing import Any

from beaconforage.checkpoint import Checkpoints
from beaconforage.run import RunResult, Simulation, run
from beaconforage.scenario import Override, Scenario, ScenarioError, load_scenario


def __getattr__(name: str) -> Any:
    # The version is looked up when asked for: importlib.metadata costs a command 40 ms.
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("beaconforage")
        except PackageNotFoundError:  # imported from a source tree that was never installed
            return "0.0.0+unknown"
    raise AttributeError(f"module 'beaconforage' has no attribute {name!r}")

__all__ = [
    "Checkpoints",
    "Override",
    "RunResult",
    "Scenario",
    "ScenarioError",
    "Simulation",
    "__version__",
    "load_scenario",
    "run",
]
