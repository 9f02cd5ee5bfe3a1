"""The report of one or more sweeps: figures, ANOVA, Tukey groups, and the paper beside us.

`build_report` reads results directories (docs/results-format.md), tests the experiment's
metric at the last measurement (one-way ANOVA and Tukey HSD at p = 0.05, as the paper
does), draws the paper's figure, and writes `report.md` with one section per experiment:
what was run, the figure, the ANOVA line, the homogeneous groups (Table 1 for the removal
experiment), and a "paper vs ours" table whose every row names the test behind it. The
report is written once, as Markdown; `report.html` is that Markdown converted by
markdown-it-py, self-contained (figures inline as SVG, where `report.md` shows the PNG
files beside it) and with Table 1's overbars. Numbers are written as `beaconforage.text`
says. Every file is written atomically and depends on the results alone (no dates), so the
same results give the same report.

Example:
    >>> from beaconforage.report import build_report
    >>> build_report("results/occlusion")  # doctest: +SKIP
    PosixPath('results/occlusion/report')
    >>> build_report(["results/validation", "results/occlusion"], "results/report")  # doctest: +SKIP
    PosixPath('results/report')
"""

from __future__ import annotations

import base64
import dataclasses
import html
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import pandas as pd
from markdown_it import MarkdownIt
from markdown_it.token import Token

from beaconforage import activity, figures, paper
from beaconforage.files import write_atomically
from beaconforage.results import ResultsError, load_results
from beaconforage.stats import (
    ALPHA,
    MEDIUM_EFFECT,
    RECOVERED_SHARE,
    Comparison,
    ExperimentStats,
    analyse,
    calibration,
    event_step,
    strip_recovery,
)
from beaconforage.text import interval, number, p_value, setting, share, when

__all__ = ["FIGURE_OMISSIONS", "build_report"]

FIGURE_OMISSIONS: dict[str, dict[str, tuple[float, ...]]] = {"removal": {"p_occlude": (0.1,)}}
"""Treatments the paper's figures leave out: Figure 5 omits 10% occlusion "for clarity"
(Table 1 keeps it)."""

_TITLE = "beaconforage: our results beside the paper's"
_BEYOND_TITLE = "beaconforage: experiments beyond the paper"
_TABLE_1_TITLE = "Table 1: settings sorted by performance at each level"
_SORTED_TITLE = "Settings sorted by performance at each level"  # another two-factor experiment's


def build_report(
    results_dirs: str | Path | Sequence[str | Path],
    out_dir: str | Path | None = None,
    *,
    alpha: float = ALPHA,
    paper_omissions: bool = True,
    readings: Sequence[str | Path] = (),
) -> Path:
    """Write `report.md`, `report.html` and the figures (PNG and SVG) of some sweeps.

    Args:
        results_dirs: One results directory, or several (one per experiment) for one
            combined report with a section each, in the order given.
        out_dir: Where the report goes (created if needed). Default, for one directory:
            its `report/`; with several directories it must be given.
        alpha: Significance level of the ANOVA and Tukey tests.
        paper_omissions: Leave out of the figures what the paper's figures leave out
            (`FIGURE_OMISSIONS`); the statistics always use every treatment.
        readings: Results directories of experiments run under other readings
            (`beaconforage sweep --reading`): the report adds a table of each finding
            under each reading beside `results_dirs`' own.

    Returns:
        The report directory.

    Raises:
        ResultsError: If a directory has no experiment.json or no finished run, a
            `readings` directory holds no reading's results, or several directories are
            given without `out_dir`; one line naming it.
    """
    directories = [Path(results_dirs)] if isinstance(results_dirs, (str, Path)) else [Path(d) for d in results_dirs]
    if not directories:
        raise ResultsError("no results directory given")
    if out_dir is None:
        if len(directories) > 1:
            raise ResultsError("a report of several results directories needs an output directory")
        out_dir = directories[0] / "report"
    out = Path(out_dir)
    loaded = [_load(directory) for directory in directories]
    other_readings = [_load(Path(directory)) for directory in readings]
    for directory, manifest, _ in other_readings:
        if not manifest.get("reading"):
            raise ResultsError(f"{directory}: not the results of a reading (its experiment.json names none)")
    out.mkdir(parents=True, exist_ok=True)

    sections: list[_Section] = []
    stems: set[str] = set()
    for directory, manifest, frame in loaded:
        stem = _unique(re.sub(r"[^A-Za-z0-9_-]+", "-", str(manifest.get("name", "experiment"))), stems)
        sections.append(_experiment_section(directory, manifest, frame, out, stem, alpha, paper_omissions))
    parts = _document(sections, directories)
    if other_readings:
        parts += _sensitivity(sections, other_readings, alpha)
    markdown = "\n\n".join(parts) + "\n"
    write_atomically(out / "report.md", markdown.encode("utf-8"))
    write_atomically(out / "report.html", _html(markdown, out).encode("utf-8"))
    return out


