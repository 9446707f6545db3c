"""The differential fuzzer's check passes on every seed and catches a planted disagreement."""
import pytest

from floorloop.protocol.fuzz import differential
from floorloop.protocol.fuzz.seeds import vector_frames, vector_sequences


@pytest.mark.parametrize("mode", [b"\x00", b"\x01"])
def test_codecs_agree_on_every_seed(mode):
    for frame in vector_frames():
        differential.test_one_input(mode + frame)


@pytest.mark.parametrize("mode", [b"\x02", b"\x03"])
def test_codecs_agree_on_every_stateful_sequence(mode):
    for sequence in vector_sequences():
        differential.test_one_input(mode + sequence)


def test_a_planted_freshness_divergence_is_caught(monkeypatch):
    """A Python window that forgets its streams would accept the replayed frame; the sequence mode sees it."""
    monkeypatch.setattr(differential.ReplayWindow, "accept", lambda self, link, ts: None)
    with pytest.raises(AssertionError, match="freshness verdicts differ"):
        for sequence in vector_sequences():
            differential.test_one_input(b"\x02" + sequence)


def test_a_planted_divergence_is_caught(monkeypatch):
    original = differential.python_view

    def python_view_that_drops_the_last_value(data, key):
        view = original(data, key)
        return view[:-1] + (view[-1][:-1],) if len(view) > 1 and view[-1] else view

    monkeypatch.setattr(differential, "python_view", python_view_that_drops_the_last_value)
    with pytest.raises(AssertionError, match="decoders disagree"):
        for frame in vector_frames():
            differential.test_one_input(b"\x00" + frame)
