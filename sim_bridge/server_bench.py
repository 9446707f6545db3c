"""The manipulator cell's device servers under attack (make bench): how fast a normal client is answered
while hostile clients attack, against the same client's answer on the idle server in the same run.

The devices (the MiR's REST API and Modbus map, a printing station's Modbus server, the UR5e's RTDE,
dashboard and script port, the Robotiq URCap socket and the gripper's RTU line) run in a process of
their own, as in the hostile suites (tests/test_hostile_*.py), which assert that a normal client is
answered at all; how fast is measured here, where load on a shared machine cannot fail a test.

For each TCP server: a normal client (a new connection, one request, its answer) idle, during an attack
(slowloris clients trickling a request, idle connections, garbage on fresh connections; half the
server's connection cap in all, so that the cap itself refuses no one) and after it, against issue
12's bar of 100 ms; the time at which the trickling clients were cut off (the request deadline);
the server's connection cap; and 60 clients connecting at once: the slowest connect (a full listen
backlog shows as a 1 s SYN retransmit) and the connections answered per second. The RTU line has one
master, so its normal request follows each burst of garbage instead of running beside it.

    python -m floorloop.sim_bridge.server_bench
"""
from __future__ import annotations

import base64
import hashlib
import itertools
import json
import random
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from typing import Callable

import serial

from floorloop.sim_bridge.end_effectors.robotiq_urcap import URCAP_LIMITS
from floorloop.sim_bridge.fieldbus.modbus_rtu import crc16_modbus
from floorloop.sim_bridge.fieldbus.modbus_tcp_device import ModbusTcpConfig
from floorloop.sim_bridge.mir.rest_http import HttpLimits
from floorloop.sim_bridge.ur.emulator import free_loopback_host
from floorloop.sim_bridge.ur.rtde_server import RTDE_LIMITS
from floorloop.sim_bridge.ur.servers import DASHBOARD_LIMITS, SCRIPT_LIMITS

BAR_S = 0.1           # issue 12: a normal client answered within 100 ms during an attack and after it
PROBES = 40           # normal requests per phase
BURST = 60            # clients connecting at once
SYN_RETRANSMIT_S = 1.0
TRICKLE_S = 0.5       # a slowloris client's byte interval (a Modbus frame takes 3 s to trickle)
HOST = free_loopback_host()
CHILD = f"""
import json, sys
from floorloop.sim_bridge.end_effectors.gripper_device import GripperConfig, GripperDevice
from floorloop.sim_bridge.fieldbus.modbus_tcp_device import ModbusTcpConfig
from floorloop.sim_bridge.mir.emulator import MirConfig, MirEmulator
from floorloop.sim_bridge.stations.device import StationConfig, StationDevice
from floorloop.sim_bridge.stations.job_stations import PrintingMachine
from floorloop.sim_bridge.ur.emulator import UrConfig, UrEmulator
mir = MirEmulator(MirConfig(http_port=0, modbus_port=0))
printer = StationDevice("printer", PrintingMachine(), StationConfig(ModbusTcpConfig(port=0)))
ur = UrEmulator(UrConfig(host={HOST!r}, powered_on=True))
gripper = GripperDevice(GripperConfig(urcap_host="127.0.0.1", urcap_port=0))
for device in (mir, printer, ur, gripper):
    device.start()
print(json.dumps({{"rest": mir.rest.address, "mir_modbus": mir.modbus.address, "printer": printer.server.address,
                  **ur.endpoints(), "urcap": gripper.urcap.address, "rtu": gripper.endpoints()["gripper_serial"]}}), flush=True)
sys.stdin.read()
for device in (gripper, ur, printer, mir):
    device.stop()
"""
AUTH = "Basic " + base64.b64encode(b"Distributor:" + hashlib.sha256(b"distributor").hexdigest().encode()).decode()


def _exactly(connection: socket.socket, size: int) -> bytes:
    data = b""
    while len(data) < size:
        chunk = connection.recv(size - len(data))
        if not chunk:
            raise ConnectionError("closed by the server")
        data += chunk
    return data


