"""How the report writes a number: one rule for each kind, used by the report, the paper's
checks, the statistics' descriptions and the figures' labels.

- A p-value: three decimals, and below 0.001 `< 0.001` (APA style): `p = 0.032`,
  `p_adj < 0.001`.
- A measured number (a mean, sd, F, a mean count): three significant digits, whole with
  thousands separators from 100 on: `0.553`, `27.5`, `908`, `1,235`.
- A whole number (runs, a step): with thousands separators, `12,800`, as `f"{n:,}"` and
  `number` both write it.
- A share: that number, in percent: `83.2%`, `100%`.
- A setting, a value someone chose (a factor's level, alpha, a threshold): exactly as
  given, in percent for a probability: `0.25`, `25%`.
- A time: the paper's units, `45 min`, `hour 12` (800 steps are 15 minutes).

An undefined value (NaN) is `undefined`.

Example:
    >>> from beaconforage import text
    >>> text.p_value(0.0321), text.p_value(2e-9, "p_adj"), text.number(1234.5), text.share(0.8317)
    ('p = 0.032', 'p_adj < 0.001', '1,234', '83.2%')
"""

from __future__ import annotations

import math

from beaconforage.snapshots import STEPS_PER_HOUR

__all__ = ["UNDEFINED", "interval", "number", "p_value", "setting", "share", "when"]

UNDEFINED = "undefined"
"""How a NaN is written."""

_P_FLOOR = 0.001  # smaller p-values are all `< 0.001`: their digits say nothing more


def p_value(p: float, name: str = "p") -> str:
    """`p = 0.032`, `p < 0.001`, `p undefined`; with `name=""` only the value, for a
    table's cell: `0.032`, `< 0.001`, `undefined`."""
    if math.isnan(p):
        said = UNDEFINED
    elif p < _P_FLOOR:
        said = f"< {_P_FLOOR}"
    else:
        said = f"= {p:.3f}"
    return f"{name} {said}" if name else said.removeprefix("= ")


def number(value: float, *, signed: bool = False) -> str:
    """A measured number: `0.553`, `27.5`, `1,234`, `inf`, `undefined`; `+1.5` with `signed`."""
    if math.isnan(value):
        return UNDEFINED
    sign = "+" if signed else ""
    # From 100 on, three significant digits would need an exponent (1.23e+03).
    return f"{value:{sign},.0f}" if abs(value) >= 100 else f"{value:{sign}.3g}"


def interval(low: float, high: float) -> str:
    """`2.52 to 7.48`, or `undefined` if either end is."""
    if math.isnan(low) or math.isnan(high):
        return UNDEFINED
    return f"{number(low)} to {number(high)}"


def share(value: float) -> str:
    """A fraction as a percentage, written as any number: `83.2%`, `5%`, `undefined`."""
    return UNDEFINED if math.isnan(value) else f"{number(value * 100)}%"


def setting(value: float, *, percent: bool = False) -> str:
    """A chosen value, exactly: `0.25`, `12`, or `25%` with `percent` (for a probability)."""
    return f"{value * 100:g}%" if percent else f"{value:g}"


def when(step: int) -> str:
    """`45 min` up to an hour, then `hour 4.5`, `hour 12`."""
    minutes = step * 60 / STEPS_PER_HOUR
    if minutes <= 60:
        return f"{minutes:g} min"
    return f"hour {minutes / 60:g}"
