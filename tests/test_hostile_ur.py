"""Hostile input on the UR5e emulator's servers (RTDE 30004, dashboard 29999, script ports 30001-30003), the
emulator in a process of its own: garbage, truncation, oversized packet lengths, floods, slowloris, bad
recipes, huge/NaN/negative register values, unknown commands, many connections. After each group: the
checks of hostile.py. Raw sockets speak the protocols, so that every byte is the attacker's choice."""
import math
import random
import socket
import struct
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

from floorloop.sim_bridge.ur.emulator import free_loopback_host
from floorloop.sim_bridge.ur.rtde_server import MAX_RECIPES, RTDE_LIMITS
from floorloop.sim_bridge.ur.servers import DASHBOARD_LIMITS, SCRIPT_LIMITS

HOST = free_loopback_host()
CHILD = f"""
import json, sys
from floorloop.sim_bridge.ur.emulator import UrConfig, UrEmulator
emulator = UrEmulator(UrConfig(host={HOST!r}, powered_on=True))
emulator.start()
print(json.dumps(emulator.endpoints()), flush=True)
sys.stdin.read()
emulator.stop()
"""
RTDE, DASHBOARD, SCRIPT = (HOST, 30004), (HOST, 29999), (HOST, 30002)
GREETING = b"Connected: Universal Robots Dashboard Server\n"


def rtde_packet(kind: str, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), ord(kind)) + payload


def read_packet(connection: socket.socket) -> tuple[int, bytes]:
    header = _exactly(connection, 3)
    size, kind = struct.unpack(">HB", header)
    return kind, _exactly(connection, size - 3)


def _exactly(connection: socket.socket, size: int) -> bytes:
    data = b""
    while len(data) < size:
        chunk = connection.recv(size - len(data))
        assert chunk, "the server closed the connection"
        data += chunk
    return data


def rtde_client(timeout_s: float = 5.0) -> socket.socket:
    connection = socket.create_connection(RTDE, timeout=timeout_s)
    connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    connection.sendall(rtde_packet("V", struct.pack(">H", 2)))
    assert read_packet(connection) == (ord("V"), b"\x01")
    return connection


def subscribe(connection: socket.socket, names: str, frequency_hz: float = 500.0) -> bytes:
    connection.sendall(rtde_packet("O", struct.pack(">d", frequency_hz) + names.encode()))
    return read_packet(connection)[1]


def next_data(connection: socket.socket) -> bytes:
    while True:
        kind, payload = read_packet(connection)
        if kind == ord("U"):
            return payload


def output_int(connection: socket.socket, names: str) -> tuple[int, ...]:
    """A fresh stream of the INT32 outputs in names: the first DATA after START."""
    assert subscribe(connection, names)[:1] == b"\x01"
    connection.sendall(rtde_packet("S"))
    assert read_packet(connection) == (ord("S"), b"\x01")
    payload = next_data(connection)
    return struct.unpack(f">{len(names.split(','))}i", payload[1:])


def dashboard(command: bytes) -> bytes:
    with socket.create_connection(DASHBOARD, timeout=5.0) as connection, connection.makefile("rb") as stream:
        assert stream.readline() == GREETING
        connection.sendall(command + b"\n")
        return stream.readline().rstrip(b"\n")


def script(text: bytes) -> None:
    with socket.create_connection(SCRIPT, timeout=5.0) as connection:
        connection.sendall(text)


def probe() -> None:
    """A normal client of each server: RTDE version and a streamed register, the dashboard, a script statement."""
    value = random.randrange(1, 1000)
    script(f"write_output_integer_register(7, {value})\n".encode())

    def streamed() -> bool:
        with rtde_client() as connection:
            return output_int(connection, "output_int_register_7") == (value,)
    wait_for(streamed, "the statement's register", timeout_s=5.0)
    assert dashboard(b"robotmode") == b"Robotmode: RUNNING"


@pytest.fixture(scope="module")
def ur():
    process = DeviceProcess(CHILD)
    process.settle(lambda: [probe() for _ in range(3)])
    yield process
    process.close()


