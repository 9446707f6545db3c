"""The decoder builds its Frame without the dataclass's __init__ (frame.py, for speed): what it returns
must still be the frozen dataclass the constructor makes, field for field."""
import dataclasses

import pytest

from floorloop.protocol import Frame, decode_frame, encode_frame
from floorloop.protocol.messages import Ping, SetTwist

KEY = bytes(range(32))


@pytest.mark.parametrize("signed", [True, False])
def test_decoded_frame_is_the_constructed_dataclass(signed):
    message = Ping(nonce=7, sent_time_s=1.5) if not signed else SetTwist(linear_m_s=0.25, angular_rad_s=-1.0,
                                                                          lifetime_s=0.5)
    data = encode_frame(message, robot_id=3, seq=9, key=KEY if signed else None, link_id=2, timestamp=44)
    frame = decode_frame(data, KEY)
    expected = Frame(frame.message, 9, 3, signed, 2 if signed else None, 44 if signed else None, 0)
    assert frame.message == message
    assert frame == expected and hash(frame) == hash(expected) and repr(frame) == repr(expected)
    assert dataclasses.asdict(frame) == dataclasses.asdict(expected)
    assert dataclasses.replace(frame, seq=10).seq == 10
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.seq = 1
