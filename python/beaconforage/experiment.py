"""Experiment files: a base scenario, the factors an experiment varies, and its runs.

An experiment is a grid: the treatments are the cross product of its factors' values (the
last factor varying fastest), each run `runs` times with seeds derived from (experiment
name, treatment, replicate) alone, so results never depend on order, batching or the
number of workers. The files live in `scenarios/experiments/`.

A reading (`scenarios/experiments/readings/`) is another reading of one of the paper's
ambiguous passages, as a set of overrides; `load_experiment(..., reading=...)` runs an
experiment under it. The seeds stay those of the experiment, so a reading and the
defaults are compared on the same random streams.

Example:
    >>> from beaconforage.experiment import load_experiment
    >>> experiment = load_experiment("scenarios/experiments/occlusion.toml")
    >>> [t.label for t in experiment.treatments()][:2]
    ['P_occlude=0', 'P_occlude=0.1']
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from beaconforage.diagnostics import constraint, format_value, translate
from beaconforage.overrides import parse_value, resolve_key
from beaconforage.scenario import (
    SCENARIO_KEYS,
    SCENARIOS,
    Override,
    Scenario,
    ScenarioError,
    named_file,
    read_toml,
    scenario_from,
)

__all__ = [
    "PAPER_EXPERIMENTS",
    "PAPER_READINGS",
    "Experiment",
    "Factor",
    "Reading",
    "Treatment",
    "experiment_path",
    "load_experiment",
    "load_reading",
    "reading_path",
    "replicate_seed",
]

_SEED_MASK = 2**63 - 1  # seeds fit a signed 64-bit column


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Factor(_Table):
    """One thing an experiment varies.

    Attributes:
        name: Column name of the factor in the results (`p_occlude`).
        label: How figures and reports name it (`P_occlude`).
        keys: Scenario keys the factor sets, all to the same value (the removal
            experiment sets `p_optimize` and `p_remove` together).
        values: The factor's levels, in the order figures list them.
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    label: str = ""
    keys: list[str] = Field(min_length=1)
    values: list[float | int] = Field(min_length=1)

    def title(self) -> str:
        """The label, or the name when no label was given."""
        return self.label or self.name


