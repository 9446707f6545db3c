"""Hostile input on every Modbus TCP server of the cell (the printer, the laser cutter, the charger and
the MiR's map), each device in one process of its own: unknown function codes, bad counts, write
single coil values that are neither ON nor OFF, bad MBAP headers, pipelined frames, garbage,
truncation, a stalled frame, a connection flood. After each group: the checks of hostile.py."""
import random
import socket
import struct
import threading
import time

import pytest
from hostile import DeviceProcess, answered, mbap, read_frame, read_until_closed
from waiting import wait_for

from floorloop.sim_bridge.fieldbus.modbus_tcp_device import MAX_LENGTH, ModbusTcpConfig

CHILD = """
import json, sys
from floorloop.sim_bridge.fieldbus.modbus_tcp_device import ModbusTcpConfig
from floorloop.sim_bridge.mir.emulator import MirConfig, MirEmulator
from floorloop.sim_bridge.stations.charging_station import ChargingStation
from floorloop.sim_bridge.stations.device import StationConfig, StationDevice
from floorloop.sim_bridge.stations.job_stations import LaserCutter, PrintingMachine
stations = [StationDevice(name, model, StationConfig(ModbusTcpConfig(port=0)))
            for name, model in (("printer", PrintingMachine()), ("laser", LaserCutter()), ("charger", ChargingStation()))]
mir = MirEmulator(MirConfig(http_port=0, modbus_port=0))
for device in stations + [mir]:
    device.start()
endpoints = {s.name: s.server.address for s in stations}
endpoints["mir"] = mir.modbus.address
print(json.dumps(endpoints), flush=True)
sys.stdin.read()
for device in stations + [mir]:
    device.stop()
"""
SERVERS = ("printer", "laser", "charger", "mir")
# a read every server answers: the device type register, or the MiR's status block (40001 on the wire as 40000)
PROBES = {name: bytes([4]) + struct.pack(">HH", 0x0100, 1) for name in SERVERS[:3]}
PROBES["mir"] = bytes([3]) + struct.pack(">HH", 40000, 19)
DEFAULTS = ModbusTcpConfig()


@pytest.fixture(scope="module")
def cell():
    process = DeviceProcess(CHILD)
    process.settle(lambda: [probe_of(process, name)() for name in SERVERS for _ in range(3)])
    yield process
    process.close()


@pytest.fixture(params=SERVERS)
def server(request, cell):
    return request.param, tuple(cell.endpoints[request.param])


def connect(address) -> socket.socket:
    connection = socket.create_connection(address, timeout=5.0)
    connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return connection


def ask(connection: socket.socket, pdu: bytes, transaction: int = 1) -> bytes:
    connection.sendall(mbap(pdu, transaction))
    answer = read_frame(connection)
    assert answer is not None and answer[0] == transaction, answer
    return answer[1]


def probe_of(cell, name):
    """A normal client: connects, reads, is answered."""
    def probe():
        with connect(tuple(cell.endpoints[name])) as connection:
            answer = ask(connection, PROBES[name])
        assert not answer[0] & 0x80, answer.hex()
    return probe


def test_unknown_function_codes_get_exception_01(cell, server):
    name, address = server
    codes = [0, 7, 8, 11, 12, 17, 20, 21, 24, 43, 0x41, 0x64, 0x7F, 0x80, 0x81, 0x83, 0x90, 0xFF]
    if name != "mir":
        codes.append(22)  # the stations do no mask write
    with connect(address) as connection:
        for code in codes:
            assert ask(connection, bytes([code, 0, 0, 0, 1])) == bytes([code | 0x80, 1]), hex(code)
    cell.check(f"{name}: unknown function codes", probe_of(cell, name))


def test_bad_counts_and_lengths_get_exception_03(cell, server):
    name, address = server
    bad = [bytes([3]) + struct.pack(">HH", 0, 0), bytes([3]) + struct.pack(">HH", 0, 126),
           bytes([4]) + struct.pack(">HH", 0, 0), bytes([1]) + struct.pack(">HH", 0, 0),
           bytes([1]) + struct.pack(">HH", 0, 2001), bytes([3, 0, 0]), bytes([3]) + struct.pack(">HHH", 0, 1, 0),
           bytes([16]) + struct.pack(">HHB", 0, 2, 2) + bytes(2),  # two registers announced, one sent
           bytes([15]) + struct.pack(">HHB", 0, 9, 1) + bytes(1),  # nine coils need two bytes
           bytes([23]) + struct.pack(">HHHHB", 0, 0, 0, 1, 2) + bytes(2)]
    with connect(address) as connection:
        for pdu in bad:
            assert ask(connection, pdu) == bytes([pdu[0] | 0x80, 3]), pdu.hex()
    cell.check(f"{name}: bad counts", probe_of(cell, name))