def _load(directory: Path) -> tuple[Path, dict[str, Any], pd.DataFrame]:
    manifest, frame = load_results(directory)
    if frame.empty:
        raise ResultsError(f"{directory}: no finished runs in {directory / 'runs'} yet")
    return directory, manifest, frame


# --- the document: a list of Markdown blocks ------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Section:
    name: str
    blocks: list[str]
    tally: dict[str, int]  # agree / disagree / undecided counts
    verdicts: list[tuple[paper.Finding, paper.Verdict]] = dataclasses.field(default_factory=list)


def _document(sections: list[_Section], directories: list[Path]) -> list[str]:
    try:
        package = version("beaconforage")
    except PackageNotFoundError:  # a source tree that was never installed
        package = "unknown"
    if any(section.name in paper.PAPER for section in sections):
        title, what = _TITLE, "The experiments of \"Swarm Robot Foraging with Wireless Sensor Motes\" (AAMAS 2015), re-run"
    else:
        title, what = _BEYOND_TITLE, "Experiments beyond \"Swarm Robot Foraging with Wireless Sensor Motes\" (AAMAS 2015), run"
    blocks = [
        f"# {title}",
        f"{what} in simulation and tested as the paper tests its own: one-way ANOVA and Tukey's HSD "
        f"at the last measurement. Report by beaconforage {package} from "
        + ", ".join(f"`{d}`" for d in directories) + ".",
    ]
    if len(sections) > 1 and any(sum(s.tally.values()) for s in sections):  # findings of the paper to count
        rows = [[s.name, str(s.tally["yes"]), str(s.tally["no"]), str(s.tally["undecided"])] for s in sections]
        blocks += ["## Summary", _table(["experiment", "agree", "disagree", "undecided"], rows)]
    for section in sections:
        blocks += section.blocks
    return blocks


def _experiment_section(
    directory: Path,
    manifest: Mapping[str, Any],
    frame: pd.DataFrame,
    out: Path,
    stem: str,
    alpha: float,
    paper_omissions: bool,
) -> _Section:
    name = str(manifest.get("name", "experiment"))
    figure_name = manifest.get("figure")
    title = f"{name} ({figure_name})" if figure_name else name
    if manifest.get("reading"):
        title += f", reading {manifest['reading']['name']}"
    blocks = [f"## {title}"]
    if manifest.get("description"):
        blocks.append(str(manifest["description"]))
    blocks += _what_was_run(directory, manifest, frame)

    scenarios = [treatment.get("scenario") or {} for treatment in manifest.get("treatments", [])]
    strips = name == "strip-removal" or any(e.get("kind") == "strip_removal" for sc in scenarios for e in sc.get("events", []))
    strip_step = event_step(manifest) if strips else None
    omit = FIGURE_OMISSIONS.get(name, {}) if paper_omissions else {}
    figure = figures.plot_experiment(frame, manifest, omit=omit, event_step=strip_step[0] if strip_step else None)
    png_path, _ = figures.save_figure(figure, out / stem)
    caption = (
        "Mean over runs per treatment, with the t-based 95% confidence interval of the mean "
        "as a band (mean +- t(0.975, n - 1) sd / sqrt(n))."
    )
    if omit:
        left_out = "; ".join(f"{factor} = {', '.join(setting(v) for v in values)}" for factor, values in omit.items())
        caption += f" Left out as in the paper's figure: {left_out} (the statistics include them)."
    alt = f"{name}: {manifest.get('metric')} against time"
    blocks.append(f"![{alt}]({png_path.name})\n\n{caption}")  # _html inlines the SVG beside it

    tally = {"yes": 0, "no": 0, "undecided": 0}
    try:
        stats = analyse(manifest, frame, alpha)
    except ValueError as error:
        blocks.append(f"No statistics: {error}.")
        blocks += _what_the_robots_did(manifest, frame, out, stem)
        return _Section(name, blocks, tally)

    blocks.append("### Statistics")
    blocks.append(_anova_line(stats, stats.overall, f"{len(stats.overall.summaries)} treatments"))
    if stats.within:
        blocks += _table_1(stats)
    else:
        blocks += _groups(stats)
    if name == "validation":
        blocks += _calibration(stats)
    if name == "strip-removal":
        blocks += _recovery(stats)
    entry = paper.PAPER.get(stats.name)
    verdicts = _decidable(stats, entry.check(stats) if entry is not None else [])
    blocks += _paper_vs_ours(stats, verdicts, tally)
    blocks += _radio_cost(frame)
    blocks += _what_the_robots_did(manifest, frame, out, stem)
    return _Section(name, blocks, tally, verdicts)