def _mbap(pdu: bytes) -> bytes:
    return struct.pack(">HHHB", 1, 0, len(pdu) + 1, 1) + pdu


def _rtde(kind: str, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), ord(kind)) + payload


def _connect(address) -> socket.socket:
    connection = socket.create_connection(address, timeout=5.0)
    connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return connection


def rest_probe(address) -> None:
    with _connect(address) as connection:
        connection.sendall(f"GET /api/v2.0.0/status HTTP/1.1\r\nHost: mir\r\nAuthorization: {AUTH}\r\n"
                           "Connection: close\r\n\r\n".encode())
        answer = connection.recv(64)
    assert answer.startswith(b"HTTP/1.1 200"), answer


def modbus_probe(pdu: bytes) -> Callable:
    def probe(address) -> None:
        with _connect(address) as connection:
            connection.sendall(_mbap(pdu))
            header = _exactly(connection, 7)
            answer = _exactly(connection, struct.unpack(">HHHB", header)[2] - 1)
        assert not answer[0] & 0x80, answer.hex()
    return probe


def rtde_probe(address) -> None:
    with _connect(address) as connection:
        connection.sendall(_rtde("V", struct.pack(">H", 2)))
        assert _exactly(connection, 4) == struct.pack(">HB", 4, ord("V")) + b"\x01"


def dashboard_probe(address) -> None:
    with _connect(address) as connection, connection.makefile("rb") as stream:
        assert stream.readline().startswith(b"Connected")
        connection.sendall(b"robotmode\n")
        assert stream.readline() == b"Robotmode: RUNNING\n"


def script_probe(rtde_address) -> Callable:
    """A statement on the script port, answered when its register reaches a fresh RTDE stream."""
    registers = itertools.count()

    def probe(address) -> None:
        value, register = random.randrange(1, 1 << 30), next(registers) % 48  # each client its own register
        with _connect(address) as connection:
            connection.sendall(f"write_output_integer_register({register}, {value})\n".encode())
        deadline = time.monotonic() + 5.0
        with _connect(rtde_address) as stream:
            stream.sendall(_rtde("V", struct.pack(">H", 2)) + _rtde("O", struct.pack(">d", 500.0)
                                                                    + f"output_int_register_{register}".encode())
                           + _rtde("S"))
            while time.monotonic() < deadline:
                size, kind = struct.unpack(">HB", _exactly(stream, 3))
                payload = _exactly(stream, size - 3)
                if kind == ord("U") and struct.unpack(">i", payload[1:5])[0] == value:
                    return
        raise AssertionError("the statement's register never reached the stream")
    return probe


def urcap_probe(address) -> None:
    with _connect(address) as connection:
        connection.sendall(b"GET STA\n")
        assert connection.recv(64).startswith(b"STA ")


class Attack:
    """Hostile clients on one server: slowloris (a request's first bytes, then a byte every TRICKLE_S),
    idle connections, and a thread sending garbage on fresh connections."""

    def __init__(self, address, first: bytes, trickle: bytes, clients: int):
        self.address, self.first, self.trickle = address, first, trickle
        self.stop, self.cut_s = threading.Event(), []
        self.started = time.monotonic()
        self.sockets = [socket.create_connection(address, timeout=5.0) for _ in range(clients)]
        half = len(self.sockets) // 2
        self.threads = [threading.Thread(target=self._slowloris, args=(s,), daemon=True) for s in self.sockets[:half]]
        self.threads.append(threading.Thread(target=self._garbage, daemon=True))
        for thread in self.threads:
            thread.start()

    def _slowloris(self, connection: socket.socket) -> None:
        try:
            connection.sendall(self.first)
            connection.settimeout(TRICKLE_S)
            while not self.stop.is_set():
                try:
                    if connection.recv(4096) == b"":
                        break
                except socket.timeout:
                    pass
                connection.sendall(self.trickle)
            else:
                return
        except OSError:
            pass
        self.cut_s.append(time.monotonic() - self.started)

    def _garbage(self) -> None:
        rng = random.Random(12)
        while not self.stop.is_set():
            try:
                with socket.create_connection(self.address, timeout=1.0) as connection:
                    connection.sendall(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 2000))))
            except OSError:
                pass
            time.sleep(0.02)

    def wait_cut(self, deadline_s: float) -> None:
        """Until every trickling client was cut off (or deadline_s + 3 s passed)."""
        until = self.started + deadline_s + 3.0
        while len(self.cut_s) < len(self.sockets) // 2 and time.monotonic() < until:
            time.sleep(0.05)

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join()
        for connection in self.sockets:
            connection.close()


