"""The errors a user's input can cause, beyond `ScenarioError` and `ValueError`, in a module
of their own so that the command line can catch them without loading what raises them."""

from __future__ import annotations

__all__ = ["ResultsError", "SweepError"]


class SweepError(Exception):
    """A sweep that cannot start or go on (one line, naming the directory)."""


class ResultsError(Exception):
    """A directory that is not (or not yet) usable sweep results; one line naming it."""
