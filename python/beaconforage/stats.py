"""The paper's statistics: one-way ANOVA at p = 0.05, Tukey's HSD, homogeneous groups.

The paper tests every experiment "using an ANOVA at p = 0.05 with a Tukey post-hoc test"
at the last measurement. `compare` does both for one metric at one measurement time and
adds the homogeneous groups of Table 1: the treatments sorted by mean (worst first) and
the maximal runs of consecutive treatments, in that order, that Tukey's test does not tell
apart (the paper's overbars). `analyse` does it for a whole results directory. Beside the
tests, the report shows what the paper measured in other ways: the steps per twelve loop
iterations (`calibration`), when food first arrives (`first_food`) and how the swarm
recovers from a strip removal (`strip_recovery`).

Example:
    >>> from beaconforage.stats import compare
    >>> result = compare({"a": [1, 2, 3], "b": [4, 5, 6], "c": [7, 8, 9]})
    >>> result.anova.describe()
    'F(2, 6) = 27, p = 0.001'
    >>> result.groups.groups
    (('a',), ('b',), ('c',))
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from collections.abc import Collection, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats as _scipy

from beaconforage.text import number, p_value, setting

__all__ = [
    "ALPHA",
    "EVENT_STEP",
    "RECOVERED_SHARE",
    "Anova",
    "Comparison",
    "ExperimentStats",
    "FactorInfo",
    "GroupSummary",
    "HomogeneousGroups",
    "PairTest",
    "StripRecoveries",
    "StripRecovery",
    "Tukey",
    "analyse",
    "calibration",
    "compare",
    "event_step",
    "first_food",
    "homogeneous_groups",
    "one_way_anova",
    "samples_at",
    "strip_recovery",
    "summarize",
    "tukey_hsd",
]

ALPHA = 0.05
"""The paper's significance level (section 5)."""


@dataclasses.dataclass(frozen=True)
class GroupSummary:
    """One treatment's sample at one measurement time.

    Attributes:
        label: The treatment.
        n: Number of runs.
        mean: Mean over runs.
        sd: Sample standard deviation (ddof 1); NaN with fewer than two runs.
        ci_low: Lower end of the t-based 95% confidence interval of the mean
            (mean - t(0.975, n - 1) * sd / sqrt(n)); NaN with fewer than two runs.
        ci_high: Upper end of that interval.
    """

    label: str
    n: int
    mean: float
    sd: float
    ci_low: float
    ci_high: float


def summarize(label: str, values: ArrayLike, confidence: float = 0.95) -> GroupSummary:
    """Mean, standard deviation and t-based confidence interval of one sample.

    Example:
        >>> summarize("a", [1, 2, 3]).mean
        2.0
    """
    data = np.asarray(values, dtype=float)
    n = int(data.size)
    if n == 0:
        return GroupSummary(label, 0, math.nan, math.nan, math.nan, math.nan)
    mean = float(data.mean())
    if n < 2:
        return GroupSummary(label, n, mean, math.nan, math.nan, math.nan)
    sd = float(data.std(ddof=1))
    half = float(_scipy.t.ppf(0.5 + confidence / 2, n - 1)) * sd / math.sqrt(n)
    return GroupSummary(label, n, mean, sd, mean - half, mean + half)


MEDIUM_EFFECT = 0.25
"""Cohen's f of a medium effect, the size the report gives each ANOVA's power for."""


@dataclasses.dataclass(frozen=True)
class Anova:
    """A one-way analysis of variance across treatments.

    Attributes:
        f: The F statistic; infinite when every treatment is constant but they differ,
            NaN when every value is the same.
        df_between: Treatments - 1.
        df_within: Runs - treatments.
        p: The p-value (NaN when `f` is NaN).
        alpha: The significance level the test is read at.
    """

    f: float
    df_between: int
    df_within: int
    p: float
    alpha: float = ALPHA

    @property
    def significant(self) -> bool:
        """Whether the treatment means differ at `alpha` (False when undefined)."""
        return bool(self.p < self.alpha)

    def power(self, effect: float = MEDIUM_EFFECT) -> float:
        """The chance this test finds an effect of Cohen's f = `effect` (0.25 is medium),
        at `alpha`, with these treatments and runs (statsmodels' FTestAnovaPower)."""
        from statsmodels.stats.power import FTestAnovaPower

        groups = self.df_between + 1
        runs = self.df_within + groups
        if self.df_between < 1 or self.df_within < 1:
            return math.nan
        return float(FTestAnovaPower().power(effect_size=effect, nobs=runs, alpha=self.alpha, k_groups=groups))

    def describe(self) -> str:
        """`F(5, 594) = 12.3, p < 0.001`, as a paper writes it."""
        return f"F({self.df_between}, {self.df_within}) = {number(self.f)}, {p_value(self.p)}"