def timed(probe: Callable, address, count: int = PROBES, interval_s: float = 0.02) -> list[float]:
    took = []
    for _ in range(count):
        started = time.perf_counter()
        probe(address)
        took.append(time.perf_counter() - started)
        time.sleep(interval_s)
    return took


def burst(address) -> float:
    """The slowest of BURST connects made at the same moment (s)."""
    barrier, took = threading.Barrier(BURST), []

    def client() -> None:
        barrier.wait()
        started = time.perf_counter()
        with socket.create_connection(address, timeout=5.0):
            took.append(time.perf_counter() - started)
    threads = [threading.Thread(target=client) for _ in range(BURST)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return max(took)


def answered_burst(probe: Callable, address, clients: int) -> float:
    """Normal clients answered per second when clients of them come at once."""
    barrier, failures = threading.Barrier(clients + 1), []

    def client() -> None:
        barrier.wait()
        try:
            probe(address)
        except (OSError, AssertionError) as error:
            failures.append(error)
    threads = [threading.Thread(target=client) for _ in range(clients)]
    for thread in threads:
        thread.start()
    barrier.wait()
    started = time.perf_counter()
    for thread in threads:
        thread.join()
    assert not failures, failures[:3]
    return clients / (time.perf_counter() - started)


def _ms(values: list[float]) -> str:
    if not values:
        return "none answered"
    ordered = sorted(values)
    return (f"median {statistics.median(ordered) * 1000:.1f} ms, p99 {ordered[int(0.99 * (len(ordered) - 1))] * 1000:.1f}"
            f" ms, max {ordered[-1] * 1000:.1f} ms")


def measure_tcp(name: str, address, probe: Callable, cap: int, deadline_s: float, first: bytes, trickle: bytes,
                at_once: int = BURST) -> dict:
    """The figures of one server; at_once: the most normal clients that come at once (within the cap)."""
    at_once = min(at_once, cap)
    idle = timed(probe, address)
    attack = Attack(address, first, trickle, cap // 2)
    time.sleep(0.3)
    during = timed(probe, address, count=PROBES, interval_s=0.03)
    attack.wait_cut(deadline_s)
    attack.close()
    after = timed(probe, address)
    time.sleep(0.2)
    slowest_connect = burst(address)
    time.sleep(0.2)
    rate = answered_burst(probe, address, at_once)
    over = sum(t >= BAR_S for t in during + after)
    cut = f"{min(attack.cut_s):.2f}-{max(attack.cut_s):.2f} s" if attack.cut_s else "not cut off"
    print(f"{name}: idle {_ms(idle)}\n  during the attack ({cap // 2} hostile clients) {_ms(during)}; after {_ms(after)};"
          f" {over} of {len(during + after)} over the {BAR_S * 1000:.0f} ms bar; median during / idle "
          f"{statistics.median(during) / statistics.median(idle):.2f}\n"
          f"  connection cap {cap}; request deadline {deadline_s:g} s: trickling clients cut off after {cut}\n"
          f"  {BURST} clients connecting at once: slowest connect {slowest_connect * 1000:.1f} ms ("
          f"{'a SYN stall' if slowest_connect >= SYN_RETRANSMIT_S else 'no SYN stall'}); {at_once} at once "
          f"answered at {rate:.0f} connections/s", flush=True)
    return {"idle": idle, "during": during, "after": after, "over_bar": over, "cut_s": attack.cut_s,
            "slowest_connect_s": slowest_connect, "answered_per_s": rate}


def measure_rtu(path: str) -> None:
    """A master's status read, idle and 20 ms after each burst of garbage. The slave frames by silence as
    its thread sees it: when the thread is not scheduled within the gap, garbage and request arrive as
    one frame with a bad CRC and get no answer, as on a bus; the master asks again (counted as lost)."""
    read_status = bytes.fromhex("090407D00003")
    rng = random.Random(3)
    lost = 0
    with serial.Serial(path, 115200, timeout=0.5) as line:
        def ask() -> bool:
            line.reset_input_buffer()
            line.write(read_status + crc16_modbus(read_status))
            reply = line.read(11)
            return reply[:3] == bytes([9, 4, 6]) and crc16_modbus(reply[:-2]) == reply[-2:]

        def probe(_address) -> None:
            assert ask(), "the gripper did not answer a status read on a quiet line"

        def after_garbage(_address) -> None:
            nonlocal lost
            line.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))))
            time.sleep(0.02)  # the silence that ends the garbage frame
            started = time.perf_counter()
            if not ask():
                lost += 1
                probe(None)   # asked again after the master's timeout: the line must answer now
                return
            took.append(time.perf_counter() - started)
        idle = timed(probe, None)
        took: list[float] = []
        timed(after_garbage, None)
    print(f"gripper RTU line: idle {_ms(idle)}; after each garbage burst {_ms(took)}; "
          f"{sum(t >= BAR_S for t in took)} of {len(took)} over the {BAR_S * 1000:.0f} ms bar; {lost} of {PROBES} "
          "merged with the garbage (no answer, asked again and answered)", flush=True)


