"""One generation of a plan's text: ``model.generate`` (or the lite runtime) streaming actions line by line.

A :class:`GenerationRun` runs ``model.generate`` in a worker thread (so every search strategy and
generation option of ``transformers`` works); a streamer hands each new token back, and an action is
yielded the moment its line's newline is generated. Its stopping criterion ends generation on the
context's ``stop_event``, on ``time_limit``, when the consumer closes the stream, and (free and grammar
modes) after ``max_steps`` lines. The result is replayed in the simulator: text a model writes can
never crash anything, it only makes the result ``invalid``.
"""

from __future__ import annotations

import functools
import queue
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from gideon_cd.decoding.modes import Mode, make_processors
from gideon_cd.errors import GideonError, InternalError, PlanSyntaxError
from gideon_cd.lm.context import PlanContext
from gideon_cd.lm.loading import is_lite, lite_request_refusal, pad_token_id
from gideon_cd.lm.prompts import prompt_ids
from gideon_cd.lm.results import PlannedStep, PlanResult, Status
from gideon_cd.pddl.logic import GroundAction
from gideon_cd.pddl.plan_text import parse_plan
from gideon_cd.pddl.state import State
from gideon_cd.pddl.task import Task
from gideon_cd.pddl.validate import ValidationReport, replay

_LINE = re.compile(r"\(([^\s()]+)((?: [^\s()]+)*)\)")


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


def _sampling(temperature: float) -> dict[str, Any]:
    """``generate`` settings for ``temperature``: plain sampling above 0, greedy at 0 (model defaults overridden)."""
    if temperature and temperature > 0:
        return {"do_sample": True, "temperature": float(temperature), "top_k": 0, "top_p": 1.0}
    return {"do_sample": False, "temperature": None, "top_k": None, "top_p": None}


@functools.cache
def _generate_hooks():
    """The stopping criterion and streamer classes ``generate`` calls back (transformers is imported on first use)."""
    import torch
    from transformers import StoppingCriteria, StoppingCriteriaList
    from transformers.generation.streamers import BaseStreamer

    class StopWhenRunSays(StoppingCriteria):
        """Ends generation once :meth:`GenerationRun.should_stop` says so (cancelled, timed out, enough lines)."""

        def __init__(self, run: GenerationRun) -> None:
            self.run = run

        def __call__(self, input_ids, scores, **kwargs):
            done = self.run.should_stop(int(input_ids[0, -1]))
            return torch.full((input_ids.shape[0],), done, dtype=torch.bool, device=input_ids.device)

    class TokenStreamer(BaseStreamer):
        """Hands each step's new token ids to the consuming thread; the prompt, sent first, is skipped."""

        def __init__(self, sink: queue.Queue) -> None:
            self.sink = sink
            self.prompt_seen = False

        def put(self, value) -> None:
            if not self.prompt_seen:
                self.prompt_seen = True
                return
            self.sink.put(value.reshape(-1).tolist())

        def end(self) -> None:
            pass

    return StopWhenRunSays, TokenStreamer, StoppingCriteriaList


class _GenerateThread:
    """``model.generate`` in a worker thread; the streamer's token ids reach the caller through :attr:`queue`."""

    def __init__(self) -> None:
        self.queue: queue.Queue = queue.Queue()  # lists of token ids, then None when generate returned
        self.ids: Any = None
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None

    def start(self, model: Any, inputs: dict[str, Any], kwargs: dict[str, Any]) -> None:
        self._thread = threading.Thread(
            target=self._work, args=(model, inputs, kwargs), name="gideon-cd-generate", daemon=True
        )
        self._thread.start()

    def _work(self, model: Any, inputs: dict[str, Any], kwargs: dict[str, Any]) -> None:
        import torch

        try:
            with torch.inference_mode():
                self.ids = model.generate(**inputs, **kwargs)
        except BaseException as exc:  # handed to the consuming thread
            self.error = exc
        finally:
            self.queue.put(None)

    def tokens(self) -> Iterator[int]:
        """Every streamed token id, until generation ends."""
        while (batch := self.queue.get()) is not None:
            yield from batch

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()


@dataclass
class _Streamed:
    """What the consumer saw while generation ran: the token ids, and when each action's line was complete."""

    tokens: list[int] = field(default_factory=list)
    times: list[float] = field(default_factory=list)