_RADIO = ("radio_robot_exchanges", "radio_mote_broadcasts")


def _radio_cost(frame: pd.DataFrame) -> list[str]:
    """For an experiment with mote-to-mote exchange (D56): what the radio carried per run
    in each treatment, and the messages it took per pellet delivered."""
    if any(column not in frame.columns for column in _RADIO) or not frame["radio_mote_broadcasts"].any():
        return []
    last = frame.sort_values("step").groupby(["treatment", "replicate"]).tail(1)
    rows = []
    for (_, label), runs in last.groupby(["treatment", "label"], sort=True):
        calls, broadcasts, pellets = (runs[c].mean() for c in (*_RADIO, "pellets_delivered"))
        messages = 2 * calls + broadcasts
        per_pellet = number(messages / pellets) if pellets else "no pellet"
        rows.append([str(label), number(pellets), number(calls), number(broadcasts), number(messages), per_pellet])
    headers = ["treatment", "pellets delivered", "robots' calls", "motes' broadcasts", "messages", "messages per pellet"]
    return [
        "### What the radio carried",
        "Means per run over the whole run. A robot's call to a beacon (a read, a write, a touch, a lock, "
        "an unlock, a status change) is two messages, the request and its answer; a mote's broadcast to the "
        "motes in range is one.",
        _table(headers, rows),
    ]


def _what_the_robots_did(manifest: Mapping[str, Any], frame: pd.DataFrame, out: Path, stem: str) -> list[str]:
    """The algorithm's counters and the robots' time use per treatment (beaconforage.activity),
    and every window column's per-run mean in a CSV file beside the report."""
    factors = [f["name"] for f in manifest.get("factors", [])]
    blocks = ["### What the robots did"]
    if activity.missing(frame, activity.ACTIVITY_TABLES[0]):
        blocks.append(
            "These results have no counters of the algorithm (an earlier beaconforage made them); "
            "sweep the experiment again into another directory to see what the robots did."
        )
        return blocks
    totals = activity.run_totals(frame, factors)
    means = totals.drop(columns=["treatment", "replicate"]).groupby("label", sort=False).mean()
    csv_name = f"{stem}-activity.csv"
    write_atomically(out / csv_name, means.to_csv(lineterminator="\n", float_format="%.6g").encode())
    treatments = manifest.get("treatments") or [{}]
    scenario = treatments[0].get("scenario")
    straight = (
        f" An undisturbed leg between the nest and the food, straight at forward speed with no survey, "
        f"takes {number(activity.straight_trip_steps(scenario))} steps."
        if scenario else ""
    )
    blocks.append(
        "Counted by the controllers as they ran (`forage_core::Counters`) and by the world "
        f"(time use), summed over each run. `{csv_name}` beside this report has every column's "
        f"per-run mean by treatment.{straight}"
    )
    for table in activity.ACTIVITY_TABLES:
        if activity.missing(frame, table):
            continue
        headers = ["treatment", *(c.header for c in table.columns)]
        blocks += [f"#### {table.title}", table.text, _table(headers, table.rows(totals))]
    return blocks


