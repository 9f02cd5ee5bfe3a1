"""The errors a user's input can cause, beyond `ScenarioError` and `ValueError`, in a module
of their own so that the command line can catch them without loading what raises them."""

from __future__ import annotations

__all__ = ["CheckpointError", "ResultsError", "SweepError"]


class SweepError(Exception):
    """A sweep that cannot start or go on (one line, naming the directory)."""


class ResultsError(Exception):
    """A directory that is not (or not yet) usable sweep results; one line naming it."""


class CheckpointError(Exception):
    """A checkpoint file that cannot be read, or a replay that does not meet it; one line
    naming the file."""
