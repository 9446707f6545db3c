"""Frames: header, CRC with schema seed, HMAC tag and freshness (SPEC.md, sections 1-5)."""
from __future__ import annotations

import hashlib
import hmac
import os
import socket
import struct
import time
from dataclasses import dataclass
from functools import lru_cache

from floorloop.protocol.crc import crc16
from floorloop.protocol.errors import ProtocolError
from floorloop.protocol.messages import MESSAGES_BY_ID, Nack
from floorloop.protocol.payload import Message, integer_wire_values, payload_codec
from floorloop.protocol.tables import PROTOCOL_VERSION, ErrorCode

MAGIC = 0xF1
FLAG_SIGNED = 0x01
HEADER_SIZE = 9
CRC_SIZE = 2
LINK_ID_SIZE = 1
TIMESTAMP_SIZE = 6
TAG_SIZE = 8
SIGNATURE_SIZE = LINK_ID_SIZE + TIMESTAMP_SIZE + TAG_SIZE
KEY_SIZE = 32
MAX_FRAME_SIZE = HEADER_SIZE + 255 + CRC_SIZE + SIGNATURE_SIZE
TIMESTAMP_MAX = (1 << 48) - 1
BROADCAST_ROBOT_ID = 0xFF
# A robot's flash high-water mark runs this far ahead of the newest accepted timestamp (SPEC.md 4).
REPLAY_RESERVE = 6_000_000

_HEADER = struct.Struct("<BBBBBHBB")
_CRC = struct.Struct("<H")
_SIGNATURE = struct.Struct("<BIH")  # link_id, the 48-bit timestamp as its low 32 and high 16 bits
_CRC_SIGNATURE = struct.Struct("<HBIH")
_PAYLOAD_SIZES = {msg_id: (cls.fixed_size(), cls.max_size()) for msg_id, cls in MESSAGES_BY_ID.items()}
_EXTRA_BYTE = [bytes([b]) for b in range(256)]  # the schema seed as the CRC's last input byte
_EPOCH_2025_S = 1735689600  # 2025-01-01T00:00:00Z
_new = object.__new__


@dataclass(frozen=True)
class Frame:
    """A decoded, verified frame."""

    message: Message
    seq: int
    robot_id: int
    signed: bool
    link_id: int | None = None
    timestamp: int | None = None
    compat_flags: int = 0


def _check_key(key: bytes) -> None:
    if len(key) != KEY_SIZE:
        raise ValueError(f"keys are {KEY_SIZE} bytes, not {len(key)}")


_IPAD = bytes(b ^ 0x36 for b in range(256))  # translation tables: each key byte XOR the pad
_OPAD = bytes(b ^ 0x5C for b in range(256))


@lru_cache(maxsize=256)
def _keyed_states(key: bytes) -> tuple:
    """HMAC-SHA256's (RFC 2104) inner and outer SHA-256 states with the key's pads already hashed;
    copied per frame, which saves two SHA-256 blocks and the hmac module's Python layer."""
    block = (hashlib.sha256(key).digest() if len(key) > 64 else key).ljust(64, b"\0")
    return hashlib.sha256(block.translate(_IPAD)), hashlib.sha256(block.translate(_OPAD))


def compute_tag(key: bytes, signed_part: bytes) -> bytes:
    """The first 8 bytes of HMAC-SHA256 over the frame from magic to the end of the timestamp."""
    inner_state, outer_state = _keyed_states(key if key.__class__ is bytes else bytes(key))
    inner = inner_state.copy()
    inner.update(signed_part)
    outer = outer_state.copy()
    outer.update(inner.digest())
    return outer.digest()[:TAG_SIZE]


def encode_frame(message: Message, *, robot_id: int, seq: int, key: bytes | None = None,
                 link_id: int = 0, timestamp: int = 0) -> bytes:
    """Encodes one frame; signed when a key is given. Raises ProtocolError(OUT_OF_RANGE) for bad fields."""
    payload = message.encode_payload()
    if not 0 <= robot_id <= 0xFF or not 0 <= seq <= 0xFFFF:
        raise ValueError("robot_id is a byte and seq a u16")
    flags = FLAG_SIGNED if key is not None else 0
    body = _HEADER.pack(MAGIC, PROTOCOL_VERSION, flags, 0, len(payload), seq, robot_id, message.MSG_ID) + payload
    crc = crc16(body[1:] + _EXTRA_BYTE[message.CRC_EXTRA])
    if key is None:
        return body + _CRC.pack(crc)
    _check_key(key)
    if not 0 <= link_id <= 0xFF or not 0 <= timestamp <= TIMESTAMP_MAX:
        raise ValueError("link_id is a byte and timestamp 48 bits")
    frame = body + _CRC_SIGNATURE.pack(crc, link_id, timestamp & 0xFFFFFFFF, timestamp >> 32)
    return frame + compute_tag(key, frame)


