"""``plan()`` and ``stream_plan()``: a language model writes a plan, one action per line.

Generation runs ``model.generate`` (so every search strategy and generation
option of ``transformers`` works) in a worker thread; a streamer hands each new
token back, and an action is yielded the moment its line's newline is
generated. A stopping criterion ends generation on ``stop_event``, on
``time_limit``, when the consumer closes the stream, and (free and grammar
modes) after ``max_steps`` lines; in state mode the constraint itself ends the
plan at the goal, at a dead end or at the step limit. Whatever the mode, the
result is replayed in the simulator (:func:`gideon_cd.pddl.validate.replay`); text a
model writes can never crash anything, it only makes the result ``invalid``.
"""

from __future__ import annotations

import queue
import re
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gideon_cd.decoding.modes import check_mode, make_processors
from gideon_cd.errors import GideonError, InternalError, PlanSyntaxError
from gideon_cd.lm.prompts import STEPWISE_FORMATS, build_prompt
from gideon_cd.pddl.logic import GroundAction, GroundAtom
from gideon_cd.pddl.plan_text import format_plan, parse_plan
from gideon_cd.pddl.simulator import Simulator
from gideon_cd.pddl.state import state_from_atoms
from gideon_cd.pddl.task import Task, load_task
from gideon_cd.pddl.validate import ValidationReport, replay

STATUSES = ("solved", "dead-end", "step-limit", "invalid", "cancelled", "timeout")
_LINE = re.compile(r"\(([^\s()]+)((?: [^\s()]+)*)\)")


@dataclass(frozen=True)
class PlannedStep:
    """One action as soon as it was generated; ``index`` is 0-based, ``elapsed_s`` since the call began."""

    index: int
    action: GroundAction
    elapsed_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "action": str(self.action), "elapsed_s": round(self.elapsed_s, 6)}


@dataclass(frozen=True)
class PlanResult:
    """The finished plan, why it ended, its validation and its timings."""

    actions: list[GroundAction]
    status: str
    report: ValidationReport
    tokens_generated: int
    time_to_first_action_s: float | None
    total_time_s: float
    action_times_s: list[float] = field(default_factory=list)
    mode: str = "state"
    text: str = ""

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    @property
    def plan_text(self) -> str:
        return format_plan(self.actions)

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "mode": self.mode,
            "actions": [str(a) for a in self.actions],
            "steps": len(self.actions),
            "valid": self.report.valid,
            "report": self.report.to_dict(),
            "tokens_generated": self.tokens_generated,
            "time_to_first_action_s": self.time_to_first_action_s,
            "total_time_s": self.total_time_s,
            "action_times_s": self.action_times_s,
        }


def plan(
    domain: str | Path | Task,
    problem: str | Path | None = None,
    model: Any = None,
    mode: str = "state",
    *,
    initial_state: Iterable[GroundAtom | str] | None = None,
    max_steps: int = 200,
    temperature: float = 0.0,
    stop_event: threading.Event | None = None,
    time_limit: float | None = None,
    stop_at_goal: bool = True,
    avoid_loops: bool = True,
    **generation_kwargs: Any,
) -> PlanResult:
    """Plan ``problem`` with ``model`` in ``mode``; see :func:`stream_plan` for the arguments."""
    result = None
    for item in stream_plan(
        domain,
        problem,
        model,
        mode,
        initial_state=initial_state,
        max_steps=max_steps,
        temperature=temperature,
        stop_event=stop_event,
        time_limit=time_limit,
        stop_at_goal=stop_at_goal,
        avoid_loops=avoid_loops,
        **generation_kwargs,
    ):
        result = item
    assert isinstance(result, PlanResult)
    return result


