"""What the paper reports (SPEC.md section 6), as data, each finding with a check.

`PAPER` has one entry per experiment name (`validation`, `occlusion`, `removal`,
`reliability`, `strip-removal`). Each entry lists the paper's findings in its own words;
each finding has a `check` that takes our statistics (`beaconforage.stats.analyse`) and
returns a `Verdict`: whether we agree (True, False, or None when our results cannot decide
it, e.g. a treatment is missing) and what we found, in words. The thresholds that turn a
phrase like "close to total" into a test are written in each finding's `test`.

Example:
    >>> from beaconforage.paper import PAPER
    >>> PAPER["occlusion"].findings[0].claim
    '0%, 10% and 30% occlusion are not statistically significantly different from each other.'
    >>> # verdicts = PAPER["occlusion"].check(analyse(manifest, frame))
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple

import numpy as np
from scipy import stats as _scipy

from beaconforage.stats import (
    RECOVERED_SHARE,
    Comparison,
    ExperimentStats,
    StripRecoveries,
    StripRecovery,
    calibration,
    compare,
    first_food,
    strip_recovery,
)
from beaconforage.text import number, p_value, setting, share

__all__ = [
    "CALIBRATION_STEPS",
    "PAPER",
    "TABLE_1",
    "TABLE_1_EXPERIMENT",
    "Finding",
    "PaperExperiment",
    "Verdict",
]

CALIBRATION_STEPS = 800
"""The paper's steps for twelve loop iterations in the validation field (section 5.1)."""

_CALIBRATION_TOLERANCE = 0.2  # "approximately 800": within 20%
_PARALYZED = 0.1  # "paralyzed": under 10% of the best swarm's food
_CLOSE_TO_TOTAL = 0.8  # recovery "close to total": back to 80% of the pre-removal level
_LINEAR_R2 = 0.9  # "almost perfectly linearly": R^2 of a straight line at least 0.9
_FINAL_TUKEY = "Tukey HSD on the runs' final-hour means"


class Verdict(NamedTuple):
    """Our side of one finding.

    Attributes:
        agrees: True or False, or None when our results cannot decide the finding.
        ours: What we found, in words, with the numbers behind it.
    """

    agrees: bool | None
    ours: str


@dataclasses.dataclass(frozen=True)
class Finding:
    """One thing the paper reports, and how we test it.

    Attributes:
        claim: The paper's finding, in (close to) its words.
        test: The test we apply, with its thresholds.
        check: Our statistics -> `Verdict`.
    """

    claim: str
    test: str
    check: Callable[[ExperimentStats], Verdict]

    def verdict(self, stats: ExperimentStats) -> Verdict:
        """`check(stats)`, undecided instead of failing when a treatment is missing."""
        try:
            return self.check(stats)
        except (KeyError, ValueError) as error:  # _Undecidable, too little data for stats, a treatment missing
            reason = error.args[0] if error.args else error
            return Verdict(None, f"cannot decide: {reason}")


@dataclasses.dataclass(frozen=True)
class PaperExperiment:
    """One experiment of the paper and its reported findings.

    Attributes:
        name: The experiment name our experiment files use.
        figure: Where the paper shows it.
        section: The paper's section.
        words: The paper's summary of its result, quoted.
        findings: The findings, each with its check.
        note: What the comparison cannot cover, if anything.
    """

    name: str
    figure: str
    section: str
    words: str
    findings: tuple[Finding, ...]
    note: str = ""

    def check(self, stats: ExperimentStats) -> list[tuple[Finding, Verdict]]:
        """Every finding with our verdict on it."""
        return [(finding, finding.verdict(stats)) for finding in self.findings]


class _Undecidable(ValueError):
    """Our results cannot decide a finding; the message says why."""


# --- helpers -------------------------------------------------------------------------


def _pct(value: float) -> str:
    """A probability setting: `25%`."""
    return setting(value, percent=True)


def _labels(stats: ExperimentStats, values: Sequence[float]) -> list[str]:
    """The treatments of a one-factor experiment with these factor values, in order."""
    return [stats.label_of(value) for value in values]