def one_way_anova(samples: Mapping[str, ArrayLike], alpha: float = ALPHA) -> Anova:
    """One-way ANOVA of the samples (`scipy.stats.f_oneway`).

    Args:
        samples: Treatment label to its values (one per run).
        alpha: Significance level.

    Raises:
        ValueError: With fewer than two treatments or no residual degrees of freedom
            (every treatment a single run).

    Example:
        >>> one_way_anova({"a": [1, 2, 3], "b": [4, 5, 6], "c": [7, 8, 9]}).f
        27.0
    """
    groups = _check_samples(samples)
    with warnings.catch_warnings():  # constant groups: scipy warns and returns inf or nan
        warnings.simplefilter("ignore")
        result = _scipy.f_oneway(*groups.values())
    total = sum(len(values) for values in groups.values())
    return Anova(
        f=float(result.statistic),
        df_between=len(groups) - 1,
        df_within=total - len(groups),
        p=float(result.pvalue),
        alpha=alpha,
    )


@dataclasses.dataclass(frozen=True)
class PairTest:
    """Tukey's test of one pair of treatments.

    Attributes:
        first: One treatment.
        second: The other.
        mean_difference: mean(second) - mean(first).
        p_adjusted: Tukey's family-wise adjusted p-value (NaN when both treatments and
            every other are constant and equal: nothing to test).
        low: Lower end of the simultaneous confidence interval of the difference.
        high: Upper end.
        significant: Whether the pair differs at the family-wise `alpha`.
    """

    first: str
    second: str
    mean_difference: float
    p_adjusted: float
    low: float
    high: float
    significant: bool


@dataclasses.dataclass(frozen=True)
class Tukey:
    """Tukey's honestly significant difference test of every pair of treatments.

    Attributes:
        alpha: The family-wise significance level.
        tests: One test per unordered pair, in the order of the treatments given.
    """

    alpha: float
    tests: tuple[PairTest, ...]

    def test(self, first: str, second: str) -> PairTest:
        """The test of one pair, in either order (the difference keeps the stored sign).

        Raises:
            KeyError: If the pair was not tested.
        """
        for test in self.tests:
            if {test.first, test.second} == {first, second}:
                return test
        raise KeyError(f"no Tukey test of {first!r} and {second!r}")

    def differ(self, first: str, second: str) -> bool:
        """Whether two treatments differ significantly."""
        return self.test(first, second).significant

    def significant_pairs(self) -> frozenset[frozenset[str]]:
        """Every pair that differs significantly, as two-element sets."""
        return frozenset(frozenset((t.first, t.second)) for t in self.tests if t.significant)


def tukey_hsd(samples: Mapping[str, ArrayLike], alpha: float = ALPHA) -> Tukey:
    """Tukey's HSD of every pair (`statsmodels.stats.multicomp.pairwise_tukeyhsd`;
    Tukey-Kramer when the treatments have different numbers of runs).

    Raises:
        ValueError: As `one_way_anova`.

    Example:
        >>> tukey_hsd({"a": [1, 2, 3], "b": [4, 5, 6], "c": [7, 8, 9]}).differ("a", "b")
        True
    """
    from statsmodels.stats.multicomp import pairwise_tukeyhsd  # slow to import

    groups = _check_samples(samples)
    labels = list(groups)
    # Integer codes keep the treatments in our order (statsmodels sorts its group names).
    endog = np.concatenate([groups[label] for label in labels])
    codes = np.concatenate([np.full(len(groups[label]), i) for i, label in enumerate(labels)])
    with warnings.catch_warnings():  # zero variance everywhere: division by zero
        warnings.simplefilter("ignore")
        result = pairwise_tukeyhsd(endog, codes, alpha=alpha)
    tests = tuple(
        PairTest(
            first=labels[int(first)],
            second=labels[int(second)],
            mean_difference=float(difference),
            p_adjusted=float(p),
            low=float(low),
            high=float(high),
            significant=bool(reject),
        )
        for first, second, difference, p, (low, high), reject in zip(
            result.group_c, result.group_t, result.meandiffs, result.pvalues,
            result.confint, result.reject,
        )
    )
    return Tukey(alpha, tests)


