"""The C++ codec, loaded as libfloorloop_protocol_c.so through NativeCodec, against every shared vector.

The same checks as protocol/cpp/tests/test_codec.cpp, through the C ABI, so they also prove the
shared library build. A missing library is an error, not a skip: `make test` builds it first.
"""
import json
from pathlib import Path

import pytest

from floorloop.protocol import ErrorCode
from floorloop.protocol.messages import MESSAGES_BY_ID
from floorloop.protocol.native import Decoded, NativeCodec

VECTORS = Path(__file__).resolve().parent.parent / "vectors"
VALID = json.loads((VECTORS / "valid.json").read_text(encoding="utf-8"))
INVALID = json.loads((VECTORS / "invalid.json").read_text(encoding="utf-8"))
KEY = bytes.fromhex(VALID["key_hex"])
MSG_IDS = {cls.NAME: cls.MSG_ID for cls in MESSAGES_BY_ID.values()}


@pytest.fixture(scope="module")
def codec() -> NativeCodec:
    return NativeCodec()


def expected_decode(vector: dict) -> Decoded:
    return Decoded(error=ErrorCode.OK, msg_id=MSG_IDS[vector["message"]], robot_id=vector["robot_id"],
                   signed=vector["signed"], link_id=vector["link_id"] or 0,
                   timestamp=vector["timestamp"] or 0, seq=vector["seq"], values=vector["values"])


@pytest.mark.parametrize("vector", VALID["vectors"], ids=lambda v: v["name"])
def test_valid_vector_decodes_to_its_fields(codec, vector):
    frame = bytes.fromhex(vector["frame_hex"])
    with codec.replay_window() as replay:
        assert codec.decode_fresh(frame, KEY, replay) == expected_decode(vector)
    assert codec.decode(frame, KEY) == expected_decode(vector)


@pytest.mark.parametrize("vector", VALID["vectors"], ids=lambda v: v["name"])
def test_valid_vector_reencodes_to_its_bytes(codec, vector):
    key = KEY if vector["signed"] else None
    frame = codec.encode(MSG_IDS[vector["message"]], vector["values"], vector["robot_id"], vector["seq"],
                         key, vector["link_id"] or 0, vector["timestamp"] or 0)
    assert frame.hex() == vector["frame_hex"]


@pytest.mark.parametrize("vector", INVALID["vectors"], ids=lambda v: v["name"])
def test_invalid_vector_gives_its_error(codec, vector):
    with codec.replay_window() as replay:
        for frame_hex in vector["accepted_before"]:
            assert codec.decode_fresh(bytes.fromhex(frame_hex), KEY, replay).error == ErrorCode.OK
        key = KEY if vector["use_key"] else None
        got = codec.decode_fresh(bytes.fromhex(vector["frame_hex"]), key, replay)
        assert got.error == ErrorCode[vector["error"]]
        for frame_hex in vector["accepted_after"]:
            assert codec.decode_fresh(bytes.fromhex(frame_hex), KEY, replay).error == ErrorCode.OK


def test_a_missing_library_says_how_to_build_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="run make build"):
        NativeCodec(tmp_path / "libfloorloop_protocol_c.so")


def test_encode_refuses_out_of_range_and_truncated_values(codec):
    twist = MSG_IDS["SET_TWIST"]
    assert codec.encode(twist, [2500, -15000, 200], 3, 1, KEY, 1, 5)
    with pytest.raises(ValueError):
        codec.encode(twist, [50001, -15000, 200], 3, 1, KEY, 1, 5)  # above 5 m/s
    with pytest.raises(ValueError):
        codec.encode(twist, [(1 << 32) + 2500, -15000, 200], 3, 1, KEY, 1, 5)  # wraps to 2500 in an i32
    with pytest.raises(ValueError):
        codec.encode(twist, [2500, -15000], 3, 1, KEY, 1, 5)  # a value short
    with pytest.raises(ValueError):
        codec.encode(twist, [2500, -15000, 200], 3, 1, KEY, 1, 1 << 48)  # timestamp beyond 48 bits


def test_u64_values_travel_as_twos_complement(codec):
    nack = MSG_IDS["NACK"]
    frame = codec.encode(nack, [11, 9, int(ErrorCode.REPLAYED), (1 << 64) - 1], 3, 1)
    assert codec.decode(frame).values == [11, 9, int(ErrorCode.REPLAYED), -1]


def test_a_closed_replay_window_cannot_be_used(codec):
    replay = codec.replay_window()
    replay.close()
    with pytest.raises(ValueError, match="closed"):
        codec.decode_fresh(b"", KEY, replay)


def test_bench_roundtrip_reports_a_rate(codec):
    assert codec.bench_roundtrip(KEY, 200) > 0
