"""What one request may spend: a deadline, a stop event and a size limit, checked by the work done for it.

A plan request carries a time limit and may be cancelled; most of its time goes to
generation, which checks both after every token, but grounding a large problem, the
relaxation's h_FF evaluations and shortening a long plan are long loops of their own.
Each takes the request's :class:`Budget` and calls :meth:`Budget.check` every few
thousand iterations (:data:`CHECK_EVERY`), which raises :class:`~gideon_cd.errors.TimeLimitReached`
or :class:`~gideon_cd.errors.WorkCancelled`; the planning layer turns those into a
``timeout`` or ``cancelled`` result. Work that has a useful answer so far (shortening:
the plan as shortened until then) asks :meth:`Budget.exhausted` instead and returns it.

``max_grounding`` bounds the size of a grounding (:mod:`gideon_cd.planners.relaxed`):
a problem whose ground actions could exceed it is refused before any is built.

The budget travels on the simulator of the request (``Simulator(task, budget=...)``),
so everything that works for that simulator honours it without another argument.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from gideon_cd.errors import TimeLimitReached, WorkCancelled

DEFAULT_MAX_GROUNDING = 1_000_000  # ground actions at most (a 700-block blocksworld has 981,400: about 1.5 GB)
CHECK_EVERY = 2048  # iterations of a long loop between two checks (a check costs well under a microsecond)


@dataclass(frozen=True)
class Budget:
    """The limits of one request: ``deadline`` (a :func:`time.monotonic` value), ``stop_event`` and
    ``max_grounding`` (ground actions at most; ``None``: any number). ``Budget()`` has no time limit."""

    deadline: float | None = None
    stop_event: threading.Event | None = None
    max_grounding: int | None = DEFAULT_MAX_GROUNDING

    @classmethod
    def starting(
        cls,
        start: float,
        time_limit: float | None = None,
        stop_event: threading.Event | None = None,
        max_grounding: int | None = DEFAULT_MAX_GROUNDING,
    ) -> Budget:
        """The budget of a request that began at ``start`` (a :func:`time.monotonic` value) with ``time_limit``
        seconds (``None``: no limit)."""
        return cls(None if time_limit is None else start + time_limit, stop_event, max_grounding)

    def exhausted(self) -> str | None:
        """``"cancelled"`` or ``"timeout"`` once the request is cancelled or out of time, else ``None``."""
        if self.stop_event is not None and self.stop_event.is_set():
            return "cancelled"
        if self.deadline is not None and time.monotonic() > self.deadline:
            return "timeout"
        return None

    def check(self, doing: str) -> None:
        """Raise :class:`~gideon_cd.errors.WorkCancelled` or :class:`~gideon_cd.errors.TimeLimitReached` once
        the request is cancelled or out of time; ``doing`` says what was cut short (``"grounding"``)."""
        reason = self.exhausted()
        if reason == "cancelled":
            raise WorkCancelled(f"cancelled while {doing}")
        if reason == "timeout":
            raise TimeLimitReached(f"the time limit ran out while {doing}")


UNLIMITED = Budget(max_grounding=None)  # no deadline, no stop event, no size limit
