"""`beaconforage bench`: the benchmark workloads run and report their figures."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from beaconforage.bench import RUST_SCENARIOS, rust_scenario
from conftest import REPO, beaconforage

pytestmark = pytest.mark.core


def test_bench_quick_reports_every_workload_as_a_markdown_table(tmp_path: Path) -> None:
    result = beaconforage("bench", "--quick", "--repeat", "1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.startswith("| ")]
    names = [row.split("|")[1].strip() for row in rows[2:]]
    expected = ["defaults", "validation", "validation, 64 robots", "occlusion, P_occlude 0.7"] + [
        f"scaling, {robots} robots" for robots in ("100", "400", "1600", "6400", "25600")
    ]
    assert names == expected
    for row in rows[2:]:
        nanoseconds = float(row.split("|")[8])
        assert nanoseconds > 0, f"no time measured in {row}"
        assert row.split("|")[6].strip().endswith("%"), f"no setup share in {row}"
    from beaconforage._core import PROFILE_OPTIMISED

    built = "the extension optimised by profile" if PROFILE_OPTIMISED else "the extension not optimised by profile"
    assert re.search(rf"peak resident memory \d+ MiB; {built}", result.stdout), result.stdout
    # Then a sweep's run file: an occlusion replicate's 48 measurement rows (38,400 steps,
    # one every 800), encoded and stored as a sweep does.
    files = re.search(
        r"run file \(occlusion, 48 rows x (\d+) columns, \d+ KiB\), best and median of 20: "
        r"encoded in ([\d.]+) and ([\d.]+) ms, written in ([\d.]+) and ([\d.]+) ms",
        result.stdout,
    )
    assert files is not None, result.stdout
    from beaconforage._core import MEASUREMENT_COLUMNS

    columns, *milliseconds = files.groups()
    assert int(columns) > len(MEASUREMENT_COLUMNS), "the run's metadata columns are missing"
    assert all(float(ms) > 0 for ms in milliseconds), files[0]
    assert not list(tmp_path.iterdir()), "the run files were left behind"


@pytest.mark.parametrize("name", sorted(RUST_SCENARIOS))
def test_the_rust_benchmarks_run_the_scenarios_of_the_toml_files(name: str) -> None:
    written = (REPO / "benches" / "scenarios" / f"{name}.json").read_text()
    assert written == rust_scenario(name), f"benches/scenarios/{name}.json is stale: see bench.rust_scenario"
