"""Reading a sweep's results directory (docs/results-format.md).

Example:
    >>> from beaconforage.results import load_results
    >>> manifest, frame = load_results("results/occlusion")  # doctest: +SKIP
    >>> frame.groupby("label")["pellets_window"].mean()  # doctest: +SKIP
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["MANIFEST", "RUNS", "ResultsError", "load_manifest", "load_results"]

MANIFEST = "experiment.json"
RUNS = "runs"


class ResultsError(Exception):
    """A directory that is not (or not yet) usable sweep results; one line naming it."""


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
            cannot be read.
    """
    directory = Path(results_dir)
    manifest = load_manifest(directory)
    files = sorted(p for p in (directory / RUNS).glob("*.parquet") if not p.name.startswith("."))
    if not files:
        return manifest, pd.DataFrame()
    tables = []
    for file in files:
        try:
            tables.append(pq.read_table(file))
        except (OSError, pa.ArrowException) as error:
            raise ResultsError(f"{file}: unreadable run file ({error})") from None
    frame = pa.concat_tables(tables, promote_options="default").to_pandas()
    frame = frame.sort_values(["treatment", "replicate", "step"], kind="stable").reset_index(drop=True)
    return manifest, frame
