"""Hostile input on the gripper's Modbus RTU line, the emulator in a process of its own: garbage,
truncated frames, a flood past the RTU maximum, unknown function codes, bad counts, other slave ids
and broadcasts. After each group: the checks of hostile.py (a normal master reads the status)."""
import random
import struct
import time

import pytest
import serial
from hostile import DeviceProcess, answered

from floorloop.sim_bridge.fieldbus.modbus_rtu import MAX_ADU_BYTES, crc16_modbus

CHILD = """
import json, sys
from floorloop.sim_bridge.end_effectors.gripper_device import GripperConfig, GripperDevice
gripper = GripperDevice(GripperConfig(serve_urcap=False))
gripper.start()
print(json.dumps(gripper.endpoints()), flush=True)
sys.stdin.read()
gripper.stop()
"""
READ_STATUS = bytes.fromhex("090407D00003")
SILENCE_S = 0.02  # well past the 1.75 ms that ends a frame


def framed(adu: bytes) -> bytes:
    return adu + crc16_modbus(adu)


@pytest.fixture(scope="module")
def gripper():
    process = DeviceProcess(CHILD)
    process.line = serial.Serial(process.endpoints["gripper_serial"], 115200, timeout=0.5)
    process.settle(lambda: [probe_of(process)() for _ in range(3)])
    yield process
    process.line.close()
    process.close()


def probe_of(gripper):
    """A normal master: reads the gripper status (three input registers) and gets its answer."""
    def probe():
        assert ask(gripper.line, READ_STATUS, 11)[:3] == bytes([9, 4, 6])
    return probe


def ask(line: serial.Serial, adu: bytes, reply_length: int) -> bytes:
    line.reset_input_buffer()
    line.write(framed(adu))
    reply = line.read(reply_length)
    assert len(reply) == reply_length and crc16_modbus(reply[:-2]) == reply[-2:], (adu.hex(), reply.hex())
    return reply[:-2]


def unanswered(line: serial.Serial, data: bytes) -> None:
    line.reset_input_buffer()
    line.write(data)
    time.sleep(SILENCE_S)
    line.timeout = 0.1
    try:
        assert line.read(256) == b"", data[:16].hex()
    finally:
        line.timeout = 0.5


def test_garbage_and_truncated_frames_are_dropped(gripper):
    rng = random.Random(3)
    for _ in range(30):
        noise = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
        gripper.line.write(noise)  # a valid CRC by chance is answered: nothing is asserted of the answer
        time.sleep(SILENCE_S)
    for cut in range(1, 8):  # a request cut short: no answer, and the next one is answered
        unanswered(gripper.line, framed(READ_STATUS)[:cut])
        answered(probe_of(gripper), f"after a frame cut at {cut} bytes")
    unanswered(gripper.line, READ_STATUS + b"\x00\x00")  # bad CRC
    gripper.check("garbage and truncation", probe_of(gripper))


def test_a_flood_past_the_rtu_maximum_is_an_overrun(gripper):
    unanswered(gripper.line, framed(bytes([9, 16, 0x03, 0xE8, 0, 150, 44]) + bytes(MAX_ADU_BYTES)))  # one oversized frame
    unanswered(gripper.line, framed(READ_STATUS) * 2000)  # 16 kB without a gap: one overrun, dropped whole
    gripper.check("floods", probe_of(gripper))


def test_unknown_functions_bad_counts_and_other_slaves(gripper):
    for code in (1, 2, 5, 7, 8, 15, 17, 22, 43, 0x41, 0x7F, 0x80, 0x81, 0xFF):
        assert ask(gripper.line, bytes([9, code, 0, 0, 0, 1]), 5) == bytes([9, code | 0x80, 1]), hex(code)
    for adu in (bytes([9, 4]) + struct.pack(">HH", 0x07D0, 0), bytes([9, 3]) + struct.pack(">HH", 0x07D0, 126),
                bytes([9, 16]) + struct.pack(">HHB", 0x03E8, 2, 2) + bytes(2), bytes([9, 4, 0x07])):
        assert ask(gripper.line, adu, 5) == bytes([9, adu[1] | 0x80, 3]), adu.hex()
    unanswered(gripper.line, framed(bytes([8]) + READ_STATUS[1:]))  # another slave
    unanswered(gripper.line, framed(bytes([0, 6]) + struct.pack(">HH", 0x03E8, 0)))  # a broadcast: done, not answered
    gripper.check("functions, counts and slave ids", probe_of(gripper))