def _what_was_run(directory: Path, manifest: Mapping[str, Any], frame: pd.DataFrame) -> list[str]:
    runs = frame.groupby("label")["replicate"].nunique()
    planned = int(manifest.get("runs", 0))
    treatments = sorted(manifest.get("treatments", []), key=lambda t: t["index"])
    found = [int(runs.get(t["label"], 0)) for t in treatments]
    steps = int(manifest.get("steps", frame["step"].max()))
    every = int(manifest.get("measure_every", 0))
    rows = [
        ["results", f"`{directory}`"],
        ["metric", f"`{manifest.get('metric')}`"],
        *[
            [f"factor `{f['name']}`", f"{f.get('label') or f['name']} = " + ", ".join(setting(v) for v in f["values"])
             + (f" (sets {', '.join(f'`{k}`' for k in f.get('keys', []))})" if f.get("keys") else "")]
            for f in manifest.get("factors", [])
        ],
        ["treatments", str(len(treatments))],
        ["runs per treatment", f"{planned} planned; {_runs_found(found)} found"],
        ["steps", f"{steps:,} ({when(steps)}), measured every {every:,} steps" if every else f"{steps:,}"],
        *([["reading", f"{manifest['reading']['label']}: {manifest['reading']['description']}"]]
          if manifest.get("reading") else []),
        ["experiment hash", f"`{str(manifest.get('hash', ''))[:16]}`"],
        ["simulator version", str(manifest.get("version", "unknown"))],
    ]
    blocks = ["### What was run", _table(["", ""], rows)]
    missing = [t["label"] for t, n in zip(treatments, found) if n < planned]
    if missing:
        blocks.append(
            f"Incomplete sweep: {len(missing)} of {len(treatments)} treatments have fewer than the "
            f"{planned} planned runs (first: {missing[0]}). The statistics use the runs found."
        )
    return blocks


def _runs_found(runs: list[int]) -> str:
    """`100`, or `95 to 100` when the treatments have different numbers of runs."""
    low, high = min(runs, default=0), max(runs, default=0)
    return number(low) if low == high else interval(low, high)


def _anova_line(stats: ExperimentStats, comparison: Comparison, what: str) -> str:
    runs = sum(s.n for s in comparison.summaries)
    verdict = (
        f"the treatment means differ (p < {setting(stats.alpha)})" if comparison.anova.significant
        else f"no significant difference at p = {setting(stats.alpha)}"
    )
    power = comparison.anova.power()
    power_text = "" if math.isnan(power) else (
        f" With these runs it finds a medium effect (Cohen's f = {setting(MEDIUM_EFFECT)}) {share(power)} of the time."
    )
    return (
        f"One-way ANOVA of `{stats.metric}` at step {stats.step:,} ({when(stats.step)}), "
        f"{what}, {runs} runs: {comparison.anova.describe()}: {verdict}.{power_text}"
    )


def _groups(stats: ExperimentStats) -> list[str]:
    comparison = stats.overall
    letters = comparison.groups.letters()
    rows = []
    for rank, label in enumerate(comparison.groups.order, 1):
        s = comparison.summary(label)
        rows.append([str(rank), label, str(s.n), number(s.mean), number(s.sd), interval(s.ci_low, s.ci_high),
                     letters[label]])
    groups = "; ".join("{" + ", ".join(group) + "}" for group in comparison.groups.groups)
    pairs = [
        [t.first, t.second, number(t.mean_difference, signed=True), p_value(t.p_adjusted, ""),
         interval(t.low, t.high), "yes" if t.significant else "no"]
        for t in comparison.tukey.tests
    ]
    return [
        "### Tukey groups",
        f"Treatments sorted worst to best by mean at step {stats.step:,}; those sharing a letter "
        f"do not differ significantly (Tukey HSD, family-wise alpha {setting(stats.alpha)}). "
        f"Homogeneous groups: {groups}.",
        _table(["rank", "treatment", "runs", "mean", "sd", "95% CI", "group"], rows),
        "#### Every pair (Tukey HSD)",
        _table(["treatment", "vs", "difference", "p adj", "95% simultaneous CI", "significant"], pairs),
    ]


def _level(factor_name: str, value: float) -> str:
    """A factor's level, in percent for a probability (`p_occlude`)."""
    return setting(value, percent=factor_name.startswith("p_"))


