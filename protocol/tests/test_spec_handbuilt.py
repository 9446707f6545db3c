"""Frames built by hand from SPEC.md and messages.toml alone, decoded by the Python codec.

Everything that builds a frame here (CRC-16/MCRF4XX, the crc_extra schema seed, field packing,
HMAC-SHA256 signing, COBS) is written from the spec's text with the standard library only; the
project is imported only to decode and check.
"""

import hashlib
import hmac
import re
import struct
import tomllib
from pathlib import Path

import pytest

from floorloop.protocol import ErrorCode, ProtocolError, ReplayWindow, decode_frame, host_link_id

HERE = Path(__file__).resolve().parent.parent
SPEC = (HERE / "SPEC.md").read_text(encoding="utf-8")
TABLE = tomllib.loads((HERE / "messages.toml").read_text(encoding="utf-8"))
MESSAGES = {m["name"]: m for m in TABLE["message"]}

KEY = bytes(range(32))  # the spec's test key, 0x00..0x1F
WRONG_KEY = bytes(range(1, 33))

MAGIC = 0xF1
VERSION = 1
FLAG_SIGNED = 0x01

# SPEC 1: u8 i8 u16 i16 u32 i32 u64, f32 sent as its IEEE 754 binary32 bit pattern; little-endian.
STRUCT_CODES = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "u64": "Q", "f32": "f"}


# ---------------------------------------------------------------- CRC and schema seed (SPEC 2)

