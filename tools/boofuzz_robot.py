"""make fuzz-live-compare: the live network fuzzer (floorloop fuzz) beside boofuzz, against the SITL robot.

    python -m floorloop.tools.boofuzz_robot --seconds 60

Both drive the real-time SITL robot process (firmware/sitl/main.cpp) over UDP on 127.0.0.1 only,
each against a freshly provisioned robot, for the same time. boofuzz gets a protocol definition
generated from the message table (messages.toml, via floorloop.protocol.messages): one request per
message, the header's bytes and every field as boofuzz primitives of the field's wire type, the
payload length as a Size, the CRC with the message's schema seed and the link_id, timestamp and
HMAC tag as Checksums computed over what boofuzz rendered (a fresh timestamp per case), so a mutated
field still arrives correctly signed. After each case a separate signed stream PINGs the robot (the
liveness probe). Printed per fuzzer: cases, cases/s, liveness failures, frames from the robot the
host cannot verify, and how many distinct answers (message, NACK reason) the cases drew out, which
says how deep into the command handler they got.
"""
from __future__ import annotations

import argparse
import random
import struct
import sys
import tempfile
import time
from collections import Counter
from importlib.metadata import version
from pathlib import Path

from floorloop.protocol import ProtocolError, decode_frame
from floorloop.protocol.crc import crc16
from floorloop.protocol.frame import compute_tag
from floorloop.protocol.messages import MESSAGES_BY_ID, Nack, Ping, Pong
from floorloop.protocol.tables import ErrorCode
from floorloop.tools import provision
from floorloop.tools.live_fuzz import LiveFuzzer
from floorloop.tools.sitl_robot import SignedLink, running_sitl_robot

ROBOT_ID = 3
KEY = bytes(range(32))
FUZZ_LINK = 5
PROBE_LINK = 9


class Tally:
    """What the robot answered, and what went wrong."""

    def __init__(self):
        self.answers: Counter = Counter()
        self.undecodable = 0
        self.liveness_failures = 0

    def record(self, data: bytes | None) -> None:
        if not data:
            return
        try:
            frame = decode_frame(data, KEY)
        except ProtocolError:
            self.undecodable += 1
            return
        message = frame.message
        kind = type(message).__name__
        if isinstance(message, Nack):
            kind += f"({ErrorCode(message.reason).name})"
        self.answers[kind] += 1


class Probe:
    """A signed PING on its own stream; True when the robot answers within half a second."""

    def __init__(self, udp: tuple[str, int]):
        self.link = SignedLink(udp, ROBOT_ID, KEY, link_id=PROBE_LINK)
        self.nonce = 0

    def alive(self) -> bool:
        for _ in range(3):
            self.nonce += 1
            self.link.send(Ping(nonce=self.nonce, sent_time_s=0.0))
            try:
                if any(isinstance(m, Pong) and m.nonce == self.nonce for m in self.link.messages(0.5)):
                    return True
            except RuntimeError:
                return False
        return False


def provision_robot(sitl, directory: Path) -> None:
    secrets = directory / "secrets.toml"
    secrets.write_text(f'[robots.{ROBOT_ID}]\nkey = "{KEY.hex()}"\n')
    secrets.chmod(0o600)
    assert provision.main(["--port", sitl.console, "--robot", str(ROBOT_ID), "--secrets", str(secrets),
                           "--param", "telemetry_rate_hz=0", "--reboot"]) == 0


def boofuzz_requests(timestamps):
    """One boofuzz Request per message of the table, signed through Checksum callbacks."""
    from boofuzz import Block, Byte, Bytes, Checksum, DWord, QWord, Request, Size, Static, String, Word

    primitive = {"u8": Byte, "i8": Byte, "u16": Word, "i16": Word, "u32": DWord, "i32": DWord, "f32": DWord,
                 "u64": QWord}
    width = {"u8": 8, "i8": 8, "u16": 16, "i16": 16, "u32": 32, "i32": 32, "f32": 32, "u64": 64}

    def sign(data: bytes) -> bytes:
        stamp = bytes([FUZZ_LINK]) + next(timestamps).to_bytes(6, "little")
        return stamp + compute_tag(KEY, data + stamp)

    requests = []
    for cls in MESSAGES_BY_ID.values():
        fields = []
        for spec in cls.FIELDS:
            if spec.type == "char":
                fields.append(String(spec.name, default_value="ok", max_len=spec.raw_max))
                continue
            raw = max(spec.raw_min, min(spec.raw_max, 0)) if spec.raw_min is not None else 0
            if spec.type == "f32":
                raw = struct.unpack("<I", struct.pack("<f", 1.0))[0]
            fields.append(primitive[spec.type](spec.name, default_value=raw % (1 << width[spec.type]), endian="<"))

        def crc(data: bytes, extra: int = cls.CRC_EXTRA) -> bytes:
            return struct.pack("<H", crc16(bytes([extra]), crc16(data)))

        requests.append(Request(cls.NAME, children=(
            Block("signed", children=(
                Static("magic", b"\xf1"),
                Block("body", children=(
                    Byte("version", default_value=1), Byte("incompat", default_value=1), Byte("compat", default_value=0),
                    Size("payload_len", block_name="payload", length=1, fuzzable=True),
                    Word("seq", default_value=0, endian="<", fuzzable=False),
                    Byte("robot_id", default_value=ROBOT_ID), Byte("msg_id", default_value=cls.MSG_ID),
                    Block("payload", children=tuple(fields) or (Bytes("empty", default_value=b"", max_len=8),)),
                )),
                Checksum("crc", block_name="body", algorithm=crc, length=2, fuzzable=False),
            )),
            Checksum("signature", block_name="signed", algorithm=sign, length=15, fuzzable=False),
        )))
    return requests


