"""Reading a sweep's results directory (docs/results-format.md).

Example:
    >>> from beaconforage.results import load_results
    >>> manifest, frame = load_results("results/occlusion")  # doctest: +SKIP
    >>> frame.groupby("label")["pellets_window"].mean()  # doctest: +SKIP
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from beaconforage.errors import ResultsError
from beaconforage.experiment import replicate_seed

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["MANIFEST", "RUNS", "ResultsError", "check_run", "check_runs", "load_manifest", "load_results", "read_runs"]

MANIFEST = "experiment.json"
RUNS = "runs"


def load_manifest(results_dir: str | Path) -> dict[str, Any]:
    """The experiment.json of a results directory.

    Raises:
        ResultsError: If the directory has no readable experiment.json.
    """
    directory = Path(results_dir)
    path = directory / MANIFEST
    if not path.is_file():
        raise ResultsError(f"{directory}: no {MANIFEST} here, so not a sweep's results directory")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise ResultsError(f"{path}: unreadable ({error})") from None


_RUN_NAME = re.compile(r"t(\d{3,})-r(\d{4,})\.parquet")

_CHECKED = ("treatment", "replicate", "seed", "scenario_hash")
"""The columns `check_run` reads."""


def check_run(file: Path, table: pa.Table, experiment: str, treatments: dict[int, dict[str, Any]]) -> None:
    """A run file belongs to its sweep: its name is its (treatment, replicate), its rows
    are that one run, the treatment is in the manifest with this scenario hash, and the
    seed is the one `replicate_seed` gives it. So a copied, renamed or foreign file is
    refused rather than counted.

    Raises:
        ResultsError: Naming the file and what does not match.
    """
    named = _RUN_NAME.fullmatch(file.name)
    if named is None:
        raise ResultsError(f"{file}: not a run file's name (tTTT-rRRRR.parquet)")
    missing = [c for c in _CHECKED if c not in table.column_names]
    if missing:
        raise ResultsError(f"{file}: not a run of a sweep (no column {missing[0]})")
    inside = {c: table.column(c).unique().to_pylist() for c in _CHECKED}
    if any(len(values) != 1 for values in inside.values()):
        raise ResultsError(f"{file}: holds more than one run")
    treatment, replicate = int(named[1]), int(named[2])
    if (inside["treatment"][0], inside["replicate"][0]) != (treatment, replicate):
        raise ResultsError(
            f"{file}: holds treatment {inside['treatment'][0]}, replicate {inside['replicate'][0]}, "
            "not what its name says"
        )
    if treatment not in treatments:
        raise ResultsError(f"{file}: treatment {treatment} is not in experiment.json")
    expected = treatments[treatment]
    if inside["scenario_hash"][0] != expected.get("scenario_hash"):
        raise ResultsError(f"{file}: its scenario is not treatment {treatment}'s in experiment.json")
    if inside["seed"][0] != replicate_seed(experiment, expected.get("values", {}), replicate):
        raise ResultsError(f"{file}: its seed is not replicate {replicate}'s of treatment {treatment}")


def read_runs(directory: Path, manifest: dict[str, Any], whole: bool = True) -> Iterator[pa.Table]:
    """Every finished run file of `directory` (of the experiment `manifest`), read and
    checked (`check_run`), in name order; temporary files (names starting with a dot) are
    skipped. With `whole` False, only the columns the check reads.

    Raises:
        ResultsError: If a run file cannot be read or does not belong.
    """
    treatments = {int(t["index"]): t for t in manifest.get("treatments", [])}
    for file in sorted(p for p in (directory / RUNS).glob("*.parquet") if not p.name.startswith(".")):
        try:
            # A column the file lacks is check_run's to name, not the reader's to refuse.
            columns = None if whole else [c for c in pq.read_schema(file).names if c in _CHECKED]
            table = pq.read_table(file, columns=columns)
        except (OSError, pa.ArrowException) as error:
            raise ResultsError(f"{file}: unreadable run file ({error})") from None
        check_run(file, table, manifest.get("name", ""), treatments)
        yield table


def check_runs(directory: Path, manifest: dict[str, Any]) -> None:
    """Read and check every finished run file of `directory` (`read_runs`), only the
    columns the check needs, keeping none.

    Raises:
        ResultsError: If a run file cannot be read or does not belong.
    """
    for _ in read_runs(directory, manifest, whole=False):
        pass


def load_results(results_dir: str | Path) -> tuple[dict[str, Any], pd.DataFrame]:
    """The experiment.json and every finished run of a results directory.

    Args:
        results_dir: A directory written by `beaconforage sweep`.

    Returns:
        The manifest, and one row per (treatment, replicate, measurement time), sorted by
        treatment, replicate and step; an empty frame when no run has finished yet.
        Temporary files of runs being written (names starting with a dot) are skipped.

    Raises:
        ResultsError: If the directory has no readable experiment.json, or a run file
            cannot be read or does not belong (see `check_run`).
    """
    directory = Path(results_dir)
    manifest = load_manifest(directory)
    tables = list(read_runs(directory, manifest))
    if not tables:
        import pandas as pd

        return manifest, pd.DataFrame()
    frame = pa.concat_tables(tables, promote_options="default").to_pandas()
    frame = frame.sort_values(["treatment", "replicate", "step"], kind="stable").reset_index(drop=True)
    return manifest, frame
