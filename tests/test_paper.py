"""The paper's findings as checks, on hand-made results whose answer is known."""

from __future__ import annotations

from pathlib import Path

import pytest
from beaconforage.paper import PAPER
from beaconforage.results import load_results
from beaconforage.stats import analyse
from synthetic_results import strip_window, write_results


def stats_of(directory: Path):
    return analyse(*load_results(directory))


def verdicts(name: str, directory: Path) -> list[bool | None]:
    return [verdict.agrees for _, verdict in PAPER[name].check(stats_of(directory))]


def test_every_experiment_of_the_paper_has_findings():
    expected = ["validation", "occlusion", "removal", "reliability", "strip-removal"]
    assert list(PAPER) == expected
    assert all(entry.findings and entry.words for entry in PAPER.values())


def validation_window(values, replicate, step):
    # Food at 3200 steps: 1: 8, 2: 12, 4: 20, 8: 32, 16: 40, 32: 24, 64: 4, 128: 0 (+-1 by replicate).
    robots = int(values["robots"])
    per_window = {1: 2, 2: 3, 4: 5, 8: 8, 16: 10, 32: 6, 64: 1, 128: 0}[robots]
    start = {32: 1600, 64: 2400}.get(robots, 800)  # larger swarms deliver their first food later
    if step < start or per_window == 0:
        return 0
    windows = (3200 - start) // 800 + 1
    return per_window * 4 // windows + (replicate - 1 if step == 3200 else 0)


def test_validation_checks_agree_with_a_swarm_shaped_like_the_paper(tmp_path: Path):
    sizes = [1, 2, 4, 8, 16, 32, 64, 128]
    directory = write_results(tmp_path / "v", "validation", [("robots", "robots", sizes)], validation_window,
                              metric="pellets_delivered")
    result = verdicts("validation", directory)
    expected = [True, True, True, True, True, True, True]
    assert result == expected


def test_validation_without_128_robots_cannot_decide_paralysis(tmp_path: Path):
    directory = write_results(tmp_path / "v", "validation", [("robots", "robots", [1, 2, 4, 8, 16, 32, 64])],
                              validation_window, metric="pellets_delivered")
    checks = {finding.claim: verdict for finding, verdict in PAPER["validation"].check(stats_of(directory))}
    verdict = checks["With 128 robots the swarm is paralyzed."]
    assert verdict == (None, "cannot decide: no 128-robot treatment in the results")


def test_reliability_checks_on_linear_results(tmp_path: Path):
    means = {0.0: 30, 0.05: 30, 0.1: 27, 0.25: 22, 0.5: 15}
    directory = write_results(tmp_path / "r", "reliability", [("p_unreliable", "P_unreliable", list(means))],
                              lambda values, replicate, step: means[values["p_unreliable"]] + replicate - 1,
                              steps=1600)
    assert verdicts("reliability", directory) == [True, True, True]


def removal_results(tmp_path: Path, means: dict[float, dict[float, int]]) -> Path:
    factors = [("p_occlude", "P_occlude", list(means)), ("p_remove_optimize", "P_remove=P_optimize", [0.0, 0.25, 0.5])]
    return write_results(tmp_path / "removal", "removal", factors,
                         lambda v, r, s: means[v["p_occlude"]][v["p_remove_optimize"]] + r - 1, steps=1600)


@pytest.mark.parametrize(
    ("at_zero", "expected"),
    [
        ({0.0: 10, 0.25: 20, 0.5: 30}, True),  # the paper's order
        ({0.0: 10, 0.25: 31, 0.5: 30}, None),  # 25% above 50%, by 1 with sd 1: not significant
        ({0.0: 30, 0.25: 20, 0.5: 10}, False),  # reversed, far apart
    ],
)
def test_table_1_ordering_is_undecided_when_the_swap_is_not_significant(tmp_path: Path, at_zero, expected):
    directory = removal_results(tmp_path, {0.0: at_zero})
    checks = PAPER["removal"].check(stats_of(directory))
    result = checks[0][1].agrees  # Table 1, 0% occlusion
    assert result == expected, checks[0][1].ours


def test_table_1_ordering_with_tied_means_says_they_tie(tmp_path: Path):
    # The paper at 10%: 50% < 25% < 0%; ours 25% and 50% tie, so the orders differ only there.
    directory = removal_results(tmp_path, {0.1: {0.0: 30, 0.25: 20, 0.5: 20}})
    verdict = PAPER["removal"].check(stats_of(directory))[1][1]
    assert verdict.agrees is None
    assert verdict.ours.endswith("; equal means (50% and 25%) cannot be ordered"), verdict.ours


def test_strip_removal_checks_on_a_recovery_like_the_paper(tmp_path: Path):
    widths = [0.0, 20.0, 40.0, 60.0]
    directory = write_results(tmp_path / "s", "strip-removal", [("strip_width", "strip width", widths)],
                              strip_window, steps=38400, extra={"event_step": 12800})
    assert verdicts("strip-removal", directory) == [True, True, True]
