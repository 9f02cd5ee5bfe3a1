"""The errors a user's input can cause, beyond `ValueError`, in a module of their own so
that the command line can catch them without loading what raises them."""

from __future__ import annotations

__all__ = ["CheckpointError", "ResultsError", "ScenarioError", "SweepError"]


class SweepError(Exception):
    """A sweep that cannot start or go on (one line, naming the directory)."""


class ResultsError(Exception):
    """A directory that is not (or not yet) usable sweep results; one line naming it."""


class CheckpointError(Exception):
    """A checkpoint file that cannot be read, or a replay that does not meet it; one line
    naming the file."""


class ScenarioError(Exception):
    """A scenario that cannot be used, with where and why, as one line.

    `str(error)` reads like `scenarios/x.toml: probabilities.p_occlude = 1.5: must be at
    most 1`, naming the file (or the `--set` override) the bad value came from.

    Attributes:
        source: The file path, or the override (`--set KEY=VALUE`), that is at fault.
        key: The dotted key (`beacons.placed[3].x`), or None for the whole file.
        value: The offending value as written, or None when there is none to show.
        reason: What is wrong, e.g. `must be at most 1`.
        more: How many further problems were found and not reported.
    """

    def __init__(
        self,
        source: str,
        reason: str,
        key: str | None = None,
        value: str | None = None,
        more: int = 0,
    ) -> None:
        self.source = source
        self.key = key
        self.value = value
        self.reason = reason
        self.more = more
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [self.source, self.reason]
        if self.key:
            parts.insert(1, self.key if self.value is None else f"{self.key} = {self.value}")
        line = ": ".join(parts)
        if self.more:
            line += f" (and {self.more} more problem{'s' if self.more > 1 else ''})"
        return " ".join(line.splitlines())  # one line, whatever a message contained
