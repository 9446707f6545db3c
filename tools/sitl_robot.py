"""The stand-alone SITL robot process (firmware/sitl/main.cpp) and a minimal signed host link to it,
for the demo and the tests: start it, provision it over its console, talk to it over UDP."""
from __future__ import annotations

import subprocess
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from floorloop.protocol import ProtocolError, ReplayWindow, Sender, decode_frame, replay_floor
from floorloop.protocol.messages import Ping, Pong
from floorloop.protocol.transport import UdpTransport

REPO = Path(__file__).resolve().parents[1]
SITL_BINARY = REPO / "build" / "firmware" / "floorloop_robot_sitl"


@dataclass
class SitlProcess:
    udp: tuple[str, int]
    console: str  # the pseudo-terminal of its serial console
    storage: Path  # its flash
    process: subprocess.Popen


@contextmanager
def running_sitl_robot(storage: Path, binary: Path = SITL_BINARY):
    """Starts the process on a free loopback port; stops it on exit."""
    if not binary.exists():
        raise FileNotFoundError(f"{binary} is missing: run make build")
    process = subprocess.Popen([str(binary), "--bind", "127.0.0.1", "--port", "0", "--storage", str(storage)],
                               stdout=subprocess.PIPE, text=True)
    try:
        words = process.stdout.readline().split()  # sitl robot: udp ADDR:PORT console PTY
        if len(words) != 6:
            raise RuntimeError(f"{binary} did not start: {' '.join(words)!r}")
        host, port = words[3].rsplit(":", 1)
        yield SitlProcess((host, int(port)), words[5], storage, process)
    finally:
        process.terminate()
        process.wait(timeout=5)


class SignedLink:
    """A host's signed stream to one robot over UDP, and the freshness state of its replies."""

    def __init__(self, remote: tuple[str, int], robot_id: int, key: bytes, link_id: int = 1):
        self.transport = UdpTransport(remote=remote)
        self.key = key
        self.sender = Sender(robot_id, key, link_id=link_id)
        self.replies = ReplayWindow()

    def send(self, message) -> None:
        self.transport.send(self.sender.encode(message))

    def messages(self, duration: float):
        """The verified messages that arrive in the next duration seconds; raises on a bad frame."""
        end = time.monotonic() + duration
        while (remaining := end - time.monotonic()) > 0:
            if (data := self.transport.receive(remaining)) is None:
                return
            try:
                frame = decode_frame(data, self.key, self.replies)
            except ProtocolError as error:
                raise RuntimeError(f"the robot sent a frame the host rejects: {error}") from error
            if (floor := replay_floor(frame)) is not None:
                self.sender.skip_past(floor)  # the robot rebooted: continue above its floor
            yield frame.message

    def wait_alive(self, seconds: float = 5.0) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.send(Ping(nonce=1, sent_time_s=0.0))
            if any(isinstance(m, Pong) for m in self.messages(0.2)):
                return
        raise TimeoutError("the robot does not answer a signed PING")

    def close(self) -> None:
        self.transport.close()
