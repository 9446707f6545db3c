"""The codec round trip of the demo: the host's Python codec talks over UDP on loopback to an endpoint
that decodes and answers with the C++ codec (the firmware's codec, through its C ABI).

It sends a signed PING, a SET_TWIST, a STOP, a replayed frame and a forged one, and prints what the
C++ side made of each and what came back.
"""
from __future__ import annotations

import socket
import threading

from floorloop.protocol import ErrorCode, ProtocolError, ReplayWindow, Sender, decode_frame
from floorloop.protocol.messages import Ack, Nack, Ping, Pong, SetTwist, Stop
from floorloop.protocol.native import NativeCodec
from floorloop.protocol.transport import UdpTransport

ROBOT_ID = 3
KEY = bytes(range(32))  # a demo key; real keys come from the secrets file


def serve_robot(sock: socket.socket, codec: NativeCodec, stop: threading.Event, log: list[str]) -> None:
    """A robot's receive loop, reduced to the codec: decode with freshness; answer PING with PONG,
    STOP with ACK, accepted motion with nothing (SPEC.md 8), refusals with NACK."""
    replay = codec.replay_window()
    seq = 0
    timestamp = 1
    sock.settimeout(0.1)
    while not stop.is_set():
        try:
            data, host = sock.recvfrom(512)
        except TimeoutError:
            continue
        decoded = codec.decode_fresh(data, KEY, replay)
        log.append(f"  robot (C++ codec): {decoded.error.name:8s} msg_id {decoded.msg_id:2d} values {decoded.values}")
        if decoded.error == ErrorCode.OK and decoded.msg_id == Ping.MSG_ID:
            nonce, sent_time_raw = decoded.values
            reply = (Pong.MSG_ID, [nonce, sent_time_raw, 1234])
        elif decoded.error == ErrorCode.OK and decoded.msg_id == SetTwist.MSG_ID:
            continue
        elif decoded.error == ErrorCode.OK:
            reply = (Ack.MSG_ID, [decoded.msg_id, decoded.seq])
        elif decoded.error in (ErrorCode.REPLAYED, ErrorCode.BAD_TAG, ErrorCode.OUT_OF_RANGE):
            # detail: the floor a REPLAYED sender must continue above (here, no reboot: the stream's own).
            floor = decoded.timestamp if decoded.error == ErrorCode.REPLAYED else 0
            reply = (Nack.MSG_ID, [decoded.msg_id, decoded.seq, int(decoded.error), floor])
        else:
            continue
        sock.sendto(codec.encode(*reply, robot_id=ROBOT_ID, seq=seq, key=KEY, timestamp=timestamp), host)
        seq += 1
        timestamp += 1


def main(argv: list[str] | None = None) -> int:
    codec = NativeCodec()
    robot_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot_sock.bind(("127.0.0.1", 0))
    stop = threading.Event()
    log: list[str] = []
    robot = threading.Thread(target=serve_robot, args=(robot_sock, codec, stop, log), daemon=True)
    robot.start()

    host = UdpTransport(remote=robot_sock.getsockname())
    sender = Sender(ROBOT_ID, KEY, link_id=1)
    forger = Sender(ROBOT_ID, bytes(32), link_id=1)
    replies = ReplayWindow()
    ping = sender.encode(Ping(nonce=42, sent_time_s=1.5))
    twist = sender.encode(SetTwist(linear_m_s=0.2, angular_rad_s=0.5, lifetime_s=0.3))
    steps = [
        ("signed PING", ping, Pong),
        ("SET_TWIST 0.2 m/s, 0.5 rad/s", twist, None),  # accepted motion is not answered
        ("the same SET_TWIST again (replay)", twist, Nack),
        ("STOP signed with a wrong key", forger.encode(Stop()), Nack),
        ("STOP", sender.encode(Stop()), Ack),
    ]
    failures = 0
    print(f"floorloop protocol demo: host (Python codec) -> UDP {host.remote[0]}:{host.remote[1]} "
          "-> robot endpoint (C++ codec)")
    for title, frame, expected in steps:
        log.clear()
        host.send(frame)
        answer = host.receive(timeout=2.0 if expected else 0.3)
        print(f"host sends {title} ({len(frame)} bytes)")
        print("\n".join(log))
        try:
            reply = decode_frame(answer, KEY, replies) if answer else None
        except ProtocolError as error:
            reply, note = None, f"rejected: {error}"
        else:
            note = repr(reply.message) if reply else "no answer"
        ok = reply is None if expected is None else reply is not None and isinstance(reply.message, expected)
        failures += not ok
        print(f"  host receives {note}  [{'ok' if ok else 'UNEXPECTED'}]")
    stop.set()
    robot.join()
    host.close()
    robot_sock.close()
    print("demo passed" if failures == 0 else f"demo FAILED: {failures} unexpected answers")
    return 1 if failures else 0
