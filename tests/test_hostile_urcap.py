"""Hostile input on the Robotiq URCap's gripper socket (63352), the gripper in a process of its own:
garbage, non-ASCII, over-long lines, floods, huge/negative/NaN values, unknown commands, slowloris,
many connections. After each group: the checks of hostile.py."""
import contextlib
import random
import socket
import threading
import time

import pytest
from hostile import (
    SYN_RETRANSMIT_S,
    DeviceProcess,
    answered,
    connect_at_once,
    read_until_closed,
    trickle_until_closed,
)
from waiting import wait_for

from floorloop.sim_bridge.end_effectors.robotiq_urcap import MAX_LINE_BYTES, URCAP_LIMITS

CHILD = """
import json, sys
from floorloop.sim_bridge.end_effectors.gripper_device import GripperConfig, GripperDevice
device = GripperDevice(GripperConfig(urcap_host="127.0.0.1", urcap_port=0))
device.start()
print(json.dumps(device.urcap.address), flush=True)
sys.stdin.read()
device.stop()
"""


@pytest.fixture(scope="module")
def urcap():
    process = DeviceProcess(CHILD)
    process.address = tuple(process.endpoints)
    process.settle(lambda: [probe_of(process)() for _ in range(3)])
    yield process
    process.close()


def ask(connection: socket.socket, line: bytes) -> bytes:
    connection.sendall(line + b"\n")
    return connection.recv(4096)


def probe_of(urcap):
    def probe():
        with socket.create_connection(urcap.address, timeout=5.0) as connection:
            assert ask(connection, b"GET STA").startswith(b"STA ")
    return probe


def test_garbage_non_ascii_and_unknown_commands(urcap):
    rng = random.Random(63352)
    with socket.create_connection(urcap.address, timeout=5.0) as connection:
        for line in (b"\xff\xfe\x00", b"GET", b"GET NOPE", b"SET", b"SET POS", b"SET POS 1 POS 2", b"SET ACT x",
                     "GET ST\u00c4".encode(), b"DELETE POS", b"SET POS 99999999999999999999", b"SET POS -1",
                     b"SET POS nan", b"SET SPE 256", b"SET FOR 1e9", b"SET ACT 2", b"get sta"):
            assert ask(connection, line) == b"?\n", line
        for _ in range(20):
            garbage = b"Z" + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 900))).replace(b"\n", b"")
            assert ask(connection, garbage) == b"?\n"
    urcap.check("garbage and unknown commands", probe_of(urcap))


def test_over_long_lines_and_floods(urcap):
    with socket.create_connection(urcap.address, timeout=5.0) as connection:
        connection.sendall(b"G" * (MAX_LINE_BYTES * 50) + b"\nGET STA\n")
        answer = b""
        while not answer.endswith(b"\n") or answer.count(b"\n") < 2:
            answer += connection.recv(4096)
        assert answer.startswith(b"?\n") and answer[2:].startswith(b"STA ")   # refused once, then served
    with socket.create_connection(urcap.address, timeout=5.0) as connection:
        connection.sendall(b"GET POS\n" * 5000)
        answer = b""
        while answer.count(b"\n") < 5000:
            answer += connection.recv(65536)
        assert all(line.startswith(b"POS ") for line in answer.split(b"\n")[:-1])
    urcap.check("over-long lines and floods", probe_of(urcap))


def test_slowloris_is_cut_off_at_the_line_deadline(urcap):
    cut: list[float] = []
    slow = threading.Thread(target=lambda: cut.append(trickle_until_closed(urcap.address, b"GET", interval_s=0.05)))
    slow.start()
    time.sleep(0.5)
    answered(probe_of(urcap), "during slowloris")
    slow.join()
    took = cut[0]
    print(f"\nURCap: a byte every 50 ms is cut off after {took:.2f} s (deadline {URCAP_LIMITS.request_deadline_s:g} s)")
    assert URCAP_LIMITS.request_deadline_s <= took < URCAP_LIMITS.request_deadline_s + 1.5
    urcap.check("slowloris", probe_of(urcap))


def test_many_connections_are_capped(urcap):
    connected, _, _ = connect_at_once(urcap.address, 60, first_bytes=0)
    print(f"\nURCap: 60 clients at once, all connected within {max(connected) * 1000:.0f} ms "
          f"({60 / max(connected):.0f}/s)")
    assert max(connected) < SYN_RETRANSMIT_S   # no SYN dropped: the backlog holds the burst
    wait_for(lambda: urcap.threads() <= urcap.baseline[0], "the 60 clients' threads gone", timeout_s=10.0)
    held = [socket.create_connection(urcap.address, timeout=5.0) for _ in range(URCAP_LIMITS.max_connections + 5)]
    for connection in held:
        with contextlib.suppress(OSError):  # the ones over the cap may be closed already
            connection.sendall(b"GET STA\n")
    answers = [read_until_closed(connection, timeout_s=0.5) if index >= URCAP_LIMITS.max_connections
               else connection.recv(100) for index, connection in enumerate(held)]
    served = sum(answer.startswith(b"STA ") for answer in answers)
    assert served == URCAP_LIMITS.max_connections and answers[-5:] == [b""] * 5, answers
    print(f"URCap: {served} connections served (the cap), 5 more accepted and closed")
    for connection in held:
        connection.close()
    answered(probe_of(urcap), "after the cap")
    urcap.check("many connections", probe_of(urcap))
