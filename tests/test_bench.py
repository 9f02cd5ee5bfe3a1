"""`beaconforage bench`: the benchmark workloads run and report their figures."""

from __future__ import annotations

import pytest

from conftest import beaconforage

pytestmark = pytest.mark.core


def test_bench_quick_reports_every_workload_as_a_markdown_table() -> None:
    result = beaconforage("bench", "--quick", "--repeat", "1")
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.startswith("| ")]
    names = [row.split("|")[1].strip() for row in rows[2:]]
    expected = ["defaults", "validation", "scaling, 100 robots", "scaling, 400 robots", "scaling, 1600 robots"]
    assert names == expected
    for row in rows[2:]:
        nanoseconds = float(row.split("|")[6])
        assert nanoseconds > 0, f"no time measured in {row}"
    assert "peak resident memory" in result.stdout