def _pair_text(comparison: Comparison, first: str, second: str) -> str:
    test = comparison.tukey.test(first, second)
    mark = "significant" if test.significant else "not significant"
    return f"{first} vs {second}: {p_value(test.p_adjusted, 'p_adj')}, {mark}"


def _order_text(order: Sequence[str], means: Mapping[str, float], name: Callable[[str], str]) -> str:
    return " < ".join(f"{name(label)} ({number(means[label])})" for label in order)


# --- calibration ---------------------------------------------------------------------


def _check_calibration(stats: ExperimentStats) -> Verdict:
    values = calibration(stats)
    if not values:
        raise _Undecidable("no run with loop iterations")
    small = {label: value for label, value in values.items() if stats.levels[label][0] <= 8}
    if not small:
        raise _Undecidable("no swarm of 1 to 8 robots (the physical robots' sizes) in the results")
    low, high = CALIBRATION_STEPS * (1 - _CALIBRATION_TOLERANCE), CALIBRATION_STEPS * (1 + _CALIBRATION_TOLERANCE)
    inside = all(low <= value <= high for value in small.values())
    shown = ", ".join(f"{label}: {number(value)}" for label, value in values.items())
    return Verdict(inside, f"steps per twelve loop iterations: {shown}")


# --- validation ----------------------------------------------------------------------

_UP_TO_16 = (1, 2, 4, 8, 16)
_UP_TO_64 = (1, 2, 4, 8, 16, 32, 64)


def _validation_up_to_64(stats: ExperimentStats) -> Comparison:
    """The paper's own test: 1 to 64 robots (128 is "not shown")."""
    present = [n for n in _UP_TO_64 if _has(stats, n)]
    if len(present) < 2:
        raise _Undecidable("fewer than two of the swarm sizes 1 to 64 in the results")
    return stats.compare(_labels(stats, present))


def _has(stats: ExperimentStats, *values: float) -> bool:
    try:
        stats.label_of(*values)
    except KeyError:
        return False
    return True


def _check_more_robots(stats: ExperimentStats) -> Verdict:
    means = [stats.overall.mean(label) for label in _labels(stats, _UP_TO_16)]
    increasing = all(b > a for a, b in itertools.pairwise(means))
    ratios = [b / a if a > 0 else math.inf for a, b in itertools.pairwise(means)]
    sublinear = all(ratio < 2 for ratio in ratios)
    shown = ", ".join(f"{n}: {number(m)}" for n, m in zip(_UP_TO_16, means))
    gains = ", ".join(f"x{number(r)}" for r in ratios)
    return Verdict(
        increasing and sublinear,
        f"means {shown}; {'rising' if increasing else 'not rising'} at every doubling; "
        f"gain per doubling {gains} ({'all' if sublinear else 'not all'} under x2)",
    )


def _check_32_fewer(stats: ExperimentStats) -> Verdict:
    comparison = _validation_up_to_64(stats)
    sixteen, thirty_two = _labels(stats, (16, 32))
    fewer = comparison.mean(thirty_two) < comparison.mean(sixteen)
    return Verdict(
        fewer,
        f"32 robots {number(comparison.mean(thirty_two))} vs 16 robots {number(comparison.mean(sixteen))} "
        f"({_pair_text(comparison, sixteen, thirty_two)})",
    )


def _check_64_fewer(stats: ExperimentStats) -> Verdict:
    comparison = _validation_up_to_64(stats)
    thirty_two, sixty_four = _labels(stats, (32, 64))
    test = comparison.tukey.test(thirty_two, sixty_four)
    fewer = comparison.mean(sixty_four) < comparison.mean(thirty_two)
    return Verdict(
        fewer and test.significant,
        f"64 robots {number(comparison.mean(sixty_four))} vs 32 robots {number(comparison.mean(thirty_two))} "
        f"({_pair_text(comparison, thirty_two, sixty_four)})",
    )


