"""The from-scratch tokenizer: indexed names get whole tokens with headroom, and text round-trips.

That names stay whole after a reload with ``AutoTokenizer`` is checked in ``tests/lm/test_training.py``.
"""

from __future__ import annotations

from gideon_cd.lm.tokenizer import (
    EOS_TOKEN,
    INDEX_HEADROOM,
    PAD_TOKEN,
    largest_indices,
    train_tokenizer,
    with_index_headroom,
)
from gideon_cd.resources import domain_path


def test_largest_index_per_stem():
    names = ["ball3", "ball12", "room1", "gripper", "left", "b2b7", ""]
    largest = largest_indices(names)
    assert largest["ball"] == 12 and largest["room"] == 1
    assert "gripper" not in largest and "left" not in largest


def test_headroom_adds_every_index_up_to_three_times_the_largest():
    whole = with_index_headroom(["floor4", "up", ""])
    assert INDEX_HEADROOM == 3
    assert whole == {"up", *(f"floor{i}" for i in range(1, 13))}


def test_a_trained_tokenizer_round_trips_and_keeps_names_whole():
    text = domain_path("gripper").read_text()
    problem = "(pick ball7 rooma left)\n(move rooma roomb)\n"
    tokenizer = train_tokenizer([text, problem] * 3, vocab_size=400, min_frequency=1, names=["ball2", "rooma"])
    assert (tokenizer.eos_token, tokenizer.pad_token) == (EOS_TOKEN, PAD_TOKEN)
    assert tokenizer.decode(tokenizer(problem)["input_ids"]) == problem
    assert tokenizer.tokenize(" ball6") == [" ball6"]  # within 3x of ball2
    assert tokenizer.tokenize(" rooma") == [" rooma"] and tokenizer.tokenize("(rooma") == ["(rooma"]
    assert tokenizer.tokenize(" ball7") != [" ball7"]  # beyond the headroom: not a whole token