def crc16_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """Byte-wise update exactly as SPEC 2 gives it: reflected poly 0x8408, init 0xFFFF, no final XOR."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


def schema_string(msg: dict) -> str:
    """Name, then per field 'type name scale_exp' (max_len for char), space separated, trailing space.

    SPEC.md does not say what to write for a field without scale_exp; messages.toml's header says
    scale_exp is "0 if absent", and only that reading reproduces the spec's crc_extra table.
    """
    parts = [msg["name"]]
    for field in msg["fields"]:
        last = field["max_len"] if field["type"] == "char" else field.get("scale_exp", 0)
        parts += [field["type"], field["name"], str(last)]
    return " ".join(parts) + " "


def crc_extra(msg: dict) -> int:
    crc = crc16_mcrf4xx(schema_string(msg).encode("ascii"))
    return (crc & 0xFF) ^ (crc >> 8)


def spec_crc_extra_table() -> dict:
    """The crc_extra table of SPEC 2, parsed from its two side-by-side '| id | message | crc_extra |' halves."""
    section = SPEC.split("## 2.", 1)[1].split("## 3.", 1)[0]
    table = {}
    for line in section.splitlines():
        for ident, name, extra in re.findall(r"\|\s*(\d+)\s*\|\s*([A-Z_]+)\s*\|\s*(\d+)\s*", line):
            table[name] = (int(ident), int(extra))
    return table


# ---------------------------------------------------------------- frame building (SPEC 1, 3)

def to_raw(field: dict, si):
    """SI value -> wire value, raw = round(SI * 10^-e) (halves away from zero, SPEC 1 'SHOULD')."""
    if field["type"] in ("char", "f32") or "scale_exp" not in field:
        return si
    scaled = si * 10 ** (-field["scale_exp"])
    return int(scaled + 0.5) if scaled >= 0 else -int(-scaled + 0.5)


def to_si(field: dict, raw):
    if field["type"] in ("char", "f32") or "scale_exp" not in field:
        return raw
    return raw * 10 ** field["scale_exp"]


def pack_payload(msg: dict, raw: dict) -> bytes:
    """Fields in table order, no padding; a char tail is its ASCII bytes with no terminator."""
    out = b""
    for field in msg["fields"]:
        value = raw[field["name"]]
        if field["type"] == "char":
            out += value.encode("ascii")
        else:
            out += struct.pack("<" + STRUCT_CODES[field["type"]], value)
    return out


def build_frame(name: str, raw: dict, *, seq: int, robot_id: int, key: bytes | None = None,
                link_id: int = 0, timestamp: int = 0, payload: bytes | None = None) -> bytes:
    """Header + payload + CRC, then (when key is given) link_id + timestamp + tag.

    `payload`, when given, replaces the packed fields (to build deliberately odd frames).
    """
    msg = MESSAGES[name]
    if payload is None:
        payload = pack_payload(msg, raw)
    flags = FLAG_SIGNED if key is not None else 0
    header = struct.pack("<BBBBBHBB", MAGIC, VERSION, flags, 0, len(payload), seq, robot_id, msg["id"])
    assert len(header) == 9
    body = header + payload
    crc = crc16_mcrf4xx(body[1:] + bytes([crc_extra(msg)]))
    frame = body + struct.pack("<H", crc)
    if key is None:
        assert len(frame) == 11 + len(payload)
        return frame
    frame += bytes([link_id]) + timestamp.to_bytes(6, "little")
    frame += sign(frame, key)
    assert len(frame) == 26 + len(payload)
    return frame


def sign(covered: bytes, key: bytes) -> bytes:
    """Tag = first 8 bytes of HMAC-SHA256 over frame bytes 0 .. 17+n (SPEC 3)."""
    return hmac.new(key, covered, hashlib.sha256).digest()[:8]


def flip_bit(frame: bytes, offset: int, bit: int = 0) -> bytes:
    out = bytearray(frame)
    out[offset] ^= 1 << bit
    return bytes(out)


def build_si(name: str, si: dict, **kw) -> bytes:
    msg = MESSAGES[name]
    raw = {f["name"]: to_raw(f, si[f["name"]]) for f in msg["fields"]}
    return build_frame(name, raw, **kw)


def show(label: str, frame: bytes) -> None:
    print(f"\n{label} ({len(frame)} B): {frame.hex(' ')}")


def expect_error(code: ErrorCode, frame: bytes, **kw) -> None:
    with pytest.raises(ProtocolError) as info:
        decode_frame(frame, **kw)
    assert info.value.code == code, f"expected {code.name}, got {info.value.code!r}"


def assert_fields(message, name: str, raw: dict) -> None:
    """Decoded fields equal the hand-packed raw values, converted to SI as SPEC 1 says."""
    assert message.NAME == name
    for field in MESSAGES[name]["fields"]:
        got = getattr(message, field["name"])
        want = to_si(field, raw[field["name"]])
        if field["type"] == "char":
            assert got == want
        elif "scale_exp" in field:
            assert isinstance(got, float), field["name"]
            assert got == pytest.approx(want, rel=1e-12, abs=1e-15), field["name"]
            assert round(got * 10 ** (-field["scale_exp"])) == raw[field["name"]], field["name"]
        else:
            assert isinstance(got, int) and not isinstance(got, bool), field["name"]
            assert got == want, field["name"]


# ---------------------------------------------------------------- COBS (SPEC 9)

def cobs_encode(data: bytes) -> bytes:
    """Split at each zero (and after 254 non-zero bytes); code byte = block length + 1; last zero implied."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        assert code != 0 and i + code <= len(data), "invalid COBS"
        out += data[i + 1:i + code]
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


# ================================================================= tests

def test_crc_and_crc_extra_match_spec():
    check = crc16_mcrf4xx(b"123456789")
    print(f"\nCRC-16/MCRF4XX('123456789') = {check:#06x}")
    assert check == 0x6F91

    twist = MESSAGES["SET_TWIST"]
    assert schema_string(twist) == "SET_TWIST i32 linear_m_s -4 i32 angular_rad_s -4 u16 lifetime_s -3 "
    assert crc_extra(twist) == 126

    spec_table = spec_crc_extra_table()
    assert set(spec_table) == set(MESSAGES), "SPEC 2's crc_extra table and messages.toml list different messages"
    for name, msg in MESSAGES.items():
        ident, extra = spec_table[name]
        print(f"{name:17} id {msg['id']:3}  crc_extra {crc_extra(msg):3} (spec {extra})")
        assert ident == msg["id"], name
        assert crc_extra(msg) == extra, name