def _check_all_differ(stats: ExperimentStats) -> Verdict:
    comparison = _validation_up_to_64(stats)
    alike = [t for t in comparison.tukey.tests if not t.significant]
    sizes = ", ".join(comparison.labels)
    if not alike:
        return Verdict(True, f"all {len(comparison.tukey.tests)} pairs of {sizes} differ significantly")
    shown = "; ".join(f"{t.first} vs {t.second} ({p_value(t.p_adjusted, 'p_adj')})" for t in alike)
    return Verdict(False, f"{len(alike)} of {len(comparison.tukey.tests)} pairs do not differ significantly: {shown}")


def _check_paralyzed(stats: ExperimentStats) -> Verdict:
    if not _has(stats, 128):
        raise _Undecidable("no 128-robot treatment in the results")
    means = stats.overall.means()
    food = means[stats.label_of(128)]
    best = max(means.values())
    if best <= 0:
        raise _Undecidable("no swarm size delivered any food")
    text = f"128 robots {number(food)} pellets, {share(food / best)} of the best swarm's {number(best)}"
    return Verdict(food <= _PARALYZED * best, text)


def _check_slow_start(stats: ExperimentStats) -> Verdict:
    firsts = first_food(stats)
    labels = _labels(stats, (16, 32, 64))
    times = [firsts[label] for label in labels]
    slower = times[0] < times[1] < times[2]
    shown = ", ".join(f"{n} robots step {number(t)}" for n, t in zip((16, 32, 64), times))
    return Verdict(slower, f"mean first measurement with food delivered: {shown}")


# --- occlusion -----------------------------------------------------------------------

_OCCLUSION = (0.0, 0.1, 0.3, 0.7, 0.9, 1.0)
_LOW_OCCLUSION = (0.0, 0.1, 0.3)


def _check_low_occlusion_alike(stats: ExperimentStats) -> Verdict:
    labels = _labels(stats, _LOW_OCCLUSION)
    tests = [stats.overall.tukey.test(a, b) for a, b in itertools.combinations(labels, 2)]
    alike = all(not t.significant for t in tests)
    shown = "; ".join(_pair_text(stats.overall, t.first, t.second) for t in tests)
    return Verdict(alike, shown)


def _others_differ(stats: ExperimentStats, others: list[tuple[str, str]]) -> Verdict:
    """Do all these pairs differ significantly (Tukey)?"""
    alike = [(a, b) for a, b in others if not stats.overall.tukey.differ(a, b)]
    if not alike:
        return Verdict(True, f"all {len(others)} other pairs differ significantly")
    shown = "; ".join(_pair_text(stats.overall, a, b) for a, b in alike)
    return Verdict(False, f"{len(alike)} of {len(others)} other pairs do not: {shown}")


def _check_other_occlusion_differ(stats: ExperimentStats) -> Verdict:
    low = set(_labels(stats, _LOW_OCCLUSION))
    labels = _labels(stats, _OCCLUSION)
    return _others_differ(
        stats, [(a, b) for a, b in itertools.combinations(labels, 2) if not (a in low and b in low)]
    )


def _check_occlusion_falls(stats: ExperimentStats) -> Verdict:
    labels = _labels(stats, _OCCLUSION)
    means = stats.overall.means()
    falling = all(means[b] < means[a] for a, b in itertools.pairwise(labels[2:]))
    small_loss = means[labels[2]] / means[labels[0]] if means[labels[0]] > 0 else math.nan
    shown = ", ".join(f"{_pct(v)}: {number(means[label])}" for v, label in zip(_OCCLUSION, labels))
    return Verdict(
        falling,
        f"means {shown}; 30% keeps {share(small_loss)} of 0%; "
        f"{'falling' if falling else 'not falling'} at every step from 30% on",
    )


# --- removal and optimization (Table 1) ----------------------------------------------

_REMOVAL = (0.0, 0.25, 0.5)
TABLE_1: dict[float, tuple[float, float, float]] = {
    0.0: (0.0, 0.25, 0.5),
    0.1: (0.5, 0.25, 0.0),
    0.3: (0.5, 0.25, 0.0),
    0.7: (0.5, 0.0, 0.25),
    0.9: (0.0, 0.25, 0.5),
    1.0: (0.0, 0.25, 0.5),
}
"""Table 1: P_occlude -> P_remove = P_optimize settings sorted worst to best."""