@dataclasses.dataclass(frozen=True)
class HomogeneousGroups:
    """Treatments sorted by mean and the sets of them that do not differ (Table 1).

    Attributes:
        order: The treatments, lowest mean (worst) first; ties keep the given order.
        groups: Maximal runs of consecutive treatments in `order` whose every pair is
            non-significant, left to right. A treatment that differs from both
            neighbours is a group of its own; every treatment is in at least one group.
    """

    order: tuple[str, ...]
    groups: tuple[tuple[str, ...], ...]

    def letters(self) -> dict[str, str]:
        """The compact letter display: group k gets the k-th letter, each treatment the
        letters of its groups, so treatments sharing a letter do not differ.

        Example:
            >>> HomogeneousGroups(("a", "b", "c"), (("a", "b"), ("b", "c"))).letters()
            {'a': 'a', 'b': 'ab', 'c': 'b'}
        """
        return {
            label: "".join(_letter(k) for k, group in enumerate(self.groups) if label in group)
            for label in self.order
        }

    def together(self, first: str, second: str) -> bool:
        """Whether two treatments share a group."""
        return any(first in group and second in group for group in self.groups)


def homogeneous_groups(
    means: Mapping[str, float], different: Collection[Collection[str]]
) -> HomogeneousGroups:
    """Sort treatments by mean and group the consecutive ones that do not differ.

    Args:
        means: Treatment label to its mean.
        different: The pairs that differ significantly (any two-element collections,
            e.g. `Tukey.significant_pairs()`); every other pair does not.

    Example:
        >>> homogeneous_groups({"x": 3.0, "y": 1.0, "z": 2.0}, [("x", "y")]).groups
        (('y', 'z'), ('z', 'x'))
    """
    order = tuple(sorted(means, key=lambda label: means[label]))  # stable for ties
    split = {frozenset(pair) for pair in different}
    runs: list[tuple[str, ...]] = []
    end = -1
    for start in range(len(order)):
        stop = max(start, end)
        # Treatments start..stop are known to be mutually alike (a run from an earlier
        # start reaching stop); extend while the next one is alike to all of them.
        while stop + 1 < len(order) and all(
            frozenset((order[k], order[stop + 1])) not in split for k in range(start, stop + 1)
        ):
            stop += 1
        if stop > end:  # otherwise this run lies inside the previous one
            runs.append(order[start : stop + 1])
            end = stop
    return HomogeneousGroups(order, tuple(runs))


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Everything the paper reports about one metric at one measurement time.

    Attributes:
        summaries: One per treatment, in the order given.
        anova: The one-way ANOVA.
        tukey: Tukey's HSD of every pair.
        groups: The homogeneous groups from `tukey`.
    """

    summaries: tuple[GroupSummary, ...]
    anova: Anova
    tukey: Tukey
    groups: HomogeneousGroups

    @property
    def labels(self) -> tuple[str, ...]:
        """The treatments, in the order given."""
        return tuple(summary.label for summary in self.summaries)

    def summary(self, label: str) -> GroupSummary:
        """One treatment's summary.

        Raises:
            KeyError: For an unknown label.
        """
        for summary in self.summaries:
            if summary.label == label:
                return summary
        raise KeyError(label)

    def mean(self, label: str) -> float:
        """One treatment's mean."""
        return self.summary(label).mean

    def means(self) -> dict[str, float]:
        """Every treatment's mean."""
        return {summary.label: summary.mean for summary in self.summaries}


