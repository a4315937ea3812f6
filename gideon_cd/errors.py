"""One exception family for everything a user can get wrong.

Every error carries where it happened (file, line, column, or a JSON path) so the
CLI can print it on one line and exit 2 instead of showing a traceback
(:class:`InternalError`, which is not the user's fault, exits 3).
"""

from __future__ import annotations


class GideonError(Exception):
    """Base of all user-facing errors; ``str()`` is one line with the location first."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        column: int | None = None,
        json_path: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.file = file
        self.line = line
        self.column = column
        self.json_path = json_path

    @property
    def location(self) -> str:
        parts = [self.file or "<text>"]
        if self.line is not None:
            parts.append(str(self.line))
            if self.column is not None:
                parts.append(str(self.column))
        where = ":".join(parts)
        if self.json_path:
            where += f": at {self.json_path}"
        return where

    def __str__(self) -> str:
        has_place = self.file or self.line is not None or self.json_path
        text = f"{self.location}: {self.message}" if has_place else self.message
        return " ".join(text.split("\n"))


class PDDLError(GideonError):
    """A domain or problem file that cannot be read: syntax or meaning."""


class UnsupportedRequirementError(PDDLError):
    """A PDDL requirement gideon-cd does not implement (numeric fluents, durative actions...)."""


class InapplicableActionError(GideonError):
    """An action applied in a state where it is not applicable (unknown, ill-typed, or a false precondition)."""


class PlanSyntaxError(GideonError):
    """Plan text that is not a sequence of actions."""


class ConfigError(GideonError):
    """A DPGC or other JSON configuration that is malformed or does not fit the domain."""


class ModelError(GideonError):
    """A model that cannot be loaded, or is missing."""


class PlannerError(GideonError):
    """A classical planner that is not installed or cannot run at all."""


class InternalError(GideonError):
    """A failure that is not the user's fault (a crash inside generation, say).

    A GideonError so that code which records failures and carries on (the benchmark,
    the service) handles it with the rest; but the service answers it with 500, not
    400, and the CLI exits 3, not 2.
    """


class WorkStopped(GideonError):
    """Work for a request stopped before its end: its time limit ran out, or it was cancelled.

    Raised from deep inside (grounding, the relaxation) where no partial answer exists;
    the planning layer turns it into a plan result of status :attr:`status`, so a caller
    of ``plan()`` sees ``timeout`` or ``cancelled``, never this error.
    """

    status = "stopped"


class TimeLimitReached(WorkStopped):
    """The request's time limit ran out (:class:`~gideon_cd.pddl.budget.Budget`'s deadline)."""

    status = "timeout"


class WorkCancelled(WorkStopped):
    """The request was cancelled (:class:`~gideon_cd.pddl.budget.Budget`'s stop event was set)."""

    status = "cancelled"


class LimitError(GideonError):
    """A request larger than a configured limit allows; the message names the limit and what raises it."""