def test_rtde_garbage_truncation_and_oversized_lengths(ur):
    rng = random.Random(12)
    attacks = [b"\xff\xff\x55" + bytes(100), b"\x00\x00\x56", b"\x00\x02\x56", b"\x10\x01\x55" + bytes(10)]
    attacks += [bytes(rng.randrange(256) for _ in range(rng.randrange(3, 3000))) for _ in range(20)]
    for attack in attacks:
        with socket.create_connection(RTDE, timeout=5.0) as connection:
            connection.sendall(attack)
            connection.shutdown(socket.SHUT_WR)
            read_until_closed(connection)   # closed (framing lost), or whatever it answered, then closed
    with rtde_client() as connection:        # truncated and unknown packets keep a well-framed session
        for packet in (rtde_packet("U", b"\x09" + bytes(8)), rtde_packet("U"), rtde_packet("Z", b"zz"),
                       rtde_packet("V"), rtde_packet("O", b"\x00" * 3), rtde_packet("I", b"")):
            connection.sendall(packet)
        connection.sendall(rtde_packet("V", struct.pack(">H", 2)))
        replies = [read_packet(connection) for _ in range(4)]
        assert replies[-1] == (ord("V"), b"\x01"), replies
    ur.check("RTDE garbage, truncation, oversized lengths", probe)


def test_rtde_bad_recipes_and_the_256th_output_recipe(ur):
    with rtde_client() as connection:
        for frequency in (math.nan, math.inf, -1.0, 0.0, 1e308):
            assert subscribe(connection, "timestamp", frequency)[:1] == b"\x00"
        assert subscribe(connection, "no_such_output,timestamp") == b"\x00NOT_FOUND,DOUBLE"
        assert subscribe(connection, ",,,")[:1] == b"\x00"
        assert subscribe(connection, "timestamp," * 300)[:1] == b"\x00"            # a name list over 2048 bytes
        connection.sendall(rtde_packet("I", "input_int_register_99,\xff".encode("latin-1")))
        assert read_packet(connection)[1][:1] == b"\x00"
        ids = [subscribe(connection, "timestamp", 10.0)[0] for _ in range(MAX_RECIPES + 1)]
        assert ids[:MAX_RECIPES] == list(range(1, MAX_RECIPES + 1)) and ids[MAX_RECIPES] == 0
        connection.sendall(rtde_packet("S"))                # the session goes on, with its 255 recipes
        assert read_packet(connection) == (ord("S"), b"\x01")
        seen = {next_data(connection)[0] for _ in range(MAX_RECIPES)}
        assert seen == set(range(1, MAX_RECIPES + 1))
        print(f"\nRTDE: {MAX_RECIPES} output recipes on one connection, the {MAX_RECIPES + 1}th answered with "
              "id 0, the session kept streaming")
    ur.check("RTDE bad recipes", probe)


def test_register_values_out_of_range_never_break_the_stream(ur):
    with rtde_client() as streaming:
        assert subscribe(streaming, "output_int_register_0,output_int_register_47")[:1] == b"\x01"
        streaming.sendall(rtde_packet("S"))
        assert read_packet(streaming) == (ord("S"), b"\x01")
        script(b"write_output_integer_register(0, 5)\nwrite_output_integer_register(47, 6)\n")
        script(b"write_output_integer_register(0, 99999999999)\nwrite_output_integer_register(-1, 9)\n"
               b"write_output_integer_register(48, 9)\nwrite_output_integer_register(0, -2147483649)\n"
               b"write_output_float_register(0, nan)\nwrite_output_float_register(0, 1e999)\n"
               b"write_output_boolean_register(128, True)\nwrite_output_integer_register(0 +, 1)\n"
               b"def hold():\n  sleep(30)\nend\n")      # one connection: run in this order
        wait_for(lambda: struct.unpack(">ii", next_data(streaming)[1:]) == (5, 6), "the registers as they were")
        with rtde_client() as fresh:                         # a new subscriber starts and streams
            assert output_int(fresh, "output_int_register_0,output_int_register_47") == (5, 6)
    # Inside a program, the bad write is a runtime exception: the program stops.
    wait_for(lambda: dashboard(b"programState") == b"PLAYING hold", "the program running")
    script(b"def bad():\n  write_output_integer_register(0, 99999999999)\n  sleep(30)\nend\n")
    wait_for(lambda: dashboard(b"programState").startswith(b"STOPPED"), "the program stopped by the exception")
    assert dashboard(b"safetystatus") == b"Safetystatus: NORMAL"
    ur.check("huge, NaN and negative register values", probe)