TABLE_1_EXPERIMENT = "removal"
"""The experiment Table 1 sorts; other two-factor experiments have no paper row to meet."""


def _within(stats: ExperimentStats, occlusion: float) -> Comparison:
    for level, comparison in stats.within.items():
        if math.isclose(level, occlusion, abs_tol=1e-9):
            return comparison
    raise _Undecidable(f"no removal settings at {_pct(occlusion)} occlusion in the results")


def _removal_label(stats: ExperimentStats, occlusion: float, removal: float) -> str:
    return stats.label_of(occlusion, removal)


def _ordering_check(occlusion: float) -> Callable[[ExperimentStats], Verdict]:
    expected = TABLE_1[occlusion]

    def check(stats: ExperimentStats) -> Verdict:
        comparison = _within(stats, occlusion)
        label = {r: _removal_label(stats, occlusion, r) for r in _REMOVAL}
        removal = {text: r for r, text in label.items()}
        ours = tuple(removal[text] for text in comparison.groups.order)
        means = comparison.means()
        groups = " ".join(
            "{" + ", ".join(_pct(removal[text]) for text in group) + "}" for group in comparison.groups.groups
        )
        text = (
            f"{_order_text(comparison.groups.order, means, lambda text: _pct(removal[text]))}; "
            f"not told apart: {groups}; {comparison.anova.describe()}"
        )
        if ours == expected:
            return Verdict(True, text)
        # Pairs the paper puts one way round and our means the other.
        swapped = [
            (worse, better) for worse, better in itertools.combinations(expected, 2)
            if means[label[worse]] > means[label[better]]
        ]
        if not swapped:  # the orders differ only where our means tie
            tied = [
                (a, b) for a, b in itertools.combinations(expected, 2) if means[label[a]] == means[label[b]]
            ]
            shown = ", ".join(f"{_pct(a)} and {_pct(b)}" for a, b in tied)
            return Verdict(None, f"{text}; equal means ({shown}) cannot be ordered")
        significant = [(a, b) for a, b in swapped if comparison.tukey.differ(label[a], label[b])]
        shown = ", ".join(f"{_pct(a)} above {_pct(b)}" for a, b in (significant or swapped))
        if significant:
            return Verdict(False, f"{text}; significantly the other way round: {shown}")
        return Verdict(None, f"{text}; the order differs ({shown}) but not significantly")

    return check


def _check_removal_helps_without_occlusion(stats: ExperimentStats) -> Verdict:
    comparison = _within(stats, 0.0)
    base, quarter, half = (_removal_label(stats, 0.0, r) for r in _REMOVAL)
    better = all(
        comparison.mean(x) > comparison.mean(base) and comparison.tukey.differ(base, x) for x in (quarter, half)
    )
    parts = []
    for name, x in (("25%", quarter), ("50%", half)):
        test = comparison.tukey.test(base, x)
        parts.append(
            f"{name} {number(comparison.mean(x))} vs 0% {number(comparison.mean(base))} "
            f"({p_value(test.p_adjusted, 'p_adj')}, {'significant' if test.significant else 'not significant'})"
        )
    return Verdict(better, "; ".join(parts))


def _check_removal_helps_when_occluded(stats: ExperimentStats) -> Verdict:
    parts, agree = [], True
    for occlusion in (0.9, 1.0):
        comparison = _within(stats, occlusion)
        labels = [_removal_label(stats, occlusion, r) for r in _REMOVAL]
        means = [comparison.mean(label) for label in labels]
        rising = means[0] < means[1] < means[2]
        test = comparison.tukey.test(labels[0], labels[2])
        agree = agree and rising and test.significant
        parts.append(
            f"{_pct(occlusion)} occlusion: means {', '.join(number(m) for m in means)} for removal 0, 25, 50% "
            f"({'rising' if rising else 'not rising'}), 0% vs 50% {p_value(test.p_adjusted, 'p_adj')} "
            f"({'significant' if test.significant else 'not significant'})"
        )
    return Verdict(agree, "; ".join(parts))