class ReplayWindow:
    """A receiver's freshness state: a floor and the last accepted timestamp of each stream (link_id),
    in order of use (least recently accepted first).

    check() only reads and accept() only writes; decode_frame calls check() after the tag is verified
    and accept() after the whole frame is valid, so a forged or invalid frame changes nothing. A new
    stream on a full table evicts the least recently used one and raises the floor to its last
    timestamp, so none of the evicted stream's frames is fresh again (SPEC.md 4).
    """

    def __init__(self, floor: int = 0, capacity: int = 4):
        self.floor = floor
        self.capacity = capacity
        self.last: dict[int, int] = {}  # insertion order is the order of use

    def bound(self, link_id: int) -> int:
        """The value a timestamp on link_id must exceed to be fresh (NACK(REPLAYED).detail)."""
        last = self.last.get(link_id)
        if last is None:
            last = next(iter(self.last.values())) if len(self.last) >= self.capacity else 0
        return max(self.floor, last)

    def check(self, link_id: int, timestamp: int) -> None:
        bound = self.bound(link_id)
        if timestamp <= bound:
            raise ProtocolError(ErrorCode.REPLAYED, f"link {link_id} timestamp {timestamp} not above {bound}")

    def accept(self, link_id: int, timestamp: int) -> None:
        if link_id not in self.last and len(self.last) >= self.capacity:
            evicted = next(iter(self.last))
            self.floor = max(self.floor, self.last.pop(evicted))
        self.last.pop(link_id, None)
        self.last[link_id] = timestamp

def _decode_checked(data: bytes, key: bytes | None, replay: ReplayWindow | None) -> tuple[Frame, tuple]:
    """SPEC.md section 5, steps 1-13, in order. Returns the frame and its raw wire values."""
    if data.__class__ is not bytes:
        data = bytes(data)  # a bytearray or memoryview
    n = len(data)
    if n == 0:
        raise ProtocolError(ErrorCode.TRUNCATED, "empty input")
    if data[0] != MAGIC:
        raise ProtocolError(ErrorCode.BAD_MAGIC, f"first byte 0x{data[0]:02x}")
    if n < HEADER_SIZE:
        raise ProtocolError(ErrorCode.TRUNCATED, f"{n} bytes, header needs {HEADER_SIZE}")
    _, version, incompat, compat, plen, seq, robot_id, msg_id = _HEADER.unpack_from(data)
    if version != PROTOCOL_VERSION:
        raise ProtocolError(ErrorCode.UNSUPPORTED_VERSION, f"version {version}")
    if incompat & ~FLAG_SIGNED:
        raise ProtocolError(ErrorCode.UNKNOWN_FLAG, f"incompat_flags 0x{incompat:02x}")
    signed = bool(incompat & FLAG_SIGNED)
    crc_end = HEADER_SIZE + plen
    expected = crc_end + CRC_SIZE + (SIGNATURE_SIZE if signed else 0)
    if n < expected:
        raise ProtocolError(ErrorCode.TRUNCATED, f"{n} bytes, frame needs {expected}")
    if n > expected:
        raise ProtocolError(ErrorCode.BAD_LENGTH, f"{n - expected} bytes after the frame")
    cls = MESSAGES_BY_ID.get(msg_id)
    if cls is None:
        raise ProtocolError(ErrorCode.UNKNOWN_MESSAGE, f"msg_id {msg_id}")
    if crc16(data[1:crc_end] + _EXTRA_BYTE[cls.CRC_EXTRA]) != _CRC.unpack_from(data, crc_end)[0]:
        raise ProtocolError(ErrorCode.BAD_CRC, f"{cls.NAME}")
    fixed_size, max_size = _PAYLOAD_SIZES[msg_id]
    if not fixed_size <= plen <= max_size:
        raise ProtocolError(ErrorCode.BAD_LENGTH, f"{cls.NAME} payload of {plen} bytes")
    link_id = timestamp = None
    if not signed:
        if cls.AUTH_REQUIRED:
            raise ProtocolError(ErrorCode.AUTH_REQUIRED, f"{cls.NAME} must be signed")
    else:
        if key is None:
            raise ProtocolError(ErrorCode.NO_KEY, f"signed {cls.NAME} and no key")
        _check_key(key)
        tag_at = expected - TAG_SIZE
        if not hmac.compare_digest(compute_tag(key, data[:tag_at]), data[tag_at:]):
            raise ProtocolError(ErrorCode.BAD_TAG, f"{cls.NAME}")
        link_id, low, high = _SIGNATURE.unpack_from(data, crc_end + CRC_SIZE)
        timestamp = high << 32 | low
        if replay is not None:
            replay.check(link_id, timestamp)
    message, raw = payload_codec(cls)[1](data[HEADER_SIZE:crc_end])
    # As the message decoders do: the instance's dict filled at once, not the frozen dataclass's
    # __init__ (an object.__setattr__ per field, a tenth of a signed round trip).
    frame = _new(Frame)
    frame.__dict__.update({"message": message, "seq": seq, "robot_id": robot_id, "signed": signed,
                           "link_id": link_id, "timestamp": timestamp, "compat_flags": compat})
    return frame, raw


