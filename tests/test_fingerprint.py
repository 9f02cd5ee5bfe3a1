"""The model's fingerprint: the measurement tables of a few (scenario, seed) pairs, pinned.

A change that moves a fingerprint changes what the simulator computes. Make one only on
purpose: say so in the commit, regenerate `docs/reproduction/` (`beaconforage reproduce
--readings all`), and pin the new values here. Speed work, refactoring and new tools must
leave every fingerprint as it is.

The pairs cover the simulation defaults (the paper's section 6), the validation (section
5.1), occlusion with removal and optimization, unreliable motes with a strip removal, and
every other reading of the decisions at once (docs/decisions.md).
"""

from __future__ import annotations

import hashlib
import json

import pytest
from beaconforage import load_scenario, run
from conftest import SCENARIOS

pytestmark = pytest.mark.core

DEFAULTS = SCENARIOS / "defaults.toml"
VALIDATION = SCENARIOS / "validation.toml"

STRIP = '[{ kind = "strip_removal", step = 6400, width = 40.0 }]'

# (scenario, overrides, seed) -> sha256 of the measurement table
FINGERPRINTS = [
    (DEFAULTS, {}, 3, "fd978994f64f2f95aeec3b50369a3a479aac968e61656a7db3e1cc7e228fa40e"),
    (VALIDATION, {"robots.count": "8"}, 1, "e7d08f08acf3d552d0228ffb4ea4ca277e40d74661ed86efce41a88cf8196302"),
    (DEFAULTS, {"p_occlude": "0.3", "p_optimize": "0.5", "p_remove": "0.5"}, 2, "238be7da87b2a7825b7250a7ae2c7f58bf340b2bb92c2e0ec29c60d339af200c"),
    (DEFAULTS, {"p_unreliable": "0.25", "steps": "12800", "events": STRIP}, 5, "2d89b78394df033e0c71ad2e505e8c10273d13744ced2a4715ba11af3297267e"),
    (
        DEFAULTS,
        {
            "deploy_min_spacing": "0.5",
            "occlusion_per_robot": "false",
            "occlusion_in_travel": "true",
            "walk_gives_up": "true",
            "release": '"together"',
            "p_occlude": "0.1",
            "steps": "12800",
        },
        4,
        "a9ae5363654541299269f60dd64a7215cba5b10d0a54851eef2b3587a17388f9",
    ),
]


def fingerprint(measurements: dict[str, list[int]]) -> str:
    """sha256 of the table as canonical JSON: column names in order, every value."""
    canonical = json.dumps(measurements, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


@pytest.mark.parametrize(("path", "overrides", "seed", "expected"), FINGERPRINTS,
                         ids=["defaults", "validation", "removal", "unreliable-strip", "first-readings"])
def test_a_run_keeps_its_fingerprint(path, overrides: dict[str, str], seed: int, expected: str) -> None:
    result = run(load_scenario(path, overrides), seed)
    table = {name: result.measurements[name].tolist() for name in result.measurements.columns}
    assert fingerprint(table) == expected, "the model's results changed: see this module's docstring"
