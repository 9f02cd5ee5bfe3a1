"""One way to write each kind of number in the report (beaconforage.text)."""

from __future__ import annotations

import math

import pytest
from beaconforage.text import interval, number, p_value, setting, share, when


@pytest.mark.parametrize(
    ("p", "name", "expected"),
    [
        (0.0321, "p", "p = 0.032"),
        (0.91, "p_adj", "p_adj = 0.910"),
        (0.001, "p", "p = 0.001"),
        (0.000999, "p", "p < 0.001"),
        (0.0, "p", "p < 0.001"),  # constant treatments that differ
        (1e-20, "p_adj", "p_adj < 0.001"),
        (math.nan, "p", "p undefined"),
        (0.0321, "", "0.032"),  # a table's cell
        (1e-20, "", "< 0.001"),
        (math.nan, "", "undefined"),
    ],
)
def test_a_p_value_has_three_decimals_and_a_floor_of_one_in_a_thousand(p, name, expected):
    assert p_value(p, name) == expected


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (0.55312, "0.553"),
        (27.46, "27.5"),
        (5.0, "5"),
        (908.4, "908"),
        (999.7, "1,000"),  # not 1e+03
        (1234.5, "1,234"),
        (-1234.5, "-1,234"),
        (0.0000123, "1.23e-05"),
        (math.inf, "inf"),
        (math.nan, "undefined"),
    ],
)
def test_a_measured_number_has_three_significant_digits_and_no_exponent_from_100_on(value, expected):
    assert number(value) == expected


def test_a_difference_carries_its_sign():
    result = [number(v, signed=True) for v in (1.5, -1.5, 0.0, 1234.5)]
    assert result == ["+1.5", "-1.5", "+0", "+1,234"]


def test_an_interval_is_two_numbers_or_undefined():
    result = [interval(2.5166, 7.4834), interval(math.nan, 3.0)]
    assert result == ["2.52 to 7.48", "undefined"]


def test_a_share_is_its_percentage_written_as_a_number():
    result = [share(v) for v in (0.8317, 0.25, 1.0, 0.0123, math.nan)]
    assert result == ["83.2%", "25%", "100%", "1.23%", "undefined"]


def test_a_setting_is_written_exactly_as_given():
    result = [setting(0.25), setting(12.0), setting(0.07, percent=True), setting(0.125, percent=True)]
    assert result == ["0.25", "12", "7%", "12.5%"]


def test_a_time_is_in_minutes_up_to_an_hour_then_in_hours():
    result = [when(800), when(3200), when(14400), when(38400)]
    assert result == ["15 min", "60 min", "hour 4.5", "hour 12"]