def stream_plan(
    domain: str | Path | Task,
    problem: str | Path | None = None,
    model: Any = None,
    mode: str = "state",
    *,
    initial_state: Iterable[GroundAtom | str] | None = None,
    max_steps: int = 200,
    temperature: float = 0.0,
    stop_event: threading.Event | None = None,
    time_limit: float | None = None,
    stop_at_goal: bool = True,
    avoid_loops: bool = True,
    **generation_kwargs: Any,
) -> Iterator[PlannedStep | PlanResult]:
    """Yield a :class:`PlannedStep` per generated action, then exactly one :class:`PlanResult`.

    ``domain``/``problem`` are file paths (or a loaded :class:`Task` and ``None``; for PDDL text,
    :func:`gideon_cd.pddl.task.parse_task` gives the Task);
    ``model`` is anything :func:`gideon_cd.lm.loading.load_model` accepts; ``initial_state``
    replaces the problem's init (replanning with the same goal; the fluent facts that hold now,
    static ones come from the problem: :func:`gideon_cd.pddl.state.state_from_atoms`); ``temperature`` 0 is greedy;
    ``stop_at_goal`` and ``avoid_loops`` tune the state constraint (see
    :class:`gideon_cd.decoding.state.StateConstraintProcessor`); other keyword arguments go to
    ``model.generate`` (``num_beams``, ``top_p``, ``max_new_tokens``, ``repetition_penalty``...).
    """
    from gideon_cd.lm.loading import load_model

    check_mode(mode)
    if max_steps < 0:
        raise GideonError(f"max_steps must be >= 0, got {max_steps}")
    task = domain if isinstance(domain, Task) else load_task(domain, problem)
    loaded = load_model(model)
    start = time.monotonic()
    sim = Simulator(task)
    state = None if initial_state is None else state_from_atoms(task, initial_state, where="initial_state")
    constraint = {"stop_at_goal": stop_at_goal, "avoid_loops": avoid_loops}
    if loaded.prompt_format in STEPWISE_FORMATS:
        steps = _StepwiseRun(loaded, task, sim, state, mode, max_steps, temperature, stop_event, time_limit, start)
        yield from steps.run(constraint, generation_kwargs)
        return
    prompt = prompt_for(task, loaded.prompt_format, state)
    run = _Run(loaded, task, sim, state, prompt, mode, max_steps, temperature, stop_event, time_limit, start)
    run.constraint = constraint
    yield from run.run(generation_kwargs)


prompt_for = build_prompt  # the prompt of a task in a format, from a given state (one definition: prompts.py)


def parse_line(line: str) -> GroundAction | None:
    """One generated line as an action, or ``None`` when it is not one (never raises)."""
    text = line.strip()
    match = _LINE.fullmatch(text)
    if match:
        return GroundAction(match.group(1).lower(), tuple(match.group(2).lower().split()))
    if not text:
        return None
    try:
        actions = parse_plan(text + "\n").actions
    except (PlanSyntaxError, GideonError, RecursionError):
        return None
    return actions[0] if len(actions) == 1 else None


def max_line_chars(task: Task) -> int:
    """Characters in the longest canonical action line of ``task`` (bounds the tokens of one step)."""
    longest = 0
    for schema in task.actions:
        size = len(schema.name) + 3
        for _, typ in schema.parameters:
            size += 1 + max((len(o) for o in task.objects_of(typ)), default=0)
        longest = max(longest, size)
    return longest