# --- reliability ---------------------------------------------------------------------


def _check_95_alike(stats: ExperimentStats) -> Verdict:
    full, ninety_five = stats.label_of(0.0), stats.label_of(0.05)
    test = stats.overall.tukey.test(full, ninety_five)
    return Verdict(not test.significant, _pair_text(stats.overall, full, ninety_five))


def _check_other_reliability_differ(stats: ExperimentStats) -> Verdict:
    labels = list(stats.levels)
    if len(labels) < 3:
        raise _Undecidable("fewer than three reliability levels in the results")
    pair = {stats.label_of(0.0), stats.label_of(0.05)}
    return _others_differ(stats, [(a, b) for a, b in itertools.combinations(labels, 2) if {a, b} != pair])


def _check_linear(stats: ExperimentStats) -> Verdict:
    labels = list(stats.levels)
    if len(labels) < 3:
        raise _Undecidable("fewer than three reliability levels: a line through two points says nothing")
    reliability = np.array([1.0 - stats.levels[label][0] for label in labels])
    means = np.array([stats.overall.mean(label) for label in labels])
    fit = _scipy.linregress(reliability, means)
    per_run = stats.samples()
    x = np.concatenate([np.full(len(per_run[label]), 1.0 - stats.levels[label][0]) for label in labels])
    y = np.concatenate([per_run[label] for label in labels])
    run_fit = _scipy.linregress(x, y)
    agrees = bool(fit.slope > 0 and fit.rvalue**2 >= _LINEAR_R2)
    return Verdict(
        agrees,
        f"treatment means on reliability: slope {number(fit.slope / 100)} pellets per percentage point, "
        f"R^2 = {number(fit.rvalue**2)}; over single runs R^2 = {number(run_fit.rvalue**2)}",
    )


# --- strip removal -------------------------------------------------------------------


def _removed_strips(stats: ExperimentStats) -> tuple[StripRecoveries, list[StripRecovery]]:
    recoveries = strip_recovery(stats)
    removed = recoveries.removed()
    if len(removed) < 2:
        raise _Undecidable("fewer than two strip widths above 0 in the results")
    if recoveries.baseline <= 0:
        raise _Undecidable(f"no food delivered just before the removal at step {recoveries.step:,}")
    return recoveries, removed


def _check_close_to_total(stats: ExperimentStats) -> Verdict:
    recoveries, removed = _removed_strips(stats)
    close = all(recoveries.ratio(s) >= _CLOSE_TO_TOTAL for s in removed)
    text = (
        f"final hour as a share of the level before the removal at step {recoveries.step:,} "
        f"({number(recoveries.baseline)}, all widths pooled; step from {recoveries.source}), by width: "
        + ", ".join(f"{setting(s.width)}: {share(recoveries.ratio(s))}" for s in removed)
    )
    control = next((s for s in recoveries.strips if s.width == 0), None)
    if control is not None and control.after > 0:
        shares = ", ".join(f"{setting(s.width)}: {share(s.after / control.after)}" for s in removed)
        text += f"; as a share of the control's final hour: {shares}"
    return Verdict(close, text)


def _check_slower_wider(stats: ExperimentStats) -> Verdict:
    _, removed = _removed_strips(stats)
    times = [math.inf if s.recovered_at is None else s.recovered_at for s in removed]
    slower = all(b >= a for a, b in itertools.pairwise(times))
    shown = ", ".join(
        f"{setting(s.width)}: " + ("never" if s.recovered_at is None else f"step {s.recovered_at:,}") for s in removed
    )
    return Verdict(slower, f"mean back at {_pct(RECOVERED_SHARE)} of the level before the removal, by width: {shown}")


