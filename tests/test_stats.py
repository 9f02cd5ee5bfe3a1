"""The paper's statistics: ANOVA, Tukey's HSD and the homogeneous groups of Table 1."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from beaconforage.results import load_results
from beaconforage.stats import (
    HomogeneousGroups,
    analyse,
    calibration,
    compare,
    event_step,
    first_food,
    homogeneous_groups,
    one_way_anova,
    samples_at,
    strip_recovery,
    summarize,
    tukey_hsd,
)
from scipy import stats as scipy_stats
from statsmodels.formula.api import ols
from statsmodels.stats.anova import anova_lm
from synthetic_results import strip_window, write_results

# McDonald, Handbook of Biological Statistics: anterior adductor muscle scar length /
# shell length of the mussel Mytilus trossulus at five sites. Published answer:
# F(4, 34) = 7.12, P = 2.8 x 10^-4.
MUSSELS = {
    "Tillamook": [0.0571, 0.0813, 0.0831, 0.0976, 0.0817, 0.0859, 0.0735, 0.0659, 0.0923, 0.0836],
    "Newport": [0.0873, 0.0662, 0.0672, 0.0819, 0.0749, 0.0649, 0.0835, 0.0725],
    "Petersburg": [0.0974, 0.1352, 0.0817, 0.1016, 0.0968, 0.1064, 0.105],
    "Magadan": [0.1033, 0.0915, 0.0781, 0.0685, 0.0677, 0.0697, 0.0764, 0.0689],
    "Tvarminne": [0.0703, 0.1026, 0.0956, 0.0973, 0.1039, 0.1045],
}

SEPARATED = {"low": [1, 2, 3], "middle": [11, 12, 13], "high": [21, 22, 23]}


def test_anova_of_the_mussel_example_gives_the_textbook_answer():
    result = one_way_anova(MUSSELS)
    expected = (4, 34, 7.12, 2.8e-4)
    assert (result.df_between, result.df_within, round(result.f, 2), round(result.p, 5)) == expected
    assert result.significant, "p = 0.00028 is below 0.05"


def test_anova_of_one_to_nine_in_threes_is_f_27_p_one_in_a_thousand():
    # Between 54 on 2 df, within 6 on 6 df: F = 27; for 2 numerator df p = (1 + 2F/6)^-3.
    result = one_way_anova({"a": [1, 2, 3], "b": [4, 5, 6], "c": [7, 8, 9]})
    assert (result.df_between, result.df_within) == (2, 6)
    assert result.f == pytest.approx(27.0, rel=1e-12)
    assert result.p == pytest.approx(0.001, rel=1e-9)
    assert result.describe() == "F(2, 6) = 27, p = 0.001"


def test_anova_matches_statsmodels_ols_and_anova_lm():
    frame = pd.DataFrame(
        [(site, value) for site, values in MUSSELS.items() for value in values], columns=["site", "ratio"]
    )
    table = anova_lm(ols("ratio ~ C(site)", data=frame).fit())
    result = one_way_anova(MUSSELS)
    expected = (table.loc["C(site)", "F"], table.loc["C(site)", "PR(>F)"], table.loc["Residual", "df"])
    assert (result.f, result.p, result.df_within) == pytest.approx(expected, rel=1e-9)


def test_tukey_finds_every_pair_of_three_separated_groups_different():
    result = tukey_hsd(SEPARATED)
    expected = {frozenset(("low", "middle")), frozenset(("low", "high")), frozenset(("middle", "high"))}
    assert result.significant_pairs() == expected


def test_tukey_p_values_match_scipy():
    result = tukey_hsd(MUSSELS)
    reference = scipy_stats.tukey_hsd(*MUSSELS.values())
    names = list(MUSSELS)
    for test in result.tests:
        expected = reference.pvalue[names.index(test.first), names.index(test.second)]
        assert test.p_adjusted == pytest.approx(expected, rel=1e-6, abs=1e-12), (test.first, test.second)


def test_tukey_does_not_separate_two_identical_groups():
    result = tukey_hsd({"a": [1, 2, 3], "twin": [1, 2, 3], "far": [11, 12, 13]})
    twins = result.test("a", "twin")
    assert (twins.significant, twins.mean_difference, twins.p_adjusted) == (False, 0.0, pytest.approx(1.0))
    assert result.differ("a", "far") and result.differ("twin", "far")


def test_tukey_keeps_the_treatments_in_the_order_given():
    result = tukey_hsd({"z": [1, 2, 3], "a": [4, 5, 6], "m": [7, 8, 9]})
    expected = [("z", "a", 3.0), ("z", "m", 6.0), ("a", "m", 3.0)]
    assert [(t.first, t.second, round(t.mean_difference, 9)) for t in result.tests] == expected


def test_constant_treatments_that_differ_are_infinitely_significant():
    result = one_way_anova({"a": [2, 2, 2], "b": [3, 3, 3]})
    assert (result.f, result.p, result.significant) == (math.inf, 0.0, True)


def test_all_values_equal_is_not_significant():
    result = one_way_anova({"a": [2, 2, 2], "b": [2, 2, 2]})
    assert math.isnan(result.f) and not result.significant
    assert result.describe() == "F(1, 4) = undefined, p undefined"


@pytest.mark.parametrize(
    ("samples", "message"),
    [
        ({"a": [1, 2, 3]}, "at least two treatments"),
        ({"a": [1], "b": [2]}, "more runs than treatments"),
        ({"a": [1, 2], "b": []}, "no values for treatment 'b'"),
    ],
)
def test_too_little_data_is_refused(samples, message):
    with pytest.raises(ValueError, match=message):
        compare(samples)


# Homogeneous groups from hand-made Tukey outcomes: means, and the pairs that differ.


def test_nothing_differs_gives_one_group_sorted_worst_first():
    result = homogeneous_groups({"a": 3.0, "b": 1.0, "c": 2.0}, [])
    expected = HomogeneousGroups(("b", "c", "a"), (("b", "c", "a"),))
    assert result == expected


def test_everything_differs_gives_one_group_each():
    result = homogeneous_groups({"a": 1.0, "b": 2.0, "c": 3.0}, [("a", "b"), ("a", "c"), ("b", "c")])
    assert result.groups == (("a",), ("b",), ("c",))


def test_a_chain_of_likenesses_gives_overlapping_groups():
    # a ~ b, b ~ c, but a differs from c: Table 1's two overlapping overbars.
    result = homogeneous_groups({"a": 1.0, "b": 2.0, "c": 3.0}, [("c", "a")])
    assert result.groups == (("a", "b"), ("b", "c"))
    assert result.letters() == {"a": "a", "b": "ab", "c": "b"}


def test_groups_are_runs_of_consecutive_treatments_only():
    # a ~ c, but b (between them by mean) differs from both: no group holds a and c.
    result = homogeneous_groups({"a": 1.0, "b": 2.0, "c": 3.0}, [("a", "b"), ("b", "c")])
    assert result.groups == (("a",), ("b",), ("c",))
    assert not result.together("a", "c")


def test_groups_of_five_with_a_run_inside_another_are_kept_maximal():
    means = {"p": 1.0, "q": 2.0, "r": 3.0, "s": 4.0, "t": 5.0}
    different = [("p", "s"), ("p", "t"), ("q", "t")]
    result = homogeneous_groups(means, different)
    assert result.groups == (("p", "q", "r"), ("q", "r", "s"), ("r", "s", "t"))


def test_ties_keep_the_given_order():
    result = homogeneous_groups({"first": 1.0, "second": 1.0, "third": 0.5}, [])
    assert result.order == ("third", "first", "second")


def test_compare_groups_two_identical_treatments_apart_from_a_third():
    result = compare({"far": [11, 12, 13], "a": [1, 2, 3], "twin": [1, 2, 3]})
    assert result.groups.order == ("a", "twin", "far")
    assert result.groups.groups == (("a", "twin"), ("far",))


def test_summary_has_the_t_based_95_percent_interval():
    result = summarize("a", [1, 2, 3, 4])
    half = scipy_stats.t.ppf(0.975, 3) * np.std([1, 2, 3, 4], ddof=1) / 2
    assert (result.n, result.mean, result.ci_low, result.ci_high) == pytest.approx((4, 2.5, 2.5 - half, 2.5 + half))


def test_samples_at_picks_one_value_per_run_at_the_step():
    frame = pd.DataFrame(
        {"label": ["x", "x", "x", "x", "y", "y"], "step": [800, 1600, 800, 1600, 800, 1600], "m": [1, 2, 3, 4, 5, 6]}
    )
    result = {label: values.tolist() for label, values in samples_at(frame, "m", 1600).items()}
    assert result == {"x": [2.0, 4.0], "y": [6.0]}


def test_analyse_compares_within_each_level_of_the_first_of_two_factors():
    rows = []
    for occlusion in (0.0, 0.5):
        for removal in (0.0, 0.5):
            label = f"o={occlusion:g}, r={removal:g}"
            for replicate in range(3):
                value = 10 * removal + replicate if occlusion == 0 else 5 + replicate
                rows.append({"label": label, "step": 800, "o": occlusion, "r": removal, "m": value})
    manifest = {
        "name": "two",
        "metric": "m",
        "factors": [{"name": "o", "values": [0.0, 0.5]}, {"name": "r", "values": [0.0, 0.5]}],
        "treatments": [
            {"index": i, "label": f"o={o:g}, r={r:g}", "values": {"o": o, "r": r}}
            for i, (o, r) in enumerate([(0.0, 0.0), (0.0, 0.5), (0.5, 0.0), (0.5, 0.5)])
        ],
    }
    result = analyse(manifest, pd.DataFrame(rows))
    assert sorted(result.within) == [0.0, 0.5]
    assert result.within[0.0].tukey.differ("o=0, r=0", "o=0, r=0.5"), "means 1 and 6, sd 1"
    assert not result.within[0.5].tukey.differ("o=0.5, r=0", "o=0.5, r=0.5"), "the same values"
    assert result.label_of(0.5, 0.0) == "o=0.5, r=0"


# Beside the tests: calibration, first food, recovery from a strip removal.


def test_calibration_is_twelve_steps_times_robots_per_loop_iteration(tmp_path: Path):
    # The synthetic runs do 12 loop iterations per 800 steps and robot.
    directory = write_results(tmp_path / "v", "validation", [("robots", "robots", [1, 8])],
                              lambda values, replicate, step: 1, metric="pellets_delivered")
    result = calibration(analyse(*load_results(directory)))
    assert result == {"robots=1": 800.0, "robots=8": 800.0}


def test_first_food_counts_a_run_that_never_delivers_as_one_measurement_after_the_last(tmp_path: Path):
    # robots=1: replicates 0 and 1 deliver from step 1600, replicate 2 never (step 3200 + 800).
    directory = write_results(tmp_path / "v", "validation", [("robots", "robots", [1, 8])],
                              lambda values, replicate, step: int(step >= 1600 and (values["robots"] > 1 or replicate < 2)),
                              metric="pellets_delivered")
    result = first_food(analyse(*load_results(directory)))
    assert result == {"robots=1": (1600 + 1600 + 4000) / 3, "robots=8": 1600.0}


@pytest.mark.parametrize(
    ("manifest", "expected"),
    [
        ({"event_step": 6400}, (6400, "experiment.json event_step")),
        ({"treatments": [{"scenario": {"events": [{"kind": "strip_removal", "step": 9600, "width": 20.0}]}}]},
         (9600, "the treatments' scenarios in experiment.json")),
        ({"description": "at step 12,000 a strip is removed"}, (12000, "the experiment's description")),
        ({}, (12800, "D19 (not in experiment.json)")),
    ],
)
def test_event_step_comes_from_the_results_if_they_have_it(manifest, expected):
    assert event_step(manifest) == expected


def test_strip_recovery_finds_the_level_before_and_the_time_back_at_90_percent(tmp_path: Path):
    widths = [0.0, 20.0, 40.0, 60.0]
    directory = write_results(tmp_path / "s", "strip-removal", [("strip_width", "strip width", widths)],
                              strip_window, steps=38400, extra={"event_step": 12800})
    recoveries = strip_recovery(analyse(*load_results(directory)))
    assert (recoveries.step, recoveries.baseline) == (12800, 30.0)
    assert [s.recovered_at for s in recoveries.removed()] == [15200, 16000, 16800]
    assert [s.after for s in recoveries.removed()] == [29.0, 28.0, 27.0]


def test_strip_recovery_needs_measurements_after_the_removal(tmp_path: Path):
    directory = write_results(tmp_path / "s", "strip-removal", [("strip_width", "strip width", [0.0, 20.0])],
                              strip_window, steps=12800, extra={"event_step": 12800})
    with pytest.raises(ValueError, match="no measurements on both sides of the removal at step 12,800"):
        strip_recovery(analyse(*load_results(directory)))