class _Run:
    """One generation: threads, streaming, stopping and the final result."""

    def __init__(self, loaded, task, sim, state, prompt, mode, max_steps, temperature, stop_event, time_limit, start):
        self.loaded, self.task, self.sim, self.state = loaded, task, sim, state
        self.prompt, self.mode, self.max_steps = prompt, mode, max_steps
        self.temperature, self.stop_event, self.time_limit, self.start = temperature, stop_event, time_limit, start
        self.closed = threading.Event()
        self.constraint: dict[str, bool] = {}
        self.reason: str | None = None
        self.lines = 0

    def run(self, kwargs: dict[str, Any]) -> Iterator[PlannedStep | PlanResult]:
        import torch
        from transformers import StoppingCriteria, StoppingCriteriaList
        from transformers.generation.streamers import BaseStreamer

        from gideon_cd.decoding.vocab import vocab_index

        loaded, tokenizer = self.loaded, self.loaded.tokenizer
        texts = vocab_index(tokenizer).texts
        enc = tokenizer(self.prompt, return_tensors="pt")
        enc = {k: v.to(loaded.device) for k, v in enc.items()}
        prompt_len = enc["input_ids"].shape[1]
        if kwargs.get("num_return_sequences", 1) != 1:
            raise GideonError("plan() returns one plan: num_return_sequences must be 1 (call generate directly)")
        if self.mode == "grammar" and int(kwargs.get("num_beams", 1) or 1) > 1:
            raise GideonError("grammar mode cannot follow beam search (its matchers do not reorder); use state mode")
        processors = make_processors(
            self.mode,
            loaded,
            self.sim,
            initial_state=self.state,
            prompt_length=prompt_len,
            max_steps=self.max_steps,
            **self.constraint,
        )
        run = self

        class _Stop(StoppingCriteria):
            def __call__(self, input_ids, scores, **_):
                if run.mode != "state":  # count finished lines here, in the generating thread
                    token = int(input_ids[0, -1])
                    text = texts[token] if token < len(texts) else None
                    run.lines += text.count("\n") if text else 0
                reason = run.stop_reason()
                done = reason is not None
                if done and run.reason is None:
                    run.reason = reason
                return torch.full((input_ids.shape[0],), done, dtype=torch.bool, device=input_ids.device)

        tokens: queue.Queue = queue.Queue()

        class _Streamer(BaseStreamer):
            def __init__(self):
                self.prompt_seen = False

            def put(self, value):
                if not self.prompt_seen:
                    self.prompt_seen = True
                    return
                tokens.put(("tok", value.reshape(-1).tolist()))

            def end(self):
                pass

        beams = int(kwargs.get("num_beams", 1) or 1)
        gen_kwargs: dict[str, Any] = {
            "max_new_tokens": self.max_steps * (max_line_chars(self.task) + 1) + 2,
            "pad_token_id": tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id,
            "eos_token_id": tokenizer.eos_token_id,
        }
        if self.temperature and self.temperature > 0:
            gen_kwargs.update(do_sample=True, temperature=float(self.temperature), top_k=0, top_p=1.0)
        else:
            gen_kwargs.update(do_sample=False, temperature=None, top_k=None, top_p=None)
        gen_kwargs.update(kwargs)
        gen_kwargs["logits_processor"] = [*processors, *kwargs.get("logits_processor", [])]
        gen_kwargs["stopping_criteria"] = StoppingCriteriaList([_Stop(), *kwargs.get("stopping_criteria", [])])
        if beams == 1:
            gen_kwargs["streamer"] = _Streamer()
        outcome: dict[str, Any] = {}

        def work():
            try:
                with torch.inference_mode():
                    outcome["ids"] = loaded.model.generate(**enc, **gen_kwargs)
            except BaseException as exc:  # handed to the consumer thread
                outcome["error"] = exc
            finally:
                tokens.put(("end", None))

        worker = threading.Thread(target=work, name="gideon-cd-generate", daemon=True)
        worker.start()
        eos = set(i for i in (tokenizer.eos_token_id, tokenizer.pad_token_id) if i is not None)
        generated: list[int] = []
        buffer = ""
        actions: list[GroundAction] = []
        times: list[float] = []
        ended = False
        try:
            while True:
                kind, value = tokens.get()
                if kind == "end":
                    break
                for token in value:
                    if ended:
                        continue
                    generated.append(token)
                    if token in eos:
                        ended = True
                        continue
                    buffer += texts[token] if token < len(texts) and texts[token] is not None else ""
                    while "\n" in buffer:
                        line, buffer = buffer.split("\n", 1)
                        action = parse_line(line)
                        if action is not None and len(actions) < self.max_steps:
                            actions.append(action)
                            times.append(time.monotonic() - self.start)
                            yield PlannedStep(len(actions) - 1, action, times[-1])
        finally:
            self.closed.set()
            worker.join()
        if "error" in outcome:
            exc = outcome["error"]
            if isinstance(exc, GideonError):
                raise exc
            raise InternalError(f"generation failed: {type(exc).__name__}: {exc}") from exc
        new_ids = outcome["ids"][0, prompt_len:].tolist()
        if beams > 1 or not generated:
            generated = new_ids
        cut = next((i for i, t in enumerate(generated) if t in eos), None)
        body = generated if cut is None else generated[:cut]
        if self.mode == "state" and all(t < len(texts) and texts[t] is not None for t in body):
            text = "".join(texts[t] for t in body)
        else:
            text = tokenizer.decode(body, skip_special_tokens=True)
        lines = text.split("\n")[: text.count("\n")]  # complete lines only
        final_actions = [a for a in map(parse_line, lines) if a][: self.max_steps]
        if beams > 1:  # nothing was streamed: yield the steps now
            now = time.monotonic() - self.start
            times = [now] * len(final_actions)
            for i, action in enumerate(final_actions):
                yield PlannedStep(i, action, now)
        actions = final_actions
        times = times[: len(actions)] + [time.monotonic() - self.start] * (len(actions) - len(times))
        report = replay(self.sim, actions, self.state)
        total = time.monotonic() - self.start
        status = self._status(report, text, cut is not None, len(actions))
        yield PlanResult(
            actions=actions,
            status=status,
            report=report,
            tokens_generated=len(generated) if cut is None else cut + 1,
            time_to_first_action_s=times[0] if times else None,
            total_time_s=total,
            action_times_s=times,
            mode=self.mode,
            text=text,
        )

    def stop_reason(self) -> str | None:
        if self.closed.is_set() or (self.stop_event is not None and self.stop_event.is_set()):
            return "cancelled"
        if self.time_limit is not None and time.monotonic() - self.start > self.time_limit:
            return "timeout"
        if self.mode != "state" and self.lines >= self.max_steps:
            return "step-limit"
        return None

    def _status(self, report: ValidationReport, text: str, saw_eos: bool, steps: int) -> str:
        if report.valid:
            return "solved"
        if self.reason in ("cancelled", "timeout"):
            return self.reason
        if self.mode != "state":
            return "invalid"
        if report.failure is not None:  # cannot happen with the constraint on; never hide it
            return "invalid"
        if steps >= self.max_steps or not saw_eos:
            return "step-limit"
        return "dead-end"