def _check_lower_wider(stats: ExperimentStats) -> Verdict:
    _, removed = _removed_strips(stats)
    text = "final hour's level by width: " + ", ".join(f"{setting(s.width)}: {number(s.after)}" for s in removed)
    swapped = [(narrow, wide) for narrow, wide in itertools.combinations(removed, 2) if wide.after > narrow.after]
    if not swapped:
        return Verdict(True, f"{text}; never higher for a wider strip")
    tukey = compare({s.label: s.final_runs for s in removed}, stats.alpha).tukey
    significant = [(a, b) for a, b in swapped if tukey.differ(a.label, b.label)]
    shown = ", ".join(f"{setting(b.width)} above {setting(a.width)}" for a, b in (significant or swapped))
    if significant:
        return Verdict(False, f"{text}; a wider strip significantly higher: {shown} ({_FINAL_TUKEY})")
    return Verdict(None, f"{text}; higher for a wider strip ({shown}) but not significantly ({_FINAL_TUKEY})")


# --- the table -----------------------------------------------------------------------

PAPER: dict[str, PaperExperiment] = {
    "validation": PaperExperiment(
        name="validation",
        figure="Figure 3",
        section="5.1",
        words=(
            "The speedup was nearly the same as for the (1-8) physical robots, and continued until "
            "16 robots. At this point crowding began to take its toll, causing performance to drop "
            "with 32 robots, then significantly drop with 64 (these also had increasingly slow "
            "start-up times). With 128 robots (not shown), the swarm was paralyzed. [...] All "
            "differences are statistically significant."
        ),
        findings=(
            Finding(
                "More robots, more food, sub-linearly, up to 16 robots.",
                "means at 60 min rise at every doubling from 1 to 16 robots, each by less than x2",
                _check_more_robots,
            ),
            Finding(
                "Performance drops with 32 robots.",
                "mean(32) < mean(16) at 60 min; Tukey 16 vs 32 (among 1-64 robots) reported",
                _check_32_fewer,
            ),
            Finding(
                "Performance drops significantly with 64 robots.",
                "mean(64) < mean(32) and Tukey 32 vs 64 significant (among 1-64 robots)",
                _check_64_fewer,
            ),
            Finding(
                "All differences (1 to 64 robots) are statistically significant.",
                "every Tukey pair among 1, 2, 4, 8, 16, 32, 64 robots significant at 60 min",
                _check_all_differ,
            ),
            Finding(
                "32 and 64 robots have increasingly slow start-up times.",
                "mean over runs of the first measurement with food delivered rises from 16 to 32 to 64 "
                "robots (a run without food counts as one measurement after the end)",
                _check_slow_start,
            ),
            Finding(
                "With 128 robots the swarm is paralyzed.",
                f"mean(128) at most {_pct(_PARALYZED)} of the best swarm size's mean",
                _check_paralyzed,
            ),
            Finding(
                "Twelve loop iterations take about 800 steps (15 minutes of robot time).",
                "12 x step x robots_released / loop_iterations at 60 min, mean over runs, within "
                f"{_pct(_CALIBRATION_TOLERANCE)} of 800 for 1 to 8 robots (the paper names no swarm size)",
                _check_calibration,
            ),
        ),
        note=(
            "The paper's slow start of 8 robots is an observation on the physical robots (Figure 2), "
            "not on the simulation, and is not checked."
        ),
    ),
    "occlusion": PaperExperiment(
        name="occlusion",
        figure="Figure 4",
        section="6.1",
        words=(
            "An ANOVA of the sample at hour 12 indicates that the 0%, 10%, and 30% occlusion amounts "
            "are not statistically significantly different: but all other amounts are. [...] small "
            "amounts of occlusion are not particularly detrimental: but the effect quickly grows with "
            "more occlusion."
        ),
        findings=(
            Finding(
                "0%, 10% and 30% occlusion are not statistically significantly different from each other.",
                "Tukey pairs among P_occlude 0, 0.1, 0.3 all not significant at hour 12",
                _check_low_occlusion_alike,
            ),
            Finding(
                "All other pairs of occlusion levels are significantly different.",
                "every other Tukey pair of the six levels significant at hour 12",
                _check_other_occlusion_differ,
            ),
            Finding(
                "Small amounts of occlusion are not particularly detrimental, but the effect quickly grows.",
                "means at hour 12 fall at every step 30% -> 70% -> 90% -> 100%",
                _check_occlusion_falls,
            ),
        ),
    ),
    "removal": PaperExperiment(
        name="removal",
        figure="Figure 5, Table 1",
        section="6.1",
        words=(
            "With 0% occlusion, turning on removal and optimization at either level significantly "
            "increased its performance over the basic experiment. [...] As occlusion increased (10% "
            "and 30%), increasing removal and optimization worsened performance. [...] at high "
            "levels of occlusion (90% and 100%), increasing removal and optimization once again "
            "significantly improved performance."
        ),
        findings=(
            *(
                Finding(
                    f"Table 1, {_pct(occlusion)} occlusion, worst to best: "
                    + " < ".join(_pct(r) for r in order) + " removal and optimization.",
                    f"our means at hour 12 in the same order; if not, disagree only where Tukey HSD (among the "
                    f"three settings at {_pct(occlusion)} occlusion) finds a swapped pair significant, else undecided",
                    _ordering_check(occlusion),
                )
                for occlusion, order in TABLE_1.items()
            ),
            Finding(
                "At 0% occlusion removal and optimization at either level significantly improve performance.",
                "Tukey 0% vs 25% and 0% vs 50% removal significant and higher, at 0% occlusion",
                _check_removal_helps_without_occlusion,
            ),
            Finding(
                "At 90% and 100% occlusion more removal and optimization significantly improves performance.",
                "means rise 0% < 25% < 50% removal and Tukey 0% vs 50% significant, at both levels",
                _check_removal_helps_when_occluded,
            ),
        ),
        note=(
            "Table 1's overbars (which settings do not differ) did not survive the paper's text "
            "extraction, so only the orderings and the significance claims of the text are checked. "
            "We test each occlusion level on its own (ANOVA and Tukey HSD among its three settings); "
            "the paper does not say whether its Tukey test ran per row or over all 18 treatments."
        ),
    ),
    "reliability": PaperExperiment(
        name="reliability",
        figure="Figure 6",
        section="6.2",
        words=(
            "The differences between 100% and 95% reliability are not statistically significant, but "
            "all other differences are. The percentage of reliability almost perfectly linearly "
            "correlates with performance."
        ),
        findings=(
            Finding(
                "100% and 95% reliability are not significantly different.",
                "Tukey P_unreliable 0 vs 0.05 not significant at hour 12",
                _check_95_alike,
            ),
            Finding(
                "All other pairs of reliability levels are significantly different.",
                "every other Tukey pair significant at hour 12",
                _check_other_reliability_differ,
            ),
            Finding(
                "Performance is almost perfectly linear in reliability.",
                "least-squares line of treatment means on reliability (1 - P_unreliable): "
                f"slope > 0, R^2 >= {_LINEAR_R2}",
                _check_linear,
            ),
        ),
        note="The paper does not list its reliability levels; ours are D18's (100, 95, 90, 75, 50%).",
    ),
    "strip-removal": PaperExperiment(
        name="strip-removal",
        figure="Figure 7",
        section="6.3",
        words=(
            "the robots were clearly capable of recovering from catastrophic beacon failure. "
            "Recovery was not total, but it was close. As expected, the rate and degree of recovery "
            "was largely related to the number of beacons removed."
        ),
        findings=(
            Finding(
                "Recovery is close to total (but not total).",
                f"for every width > 0 the final hour's mean is at least {_pct(_CLOSE_TO_TOTAL)} of the "
                "window just before the removal (all widths pooled: they are the same runs until then)",
                _check_close_to_total,
            ),
            Finding(
                "The wider the strip, the slower the recovery.",
                f"first measurement with the mean back at {_pct(RECOVERED_SHARE)} of the pre-removal level "
                "is no earlier for a wider strip (never counts as latest; 800-step resolution)",
                _check_slower_wider,
            ),
            Finding(
                "The wider the strip, the lower the recovery.",
                "final hour's mean never higher for a wider strip (widths > 0); if it is, disagree only "
                "where Tukey HSD on the runs' final-hour means finds that significant, else undecided",
                _check_lower_wider,
            ),
        ),
        note="The removal happens at step 12,800 (D19) unless the results say otherwise.",
    ),
}