def _table_1(stats: ExperimentStats) -> list[str]:
    rows_factor, columns_factor = stats.factors
    compared = stats.name == paper.TABLE_1_EXPERIMENT
    rows, lines = [], []
    for level, comparison in stats.within.items():
        letters = comparison.groups.letters()
        cells = []
        for label in comparison.groups.order:
            value = stats.levels[label][1]
            # NOTE: _overbars reads the groups back from these trailing letters.
            cells.append(f"{_level(columns_factor.name, value)} ({number(comparison.mean(label))}) {letters[label]}")
        expected = next((order for key, order in paper.TABLE_1.items() if math.isclose(key, level, abs_tol=1e-9)), None)
        ours = tuple(stats.levels[label][1] for label in comparison.groups.order)
        if not compared:
            paper_text = ""
        elif expected is None:
            paper_text = "not in the paper"
        else:
            same = all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(ours, expected)) and len(ours) == len(expected)
            order = " < ".join(_level(columns_factor.name, v) for v in expected)
            paper_text = f"{order} (ours: {'same' if same else 'another'} order)"
        rows.append([_level(rows_factor.name, level), *cells, paper_text])
        what = f"the {len(comparison.summaries)} settings at this level"
        lines.append([_level(rows_factor.name, level), _anova_line(stats, comparison, what)])
    settings = max(len(r) for r in rows) - 2
    rows = [r[:-1] + [""] * (settings + 2 - len(r)) + r[-1:] for r in rows]
    middle = [""] * max(settings - 2, 0)
    headers = [rows_factor.label, "worst", *middle, "best"][: settings + 1] + ["paper (worst to best)"]
    if not compared:
        rows, headers = [row[:-1] for row in rows], headers[:-1]
    return [
        f"### {_TABLE_1_TITLE if compared else _SORTED_TITLE}",
        f"Each row: the {columns_factor.label} settings at one {rows_factor.label} level, sorted by "
        f"mean `{stats.metric}` at step {stats.step:,} (in brackets), worst to best. Settings sharing "
        "a letter do not differ significantly (Tukey HSD among the settings of that row; the "
        "paper's overbars, drawn as bars in the HTML report).",
        _table(headers, rows),
        "#### ANOVA per level",
        _table([rows_factor.label, "test"], lines),
    ]


def _calibration(stats: ExperimentStats) -> list[str]:
    try:
        values = calibration(stats)
    except KeyError as error:
        return ["### Calibration", f"Not computed: {error.args[0]}."]
    rows = [[label, number(value), str(paper.CALIBRATION_STEPS)] for label, value in values.items()]
    return [
        "### Calibration: steps per twelve loop iterations",
        f"Per run 12 x step x robots_released / loop_iterations at step {stats.step:,}, mean over "
        "runs. The paper measured about 800 steps (15 minutes of robot time). Robots released late "
        "count from step 0, so large staggered swarms read high.",
        _table(["treatment", "ours", "paper"], rows),
    ]


def _recovery(stats: ExperimentStats) -> list[str]:
    try:
        recoveries = strip_recovery(stats)
    except (ValueError, KeyError) as error:
        return ["### Recovery from the strip removal", f"Not computed: {error}."]
    back = setting(RECOVERED_SHARE, percent=True)
    rows = [
        [s.label, number(s.before_own), number(s.lowest), number(s.after), share(recoveries.ratio(s)),
         "never" if s.recovered_at is None else f"{s.recovered_at:,} ({when(s.recovered_at)})"]
        for s in recoveries.strips
    ]
    final = recoveries.final_steps
    return [
        "### Recovery from the strip removal",
        f"The strips are removed at step {recoveries.step:,} (from {recoveries.source}). Before: the "
        f"window ending at step {recoveries.before_step:,}; the level the removal interrupts is its "
        f"mean over every run of every width, {number(recoveries.baseline)} (the treatments are the same "
        f"scenario until then). Lowest: the lowest treatment mean after the removal. Final: the mean "
        f"over the windows ending at steps {final[0]:,} to {final[-1]:,}. Back at {back}: the first "
        f"measurement with the treatment mean at {back} of the level before.",
        _table(["treatment", "before", "lowest", "final", "final / level before", f"back at {back}"], rows),
    ]


_MARKS = {True: "yes", False: "no", None: "undecided"}

MIN_RUNS = 5
"""Fewer runs per treatment than this decide no finding of the paper (it ran 100)."""


def _decidable(
    stats: ExperimentStats, verdicts: list[tuple[paper.Finding, paper.Verdict]]
) -> list[tuple[paper.Finding, paper.Verdict]]:
    """The verdicts, each undecided when the runs per treatment are too few to tell."""
    fewest = min(summary.n for summary in stats.overall.summaries)
    if fewest >= MIN_RUNS:
        return verdicts
    return [
        (finding, paper.Verdict(None, f"n = {fewest} runs per treatment, too few to decide (at least {MIN_RUNS}); "
                                      f"as measured: {verdict.ours}"))
        for finding, verdict in verdicts
    ]


