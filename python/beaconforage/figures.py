"""The paper's figures 3-7: a metric against time, one line per treatment.

Each line is the mean over runs at each measurement time, with a band for the t-based 95%
confidence interval of that mean (mean +- t(0.975, n - 1) * sd / sqrt(n); no band for a
single run). The x axis is in steps, labelled also in minutes or hours as the paper does
(800 steps are 15 minutes). Experiments with two factors get Figure 5's layout: colour by
the first factor, line style by the second (solid, dotted, dashed, dash-dot).

Rendering is deterministic: the same data give the same SVG bytes (fixed hash salt, text
kept as text, no dates), and figures never touch simulation randomness. matplotlib is
driven through `Figure` and the Agg canvas only: no pyplot, no display, no global state.

Example:
    >>> from beaconforage.figures import plot_experiment, save_figure
    >>> from beaconforage.results import load_results
    >>> manifest, frame = load_results("results/removal")  # doctest: +SKIP
    >>> figure = plot_experiment(frame, manifest, omit={"p_occlude": [0.1]})  # doctest: +SKIP
    >>> save_figure(figure, "removal")  # doctest: +SKIP
    (PosixPath('removal.png'), PosixPath('removal.svg'))
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from scipy import stats as _scipy

from beaconforage.files import write_atomically
from beaconforage.text import setting

__all__ = [
    "LINE_STYLES",
    "STEPS_PER_HOUR",
    "band",
    "figure_bytes",
    "metric_title",
    "plot_experiment",
    "save_figure",
    "time_ticks",
]

STEPS_PER_HOUR = 3200
"""Simulation steps per hour of robot time: 800 steps are 15 minutes (paper, 5.1)."""

LINE_STYLES = ("-", ":", "--", "-.")
"""Line styles for the second factor's levels in order: Figure 5's solid (0), dotted
(0.25), dashed (0.5), then dash-dot."""

_RC: dict[str, Any] = {
    "svg.hashsalt": "beaconforage",  # ids in the SVG from the content, not from random
    "svg.fonttype": "none",  # text stays text: small, and no font outlines to vary
    "font.size": 9,
    "axes.spines.top": False,
    "axes.spines.right": False,
}
_METADATA = {"svg": {"Date": None, "Creator": None}, "png": {"Software": None}}


@contextlib.contextmanager
def _style() -> Iterator[None]:
    """Our rc settings for drawing and saving, without touching the global ones."""
    with matplotlib.rc_context(_RC):
        yield


def band(frame: pd.DataFrame, metric: str, by: str = "label", confidence: float = 0.95) -> pd.DataFrame:
    """Mean and t-based confidence band of `metric` per treatment and measurement time.

    Returns:
        Columns `by`, `step`, `n`, `mean`, `low`, `high` (`low`, `high` NaN for n < 2),
        treatments in order of appearance, steps ascending.
    """
    grouped = frame.groupby([by, "step"], sort=False)[metric]
    table = grouped.agg(n="count", mean="mean", sd="std").reset_index()
    quantile = _scipy.t.ppf(0.5 + confidence / 2, np.maximum(table["n"] - 1, 1))
    half = np.where(table["n"] >= 2, quantile * table["sd"] / np.sqrt(table["n"]), np.nan)
    table["low"] = table["mean"] - half
    table["high"] = table["mean"] + half
    order = {label: i for i, label in enumerate(frame[by].drop_duplicates())}
    table["_order"] = table[by].map(order)
    table = table.sort_values(["_order", "step"], kind="stable").drop(columns=["_order", "sd"])
    return table.reset_index(drop=True)


def time_ticks(last_step: int, steps_per_hour: int = STEPS_PER_HOUR) -> tuple[list[int], list[str]]:
    """Tick positions and labels: steps, with minutes (an hour or two) or hours beneath.

    Example:
        >>> time_ticks(3200)
        ([0, 800, 1600, 2400, 3200], ['0', '800\\n(15 min)', '1,600\\n(30 min)', '2,400\\n(45 min)', '3,200\\n(60 min)'])
    """
    quarter = steps_per_hour // 4
    if last_step <= 2 * steps_per_hour:
        interval = quarter * max(1, math.ceil(last_step / quarter / 8))
    else:
        hours = next((h for h in (1, 2, 4, 6, 12, 24) if last_step / (h * steps_per_hour) <= 6), 48)
        interval = hours * steps_per_hour
    positions = list(range(0, last_step + 1, interval))
    labels = ["0"]
    for step in positions[1:]:
        if interval < steps_per_hour:
            labels.append(f"{step:,}\n({step * 60 // steps_per_hour} min)")
        else:
            hours_done = step // steps_per_hour
            labels.append(f"{step:,}\n({hours_done} hour{'s' if hours_done != 1 else ''})")
    return positions, labels


def metric_title(metric: str, measure_every: int, steps_per_hour: int = STEPS_PER_HOUR) -> str:
    """The y-axis label, in the paper's words where it has them."""
    if metric == "pellets_delivered":
        return "Food pellets gathered so far"
    if metric == "pellets_window":
        minutes = measure_every * 60 / steps_per_hour
        span = f"{setting(minutes)} minutes" if minutes == int(minutes) else f"{measure_every} steps"
        return f"Food pellets gathered in the past {span}"
    return metric.replace("_", " ")