class _StepwiseRun:
    """A plan from a ``step``-format model: one generation per action, each prompted with the current state.

    The simulator computes each new state and it becomes the next prompt; in state mode
    every earlier state of the plan is passed to the constraint, so loop avoidance spans
    the whole plan. The plan ends when the goal holds (checked before each call, so the
    model is never asked past it), at a dead end, at ``max_steps``, or (free and grammar
    modes) at the first line that is not an applicable action, which makes it ``invalid``.
    """

    def __init__(self, loaded, task, sim, state, mode, max_steps, temperature, stop_event, time_limit, start):
        self.loaded, self.task, self.sim = loaded, task, sim
        self.initial = sim.initial_state if state is None else state
        self.mode, self.max_steps, self.temperature = mode, max_steps, temperature
        self.stop_event, self.time_limit, self.start = stop_event, time_limit, start

    def run(self, constraint: dict[str, bool], kwargs: dict[str, Any]) -> Iterator[PlannedStep | PlanResult]:
        state, visited = self.initial, [self.initial]
        actions: list[GroundAction] = []
        times: list[float] = []
        texts: list[str] = []
        tokens = 0
        ended: str | None = None  # the status a sub-run ended the plan with, if any
        while len(actions) < self.max_steps and not (constraint["stop_at_goal"] and self.sim.goal_reached(state)):
            remaining = None if self.time_limit is None else self.time_limit - (time.monotonic() - self.start)
            if remaining is not None and remaining <= 0:
                ended = "timeout"
                break
            step = _Run(
                self.loaded,
                self.task,
                self.sim,
                state,
                prompt_for(self.task, self.loaded.prompt_format, state, self.sim),
                self.mode,
                1,
                self.temperature,
                self.stop_event,
                remaining,
                time.monotonic(),
            )
            step.constraint = {**constraint, "visited_states": tuple(visited)}
            result = None
            for item in step.run(kwargs):
                result = item
            assert isinstance(result, PlanResult)
            tokens += result.tokens_generated
            texts.append(result.text)
            if not result.actions:  # EOS at once: fine at the goal, else a dead end (or garbage text)
                if not self.sim.goal_reached(state):
                    ended = result.status if result.status in ("cancelled", "timeout", "dead-end") else "invalid"
                break
            if result.report.failure is not None:  # free or grammar mode wrote an inapplicable action
                actions.append(result.actions[0])  # kept, so the report says where the plan fails
                ended = "invalid"
                break
            action = result.actions[0]
            state = result.report.final_state  # the sub-run's replay already applied it
            visited.append(state)
            actions.append(action)
            times.append(time.monotonic() - self.start)
            yield PlannedStep(len(actions) - 1, action, times[-1])
            if result.status in ("cancelled", "timeout"):
                ended = result.status
                break
        report = replay(self.sim, actions, self.initial)
        if report.valid:
            status = "solved"
        elif ended is not None:
            status = ended
        else:
            status = "step-limit" if self.mode == "state" else "invalid"
        yield PlanResult(
            actions=actions,
            status=status,
            report=report,
            tokens_generated=tokens,
            time_to_first_action_s=times[0] if times else None,
            total_time_s=time.monotonic() - self.start,
            action_times_s=times,
            mode=self.mode,
            text="".join(texts),
        )