class Reading(_Table):
    """Another reading of a passage of the paper that SPEC.md decides one way (D-numbers).

    Attributes:
        name: Short name, also the results directory's (`d12-first`).
        decision: The decision it reads otherwise (`D12`).
        label: How reports name it, in a few words.
        description: The reading, and the paper's words it reads.
        experiments: The paper's experiments the decision can change; `reproduce` runs
            these under the reading.
        set: The overrides that make the reading, applied after the experiment's own.
        source: The reading file's path (filled in by `load_reading`).
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9-]*$")
    decision: str = Field(pattern=r"^D[0-9]+$")
    label: str = Field(min_length=1)
    description: str = ""
    experiments: list[str] = Field(min_length=1)
    set: dict[str, Any] = Field(min_length=1)
    source: str = ""


class Experiment(_Table):
    """A whole experiment of the paper, as its file says.

    Attributes:
        name: Short name, also part of every seed (`occlusion`).
        description: What the paper did, in a sentence.
        figure: The paper's figure or table it reproduces.
        scenario: The base scenario file, relative to the experiment file.
        runs: Replicates per treatment (100 in the paper).
        metric: The measurement the paper plots and tests.
        set: Overrides applied to the base scenario in every treatment.
        factors: What varies; treatments are their cross product.
        reading: The reading it runs under, if any (`load_experiment(..., reading=...)`).
        source: The experiment file's path (filled in by `load_experiment`).
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9-]*$")
    description: str = ""
    figure: str = ""
    scenario: str
    runs: int = Field(100, ge=1)
    metric: Literal["pellets_delivered", "pellets_window"] = "pellets_window"
    set: dict[str, Any] = Field(default_factory=dict)
    factors: list[Factor] = Field(min_length=1)
    reading: Reading | None = None
    source: str = ""

    @model_validator(mode="after")
    def _distinct_factors_and_values(self) -> Experiment:
        names = [factor.name for factor in self.factors]
        if len(set(names)) != len(names):
            raise ValueError(f"factor names must differ: {names}")
        for index, factor in enumerate(self.factors):
            repeated = sorted({v for v in factor.values if factor.values.count(v) > 1})
            if repeated:  # two treatments alike, with seeds alike: the same runs twice
                raise constraint(f"factors[{index}].values", format_value(factor.values), f"{repeated[0]:g} appears twice")
        return self

    def _overrides(self) -> list[Override]:
        """The experiment's own overrides, then its reading's."""
        overrides = [Override(key, value, f"{self.source}: set.{key}") for key, value in self.set.items()]
        if self.reading is not None:
            overrides += [
                Override(key, value, f"{self.reading.source}: set.{key}") for key, value in self.reading.set.items()
            ]
        return overrides

    def base_path(self) -> Path:
        """The base scenario file."""
        return (Path(self.source).parent / self.scenario).resolve()

    def treatments(self) -> list[Treatment]:
        """Every treatment, the last factor varying fastest, each with its scenario.

        The base scenario file is read once per call, and the treatments of an experiment
        (with the same base file's contents) are built once per process: planning,
        fingerprinting and resuming a sweep of many treatments all ask for them.
        """
        base = self.base_path()
        data = read_toml(base)
        key = self.model_dump_json() + json.dumps(data, sort_keys=True, default=str)
        if key not in _TREATMENTS:
            _TREATMENTS[key] = self._build_treatments(data, str(base))
            while len(_TREATMENTS) > _TREATMENTS_KEPT:
                _TREATMENTS.pop(next(iter(_TREATMENTS)))
        return list(_TREATMENTS[key])

    def _build_treatments(self, data: dict[str, Any], base: str) -> list[Treatment]:
        treatments = []
        for index, levels in enumerate(itertools.product(*(f.values for f in self.factors))):
            values = {factor.name: level for factor, level in zip(self.factors, levels)}
            label = ", ".join(f"{factor.title()}={level:g}" for factor, level in zip(self.factors, levels))
            overrides = self._overrides()
            for factor, level in zip(self.factors, levels):
                overrides += [Override(key, level, f"{self.source}: factor {factor.name}") for key in factor.keys]
            treatments.append(Treatment(index, label, values, scenario_from(data, base, overrides)))
        return treatments

    def fingerprint(self) -> str:
        """sha256 of what determines the results: everything but `runs`, plus every
        treatment's resolved scenario (so an edited base scenario counts as a change)."""
        # A reading's overrides show in every treatment's scenario hash.
        described = self.model_dump(exclude={"runs", "source", "description", "figure", "reading"})
        described["scenarios"] = [t.scenario.scenario_hash() for t in self.treatments()]
        canonical = json.dumps(described, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()


_TREATMENTS: dict[str, list[Treatment]] = {}
_TREATMENTS_KEPT = 16  # experiments whose treatments stay built (reproduce has 27)


@dataclasses.dataclass(frozen=True)
class Treatment:
    """One cell of an experiment's grid.

    Attributes:
        index: Position in `Experiment.treatments()`.
        label: `P_occlude=0.3, P_remove=0.25`.
        values: Factor name to level.
        scenario: The scenario the treatment runs.
    """

    index: int
    label: str
    values: dict[str, float | int]
    scenario: Scenario


def replicate_seed(experiment: str, values: dict[str, float | int], replicate: int) -> int:
    """The seed of one replicate: a hash of (experiment name, treatment, replicate) only.

    Example:
        >>> replicate_seed("occlusion", {"p_occlude": 0.3}, 0) == replicate_seed("occlusion", {"p_occlude": 0.3}, 0)
        True
    """
    key = json.dumps([experiment, values, replicate], sort_keys=True, separators=(",", ":"))
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") & _SEED_MASK


EXPERIMENTS = SCENARIOS / "experiments"
READINGS = EXPERIMENTS / "readings"

PAPER_EXPERIMENTS = ["validation", "occlusion", "removal", "reliability", "strip-removal"]
"""The paper's experiments, in its order (sections 5.1 to 6.3)."""

PAPER_READINGS = ["d12-first", "d14-per-look", "d21-first", "d30-first", "d46-together"]
"""The other readings of the decisions issue 9 revisited, in D-number order."""


def experiment_path(name_or_path: str | Path) -> Path:
    """An experiment file given as a path, or by name (`occlusion`) from
    scenarios/experiments."""
    return named_file(name_or_path, EXPERIMENTS)


def reading_path(name_or_path: str | Path) -> Path:
    """A reading file given as a path, or by name (`d12-first`) from
    scenarios/experiments/readings."""
    return named_file(name_or_path, READINGS)


def load_reading(path: str | Path) -> Reading:
    """Read and validate a reading file.

    Raises:
        ScenarioError: If the file or a key is invalid; one line naming the file, the key
            and the value.
    """
    source = str(path)
    data = read_toml(path)
    try:
        return Reading.model_validate({**data, "source": source})
    except ValidationError as error:
        first, *rest = error.errors(include_url=False)
        raise translate(first, data, source, {}, len(rest), Reading) from None


def load_experiment(path: str | Path, runs: int | None = None, reading: str | Path | None = None) -> Experiment:
    """Read and validate an experiment file, and every treatment's scenario.

    Args:
        path: A TOML experiment file.
        runs: Replicates per treatment instead of the file's.
        reading: A reading file (or the name of one in scenarios/experiments/readings)
            whose overrides every treatment takes on top of the experiment's own.

    Raises:
        ScenarioError: If the file, a key, a factor value or a resulting scenario is
            invalid, or the reading sets a key one of the factors varies; one line naming
            the file, the key and the value.
    """
    source = str(path)
    data = read_toml(path)
    if runs is not None:
        if runs < 1:
            raise ScenarioError(f"--runs {runs}", "must be at least 1")
        data["runs"] = runs
    try:
        experiment = Experiment.model_validate({**data, "source": source})
    except ValidationError as error:
        first, *rest = error.errors(include_url=False)
        raise translate(first, data, source, {}, len(rest), Experiment) from None
    if not experiment.base_path().is_file():
        raise ScenarioError(source, "no such scenario file", "scenario", repr(experiment.scenario))
    if reading is not None:
        loaded = load_reading(reading_path(reading))
        varied = {key for factor in experiment.factors for key in factor.keys}
        for key in loaded.set:
            if key in varied:
                raise ScenarioError(
                    loaded.source, f"experiment {experiment.name} varies this key itself", f"set.{key}"
                )
        experiment = experiment.model_copy(update={"reading": loaded})
    experiment.treatments()  # every treatment must be a valid scenario: fail now, not mid-sweep
    return experiment


def vary_experiment(scenario: str | Path, varies: list[str], runs: int = 100) -> Experiment:
    """An experiment made on the command line (`sweep SCENARIO --vary KEY=V1,V2,...`): the
    scenario file as the base, one factor per `--vary` (a key as `--set` takes it, bare or
    dotted, and its values), `runs` replicates. Its name, and so its seeds, come from the
    scenario's file name and the keys, so the same command always makes the same runs.

    Raises:
        ScenarioError: For a missing scenario, a malformed `--vary`, an unknown key, a value
            that is not a number, a value given twice, a key varied twice, or a treatment
            that is not a valid scenario; one line naming the option and the value.
    """
    path = named_file(scenario)
    if not path.is_file():
        raise ScenarioError(str(path), "no such scenario file")
    factors = []
    for text in varies:
        key, equals, listed = text.partition("=")
        option = f"--vary {text}"
        if not equals or not key.strip() or not listed.strip():
            raise ScenarioError(option, "give a key and its values, as KEY=V1,V2,...")
        dotted = ".".join(resolve_key(Override(key.strip(), listed, option), SCENARIO_KEYS))
        values = [parse_value(value.strip()) for value in listed.split(",")]
        for value in values:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ScenarioError(option, f"{value!r} is not a number")
        repeated = sorted({v for v in values if values.count(v) > 1})
        if repeated:  # two treatments alike, with seeds alike: the same runs twice
            raise ScenarioError(option, f"{repeated[0]:g} appears twice")
        name = dotted.rsplit(".", 1)[-1]
        factors.append({"name": name, "label": name, "keys": [dotted], "values": values})
    keys = [factor["keys"][0] for factor in factors]
    for key in keys:
        if keys.count(key) > 1:
            raise ScenarioError(f"--vary {key}", "this key is varied twice")
    stem = "".join(c if c.isalnum() else "-" for c in path.stem.lower()).strip("-") or "scenario"
    data = {
        "name": "-".join([stem if stem[0].isalpha() else f"s-{stem}", "vary", *(f["name"].replace("_", "-") for f in factors)]),
        "description": f"{path.name} with {', '.join(keys)} varied (from the command line).",
        "scenario": path.name,
        "runs": runs,
        "factors": factors,
        "source": str(path),
    }
    try:
        experiment = Experiment.model_validate(data)
    except ValidationError as error:
        raise ScenarioError(f"--vary {' --vary '.join(varies)}", error.errors(include_url=False)[0]["msg"]) from None
    experiment.treatments()  # every treatment must be a valid scenario: fail now, not mid-sweep
    return experiment