class _Stop(KeyboardInterrupt):
    """Ends the boofuzz session at the time limit (its callbacks swallow ordinary exceptions)."""


def run_boofuzz(udp: tuple[str, int], seconds: float) -> tuple[int, float, Tally]:
    from boofuzz import FuzzLoggerCsv, Session, Target, UDPSocketConnection

    tally, probe = Tally(), Probe(udp)
    counter = iter(range(host_start(), 1 << 48))
    start = time.monotonic()
    cases = 0

    def after_case(target, fuzz_data_logger, session, *args, **kwargs):
        nonlocal cases
        cases += 1
        tally.record(session.last_recv)
        if not probe.alive():
            tally.liveness_failures += 1
        if time.monotonic() - start > seconds:
            raise _Stop

    connection = UDPSocketConnection(udp[0], udp[1], bind=("127.0.0.1", 0), recv_timeout=0.005)
    session = Session(target=Target(connection=connection), web_port=None, receive_data_after_fuzz=True,
                      receive_data_after_each_request=False, post_test_case_callbacks=[after_case],
                      fuzz_loggers=[FuzzLoggerCsv(file_handle=open("/dev/null", "w"))],
                      db_filename=str(Path(tempfile.mkdtemp()) / "boofuzz.db"))
    requests = boofuzz_requests(counter)
    random.Random(1).shuffle(requests)  # every message gets its turn within the budget
    for request in requests:
        session.connect(request)
    try:
        while time.monotonic() - start < seconds:
            session.fuzz()
    except _Stop:
        pass
    return cases, time.monotonic() - start, tally


def host_start() -> int:
    return int(time.time() * 100_000)


class TallyingTransport:
    """The live fuzzer's transport, recording every answer it receives."""

    def __init__(self, transport, tally: Tally):
        self.transport, self.tally = transport, tally

    def send(self, data: bytes) -> None:
        self.transport.send(data)

    def receive(self, timeout: float):
        data = self.transport.receive(timeout)
        self.tally.record(data)
        return data


def run_ours(udp: tuple[str, int], seconds: float) -> tuple[int, float, Tally]:
    from floorloop.protocol.transport import UdpTransport

    tally = Tally()
    with UdpTransport(remote=udp) as transport:
        fuzzer = LiveFuzzer(TallyingTransport(transport, tally), ROBOT_ID, KEY, random.Random(1), allow_motion=True)
        start, cases = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            batch, problems = fuzzer.run_batch(50, flood=False)
            cases += len(batch.cases)
            tally.liveness_failures += sum("no answer" in p for p in problems)
            tally.undecodable += sum("cannot decode" in p for p in problems)
        return cases, time.monotonic() - start, tally


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=60.0, help="time per fuzzer")
    args = parser.parse_args(argv)
    rows = []
    for name, run in (("floorloop fuzz", run_ours), (f"boofuzz {version('boofuzz')}", run_boofuzz)):
        with tempfile.TemporaryDirectory() as tmp, running_sitl_robot(Path(tmp) / "robot.cfg") as sitl:
            provision_robot(sitl, Path(tmp))
            cases, elapsed, tally = run(sitl.udp, args.seconds)
            crashed = sitl.process.poll() is not None
        rows.append((name, cases, elapsed, tally, crashed))
    print(f"\nlive fuzzing of the SITL robot over UDP on loopback, {args.seconds:.0f} s each")
    print(f"{'fuzzer':15s} {'cases':>7s} {'cases/s':>8s} {'dead':>5s} {'bad frames':>10s} {'answers':>8s}  answers drawn out")
    for name, cases, elapsed, tally, crashed in rows:
        kinds = ", ".join(f"{k} {n}" for k, n in tally.answers.most_common())
        print(f"{name:15s} {cases:7d} {cases / elapsed:8.0f} {tally.liveness_failures + crashed:5d} "
              f"{tally.undecodable:10d} {len(tally.answers):8d}  {kinds}")
    return 1 if any(t.liveness_failures or t.undecodable or c for _, _, _, t, c in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