class GenerationRun:
    """One generation: a worker thread runs ``generate``; this one streams its actions, then builds the result."""

    def __init__(
        self,
        context: PlanContext,
        prompt: str,
        visited: tuple[State, ...] = (),
        preferred: frozenset[GroundAction] | None = None,
    ):
        from gideon_cd.decoding.vocab import vocab_index

        loaded = context.loaded
        self.loaded, self.sim, self.state, self.prompt = loaded, context.sim, context.state, prompt
        self.options, self.mode, self.start = context.options, context.mode, context.start
        self.stop_event = context.stop_event
        self.prompt_cache = context.prompt_cache  # a stepwise plan's steps share it (lite runtime)
        self.visited = visited  # the states before this one in a stepwise plan, for loop avoidance
        self.preferred = preferred  # the state's helpful actions, the first action's pruning (state mode)
        self.texts = vocab_index(loaded.tokenizer).texts
        tokenizer = loaded.tokenizer
        self.end_ids = {i for i in (tokenizer.eos_token_id, tokenizer.pad_token_id) if i is not None}
        self.closed = threading.Event()
        self.reason: Status | None = None  # why generation was stopped early, if it was
        self.lines = 0  # lines finished so far (free and grammar modes; counted in the generating thread)

    def run(self) -> Iterator[PlannedStep | PlanResult]:
        self.check_options()
        ids = prompt_ids(self.loaded.tokenizer, self.prompt)
        prompt_len = len(ids)
        generation = self._lite(ids) if is_lite(self.loaded) else self._generate(ids)
        seen = _Streamed()
        try:
            yield from self._stream(generation, seen)
        finally:
            self.closed.set()
            generation.join()
        yield from self._finish(generation, seen, prompt_len)

    def _generate(self, ids: list[int]) -> _GenerateThread:
        """``model.generate`` started in its worker thread, streaming into the returned generation."""
        import torch

        tensor = torch.tensor([ids], device=self.loaded.device)
        inputs = {"input_ids": tensor, "attention_mask": torch.ones_like(tensor)}
        kwargs = self.generate_kwargs(len(ids))
        stop_when, streamer, criteria = _generate_hooks()
        kwargs["logits_processor"] = [*self.processors(len(ids)), *kwargs.get("logits_processor", [])]
        kwargs["stopping_criteria"] = criteria([stop_when(self), *kwargs.get("stopping_criteria", [])])
        generation = _GenerateThread()
        if self.options.beams == 1:
            kwargs["streamer"] = streamer(generation.queue)
        generation.start(self.loaded.model, inputs, kwargs)
        return generation

    def _lite(self, ids: list[int]):
        """Greedy state-mode decoding by the lite runtime (:mod:`gideon_cd.lm.lite`), in this thread."""
        from gideon_cd.lm.lite import LiteGeneration

        return LiteGeneration(self.loaded.model, ids, self.greedy_row(), self.prompt_cache)

    def greedy_row(self):
        """This generation's greedy choices under the state constraint, for the lite runtime to feed logits to."""
        from gideon_cd.decoding.constraint import TokenConstraint
        from gideon_cd.decoding.plan_tree import PlanTree
        from gideon_cd.lm.lite import GreedyRow

        opts = self.options
        refusal = lite_request_refusal(self.mode, opts)  # the mode generates here: state is what lite decodes
        if refusal is not None:
            raise GideonError(refusal)
        tree = PlanTree(
            self.sim,
            self.state,
            max_steps=opts.max_steps,
            stop_at_goal=opts.stop_at_goal,
            avoid_loops=opts.avoid_loops,
            visited=self.visited,
            preferred=self.preferred,
        )
        constraint = TokenConstraint(self.loaded.tokenizer)
        return GreedyRow(constraint, tree, self.should_stop, self.max_new_tokens)

    def check_options(self) -> None:
        if self.options.generate.get("num_return_sequences", 1) != 1:
            raise GideonError("plan() returns one plan: num_return_sequences must be 1 (call generate directly)")
        if self.mode == Mode.GRAMMAR and self.options.beams > 1:
            raise GideonError("grammar mode cannot follow beam search (its matchers do not reorder); use state mode")

    def processors(self, prompt_len: int) -> list:
        """This mode's logits processors for one row whose generated text starts at ``prompt_len``."""
        opts = self.options
        return make_processors(
            self.mode,
            self.loaded,
            self.sim,
            initial_state=self.state,
            prompt_length=prompt_len,
            max_steps=opts.max_steps,
            stop_at_goal=opts.stop_at_goal,
            avoid_loops=opts.avoid_loops,
            visited_states=self.visited,
            preferred_actions=self.preferred,
        )

    @property
    def max_new_tokens(self) -> int:
        """Our bound on the generation's length: ``max_steps`` lines of this task's longest action, and EOS."""
        return self.options.max_steps * (max_line_chars(self.sim.task) + 1) + 2

    def generate_kwargs(self, prompt_len: int) -> dict[str, Any]:
        """The caller's ``generate`` options over ours (length bound, pad/EOS, sampling); the caller adds the
        constraint (:meth:`processors`) and the stopping criterion (:meth:`should_stop`)."""
        tokenizer = self.loaded.tokenizer
        return {
            "max_new_tokens": self.max_new_tokens,
            "pad_token_id": pad_token_id(tokenizer),
            "eos_token_id": tokenizer.eos_token_id,
            **_sampling(self.options.temperature),
            **self.options.generate,
        }

    def _text(self, token: int) -> str | None:
        return self.texts[token] if token < len(self.texts) else None

    def _stream(self, generation: _GenerateThread, seen: _Streamed) -> Iterator[PlannedStep]:
        """Yield each action the moment its line is complete; nothing after the first EOS counts."""
        buffer = ""
        for token in generation.tokens():
            if seen.tokens and seen.tokens[-1] in self.end_ids:
                continue  # drain the queue: generation is ending
            seen.tokens.append(token)
            if token in self.end_ids:
                continue
            buffer += self._text(token) or ""
            while "\n" in buffer:
                line, buffer = buffer.split("\n", 1)
                action = parse_line(line)
                if action is not None and len(seen.times) < self.options.max_steps:
                    seen.times.append(time.monotonic() - self.start)
                    yield PlannedStep(len(seen.times) - 1, action, seen.times[-1])

    def _finish(
        self, generation: _GenerateThread, seen: _Streamed, prompt_len: int
    ) -> Iterator[PlannedStep | PlanResult]:
        """The plan as generated, replayed in the simulator (plus its steps, when beam search streamed none)."""
        if generation.error is not None:
            exc = generation.error
            if isinstance(exc, GideonError):
                raise exc
            raise InternalError(f"generation failed: {type(exc).__name__}: {exc}") from exc
        generated = seen.tokens
        if self.options.beams > 1 or not generated:
            generated = generation.ids[0, prompt_len:].tolist()
        yield from self.finish(generated, seen.times)

    def finish(self, generated: list[int], times: list[float]) -> Iterator[PlannedStep | PlanResult]:
        """The plan in the ``generated`` token ids (those of its actions streamed at ``times``), replayed."""
        cut = next((i for i, t in enumerate(generated) if t in self.end_ids), None)
        text = self._decode(generated if cut is None else generated[:cut])
        lines = text.split("\n")[: text.count("\n")]  # complete lines only
        actions = [a for a in map(parse_line, lines) if a][: self.options.max_steps]
        times = times[: len(actions)]
        now = time.monotonic() - self.start
        if self.options.beams > 1:  # nothing was streamed: yield the steps now
            times = [now] * len(actions)
            for i, action in enumerate(actions):
                yield PlannedStep(i, action, now)
        times += [now] * (len(actions) - len(times))
        report = replay(self.sim, actions, self.state)
        yield PlanResult(
            actions=actions,
            status=self._status(report, cut is not None, len(actions)),
            report=report,
            tokens_generated=len(generated) if cut is None else cut + 1,
            time_to_first_action_s=times[0] if times else None,
            total_time_s=time.monotonic() - self.start,
            action_times_s=times,
            mode=self.mode,
            text=text,
            from_state="problem" if self.state is None else "given",
        )

    def _decode(self, body: list[int]) -> str:
        """The text of ``body``: the vocabulary's own token texts in state mode (what the constraint tracked)."""
        if self.mode == Mode.STATE and all(self._text(t) is not None for t in body):
            return "".join(self.texts[t] for t in body)
        return self.loaded.tokenizer.decode(body, skip_special_tokens=True)

    def should_stop(self, last_token: int) -> bool:
        """After each token, in the generating thread: count finished lines, and whether to stop now."""
        if self.mode != Mode.STATE:
            self.lines += (self._text(last_token) or "").count("\n")
        reason = self.stop_reason()
        if reason is not None and self.reason is None:
            self.reason = reason
        return reason is not None

    def stop_reason(self) -> Status | None:
        opts = self.options
        if self.closed.is_set() or (self.stop_event is not None and self.stop_event.is_set()):
            return Status.CANCELLED
        if opts.time_limit is not None and time.monotonic() - self.start > opts.time_limit:
            return Status.TIMEOUT
        if self.mode != Mode.STATE and self.lines >= opts.max_steps:
            return Status.STEP_LIMIT
        return None

    def _status(self, report: ValidationReport, saw_eos: bool, steps: int) -> Status:
        if report.valid:
            return Status.SOLVED
        if self.reason in (Status.CANCELLED, Status.TIMEOUT):
            return self.reason
        if self.mode != Mode.STATE:
            return Status.INVALID
        if report.failure is not None:  # cannot happen with the constraint on; never hide it
            return Status.INVALID
        if steps >= self.options.max_steps or not saw_eos:
            return Status.STEP_LIMIT
        return Status.DEAD_END
