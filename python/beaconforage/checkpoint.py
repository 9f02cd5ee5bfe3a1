"""Checkpoints: resume a run from where it stopped, or fork it with changed settings.

A run's controllers are suspended coroutines, which cannot be saved, so a checkpoint
holds no state: it holds what determines the state (the seed, and the scenario in force
from each step on) and a digest of the state at each checkpointed step. A run is a pure
function of those, so resuming replays it to its last checkpoint, checks the digest
there, and goes on; its results are byte for byte those of a run never stopped
(docs/decisions.md, D52).

Example:
    >>> from beaconforage import Simulation
    >>> sim = Simulation("validation", seed=1)
    >>> sim.step(800)
    800
    >>> checkpoints = sim.checkpoint()
    >>> same = Simulation.resume(checkpoints)           # replayed to step 800 and checked
    >>> wider = Simulation.fork(checkpoints, {"p_occlude": "0.3"})  # the same swarm, from step 800 on
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from beaconforage.errors import CheckpointError
from beaconforage.files import write_atomically
from beaconforage.scenario import Scenario, ScenarioError, scenario_from

if TYPE_CHECKING:
    from beaconforage.run import Simulation

__all__ = ["CHECKPOINT_SUFFIX", "Checkpointer", "Checkpoints", "Mark", "Phase", "check_fork"]

FORMAT = "beaconforage checkpoints"
VERSION = 1
CHECKPOINT_SUFFIX = ".checkpoint.json"
"""How checkpoint files are named by default: `NAME-seedS.checkpoint.json`."""

FORKABLE = ("name", "steps", "events", "probabilities.p_give_up", "probabilities.p_occlude", "probabilities.p_unreliable")
"""What a fork may change (with every key of the `world` table): what the world decides
from step to step. The controllers' parameters live in their suspended coroutines, and
the rest is fixed when the run is set up."""

_CONTROLLER_KEYS = ("controller.", "probabilities.")


@dataclasses.dataclass(frozen=True)
class Mark:
    """The state of a run at `step`, as its digest (`Simulation.state_digest`)."""

    step: int
    digest: str


@dataclasses.dataclass(frozen=True)
class Phase:
    """From step `start` on (after that step's checkpoint), the run is under `scenario`."""

    start: int
    scenario: Scenario


@dataclasses.dataclass(frozen=True)
class Checkpoints:
    """A run's checkpoints: enough to replay it to any of its marks.

    Attributes:
        seed: The run's seed.
        phases: The scenario in force from step 0 on, then each fork's, in step order.
        marks: The checkpointed states, in step order.
        every: Steps between marks, as the run was asked for (None: marks taken by hand).
    """

    seed: int
    phases: tuple[Phase, ...]
    marks: tuple[Mark, ...] = ()
    every: int | None = None

    @property
    def scenario(self) -> Scenario:
        """The scenario in force at the last mark (the last phase's)."""
        return self.phases[-1].scenario

    def mark(self, step: int | None = None) -> Mark:
        """The mark at `step`, or the last one.

        Raises:
            ValueError: If there is no mark at `step` (or none at all); names those there are.
        """
        if not self.marks:
            raise ValueError("no checkpoint taken yet")
        if step is None:
            return self.marks[-1]
        for mark in self.marks:
            if mark.step == step:
                return mark
        shown = ", ".join(str(m.step) for m in self.marks[:12]) + (", ..." if len(self.marks) > 12 else "")
        raise ValueError(f"no checkpoint at step {step} (there are at steps {shown})")

    def upto(self, step: int) -> Checkpoints:
        """These checkpoints as they were at the mark at `step`: later marks dropped, and
        the phases from that step on (a phase starts after its step's mark)."""
        phases = tuple(p for p in self.phases if p.start < step or p.start == 0)
        return dataclasses.replace(self, phases=phases, marks=tuple(m for m in self.marks if m.step <= step))

    def to_json(self) -> bytes:
        """The file's bytes: canonical JSON, so equal checkpoints give equal files."""
        document = {
            "format": FORMAT,
            "version": VERSION,
            "seed": self.seed,
            "every": self.every,
            "phases": [{"start": p.start, "scenario": p.scenario.to_core()} for p in self.phases],
            "marks": [{"step": m.step, "digest": m.digest} for m in self.marks],
        }
        return json.dumps(document, indent=1, sort_keys=True, allow_nan=False).encode() + b"\n"

    def save(self, path: str | Path) -> None:
        """Write the checkpoints to `path` atomically (never a partial file)."""
        write_atomically(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> Checkpoints:
        """Read a checkpoint file.

        Raises:
            CheckpointError: If it cannot be read or is not a valid checkpoint file; one
                line naming the file and what is wrong where.
        """
        path = Path(path)
        try:
            document = json.loads(path.read_bytes())
        except OSError as error:
            raise CheckpointError(f"{path}: {error.strerror or error}") from None
        except (ValueError, UnicodeDecodeError):
            raise CheckpointError(f"{path}: not a checkpoint file (not JSON)") from None
        return cls.from_document(document, str(path))

    @classmethod
    def from_document(cls, document: Any, source: str) -> Checkpoints:
        """Checkpoints from a checkpoint file's parsed JSON; `source` names it in errors."""

        def fail(where: str, message: str) -> CheckpointError:
            return CheckpointError(f"{source}: {where}: {message}")

        if not isinstance(document, dict) or document.get("format") != FORMAT:
            raise CheckpointError(f"{source}: not a checkpoint file (no \"format\": \"{FORMAT}\")")
        if document.get("version") != VERSION:
            raise fail("version", f"{document.get('version')!r}; this beaconforage reads version {VERSION}")
        seed = document.get("seed")
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= 2**64 - 1:
            raise fail("seed", f"{seed!r}: an integer from 0 to 2**64 - 1")
        every = document.get("every")
        if every is not None and (not isinstance(every, int) or isinstance(every, bool) or every < 1):
            raise fail("every", f"{every!r}: a whole number of steps, at least 1, or null")
        phases_data, marks_data = document.get("phases"), document.get("marks")
        if not isinstance(phases_data, list) or not phases_data:
            raise fail("phases", "a list of at least one {start, scenario}")
        if not isinstance(marks_data, list):
            raise fail("marks", "a list of {step, digest}")
        phases: list[Phase] = []
        for i, entry in enumerate(phases_data):
            start = entry.get("start") if isinstance(entry, dict) else None
            previous = phases[-1].start if phases else -1
            if not isinstance(start, int) or isinstance(start, bool) or start <= previous or (i == 0) != (start == 0):
                raise fail(f"phases[{i}].start", f"{start!r}: the first phase starts at 0, each later one after the one before")
            data = entry.get("scenario")
            if not isinstance(data, dict):
                raise fail(f"phases[{i}].scenario", "a scenario table")
            try:
                phases.append(Phase(start, scenario_from(data, f"{source}: phases[{i}].scenario")))
            except ScenarioError as error:
                raise CheckpointError(str(error)) from None
        marks: list[Mark] = []
        for i, entry in enumerate(marks_data):
            step = entry.get("step") if isinstance(entry, dict) else None
            digest = entry.get("digest") if isinstance(entry, dict) else None
            if not isinstance(step, int) or isinstance(step, bool) or step <= (marks[-1].step if marks else 0):
                raise fail(f"marks[{i}].step", f"{step!r}: a step after the mark before (and after 0)")
            if not (isinstance(digest, str) and len(digest) == 64 and all(c in "0123456789abcdef" for c in digest)):
                raise fail(f"marks[{i}].digest", f"{digest!r}: 64 lowercase hex digits")
            marks.append(Mark(step, digest))
        return cls(seed, tuple(phases), tuple(marks), every)


def check_fork(in_force: Scenario, fork: Scenario, at: int) -> None:
    """Refuse a fork at step `at` from `in_force` to `fork` that changes what a fork cannot.

    Raises:
        ValueError: Naming the first key that may not change, its new value and why.
    """
    old, new = _flat(in_force.to_core()), _flat(fork.to_core())
    for key in sorted(old.keys() | new.keys()):
        if old.get(key) == new.get(key) or key == "events":
            continue
        if key in FORKABLE or key.startswith("world."):
            continue
        why = (
            "the controllers' parameters live in their suspended coroutines and cannot change during a run"
            if key.startswith(_CONTROLLER_KEYS)
            else "it is fixed when the run is set up"
        )
        raise ValueError(f"{key} = {new.get(key)!r}: a fork cannot change it ({why}); start a new run instead")
    past = [e for e in in_force.to_core()["events"] if e["step"] <= at]
    kept = [e for e in fork.to_core()["events"] if e["step"] <= at]
    if past != kept:
        raise ValueError(
            f"events = {kept!r}: the events up to step {at} have happened already ({past!r}); a fork changes only later ones"
        )
    if fork.steps <= at:
        raise ValueError(f"steps = {fork.steps}: the fork is at step {at} already")
    if at == in_force.steps and at % in_force.measure_every != 0:
        raise ValueError(
            f"steps = {fork.steps}: the run ended at step {at} with a short last measurement window "
            f"(measure_every = {in_force.measure_every}); a longer fork would keep that row in its middle"
        )


def _flat(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A scenario dict's values by dotted key (lists, such as events, as one value)."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, Mapping):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat


class Checkpointer:
    """Takes a run along its checkpoints, as `beaconforage.run` steps it: at each mark up
    to `replay_to` it checks the state's digest; every `every` steps and at the last
    it marks the state and saves the file (if it has a path); then it puts a phase starting at that step in
    force. A mark is always the state before that step's phase change.

    Args:
        checkpoints: The run so far: the phases to put in force (the first is the
            scenario the run is set up with) and the marks already taken.
        path: Where to save the checkpoints at each new mark (None: kept in memory).
        every: Steps between new marks (None: no new marks).
        replay_to: The replay meets every mark of `checkpoints` up to this step (usually
            the last mark's).
        source: How errors name the checkpoints (their file).
    """

    def __init__(
        self,
        checkpoints: Checkpoints,
        path: Path | None = None,
        every: int | None = None,
        replay_to: int = 0,
        source: str = "checkpoint",
    ) -> None:
        if every is not None and every < 1:
            raise ValueError(f"--checkpoint-every {every}: at least 1 step")
        self.checkpoints = dataclasses.replace(checkpoints, every=every if every is not None else checkpoints.every)
        self.path = path
        self.every = every
        self._to_meet = [mark for mark in checkpoints.marks if mark.step <= replay_to]
        self.source = source
        self._pending = list(checkpoints.phases[1:])

    def steps_to_next(self, step: int) -> int:
        """Steps from `step` to the next step this has something to do at."""
        due = [p.start for p in self._pending] + [m.step for m in self._to_meet]
        if self.every is not None:
            due.append(step + self.every - step % self.every)
        later = [d - step for d in due if d > step]
        return min(later) if later else 2**63

    def observe(self, simulation: Simulation) -> None:
        """Check, mark and change phase as due at the simulation's step."""
        now = simulation.now
        if self._to_meet and now == self._to_meet[0].step:
            wanted, digest = self._to_meet.pop(0).digest, simulation.state_digest()
            if digest != wanted:
                raise CheckpointError(
                    f"{self.source}: the replay reached another state at step {now} than the one checkpointed "
                    f"(digest {digest[:12]}..., not {wanted[:12]}...): this build of beaconforage "
                    "runs this scenario differently, so the run cannot be continued; start it again"
                )
        last = self.checkpoints.marks[-1].step if self.checkpoints.marks else 0
        if self.every is not None and (now % self.every == 0 or simulation.finished) and now > last:
            mark = Mark(now, simulation.state_digest())
            self.checkpoints = dataclasses.replace(self.checkpoints, marks=self.checkpoints.marks + (mark,))
            if self.path is not None:
                self.checkpoints.save(self.path)
        while self._pending and self._pending[0].start == now:
            simulation.amend(self._pending.pop(0).scenario)