def test_write_single_coil_neither_on_nor_off_gets_03_and_does_nothing(cell, server):
    name, address = server
    with connect(address) as connection:
        coils = ask(connection, bytes([1]) + struct.pack(">HH", 0, 2))
        state = ask(connection, PROBES[name] if name == "mir" else bytes([4]) + struct.pack(">HH", 0, 6))
        for value in (0x0001, 0x1234, 0xFFFF, 0x00FF, 0xFF01):
            assert ask(connection, bytes([5]) + struct.pack(">HH", 0, value)) == bytes([0x85, 3]), hex(value)
        assert ask(connection, bytes([1]) + struct.pack(">HH", 0, 2)) == coils
        after = ask(connection, PROBES[name] if name == "mir" else bytes([4]) + struct.pack(">HH", 0, 6))
        if name == "mir":  # uptime and battery move on; mode, state and error must not
            assert after[1:12] == state[1:12]
        else:
            assert after == state
    cell.check(f"{name}: write single coil values", probe_of(cell, name))


def test_bad_mbap_headers(cell, server):
    name, address = server
    with connect(address) as connection:  # another protocol id: discarded, the connection goes on
        connection.sendall(mbap(PROBES[name], transaction=1, protocol=1) + mbap(PROBES[name], transaction=2))
        assert read_frame(connection)[0] == 2
        assert ask(connection, PROBES[name], transaction=3)
    for length in (0, 1, MAX_LENGTH + 1, 0xFFFF):  # no frame can have it: the stream is lost, the connection closed
        with connect(address) as connection:
            connection.sendall(mbap(PROBES[name], length=length) + mbap(PROBES[name], transaction=2))
            assert read_until_closed(connection) == b"", length
    cell.check(f"{name}: bad MBAP headers", probe_of(cell, name))


def test_pipelined_requests_each_get_their_answer(cell, server):
    name, address = server
    with connect(address) as connection:
        connection.sendall(mbap(PROBES[name], 1) + mbap(PROBES[name], 2))  # two PDUs in one segment
        assert [read_frame(connection)[0] for _ in range(2)] == [1, 2]
        connection.sendall(b"".join(mbap(PROBES[name], n) for n in range(3, 503)))
        assert [read_frame(connection)[0] for _ in range(500)] == list(range(3, 503))
    cell.check(f"{name}: pipelined requests", probe_of(cell, name))


def test_garbage_and_truncated_frames(cell, server):
    name, address = server
    rng = random.Random(name)
    for size in [1, 3, 6, 7, 8, 12, 64, 260, 300, 4096] + [rng.randrange(1, 600) for _ in range(20)]:
        with connect(address) as connection:
            connection.sendall(bytes(rng.randrange(256) for _ in range(size)))
            connection.shutdown(socket.SHUT_WR)
            read_until_closed(connection)  # answers or not: the server lives and closes on our end
    cell.check(f"{name}: garbage", probe_of(cell, name))


def test_a_stalled_or_trickled_frame_loses_its_connection_after_the_frame_deadline(cell, server):
    name, address = server
    frame = mbap(PROBES[name])
    stalled, trickled = connect(address), connect(address)
    stalled.sendall(frame[:5])
    started = time.monotonic()
    cut_after: list[float] = []

    def trickle():
        try:
            for byte in frame * 4:
                trickled.sendall(bytes([byte]))
                time.sleep(0.5)
        except OSError:
            pass

    threading.Thread(target=trickle, daemon=True).start()
    time.sleep(0.5)
    answered(probe_of(cell, name), f"{name}: during stalled frames")
    for connection in (stalled, trickled):
        read_until_closed(connection, timeout_s=DEFAULTS.frame_deadline_s + 3.0)
        cut_after.append(time.monotonic() - started)
        connection.close()
    print(f"{name}: frame deadline {DEFAULTS.frame_deadline_s:g} s; stalled frame cut after {cut_after[0]:.2f} s, "
          f"trickled one after {cut_after[1]:.2f} s")
    assert all(DEFAULTS.frame_deadline_s - 0.1 < t < DEFAULTS.frame_deadline_s + 2.0 for t in cut_after), cut_after
    cell.check(f"{name}: stalled frames", probe_of(cell, name))


def test_a_connection_flood_does_not_lock_a_client_out(cell, server):
    name, address = server
    flood = [connect(address) for _ in range(3 * DEFAULTS.max_connections)]
    took = answered(probe_of(cell, name), f"{name}: during a connection flood")
    closed = 0
    for connection in flood:
        connection.settimeout(0.01)
        try:
            closed += connection.recv(1) == b""
        except (TimeoutError, ConnectionResetError):
            pass
        connection.close()
    print(f"{name}: {len(flood)} idle connections at a cap of {DEFAULTS.max_connections}: {closed} oldest closed "
          f"to make room, a new client answered in {took * 1000:.1f} ms")
    assert closed >= len(flood) - DEFAULTS.max_connections
    wait_for(lambda: cell.fds() <= cell.baseline[1], what="the flood's sockets closed", timeout_s=5.0)
    cell.check(f"{name}: connection flood", probe_of(cell, name))