def test_unsigned_discover():
    frame = build_frame("DISCOVER", {"nonce": 0x12345678}, seq=7, robot_id=0xFF)
    show("unsigned DISCOVER", frame)
    decoded = decode_frame(frame)
    assert decoded.message.NAME == "DISCOVER"
    assert decoded.message.nonce == 0x12345678
    assert decoded.seq == 7 and decoded.robot_id == 0xFF
    assert decoded.signed is False
    assert decoded.link_id is None and decoded.timestamp is None


def test_signed_set_twist():
    si = {"linear_m_s": 0.25, "angular_rad_s": -1.5, "lifetime_s": 0.2}
    frame = build_si("SET_TWIST", si, seq=513, robot_id=3, key=KEY, link_id=2, timestamp=123456789)
    show("signed SET_TWIST", frame)
    # the spec's own example: 0.25 m/s at e = -4 is raw 2500
    assert struct.unpack_from("<iiH", frame, 9) == (2500, -15000, 200)
    decoded = decode_frame(frame, key=KEY, replay=ReplayWindow())
    assert decoded.message.NAME == "SET_TWIST"
    for name, value in si.items():
        assert getattr(decoded.message, name) == pytest.approx(value)
    assert decoded.seq == 513 and decoded.robot_id == 3
    assert decoded.signed is True
    assert decoded.link_id == 2 and decoded.timestamp == 123456789


def test_signed_telemetry_all_fields():
    raw = {
        "uptime_s": 3_723_456, "encoder_left": -123_456, "encoder_right": 98_765,
        "measured_left_rad_s": 12_345, "measured_right_rad_s": -6_789,
        "commanded_left_rad_s": 12_500, "commanded_right_rad_s": -7_000,
        "duty_left": 4_321, "duty_right": -9_876, "pose_x_m": 15_432, "pose_y_m": -2_718,
        "heading_rad": -31_000, "battery_v": 7_412, "rssi_dbm": -67, "state": 1,
        "fault_flags": 0b1_0000_0101, "last_command_age_s": 65_535,
    }
    assert set(raw) == {f["name"] for f in MESSAGES["TELEMETRY"]["fields"]}
    frame = build_frame("TELEMETRY", raw, seq=65535, robot_id=9, key=KEY, link_id=0, timestamp=2**48 - 2)
    show("signed TELEMETRY", frame)
    decoded = decode_frame(frame, key=KEY, replay=ReplayWindow())
    assert_fields(decoded.message, "TELEMETRY", raw)
    assert decoded.seq == 65535 and decoded.robot_id == 9
    assert decoded.signed and decoded.link_id == 0 and decoded.timestamp == 2**48 - 2


def test_signed_log():
    raw = {"level": 2, "text": "battery low"}
    frame = build_frame("LOG", raw, seq=1, robot_id=4, key=KEY, link_id=1, timestamp=42)
    show("signed LOG", frame)
    assert frame[4] == 1 + len("battery low")
    decoded = decode_frame(frame, key=KEY, replay=ReplayWindow())
    assert_fields(decoded.message, "LOG", raw)
    assert decoded.message.text == "battery low"


# ---------------------------------------------------------------- negative cases (SPEC 5)

TWIST_RAW = {"linear_m_s": 2500, "angular_rad_s": -15000, "lifetime_s": 200}


def signed_twist(timestamp: int, key: bytes = KEY, **raw_overrides) -> bytes:
    return build_frame("SET_TWIST", {**TWIST_RAW, **raw_overrides}, seq=10, robot_id=3,
                       key=key, link_id=2, timestamp=timestamp)


def test_flipped_payload_bit_is_bad_crc():
    frame = flip_bit(signed_twist(1000), 9 + 2, 3)
    show("SET_TWIST, payload bit flipped", frame)
    expect_error(ErrorCode.BAD_CRC, frame, key=KEY, replay=ReplayWindow())


def test_flipped_tag_bit_is_bad_tag():
    frame = flip_bit(signed_twist(1000), -1, 7)
    show("SET_TWIST, tag bit flipped", frame)
    expect_error(ErrorCode.BAD_TAG, frame, key=KEY, replay=ReplayWindow())


