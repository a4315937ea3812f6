"""Plain text completion over the served model, for the OpenAI-compatible ``/v1/completions``.

No constraint, no simulator: the model continues the prompt. Text is handed
out in pieces as tokens are generated (never splitting a multi-byte character
or a possible stop string), and generation stops at EOS, a stop string,
``max_tokens``, the deadline, or when ``stop_event`` is set (client gone).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gideon_cd.errors import GideonError
from gideon_cd.lm.loading import pad_token_id
from gideon_cd.service.limits import lone_surrogate
from gideon_cd.service.schemas import CompletionRequest


@dataclass(frozen=True)
class Completion:
    text: str
    finish_reason: str  # "stop" (EOS or a stop string) | "length" (max_tokens or the time limit)
    prompt_tokens: int
    completion_tokens: int


def complete(
    loaded: Any,
    request: CompletionRequest,
    *,
    stop_event: threading.Event | None = None,
    deadline: float | None = None,
    emit: Callable[[str], None] | None = None,
) -> Completion:
    """Continue ``request.prompt`` with ``loaded.model``; ``emit(piece)`` receives the text as it grows."""
    import torch
    from transformers import StoppingCriteriaList

    tokenizer, model = loaded.tokenizer, loaded.model
    prompt = str(request.prompt)
    bad = lone_surrogate(prompt)
    if bad is not None:  # the tokenizer would fail with a TypeError
        raise GideonError(f"prompt is not valid Unicode: a lone surrogate at character {bad}", json_path="$.prompt")
    input_ids = tokenizer(prompt, return_tensors="pt")["input_ids"].to(model.device)
    n_prompt = int(input_ids.shape[1])
    if n_prompt == 0:
        raise GideonError("empty prompt", json_path="$.prompt")
    window = getattr(model.config, "max_position_embeddings", None)
    if window and n_prompt >= window:
        raise GideonError(f"prompt is {n_prompt} tokens; the model reads at most {window}", json_path="$.prompt")
    pieces = _Pieces(tokenizer, request.stop_strings, emit or (lambda _text: None))
    sampling: dict[str, Any] = {"do_sample": False}
    if request.temperature > 0:
        sampling = {"do_sample": True, "temperature": request.temperature, "top_p": request.top_p}
    with torch.inference_mode():
        model.generate(
            input_ids,
            attention_mask=torch.ones_like(input_ids),
            max_new_tokens=min(request.max_tokens, window - n_prompt) if window else request.max_tokens,
            streamer=pieces,
            stopping_criteria=StoppingCriteriaList([_Halt(pieces, stop_event, deadline)]),
            pad_token_id=pad_token_id(tokenizer),
            **sampling,
        )
    eos = tokenizer.eos_token_id
    ended_by_eos = bool(pieces.ids) and eos is not None and pieces.ids[-1] == eos
    finish = "stop" if pieces.hit_stop or ended_by_eos else "length"
    return Completion(pieces.text, finish, n_prompt, len(pieces.ids))


class _Pieces:
    """A ``generate`` streamer (it calls ``put`` and ``end``): decodes the growing completion, passes on final text.

    Text is final when no stop string could still start in it and it does not end
    in half of a multi-byte character.
    """

    def __init__(self, tokenizer: Any, stops: list[str], emit: Callable[[str], None]) -> None:
        self.tokenizer, self.stops, self.emit = tokenizer, stops, emit
        self.ids: list[int] = []
        self.text = ""
        self.sent = 0
        self.hit_stop = False
        self._prompt_seen = False

    def put(self, value) -> None:
        if not self._prompt_seen:  # generate() first hands over the prompt
            self._prompt_seen = True
            return
        if self.hit_stop:
            return
        self.ids.extend(int(t) for t in value.reshape(-1).tolist())
        text = self.tokenizer.decode(self.ids, skip_special_tokens=True)
        final = len(text)
        for s in self.stops:
            at = text.find(s)
            if at >= 0:
                text, final, self.hit_stop = text[:at], at, True
        if not self.hit_stop:
            final -= _held_back(text, self.stops)
            while final > self.sent and text[final - 1] == "\ufffd":  # half of a multi-byte character
                final -= 1
        self.text = text
        self._send(final)

    def end(self) -> None:
        self._send(len(self.text))

    def _send(self, upto: int) -> None:
        if upto > self.sent:
            self.emit(self.text[self.sent : upto])
            self.sent = upto


class _Halt:
    """A stopping criterion: a stop string was seen, the client left (``stop_event``), or the deadline passed."""

    def __init__(self, pieces: _Pieces, stop_event: threading.Event | None, deadline: float | None) -> None:
        self.pieces, self.stop_event, self.deadline = pieces, stop_event, deadline

    def __call__(self, ids, scores, **kwargs):
        import torch

        halt = (
            self.pieces.hit_stop
            or (self.stop_event is not None and self.stop_event.is_set())
            or (self.deadline is not None and time.monotonic() >= self.deadline)
        )
        return torch.full((ids.shape[0],), halt, dtype=torch.bool, device=ids.device)


def _held_back(text: str, stops: list[str]) -> int:
    """How many trailing characters of ``text`` might be the start of a stop string."""
    longest = 0
    for s in stops:
        for k in range(min(len(s) - 1, len(text)), longest, -1):
            if text.endswith(s[:k]):
                longest = k
                break
    return longest