def test_rtde_nan_and_huge_command_arguments_stop_the_program_not_the_arm(ur):
    script(b"def rtde_control():\n  textmsg(1)\nend\n")     # the register loop, driven by raw DATA below
    wait_for(lambda: dashboard(b"programState").startswith(b"PLAYING"), "the control program")
    with rtde_client() as connection:
        names = "input_int_register_0," + ",".join(f"input_double_register_{i}" for i in range(8))
        connection.sendall(rtde_packet("I", names.encode()))
        recipe = read_packet(connection)[1][0]
        for values in ([math.nan] * 8, [1e308] * 8, [-math.inf] * 8):
            connection.sendall(rtde_packet("U", bytes([recipe]) + struct.pack(">i8d", 1, *values)))  # moveJ
            wait_for(lambda: dashboard(b"programState").startswith(b"STOPPED"), "the runtime exception")
            connection.sendall(rtde_packet("U", bytes([recipe]) + struct.pack(">i8d", 0, *[0.0] * 8)))
            script(b"def rtde_control():\n  textmsg(1)\nend\n")
            wait_for(lambda: dashboard(b"programState").startswith(b"PLAYING"), "the control program again")
        assert subscribe(connection, "actual_q")[:1] == b"\x01"
        connection.sendall(rtde_packet("S"))
        read_packet(connection)
        q = struct.unpack(">6d", next_data(connection)[1:])
        assert all(math.isfinite(v) for v in q), q
    dashboard(b"stop")
    ur.check("NaN and huge command arguments", probe)


def test_rtde_floods_and_a_client_that_does_not_read(ur):
    with rtde_client() as connection:
        connection.sendall(rtde_packet("V", struct.pack(">H", 2)) * 20000)
        assert all(read_packet(connection) == (ord("V"), b"\x01") for _ in range(20000))
    silent = rtde_client()
    subscribe(silent, "actual_q,actual_TCP_pose,target_q,target_qd")
    silent.sendall(rtde_packet("S"))     # then never reads: the server drops packets, then the client
    time.sleep(0.5)
    took = answered(probe, "RTDE client that does not read")
    silent.close()
    print(f"\nRTDE: 20000 pipelined requests answered; a client not reading its stream leaves others "
          f"answered in {took * 1000:.1f} ms")
    ur.check("RTDE floods", probe)


def test_dashboard_unknown_commands_garbage_and_floods(ur):
    assert dashboard(b"no such command") == b"could not understand: 'no such command'"
    assert dashboard(b"\xff\xfe\x00load ../../etc/passwd").startswith(b"could not understand")
    assert dashboard(b"load ../../etc/passwd") == b"File not found: ../../etc/passwd"
    with socket.create_connection(DASHBOARD, timeout=5.0) as connection, connection.makefile("rb") as stream:
        stream.readline()
        connection.sendall(b"robotmode\n" * 3000)
        assert all(stream.readline() == b"Robotmode: RUNNING\n" for _ in range(3000))
    with socket.create_connection(DASHBOARD, timeout=5.0) as connection:
        try:
            connection.sendall(b"x" * 100_000)       # a line without end: this client is hung up on
        except (BrokenPipeError, ConnectionResetError):
            pass
        assert read_until_closed(connection).startswith(GREETING)
    ur.check("dashboard unknown commands, garbage and floods", probe)


