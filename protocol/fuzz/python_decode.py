"""atheris target for the Python decoder: any bytes give a frame or a ProtocolError, nothing else.

    python -m floorloop.protocol.fuzz.python_decode CORPUS_DIR -max_total_time=60

Accepted frames must re-encode to the same bytes; the serial deframer and the CAN reassembler get
the same bytes and must survive them.
"""
import sys

import atheris

with atheris.instrument_imports():
    from floorloop.protocol import ProtocolError, ReplayWindow, decode_frame, encode_frame
    from floorloop.protocol.can_segments import Reassembler
    from floorloop.protocol.cobs import CobsDeframer
    from floorloop.protocol.fuzz.seeds import FUZZ_KEY


def test_one_input(data: bytes) -> None:
    try:
        frame = decode_frame(data, FUZZ_KEY, ReplayWindow())
    except ProtocolError:
        pass
    else:
        if frame.compat_flags == 0:  # senders always write 0, so only then is the encoding unique
            again = encode_frame(frame.message, robot_id=frame.robot_id, seq=frame.seq,
                                 key=FUZZ_KEY if frame.signed else None, link_id=frame.link_id or 0,
                                 timestamp=frame.timestamp or 0)
            assert again == data, f"re-encoding differs: {again.hex()} != {data.hex()}"
    for decoded in CobsDeframer().feed(data):
        try:
            decode_frame(decoded, FUZZ_KEY, ReplayWindow())
        except ProtocolError:
            pass
    reassembler = Reassembler()
    for at in range(0, len(data), 8):
        try:
            reassembler.push(data[at:at + 8])
        except ProtocolError:
            pass


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