def decode_frame(data: bytes, key: bytes | None = None, replay: ReplayWindow | None = None) -> Frame:
    """Decodes and verifies one frame; raises ProtocolError with the first failing check of SPEC.md 5.

    With a ReplayWindow, a signed frame must be fresh, and the window is updated only when the frame
    is accepted.
    """
    frame, _ = _decode_checked(data, key, replay)
    if replay is not None and frame.signed:
        replay.accept(frame.link_id, frame.timestamp)
    return frame


def decode_wire_values(data: bytes, key: bytes | None = None) -> tuple[Frame, list[int]]:
    """decode_frame without freshness, with the payload's raw values as integers (for differential tests)."""
    frame, raw = _decode_checked(data, key, None)
    return frame, integer_wire_values(raw)


def replay_floor(frame: Frame) -> int | None:
    """The freshness floor a signed NACK(REPLAYED) reports (SPEC.md 4), to continue a stream above it;
    None for any other frame: an unsigned NACK's detail must not be acted on (SPEC.md 3)."""
    message = frame.message
    if frame.signed and message.MSG_ID == Nack.MSG_ID and message.reason == ErrorCode.REPLAYED:
        return min(message.detail, TIMESTAMP_MAX - 1)
    return None


def host_link_id(key: bytes, host_identity: str | None = None) -> int:
    """The link_id a host uses towards the robot with this key (SPEC.md 4): 1 + the first byte of
    HMAC-SHA256(key, "floorloop link_id " + host_identity) mod 255, so it is stable per host and key
    across runs without storage, never the robot's own link 0, and unrelated between robots.
    host_identity defaults to $FLOORLOOP_HOST_ID, else the host name."""
    _check_key(key)
    if host_identity is None:
        host_identity = os.environ.get("FLOORLOOP_HOST_ID") or socket.gethostname()
    digest = hmac.new(key, b"floorloop link_id " + host_identity.encode("utf-8"), hashlib.sha256).digest()
    return 1 + digest[0] % 255


def host_clock_timestamp() -> int:
    """Now in 10 us steps since 2025-01-01 UTC: what hosts use to seed their timestamps (SPEC.md 4)."""
    return int((time.time() - _EPOCH_2025_S) * 100_000)


class Sender:
    """One sender's stream to one robot: sequence numbers and strictly increasing signed timestamps."""

    def __init__(self, robot_id: int, key: bytes | None, link_id: int = 0, clock=host_clock_timestamp):
        if key is not None:
            _check_key(key)
        self.robot_id = robot_id
        self.key = key
        self.link_id = link_id
        self._clock = clock
        self.seq = 0
        self.timestamp = 0

    def encode(self, message: Message, *, sign: bool | None = None) -> bytes:
        """Encodes the next frame; signed when the sender has a key (or unsigned when sign=False)."""
        key = self.key if sign is not False else None
        if sign and key is None:
            raise ProtocolError(ErrorCode.NO_KEY, "this sender has no key")
        if key is not None:
            self.timestamp = max(self.timestamp + 1, self._clock())
        frame = encode_frame(message, robot_id=self.robot_id, seq=self.seq, key=key,
                             link_id=self.link_id, timestamp=self.timestamp)
        self.seq = (self.seq + 1) & 0xFFFF
        return frame

    def skip_past(self, floor: int) -> None:
        """Continue above a receiver's freshness floor (from a signed NACK(REPLAYED))."""
        self.timestamp = max(self.timestamp, floor)