def _paper_vs_ours(
    stats: ExperimentStats, verdicts: list[tuple[paper.Finding, paper.Verdict]], tally: dict[str, int]
) -> list[str]:
    entry = paper.PAPER.get(stats.name)
    if entry is None:
        return ["### Paper vs ours", f"The paper reports nothing under the name `{stats.name}`."]
    rows = []
    agreed, disagreed, undecided = [], [], []
    for finding, verdict in verdicts:
        mark = _MARKS[verdict.agrees]
        tally[mark] += 1
        {"yes": agreed, "no": disagreed, "undecided": undecided}[mark].append(finding.claim)
        rows.append([finding.claim, verdict.ours, mark, finding.test])
    summary = [f"We agree with the paper on {len(agreed)} of {len(rows)} findings."]
    if disagreed:
        summary.append("We disagree on: " + " ".join(disagreed))
    if undecided:
        summary.append("Our results cannot decide: " + " ".join(undecided))
    blocks = [
        "### Paper vs ours",
        f"The paper (section {entry.section}, {entry.figure}): \"{entry.words}\"",
        _table(["paper", "ours", "agree", "test"], rows),
        " ".join(summary),
    ]
    if entry.note:
        blocks.append(entry.note)
    return blocks


def _sensitivity(
    sections: list[_Section], readings: list[tuple[Path, dict[str, Any], pd.DataFrame]], alpha: float
) -> list[str]:
    """Each finding of the paper under the defaults and under every other reading that was
    run: agree or not, and the numbers behind it."""
    names: list[str] = []  # readings in the order given
    described: dict[str, dict[str, Any]] = {}
    verdicts: dict[tuple[str, str], dict[str, paper.Verdict]] = {}  # (experiment, reading) -> claim -> verdict
    runs: dict[str, list[str]] = {}
    for _, manifest, frame in readings:
        reading = manifest["reading"]
        if reading["name"] not in described:
            names.append(reading["name"])
            described[reading["name"]] = reading
        experiment = str(manifest.get("name"))
        runs.setdefault(reading["name"], []).append(experiment)
        entry = paper.PAPER.get(experiment)
        try:
            stats = analyse(manifest, frame, alpha)
        except ValueError:
            continue
        if entry is not None:
            verdicts[(experiment, reading["name"])] = {f.claim: v for f, v in _decidable(stats, entry.check(stats))}
    defaults = "defaults"
    blocks = [
        "## Sensitivity: each finding under each reading",
        "Where the paper's text allows more than one reading, `docs/decisions.md` takes one; "
        "here each such decision is run under its other reading "
        "(`scenarios/experiments/readings/`), on the same seeds as the defaults above, so every "
        "difference between columns is the reading's. A reading runs only the experiments its "
        "decision can change; the others show `-`. Each cell: whether we agree with the paper "
        "(yes, no, undecided), then the numbers behind it, tested as in the sections above.",
        _table(
            ["reading", "decision", "what it changes", "experiments"],
            [[name, described[name]["decision"], described[name]["description"], ", ".join(runs[name])] for name in names],
        ),
    ]
    summary = []
    for column in [defaults, *names]:
        row = [column]
        for section in sections:
            found = (
                {f.claim: v for f, v in section.verdicts} if column == defaults
                else verdicts.get((section.name, column))
            )
            if not found:
                row.append("-")
                continue
            agree = sum(v.agrees is True for v in found.values())
            row.append(f"{agree} of {len(found)}")
        summary.append(row)
    blocks += [
        "Findings we agree on, by experiment and reading:",
        _table(["reading", *(s.name for s in sections)], summary),
    ]
    for section in sections:
        if not section.verdicts:
            continue
        columns = [defaults, *(n for n in names if (section.name, n) in verdicts)]
        if len(columns) == 1:
            continue  # no reading ran this experiment: the section above has its findings
        rows = []
        for finding, verdict in section.verdicts:
            row = [finding.claim, f"{_MARKS[verdict.agrees]}: {verdict.ours}"]
            for name in columns[1:]:
                other = verdicts[(section.name, name)].get(finding.claim)
                row.append("-" if other is None else f"{_MARKS[other.agrees]}: {other.ours}")
            rows.append(row)
        blocks += [f"### {section.name} under each reading", _table(["paper", *columns], rows)]
    return blocks


