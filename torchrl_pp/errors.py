"""User-facing errors: the CLI prints these as one line (problem and fix), without a traceback."""
from __future__ import annotations


class UserError(ValueError):
    """A problem with the user's input; ``str(err)`` names the problem and the fix."""

    def __init__(self, problem: str, fix: str | None = None):
        self.problem, self.fix = problem, fix
        super().__init__(problem if fix is None else f"{problem} Fix: {fix}")
