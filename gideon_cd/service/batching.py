"""Dynamic batching: concurrent plan requests share generations.

One thread, the batcher, decodes for every batched request. A request is
prepared (parsed, matched to the model's view, its clock started) in its own
worker thread, then joins as a *row*. Each round the batcher takes the next step
of every row and decodes them together, one ``generate`` call per sampling
setting (:func:`gideon_cd.lm.batch.generate_rows`: each row keeps its own
constraint, stopping rule, ``max_steps`` and time limit, so a greedy row plans what
it would plan alone). Rows that end leave and waiting requests take their place at
the next round (continuous refill). When the batcher is idle, the first request
waits at most ``wait_s`` for others, so a burst starts as one batch (the bounded
wait). Each step goes to its request's ``emit`` as soon as its round ends, so every
request streams on its own; a request whose ``stop_event`` is set (client gone,
deadline) leaves before the next round, and mid-round its rows stop at the next token.

Only ``step``-format models batch this way (one short generation per action);
search mode and whole-plan models are planned by their request's own thread.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from gideon_cd.lm.planning import PreparedPlan
from gideon_cd.lm.results import PlannedStep, PlanResult, Status
from gideon_cd.lm.stepwise import StepwiseRun

IDLE_POLL_S = 0.5  # how often an idle batcher checks whether it was closed


class _Row:
    """One request in the batch: its plan, where its events go, and how it ends."""

    def __init__(self, plan: PreparedPlan, emit: Callable[[PlannedStep], None], stop_event: threading.Event) -> None:
        self.plan, self.emit, self.stop_event = plan, emit, stop_event
        self.run = StepwiseRun(plan.context)
        self.ended = threading.Event()
        self.result: PlanResult | None = None
        self.error: BaseException | None = None

    def finish(self, result: PlanResult | None = None, error: BaseException | None = None) -> None:
        self.result, self.error = result, error
        self.ended.set()

    def cancel(self) -> None:
        """End the plan where it is, as a cancelled one (its client is gone, or the server stops)."""
        self.run.ended, self.run.over = Status.CANCELLED, True
        self.finish(self.run.result())


class Batcher:
    """Decodes the steps of many plans together in one thread; :meth:`plan` is called from request threads."""

    def __init__(self, batch_size: int, wait_s: float) -> None:
        if batch_size < 1 or wait_s < 0:
            raise ValueError("batch_size must be >= 1 and wait_s >= 0")
        self.batch_size, self.wait_s = batch_size, wait_s
        self._incoming: queue.Queue[_Row] = queue.Queue()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._start_lock = threading.Lock()
        self.rounds = 0  # generate rounds run, rows decoded in them, and the most rows of one round
        self.rows = 0
        self.largest_round = 0

    def plan(self, plan: PreparedPlan, emit: Callable[[PlannedStep], None], stop_event: threading.Event) -> PlanResult:
        """Plan ``plan`` as a row of the batch: ``emit`` each step (in the user's names), return the walk's result on
        the model's view, for :meth:`PreparedPlan.completed` (or raise its error)."""
        self._ensure_started()
        row = _Row(plan, emit, stop_event)
        self._incoming.put(row)
        while not row.ended.wait(IDLE_POLL_S):
            if self._closed.is_set():
                raise RuntimeError("the batcher stopped")
        if row.error is not None:
            raise row.error
        assert row.result is not None
        return row.result

    def stats(self) -> dict[str, Any]:
        return {
            "batch_size": self.batch_size,
            "wait_ms": round(self.wait_s * 1000, 3),
            "rounds": self.rounds,
            "rows_decoded": self.rows,
            "largest_round": self.largest_round,
        }

    def close(self) -> None:
        self._closed.set()

    def _ensure_started(self) -> None:
        with self._start_lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="gideon-batcher", daemon=True)
                self._thread.start()

    def _loop(self) -> None:
        active: list[_Row] = []
        while not self._closed.is_set():
            if not active:
                active = self._gather()
                continue
            while len(active) < self.batch_size:  # refill between rounds, without waiting
                try:
                    active.append(self._incoming.get_nowait())
                except queue.Empty:
                    break
            active = self._round(active)
        for row in active:
            row.cancel()

    def _gather(self) -> list[_Row]:
        """Rows for the first round after idling: the first request, and any that come within ``wait_s`` of it."""
        try:
            rows = [self._incoming.get(timeout=IDLE_POLL_S)]
        except queue.Empty:
            return []
        deadline = time.monotonic() + self.wait_s
        while len(rows) < self.batch_size and (left := deadline - time.monotonic()) > 0:
            try:
                rows.append(self._incoming.get(timeout=left))
            except queue.Empty:
                break
        return rows

    def _round(self, active: list[_Row]) -> list[_Row]:
        """One step of every row (rows that are over or stopped leave first); the rows still planning."""
        from gideon_cd.lm.batch import generate_rows

        steps: dict[Any, list[tuple[_Row, Any]]] = {}
        for row in active:
            if row.stop_event.is_set():
                row.cancel()
                continue
            try:
                step = row.run.next_step()
                if step is None:
                    row.finish(row.run.result())
                    continue
            except Exception as exc:  # this row's own failure (building its prompt): only it fails
                row.finish(error=exc)
                continue
            steps.setdefault(_sampling_key(step), []).append((row, step))
        for group in steps.values():  # one generate call per sampling setting
            self.rounds += 1
            self.rows += len(group)
            self.largest_round = max(self.largest_round, len(group))
            try:
                results = generate_rows([step for _, step in group])
            except Exception as exc:  # the model failed: every row of the call fails with it
                for row, _ in group:
                    row.finish(error=exc)
                continue
            for (row, _), result in zip(group, results):
                try:
                    planned = row.run.take(result)
                    if planned is not None:
                        row.emit(row.plan.to_user(planned))
                except Exception as exc:
                    row.finish(error=exc)
        return [row for row, _ in (pair for group in steps.values() for pair in group) if not row.ended.is_set()]


def _sampling_key(step: Any) -> tuple:
    """Rows decoded in one call share its sampling settings: the temperature (the service passes no others)."""
    return (step.options.temperature, tuple(sorted((k, repr(v)) for k, v in step.options.generate.items())))