def plot_experiment(
    frame: pd.DataFrame,
    manifest: Mapping[str, Any],
    *,
    metric: str | None = None,
    colour_factor: str | None = None,
    style_factor: str | None = None,
    omit: Mapping[str, Sequence[float]] | None = None,
    event_step: int | None = None,
    title: str | None = None,
) -> Figure:
    """One experiment's figure: mean and 95% band per treatment against time.

    Args:
        frame: The tidy results (`load_results`).
        manifest: The results' experiment.json (factors, treatments, metric).
        metric: The column to plot (default: the experiment's metric).
        colour_factor: The factor that picks the colour (default: the first). With one
            factor every treatment has its own colour.
        style_factor: The factor that picks the line style (default: the second, if
            any), as `LINE_STYLES` in the order of its values.
        omit: Factor name to levels to leave out, as Figure 5 leaves out 10% occlusion
            (`{"p_occlude": [0.1]}`).
        event_step: Draw a vertical line there (the strip removal).
        title: Axes title (default: the manifest's figure and name).

    Returns:
        The figure; render it with `figure_bytes` or `save_figure`.
    """
    metric = metric or manifest["metric"]
    factors = [f["name"] for f in manifest["factors"]]
    colour_factor = colour_factor or factors[0]
    if style_factor is None and len(factors) > 1:
        style_factor = next(name for name in factors if name != colour_factor)
    values_of = {f["name"]: [float(v) for v in f["values"]] for f in manifest["factors"]}
    treatments = sorted(manifest["treatments"], key=lambda t: t["index"])
    omitted = {name: [float(v) for v in levels] for name, levels in (omit or {}).items()}
    shown = [t for t in treatments if not _omitted(t["values"], omitted)]
    table = band(frame, metric)
    palette = _palette(len(values_of[colour_factor]) if style_factor else len(shown))

    with _style():
        figure = Figure(figsize=(7.0, 4.2), layout="constrained")
        FigureCanvasAgg(figure)
        axes = figure.add_subplot()
        for position, treatment in enumerate(shown):
            rows = table[table["label"] == treatment["label"]]
            if rows.empty:
                continue
            if style_factor:
                colour = palette[_index(values_of[colour_factor], treatment["values"][colour_factor])]
                level = _index(values_of[style_factor], treatment["values"][style_factor])
                style = LINE_STYLES[level % len(LINE_STYLES)]
            else:
                colour, style = palette[position], "-"
            steps = rows["step"].to_numpy()
            label = None if style_factor else treatment["label"]  # two factors: a legend per factor
            axes.plot(steps, rows["mean"].to_numpy(), style, color=colour, linewidth=1.4, label=label)
            if rows["low"].notna().any():
                low, high = rows["low"].to_numpy(), rows["high"].to_numpy()
                axes.fill_between(steps, low, high, color=colour, alpha=0.15, linewidth=0)
        last_step = int(frame["step"].max()) if len(frame) else int(manifest.get("steps", 0))
        if event_step is not None:
            axes.axvline(event_step, color="0.4", linewidth=0.8, linestyle=(0, (2, 2)))
            axes.annotate(
                f"strips removed (step {event_step:,})", (event_step, 1.0), xycoords=("data", "axes fraction"),
                xytext=(3, -3), textcoords="offset points", va="top", fontsize=8, color="0.3",
            )
        positions, labels = time_ticks(last_step)
        axes.set_xticks(positions, labels)
        axes.set_xlim(0, max(last_step, 1))
        top = max(axes.get_ylim()[1], 1.0)
        axes.set_ylim(-0.015 * top, top)  # lines at zero stay visible above the axis
        axes.set_xlabel("Timesteps")
        axes.set_ylabel(metric_title(metric, int(manifest.get("measure_every", 800))))
        axes.set_title(title if title is not None else _title(manifest), fontsize=10)
        axes.grid(True, linewidth=0.3, color="0.85")
        if style_factor:
            _factor_legends(axes, manifest, shown, colour_factor, style_factor, palette)
        else:
            columns = 1 if len(shown) <= 12 else 2
            axes.legend(fontsize=7, frameon=False, ncols=columns, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return figure


def _factor_legends(
    axes: Any,
    manifest: Mapping[str, Any],
    shown: list[Mapping[str, Any]],
    colour_factor: str,
    style_factor: str,
    palette: list[Any],
) -> None:
    """Figure 5's key: one legend of colours (first factor), one of line styles (second)."""
    factor = {f["name"]: f for f in manifest["factors"]}
    title = {name: factor[name].get("label") or name for name in (colour_factor, style_factor)}
    levels = {name: [float(v) for v in factor[name]["values"]] for name in (colour_factor, style_factor)}
    present = {name: {_index(levels[name], t["values"][name]) for t in shown} for name in (colour_factor, style_factor)}
    colours = [
        Line2D([], [], color=palette[i], linewidth=1.4, label=setting(levels[colour_factor][i]))
        for i in sorted(present[colour_factor])
    ]
    styles = [
        Line2D([], [], color="0.2", linestyle=LINE_STYLES[i % len(LINE_STYLES)], linewidth=1.4,
               label=setting(levels[style_factor][i]))
        for i in sorted(present[style_factor])
    ]
    first = axes.legend(handles=colours, title=title[colour_factor], fontsize=7, title_fontsize=7, frameon=False,
                        loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes.add_artist(first)
    axes.legend(handles=styles, title=title[style_factor], fontsize=7, title_fontsize=7, frameon=False,
                loc="lower left", bbox_to_anchor=(1.01, 0.0), handlelength=3)


def figure_bytes(figure: Figure, fmt: str, dpi: int = 150) -> bytes:
    """The figure rendered as `png` or `svg`, the same bytes for the same figure."""
    buffer = io.BytesIO()
    with _style():
        figure.savefig(buffer, format=fmt, dpi=dpi, metadata=_METADATA[fmt])
    return buffer.getvalue()


def save_figure(figure: Figure, stem: str | Path) -> tuple[Path, Path]:
    """Write `stem.png` and `stem.svg`, each atomically; return their paths."""
    stem = Path(stem)
    paths = stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".svg")
    for path, fmt in zip(paths, ("png", "svg")):
        write_atomically(path, figure_bytes(figure, fmt))
    return paths


def _omitted(values: Mapping[str, float], omitted: Mapping[str, list[float]]) -> bool:
    return any(
        name in values and any(math.isclose(float(values[name]), level, abs_tol=1e-9) for level in levels)
        for name, levels in omitted.items()
    )


def _index(levels: list[float], value: float) -> int:
    return next(i for i, level in enumerate(levels) if math.isclose(level, float(value), abs_tol=1e-9))


def _palette(count: int) -> list[Any]:
    colours = matplotlib.colormaps["tab10" if count <= 10 else "tab20"].colors
    return [colours[i % len(colours)] for i in range(max(count, 1))]


def _title(manifest: Mapping[str, Any]) -> str:
    figure = manifest.get("figure")
    return f"{manifest['name']} ({figure} of the paper)" if figure else str(manifest["name"])
