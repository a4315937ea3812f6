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


@dataclass(frozen=True)
class Completion:
    text: str
    finish_reason: str  # "stop" (EOS or a stop string) | "length" (max_tokens or the time limit)
    prompt_tokens: int
    completion_tokens: int


def complete(
    loaded: Any,
    prompt: str,
    *,
    max_tokens: int,
    temperature: float = 1.0,
    top_p: float = 1.0,
    stop: list[str] | None = None,
    stop_event: threading.Event | None = None,
    deadline: float | None = None,
    emit: Callable[[str], None] | None = None,
) -> Completion:
    """Continue ``prompt`` with ``loaded.model``; ``emit(piece)`` receives the text as it grows."""
    import torch
    from transformers import StoppingCriteria, StoppingCriteriaList
    from transformers.generation.streamers import BaseStreamer

    tokenizer, model = loaded.tokenizer, loaded.model
    input_ids = tokenizer(prompt, return_tensors="pt")["input_ids"].to(model.device)
    n_prompt = int(input_ids.shape[1])
    if n_prompt == 0:
        raise GideonError("empty prompt", json_path="$.prompt")
    window = getattr(model.config, "max_position_embeddings", None)
    if window and n_prompt >= window:
        raise GideonError(f"prompt is {n_prompt} tokens; the model reads at most {window}", json_path="$.prompt")
    max_new = min(max_tokens, window - n_prompt) if window else max_tokens
    stops = [s for s in (stop or []) if s]
    piece = emit or (lambda _text: None)

    class Pieces(BaseStreamer):
        """Decodes the growing completion and passes on only text that is final."""

        def __init__(self) -> None:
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
            text = tokenizer.decode(self.ids, skip_special_tokens=True)
            final = len(text)
            for s in stops:
                at = text.find(s)
                if at >= 0:
                    text, final, self.hit_stop = text[:at], at, True
            if not self.hit_stop:
                final -= _held_back(text, stops)
                while final > self.sent and text[final - 1] == "\ufffd":  # half of a multi-byte character
                    final -= 1
            self.text = text
            self._send(final)

        def end(self) -> None:
            self._send(len(self.text))

        def _send(self, upto: int) -> None:
            if upto > self.sent:
                piece(self.text[self.sent : upto])
                self.sent = upto

    pieces = Pieces()

    class Halt(StoppingCriteria):
        def __call__(self, ids, scores, **kwargs):
            halt = (
                pieces.hit_stop
                or (stop_event is not None and stop_event.is_set())
                or (deadline is not None and time.monotonic() >= deadline)
            )
            return torch.full((ids.shape[0],), halt, dtype=torch.bool, device=ids.device)

    sampling: dict[str, Any] = {"do_sample": False}
    if temperature > 0:
        sampling = {"do_sample": True, "temperature": temperature, "top_p": top_p}
    eos = tokenizer.eos_token_id
    with torch.inference_mode():
        model.generate(
            input_ids,
            attention_mask=torch.ones_like(input_ids),
            max_new_tokens=max_new,
            streamer=pieces,
            stopping_criteria=StoppingCriteriaList([Halt()]),
            pad_token_id=pad_token_id(tokenizer),
            **sampling,
        )
    ended_by_eos = bool(pieces.ids) and eos is not None and pieces.ids[-1] == eos
    finish = "stop" if pieces.hit_stop or ended_by_eos else "length"
    return Completion(pieces.text, finish, n_prompt, len(pieces.ids))


def _held_back(text: str, stops: list[str]) -> int:
    """How many trailing characters of ``text`` might be the start of a stop string."""
    longest = 0
    for s in stops:
        for k in range(min(len(s) - 1, len(text)), longest, -1):
            if text.endswith(s[:k]):
                longest = k
                break
    return longest
