"""Differential fuzzer: the same bytes to the Python and the C++ decoder; any disagreement is a bug.

    python -m floorloop.protocol.fuzz.differential CORPUS_DIR -max_total_time=60

They must agree on accept or reject, on the error code, and on every header field and wire value
of an accepted frame, with and without freshness state. The first input byte picks a mode: raw
bytes, or "resealed" (the CRC and tag recomputed, so mutations reach the checks behind them).
"""
import sys

import atheris

with atheris.instrument_imports():
    from floorloop.protocol import ProtocolError, ReplayWindow, decode_frame
    from floorloop.protocol.crc import crc16
    from floorloop.protocol.frame import (FLAG_SIGNED, HEADER_SIZE, SIGNATURE_SIZE, TAG_SIZE, compute_tag,
                                          decode_wire_values)
    from floorloop.protocol.fuzz.seeds import FUZZ_KEY
    from floorloop.protocol.messages import MESSAGES_BY_ID
    from floorloop.protocol.native import NativeCodec
    from floorloop.protocol.tables import ErrorCode

NATIVE = NativeCodec()


def reseal(frame: bytes) -> bytes:
    """Recomputes CRC and tag where the frame is long enough to have them."""
    if len(frame) < HEADER_SIZE or frame[8] not in MESSAGES_BY_ID:
        return frame
    b = bytearray(frame)
    crc_end = HEADER_SIZE + b[4]
    if len(b) < crc_end + 2:
        return frame
    crc = crc16(bytes([MESSAGES_BY_ID[b[8]].CRC_EXTRA]), crc16(bytes(b[1:crc_end])))
    b[crc_end:crc_end + 2] = crc.to_bytes(2, "little")
    if b[2] & FLAG_SIGNED and len(b) >= crc_end + 2 + SIGNATURE_SIZE:
        tag_at = crc_end + 2 + SIGNATURE_SIZE - TAG_SIZE
        b[tag_at:tag_at + TAG_SIZE] = compute_tag(FUZZ_KEY, bytes(b[:tag_at]))
    return bytes(b)


def as_int64(value: int) -> int:
    """The C ABI carries u64 wire values in int64_t."""
    return value - (1 << 64) if value >= 1 << 63 else value


def python_view(data: bytes, key: bytes | None) -> tuple:
    try:
        frame, values = decode_wire_values(data, key)
    except ProtocolError as error:
        return (error.code,)
    return (ErrorCode.OK, frame.message.MSG_ID, frame.robot_id, frame.seq, frame.signed, frame.link_id or 0,
            frame.timestamp or 0, [as_int64(v) for v in values])


def native_view(data: bytes, key: bytes | None) -> tuple:
    d = NATIVE.decode(data, key)
    if d.error != ErrorCode.OK:
        return (d.error,)
    return (d.error, d.msg_id, d.robot_id, d.seq, d.signed, d.link_id, d.timestamp, d.values)


def python_fresh(data: bytes) -> ErrorCode:
    try:
        decode_frame(data, FUZZ_KEY, ReplayWindow())
    except ProtocolError as error:
        return error.code
    return ErrorCode.OK


def test_one_input(data: bytes) -> None:
    if not data:
        return
    frame = reseal(data[1:]) if data[0] & 1 else data[1:]
    for key in (FUZZ_KEY, None):
        py, cc = python_view(frame, key), native_view(frame, key)
        assert py == cc, f"decoders disagree on {frame.hex()} (key {key is not None}): python {py}, c++ {cc}"
    with NATIVE.replay_window() as window:
        cc_fresh = NATIVE.decode_fresh(frame, FUZZ_KEY, window).error
    assert python_fresh(frame) == cc_fresh, f"freshness verdicts differ on {frame.hex()}"


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