def compare(samples: Mapping[str, ArrayLike], alpha: float = ALPHA) -> Comparison:
    """ANOVA, Tukey's HSD and homogeneous groups of the samples.

    Args:
        samples: Treatment label to its values (one per run), in display order.
        alpha: Significance level of both tests.

    Raises:
        ValueError: As `one_way_anova`.
    """
    groups = _check_samples(samples)
    summaries = tuple(summarize(label, values) for label, values in groups.items())
    tukey = tukey_hsd(groups, alpha)
    means = {summary.label: summary.mean for summary in summaries}
    return Comparison(
        summaries=summaries,
        anova=one_way_anova(groups, alpha),
        tukey=tukey,
        groups=homogeneous_groups(means, tukey.significant_pairs()),
    )


def samples_at(
    frame: pd.DataFrame,
    metric: str,
    step: int,
    labels: Iterable[str] | None = None,
    by: str = "label",
) -> dict[str, np.ndarray]:
    """One sample per treatment: `metric` at measurement `step`, one value per run.

    Args:
        frame: Tidy results (`beaconforage.results.load_results`).
        metric: A measurement column.
        step: The measurement time.
        labels: The treatments, in order (default: as they appear in `frame`);
            treatments without rows at `step` are left out.
        by: The column naming the treatment.
    """
    rows = frame[frame["step"] == step]
    grouped = {label: group[metric].to_numpy(dtype=float) for label, group in rows.groupby(by, sort=False)}
    order = list(labels) if labels is not None else list(frame[by].drop_duplicates())
    return {label: grouped[label] for label in order if label in grouped}