def test_replayed_frame():
    frame = signed_twist(1000)
    show("SET_TWIST, sent twice", frame)
    window = ReplayWindow()
    decode_frame(frame, key=KEY, replay=window)
    expect_error(ErrorCode.REPLAYED, frame, key=KEY, replay=window)


def test_unsigned_set_twist_is_auth_required():
    frame = build_frame("SET_TWIST", TWIST_RAW, seq=10, robot_id=3)
    show("unsigned SET_TWIST", frame)
    expect_error(ErrorCode.AUTH_REQUIRED, frame, key=KEY, replay=ReplayWindow())


@pytest.mark.parametrize("cut", [1, 8, 25])
def test_cut_short_is_truncated(cut):
    frame = signed_twist(1000)[:-cut]
    show(f"SET_TWIST, last {cut} bytes cut", frame)
    expect_error(ErrorCode.TRUNCATED, frame, key=KEY, replay=ReplayWindow())


def test_forged_future_timestamp_does_not_lock_out_sender():
    window = ReplayWindow()
    genuine_1 = signed_twist(1000)
    forged = signed_twist(10**12, key=WRONG_KEY)
    genuine_2 = signed_twist(2000)
    show("forged SET_TWIST (wrong key, ts 10^12)", forged)
    assert decode_frame(genuine_1, key=KEY, replay=window).timestamp == 1000
    expect_error(ErrorCode.BAD_TAG, forged, key=KEY, replay=window)
    assert decode_frame(genuine_2, key=KEY, replay=window).timestamp == 2000


def test_out_of_range_lifetime_changes_no_state():
    window = ReplayWindow()
    bad = signed_twist(1000, lifetime_s=0)
    show("signed SET_TWIST, lifetime raw 0", bad)
    expect_error(ErrorCode.OUT_OF_RANGE, bad, key=KEY, replay=window)
    # SPEC 4: nothing is written unless the whole frame is valid, so ts 1000 is still fresh
    assert decode_frame(signed_twist(1000), key=KEY, replay=window).timestamp == 1000


# ---------------------------------------------------------------- serial transport (SPEC 9)

def test_cobs_spec_example_and_serial_frame():
    assert cobs_encode(bytes.fromhex("11220033")) == bytes.fromhex("0311220233")
    assert cobs_decode(bytes.fromhex("0311220233")) == bytes.fromhex("11220033")

    long_run = bytes(range(1, 256)) * 2  # > 254 non-zero bytes: exercises the 0xFF block
    assert 0 not in cobs_encode(long_run)
    assert cobs_decode(cobs_encode(long_run)) == long_run

    # a frame with zeros in it (link_id 0, high timestamp bytes), on the wire as 00 COBS(frame) 00
    frame = build_frame("SET_TWIST", TWIST_RAW, seq=256, robot_id=3, key=KEY, link_id=0, timestamp=1000)
    assert 0 in frame
    wire = b"\x00" + cobs_encode(frame) + b"\x00"
    show("COBS serial SET_TWIST", wire)
    assert 0 not in wire[1:-1] and len(wire) - 2 <= 283
    received = [chunk for chunk in wire.split(b"\x00") if chunk]  # empty frames are ignored
    assert len(received) == 1
    decoded = decode_frame(cobs_decode(received[0]), key=KEY, replay=ReplayWindow())
    assert_fields(decoded.message, "SET_TWIST", TWIST_RAW)
    assert decoded.seq == 256 and decoded.timestamp == 1000


def test_link_id_derivation_spec_examples():
    """SPEC.md 4's link_id formula, computed from its text with the standard library, gives the
    examples it states, and the Python host's host_link_id agrees."""
    for identity, stated in re.findall(r"`([\w/-]+)` give[s]? (?:link_id )?(\d+)", SPEC):
        derived = 1 + hmac.new(KEY, b"floorloop link_id " + identity.encode(), hashlib.sha256).digest()[0] % 255
        print(f"link_id for {identity}: {derived} (SPEC: {stated})")
        assert derived == int(stated) == host_link_id(KEY, identity)
    assert len(re.findall(r"`([\w/-]+)` give[s]? (?:link_id )?(\d+)", SPEC)) == 2