def main() -> None:
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        endpoints = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(child.stdout.readline()).items()}
        rest, modbus = HttpLimits(), ModbusTcpConfig()
        head = f"GET /api/v2.0.0/status HTTP/1.1\r\nHost: mir\r\nAuthorization: {AUTH}\r\n".encode()
        frame = _mbap(bytes([3]) + struct.pack(">HH", 40000, 19))
        servers = [
            ("MiR REST", endpoints["rest"], rest_probe, rest.max_connections, rest.request_deadline_s, head, b"X"),
            ("MiR Modbus", endpoints["mir_modbus"], modbus_probe(frame[7:]), modbus.max_connections,
             modbus.frame_deadline_s, frame[:6], b"\x01"),
            ("printer Modbus", endpoints["printer"], modbus_probe(bytes([4]) + struct.pack(">HH", 0x0100, 1)),
             modbus.max_connections, modbus.frame_deadline_s, frame[:6], b"\x01"),
            ("UR RTDE", endpoints["rtde"], rtde_probe, RTDE_LIMITS.max_connections, RTDE_LIMITS.request_deadline_s,
             struct.pack(">HB", 100, ord("O")), b"x"),
            ("UR dashboard", endpoints["dashboard"], dashboard_probe, DASHBOARD_LIMITS.max_connections,
             DASHBOARD_LIMITS.request_deadline_s, b"robot", b"x"),
            ("UR script 30002", endpoints["script_30002"], script_probe(endpoints["rtde"]), SCRIPT_LIMITS.max_connections,
             SCRIPT_LIMITS.request_deadline_s, b"def slow():\n", b"\n ", SCRIPT_LIMITS.max_connections // 2),  # each on RTDE too
            ("URCap", endpoints["urcap"], urcap_probe, URCAP_LIMITS.max_connections,
             URCAP_LIMITS.request_deadline_s, b"GET", b"x"),
        ]
        for server in servers:
            measure_tcp(*server)
        measure_rtu(endpoints["rtu"])
    finally:
        child.stdin.close()
        child.wait(timeout=20)
        child.stdout.close()


if __name__ == "__main__":
    main()
