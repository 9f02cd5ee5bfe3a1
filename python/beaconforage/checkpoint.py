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
from beaconforage.scenario import Override, Scenario, ScenarioError, scenario_from

if TYPE_CHECKING:
    from beaconforage.run import Simulation

__all__ = ["CHECKPOINT_SUFFIX", "Checkpointer", "Checkpoints", "Mark", "Phase", "check_fork"]

FORMAT = "beaconforage checkpoints"
VERSION = 1
CHECKPOINT_SUFFIX = ".checkpoint.json"
"""How checkpoint files are named by default: `NAME-seedS.checkpoint.json`."""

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

    def fork(self, changes: Mapping[str, str] | Sequence[Override], at: int | None = None) -> tuple[Checkpoints, Mark]:
        """The plan of a fork at the mark at step `at` (default the last), and that mark:
        these checkpoints up to it, then the scenario in force there changed by `changes`
        (overrides, as `load_scenario` takes them) from that step on.

        Raises:
            ValueError: If there is no mark at `at`, or a change is one a fork cannot make.
            ScenarioError: If an override is malformed or a value invalid.
        """
        mark = self.mark(at)
        base = self.upto(mark.step)
        changed = scenario_from(base.scenario.to_core(), f"the scenario in force at step {mark.step}", changes)
        check_fork(base.scenario, changed, mark.step)
        return dataclasses.replace(base, phases=base.phases + (Phase(mark.step, changed),)), mark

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
            if not isinstance(entry, dict):
                raise fail(f"phases[{i}]", f"{entry!r}: a table {{start, scenario}}")
            start, data = entry.get("start"), entry.get("scenario")
            if not _is_step(start) or (i == 0) != (start == 0) or (phases and not phases[-1].start < start <= phases[-1].scenario.steps):
                raise fail(f"phases[{i}].start", f"{start!r}: the first phase starts at 0, each later one after the one before and by its end")
            if not isinstance(data, dict):
                raise fail(f"phases[{i}].scenario", "a scenario table")
            try:
                scenario = scenario_from(data, f"{source}: phases[{i}].scenario")
                if phases:
                    check_fork(phases[-1].scenario, scenario, start)
            except ScenarioError as error:
                raise CheckpointError(str(error)) from None
            except ValueError as error:
                raise fail(f"phases[{i}].scenario", str(error)) from None
            phases.append(Phase(start, scenario))
        marks: list[Mark] = []
        for i, entry in enumerate(marks_data):
            if not isinstance(entry, dict):
                raise fail(f"marks[{i}]", f"{entry!r}: a table {{step, digest}}")
            step, digest = entry.get("step"), entry.get("digest")
            # A mark is the state before its step's phase change: the phase before is in force.
            in_force = [p for p in phases if p.start < step or p.start == 0][-1].scenario if _is_step(step) else None
            if in_force is None or step <= (marks[-1].step if marks else -1) or step > in_force.steps:
                raise fail(f"marks[{i}].step", f"{step!r}: a step after the mark before, and not after the run's end")
            if not (isinstance(digest, str) and len(digest) == 64 and all(c in "0123456789abcdef" for c in digest)):
                raise fail(f"marks[{i}].digest", f"{digest!r}: 64 lowercase hex digits")
            marks.append(Mark(step, digest))
        return cls(seed, tuple(phases), tuple(marks), every)


def check_fork(in_force: Scenario, fork: Scenario, at: int) -> None:
    """Refuse a fork at step `at` from `in_force` to `fork` that changes what a fork cannot:
    only `name`, `steps` (after `at`), the events after `at`, `p_give_up`, `p_occlude`,
    `p_unreliable` and the `world` table may change (`_core.fork_refusal`, the rule the
    simulator itself applies).

    Raises:
        ValueError: Naming the first key that may not change, its new value and why.
    """
    from beaconforage._core import fork_refusal

    refusal = fork_refusal(in_force.to_core(), fork.to_core(), at)
    if refusal is not None:
        raise ValueError(refusal)


def _is_step(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= 2**64 - 1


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
            raise ValueError(f"every {every}: at least 1 step between checkpoints")
        self.checkpoints = dataclasses.replace(checkpoints, every=every if every is not None else checkpoints.every)
        self.path = path
        self.every = every
        self._to_meet = [mark for mark in checkpoints.marks if mark.step <= replay_to]
        self.source = source
        self._pending = list(checkpoints.phases[1:])

    @property
    def final(self) -> Scenario:
        """The scenario the run ends under (its last phase's)."""
        return self.checkpoints.scenario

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
                    f"(digest {digest[:12]}..., not {wanted[:12]}...): the file was edited, or this build of "
                    "beaconforage runs the scenario differently; the run cannot be continued, start it again"
                )
        last = self.checkpoints.marks[-1].step if self.checkpoints.marks else 0
        if self.every is not None and (now % self.every == 0 or simulation.finished) and now > last:
            mark = Mark(now, simulation.state_digest())
            self.checkpoints = dataclasses.replace(self.checkpoints, marks=self.checkpoints.marks + (mark,))
            if self.path is not None:
                self.checkpoints.save(self.path)
        while self._pending and self._pending[0].start == now:
            simulation.amend(self._pending.pop(0).scenario)