# --- Markdown, and its HTML -------------------------------------------------------------


def _table(headers: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in headers) + " |", "|" + " --- |" * len(headers)]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


# CommonMark and its tables; raw HTML stays text, as a description's `<` should.
_MARKDOWN = MarkdownIt("commonmark", {"html": False}).enable("table")

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 64rem; margin: 2rem auto; padding: 0 1rem;
       line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.9rem; }
th, td { border-bottom: 1px solid #ddd; padding: 0.25rem 0.6rem; text-align: left; vertical-align: top; }
tr.bar td { border: none; padding: 0 0.6rem; height: 0.35rem; }
tr.bar td.on { border-top: 2px solid #333; }
img { max-width: 100%; }
code { background: #f4f4f4; padding: 0 0.2rem; }
"""


def _html(markdown: str, out: Path) -> str:
    """`markdown` as a self-contained page: each figure's SVG (beside its PNG in `out`)
    inline, and Table 1's overbars drawn."""
    tokens = _MARKDOWN.parse(markdown)
    for token in tokens:
        for child in token.children or []:
            if child.type == "image":
                svg = (out / str(child.attrGet("src"))).with_suffix(".svg").read_bytes()
                child.attrSet("src", "data:image/svg+xml;base64," + base64.b64encode(svg).decode("ascii"))
    body = _MARKDOWN.renderer.render(_overbars(tokens), _MARKDOWN.options, {})
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">\n'
        f"<title>{html.escape(_TITLE)}</title><style>{_CSS}</style></head><body>\n"
        f"{body}</body></html>\n"
    )


_LETTERS = re.compile(r"\) ([a-z]+)$")  # `25% (11.2) ab`: a Table 1 setting and its groups


def _overbars(tokens: list[Token]) -> list[Token]:
    """The tokens with a row of bars before each row of Table 1, one over each run of
    settings that share a letter, as the paper draws its groups."""
    drawn: list[Token] = []
    heading = ""
    for index, token in enumerate(tokens):
        if token.type == "inline" and tokens[index - 1].type == "heading_open":
            heading = token.content
        elif token.type == "tr_open" and heading in (_TABLE_1_TITLE, _SORTED_TITLE) and tokens[index - 1].type != "thead_open":
            cells = []
            for cell in tokens[index + 1 :]:
                if cell.type == "tr_close":
                    break
                if cell.type == "inline":
                    cells.append(cell.content)
            for line in _bar_lines(_group_spans(cells)):
                drawn.append(Token("html_block", "", 0, content=_bar_row(line, len(cells)) + "\n"))
        drawn.append(token)
    return drawn


def _group_spans(cells: list[str]) -> list[tuple[int, int]]:
    """(first, last) column of each group of two or more settings, from their letters."""
    columns: dict[str, list[int]] = {}
    for column, cell in enumerate(cells):
        match = _LETTERS.search(cell)
        for letter in match.group(1) if match else "":
            columns.setdefault(letter, []).append(column)
    return [(group[0], group[-1]) for group in columns.values() if len(group) > 1]


def _bar_lines(spans: list[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    """Overlapping bars on separate lines, each line's bars left to right."""
    lines: list[list[tuple[int, int]]] = []
    for span in sorted(spans):
        for line in lines:
            if line[-1][1] < span[0]:
                line.append(span)
                break
        else:
            lines.append([span])
    return lines


def _bar_row(line: list[tuple[int, int]], width: int) -> str:
    cells, column = [], 0
    for first, last in line:
        if first > column:
            cells.append(f'<td colspan="{first - column}"></td>')
        cells.append(f'<td class="on" colspan="{last - first + 1}"></td>')
        column = last + 1
    if column < width:
        cells.append(f'<td colspan="{width - column}"></td>')
    return '<tr class="bar">' + "".join(cells) + "</tr>"


# --- helpers -------------------------------------------------------------------------


def _unique(stem: str, taken: set[str]) -> str:
    candidate, count = stem or "experiment", 1
    while candidate in taken:
        count += 1
        candidate = f"{stem}-{count}"
    taken.add(candidate)
    return candidate