@dataclasses.dataclass(frozen=True)
class FactorInfo:
    """One factor of an experiment, from `experiment.json`.

    Attributes:
        name: Its column in the results.
        label: How reports name it.
        values: Its levels, in the manifest's order.
    """

    name: str
    label: str
    values: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class ExperimentStats:
    """An experiment's statistics at its last measurement, and the data behind them.

    Attributes:
        name: The experiment (`occlusion`).
        metric: The measurement the paper tests.
        step: The last measurement time, where the tests are made.
        alpha: The significance level.
        factors: The experiment's factors, in order.
        levels: Treatment label to its factor values (in factor order), for every
            treatment with runs, in treatment order.
        overall: The comparison of every treatment.
        within: For two-factor experiments (Table 1): one comparison per level of the
            first factor, of the treatments at that level; empty otherwise.
        frame: The tidy results.
        manifest: The experiment.json.
    """

    name: str
    metric: str
    step: int
    alpha: float
    factors: tuple[FactorInfo, ...]
    levels: dict[str, tuple[float, ...]]
    overall: Comparison
    within: dict[float, Comparison]
    frame: pd.DataFrame
    manifest: Mapping[str, Any]

    def label_of(self, *values: float) -> str:
        """The treatment whose factor values are `values` (compared to 1e-9).

        Raises:
            KeyError: If no treatment with runs has those values.
        """
        for label, levels in self.levels.items():
            if len(levels) == len(values) and all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(levels, values)):
                return label
        shown = ", ".join(f"{f.name}={setting(v)}" for f, v in zip(self.factors, values))
        raise KeyError(f"no treatment with {shown} in the results")

    def samples(self, step: int | None = None, labels: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """The metric per treatment at `step` (default: the last measurement)."""
        chosen = self.levels if labels is None else labels
        return samples_at(self.frame, self.metric, self.step if step is None else step, chosen)

    def compare(self, labels: Sequence[str], step: int | None = None) -> Comparison:
        """ANOVA and Tukey's HSD of some of the treatments only (e.g. the paper's 1 to 64
        robots, leaving out 128)."""
        return compare(self.samples(step, labels), self.alpha)

    def steps(self) -> list[int]:
        """Every measurement time, in order."""
        return sorted(int(step) for step in self.frame["step"].unique())


def analyse(manifest: Mapping[str, Any], frame: pd.DataFrame, alpha: float = ALPHA) -> ExperimentStats:
    """The statistics of one experiment at its last measurement.

    Args:
        manifest: The results' experiment.json.
        frame: The results' runs (`beaconforage.results.load_results`).
        alpha: Significance level.

    Raises:
        ValueError: If the frame lacks the metric or there are too few runs to test.
    """
    metric = manifest["metric"]
    if metric not in frame.columns:
        raise ValueError(f"the results have no column {metric!r} (the experiment's metric)")
    factors = tuple(
        FactorInfo(f["name"], f.get("label") or f["name"], tuple(float(v) for v in f["values"]))
        for f in manifest["factors"]
    )
    present = set(frame["label"].unique())
    levels = {
        t["label"]: tuple(float(t["values"][f.name]) for f in factors)
        for t in sorted(manifest["treatments"], key=lambda t: t["index"])
        if t["label"] in present
    }
    step = int(frame["step"].max())
    overall = compare(samples_at(frame, metric, step, levels), alpha)
    within: dict[float, Comparison] = {}
    if len(factors) == 2:
        for level in factors[0].values:
            labels = [label for label, values in levels.items() if math.isclose(values[0], level, abs_tol=1e-9)]
            if len(labels) >= 2:
                within[level] = compare(samples_at(frame, metric, step, labels), alpha)
    return ExperimentStats(
        name=manifest["name"],
        metric=metric,
        step=step,
        alpha=alpha,
        factors=factors,
        levels=levels,
        overall=overall,
        within=within,
        frame=frame,
        manifest=manifest,
    )


# --- beside the tests: calibration, first food, recovery from a strip removal --------


def calibration(stats: ExperimentStats) -> dict[str, float]:
    """Steps per twelve loop iterations, per treatment, at the last measurement.

    Per run 12 * step * robots_released / loop_iterations (the loop iterations a robot
    does in the field, on average; robots released late count as in the field from step
    0, so this overstates the steps for large staggered swarms), then the mean over runs.
    Runs with no loop iteration are left out.

    Raises:
        KeyError: If the results lack `robots_released` or `loop_iterations`.
    """
    for column in ("robots_released", "loop_iterations"):
        if column not in stats.frame.columns:
            raise KeyError(f"the results have no column {column!r}")
    rows = stats.frame[(stats.frame["step"] == stats.step) & (stats.frame["loop_iterations"] > 0)]
    per_run = 12.0 * rows["step"] * rows["robots_released"] / rows["loop_iterations"]
    means = per_run.groupby(rows["label"], sort=False).mean()
    return {label: float(means[label]) for label in stats.levels if label in means.index}


def first_food(stats: ExperimentStats) -> dict[str, float]:
    """Per treatment, the mean over runs of the first measurement time with food
    delivered; a run that never delivers counts as one measurement after the last."""
    frame = stats.frame
    fed = frame[frame["pellets_delivered"] > 0].groupby(["label", "replicate"])["step"].min()
    runs = frame[["label", "replicate"]].drop_duplicates()
    every = int(stats.manifest.get("measure_every") or 800)
    never = stats.steps()[-1] + every
    firsts = [fed.get((row.label, row.replicate), never) for row in runs.itertuples()]
    means = pd.Series(firsts, index=runs["label"].to_numpy(), dtype=float).groupby(level=0, sort=False).mean()
    return {label: float(means[label]) for label in stats.levels if label in means.index}


EVENT_STEP = 12_800
"""D19: the strip removal happens at hour 4, step 12,800, unless the results say otherwise."""

RECOVERED_SHARE = 0.9
"""A strip width has recovered once its treatment mean is back at this share of the level
before the removal."""

_FINAL_HOUR_WINDOWS = 4  # the last hour, four 15-minute windows


def event_step(manifest: Mapping[str, Any]) -> tuple[int, str]:
    """The strip-removal step and where it came from.

    Looked for, in order: a top-level `event_step` in experiment.json; the first
    `strip_removal` event of a treatment's resolved `scenario` (if the manifest carries
    it); the description's "step 12,800"; else D19's 12,800.
    """
    if "event_step" in manifest:
        return int(manifest["event_step"]), "experiment.json event_step"
    for treatment in manifest.get("treatments", []):
        for event in (treatment.get("scenario") or {}).get("events", []):
            if event.get("kind") == "strip_removal" and "step" in event:
                return int(event["step"]), "the treatments' scenarios in experiment.json"
    match = re.search(r"\bstep\s+(\d[\d,_]*)", str(manifest.get("description", "")))
    if match:
        return int(re.sub(r"[,_]", "", match.group(1))), "the experiment's description"
    return EVENT_STEP, "D19 (not in experiment.json)"


@dataclasses.dataclass(frozen=True)
class StripRecovery:
    """How one strip width recovered.

    Attributes:
        label: The treatment.
        width: The strip's width.
        before_own: This treatment's mean metric in the window just before the removal.
        after: Mean over runs of each run's mean over the final hour's windows.
        lowest: Lowest treatment mean after the removal.
        recovered_at: First measurement after the removal with the treatment mean back
            at `RECOVERED_SHARE` of the baseline; None if never.
        final_runs: Each run's mean over the final hour's windows (for Tukey's test).
    """

    label: str
    width: float
    before_own: float
    after: float
    lowest: float
    recovered_at: int | None
    final_runs: np.ndarray = dataclasses.field(repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class StripRecoveries:
    """The strip-removal experiment's recovery figures.

    Attributes:
        step: The removal step.
        source: Where `step` came from (`event_step`).
        before_step: The measurement just before (or at) the removal.
        baseline: The mean metric over every run of every width at `before_step`:
            until the removal all treatments run the same scenario, so their pooled
            mean is the best estimate of the level the removal interrupts.
        final_steps: The final hour's measurement times.
        strips: One per width, in treatment order.
    """

    step: int
    source: str
    before_step: int
    baseline: float
    final_steps: tuple[int, ...]
    strips: tuple[StripRecovery, ...]

    def ratio(self, strip: StripRecovery) -> float:
        """The final hour's level as a share of the baseline."""
        return strip.after / self.baseline if self.baseline > 0 else math.nan

    def removed(self) -> list[StripRecovery]:
        """The widths above 0, narrowest first."""
        return sorted((s for s in self.strips if s.width > 0), key=lambda s: s.width)


def strip_recovery(stats: ExperimentStats) -> StripRecoveries:
    """Level before the removal, final-hour level, dip and time back at
    `RECOVERED_SHARE`, per width.

    Raises:
        ValueError: If there are no measurements on both sides of the removal.
    """
    step, source = event_step(stats.manifest)
    steps = stats.steps()
    before_steps = [s for s in steps if s <= step]
    after_steps = [s for s in steps if s > step]
    if not before_steps or not after_steps:
        raise ValueError(f"no measurements on both sides of the removal at step {step:,} ({source})")
    before_step = before_steps[-1]
    final = tuple(after_steps[-_FINAL_HOUR_WINDOWS:])
    frame = stats.frame
    metric = stats.metric
    baseline = float(frame.loc[frame["step"] == before_step, metric].mean())
    means = frame.groupby(["label", "step"])[metric].mean()
    per_run_final = frame[frame["step"].isin(final)].groupby(["label", "replicate"])[metric].mean()
    strips = []
    for label, (width,) in stats.levels.items():
        series = [float(means[(label, s)]) for s in after_steps]
        runs = per_run_final.loc[label].to_numpy(dtype=float)
        back = next((s for s, m in zip(after_steps, series) if m >= RECOVERED_SHARE * baseline), None)
        before_own = float(means[(label, before_step)])
        strips.append(StripRecovery(label, width, before_own, float(runs.mean()), min(series), back, runs))
    return StripRecoveries(step, source, before_step, baseline, final, tuple(strips))


def _check_samples(samples: Mapping[str, ArrayLike]) -> dict[str, np.ndarray]:
    groups = {str(label): np.asarray(values, dtype=float).ravel() for label, values in samples.items()}
    empty = [label for label, values in groups.items() if values.size == 0]
    if empty:
        raise ValueError(f"no values for treatment {empty[0]!r}")
    if len(groups) < 2:
        raise ValueError(f"a comparison needs at least two treatments, got {len(groups)}")
    if sum(values.size for values in groups.values()) <= len(groups):
        raise ValueError("a comparison needs more runs than treatments (some with two or more)")
    return groups


def _letter(index: int) -> str:
    """a, b, ..., z, then aa, ab, ... for the 27th group on."""
    text = ""
    index += 1
    while index:
        index, rest = divmod(index - 1, 26)
        text = chr(ord("a") + rest) + text
    return text