def test_script_ports_garbage_and_floods(ur):
    rng = random.Random(3)
    for port in (30001, 30002, 30003):
        with socket.create_connection((HOST, port), timeout=5.0) as connection:
            connection.sendall(bytes(rng.randrange(256) for _ in range(5000)) + b"\nnot_a_function(((\nend\n")
    with socket.create_connection(SCRIPT, timeout=5.0) as connection:
        try:
            connection.sendall(b"def flood():\n" + b"  textmsg(1)\n" * 200_000)   # a program that never ends
        except (BrokenPipeError, ConnectionResetError):
            pass
        read_until_closed(connection)
    script(b"set_standard_digital_out(99, True)\nset_tool_digital_out(-1, True)\nsleep(nan)\n")
    ur.check("script port garbage and floods", probe)


def test_slowloris_is_cut_off_at_each_request_deadline(ur):
    attacks = {"RTDE packet": (RTDE, struct.pack(">HB", 100, ord("O")), RTDE_LIMITS.request_deadline_s),
               "dashboard line": (DASHBOARD, b"robot", DASHBOARD_LIMITS.request_deadline_s),
               "script program": (SCRIPT, b"def slow():\n", SCRIPT_LIMITS.request_deadline_s)}
    took: dict[str, float] = {}
    threads = [threading.Thread(target=lambda n=name, a=attack: took.__setitem__(
        n, trickle_until_closed(a[0], a[1], byte=b"\n " if n == "script program" else b"x", interval_s=0.05)))
        for name, attack in attacks.items()]
    for thread in threads:
        thread.start()
    time.sleep(0.5)
    answered(probe, "during slowloris")
    for thread in threads:
        thread.join()
    for name, (_, _, deadline_s) in attacks.items():
        print(f"\n{name}: a byte every 50 ms is cut off after {took[name]:.2f} s (deadline {deadline_s:g} s)")
        assert deadline_s <= took[name] < deadline_s + 1.5
    ur.check("slowloris", probe)


def test_many_connections_are_capped_with_a_clear_refusal(ur):
    connected, took, answers = connect_at_once(DASHBOARD, 60, first_bytes=len(GREETING))
    served = sum(answer == GREETING for answer in answers)
    print(f"\ndashboard: 60 clients at once, all answered within {max(took) * 1000:.0f} ms "
          f"({60 / max(took):.0f} connections/s), slowest connect {max(connected) * 1000:.1f} ms, {served} served")
    assert max(connected) < SYN_RETRANSMIT_S   # no SYN dropped: the backlog holds the burst
    wait_for(lambda: ur.threads() <= ur.baseline[0], "the 60 clients' threads gone", timeout_s=10.0)
    threads_before = ur.threads()
    idle = []
    for _ in range(300):
        connection = socket.create_connection(DASHBOARD, timeout=5.0)
        idle.append((connection, connection.makefile("rb")))
    answers = [stream.readline() for _, stream in idle]
    refused = [a for a in answers if a.startswith(b"Too many connections")]
    assert answers.count(GREETING) == DASHBOARD_LIMITS.max_connections
    assert len(refused) == 300 - DASHBOARD_LIMITS.max_connections
    grown = ur.threads() - threads_before
    assert grown <= DASHBOARD_LIMITS.max_connections
    print(f"dashboard: 300 idle clients -> {answers.count(GREETING)} served (the cap), {len(refused)} refused "
          f"with {refused[0].decode().strip()!r}; {grown} more threads")
    for connection, stream in idle:
        stream.close()
        connection.close()
    for address, limits in ((RTDE, RTDE_LIMITS), (SCRIPT, SCRIPT_LIMITS)):
        held = [socket.create_connection(address, timeout=5.0) for _ in range(limits.max_connections + 5)]
        for connection in held:
            connection.setblocking(False)
        closed: set[int] = set()

        def count_closed() -> bool:
            for index, connection in enumerate(held):
                try:
                    if index not in closed and connection.recv(1) == b"":
                        closed.add(index)
                except BlockingIOError:
                    pass
            return len(closed) >= 5
        wait_for(count_closed, "5 connections over the cap closed", timeout_s=5.0)
        time.sleep(0.2)
        assert count_closed() and len(closed) == 5, (address, len(closed))
        print(f"{address[1]}: {limits.max_connections} connections served, 5 more accepted and closed")
        for connection in held:
            connection.close()
    ur.check("many connections", probe)
