"""Plain completion over the tiny random model: pieces that add up to the text, stop strings, the reasons
generation ends. The endpoint itself (``/v1/completions``, streamed or not) is checked in
``tests/service/test_serve.py``.
"""

from __future__ import annotations

import threading
import time

import pytest

from gideon_cd.errors import GideonError
from gideon_cd.service.completions import complete
from gideon_cd.service.schemas import CompletionRequest

PROMPT = "(increase_angle"  # the tiny random model goes on with "_angle" again and again


def run(loaded, **fields):
    pieces: list[str] = []
    done = complete(loaded, CompletionRequest(prompt=PROMPT, temperature=0.0, **fields), emit=pieces.append)
    return done, pieces


def test_the_pieces_add_up_to_the_text_and_max_tokens_ends_it(loaded):
    done, pieces = run(loaded, max_tokens=12)
    assert "".join(pieces) == done.text and pieces
    assert (done.completion_tokens, done.finish_reason) == (12, "length")
    assert done.prompt_tokens == len(loaded.tokenizer(PROMPT)["input_ids"])


def test_a_stop_string_ends_the_text_before_it_and_is_never_sent(loaded):
    free, _ = run(loaded, max_tokens=12)
    assert len(free.text) >= 9, free.text
    stop = free.text[5:9]  # across the end of one token and the start of the next
    first = free.text.find(stop)
    done, pieces = run(loaded, max_tokens=12, stop=[stop])
    assert done.finish_reason == "stop" and done.text == free.text[:first]
    assert "".join(pieces) == done.text and stop not in "".join(pieces)


def test_a_client_gone_or_a_passed_deadline_ends_generation_at_once(loaded):
    gone = threading.Event()
    gone.set()
    request = CompletionRequest(prompt=PROMPT, max_tokens=50)
    assert complete(loaded, request, stop_event=gone).completion_tokens <= 1
    late = complete(loaded, request, deadline=time.monotonic() - 1)
    assert late.completion_tokens <= 1 and late.finish_reason == "length"


@pytest.mark.parametrize(
    "prompt, message",
    [("", "empty prompt"), ("ok \ud800", "prompt is not valid Unicode: a lone surrogate at character 3")],
)
def test_prompts_that_cannot_be_completed_are_refused_at_their_json_path(loaded, prompt, message):
    with pytest.raises(GideonError) as err:
        complete(loaded, CompletionRequest(prompt=prompt))
    assert err.value.json_path == "$.prompt" and err.value.message == message
