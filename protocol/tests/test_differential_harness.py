"""The differential fuzzer's check passes on every seed and catches a planted disagreement."""
import pytest

from floorloop.protocol.fuzz import differential
from floorloop.protocol.fuzz.seeds import vector_frames


@pytest.mark.parametrize("mode", [b"\x00", b"\x01"])
def test_codecs_agree_on_every_seed(mode):
    for frame in vector_frames():
        differential.test_one_input(mode + frame)


def test_a_planted_divergence_is_caught(monkeypatch):
    original = differential.python_view

    def python_view_that_drops_the_last_value(data, key):
        view = original(data, key)
        return view[:-1] + (view[-1][:-1],) if len(view) > 1 and view[-1] else view

    monkeypatch.setattr(differential, "python_view", python_view_that_drops_the_last_value)
    with pytest.raises(AssertionError, match="decoders disagree"):
        for frame in vector_frames():
            differential.test_one_input(b"\x00" + frame)
