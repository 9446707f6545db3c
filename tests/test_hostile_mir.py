"""Hostile input on the MiR's REST server, the emulator in a process of its own: garbage, truncation,
oversized bodies and lengths, bad credentials, bad JSON and numbers (NaN, Infinity, 1e308, positions
off the map), request floods, 60 clients at once, slowloris, the connection cap. After each group:
the checks of hostile.py. Prints the accept rate, the cap and the request deadline."""
import base64
import hashlib
import http.client
import json
import random
import socket
import struct
import threading
import time

import pytest
from hostile import SYN_RETRANSMIT_S, DeviceProcess, answered, mbap, read_frame, read_until_closed
from waiting import wait_for

from floorloop.sim_bridge.mir.emulator import STEP_FAILED, MirConfig, MirEmulator
from floorloop.sim_bridge.mir.rest_server import HttpLimits

LIMITS = HttpLimits(request_deadline_s=2.0)  # the default cap and backlog; a deadline short enough to wait for
CHILD = f"""
import json, sys
from floorloop.sim_bridge.mir.emulator import MirConfig, MirEmulator
from floorloop.sim_bridge.mir.rest_server import HttpLimits
mir = MirEmulator(MirConfig(http_port=0, modbus_port=0, rest_limits=HttpLimits(request_deadline_s={LIMITS.request_deadline_s})))
mir.start()
print(json.dumps({{"rest": mir.rest.address, "modbus": mir.modbus.address}}), flush=True)
sys.stdin.read()
mir.stop()
"""
AUTH = "Basic " + base64.b64encode(b"Distributor:" + hashlib.sha256(b"distributor").hexdigest().encode()).decode()
API = "/api/v2.0.0"


@pytest.fixture(scope="module")
def mir():
    process = DeviceProcess(CHILD)
    process.address = tuple(process.endpoints["rest"])
    process.settle(lambda: [probe_of(process)() for _ in range(3)])
    yield process
    process.close()


def probe_of(mir):
    """A normal client: a new connection, GET /status, 200."""
    def probe():
        status, _ = request(mir, "GET", "/status")
        assert status == 200
    return probe


def request(mir, method: str, resource: str, body=None, auth: str | None = AUTH) -> tuple[int, dict]:
    connection = http.client.HTTPConnection(*mir.address, timeout=5.0)
    headers = {"Authorization": auth} if auth else {}
    data = None
    if body is not None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    try:
        connection.request(method, API + resource, data, headers)
        response = connection.getresponse()
        payload = response.read()
        return response.status, json.loads(payload) if payload else None
    finally:
        connection.close()


def raw(mir, data: bytes, close_write: bool = True) -> bytes:
    with socket.create_connection(mir.address, timeout=5.0) as connection:
        connection.sendall(data)
        if close_write:
            connection.shutdown(socket.SHUT_WR)
        return read_until_closed(connection)


def head(resource: str, *lines: str, method: str = "PUT") -> bytes:
    return (f"{method} {API}{resource} HTTP/1.1\r\nHost: mir\r\n" + "".join(line + "\r\n" for line in lines)
            + "\r\n").encode()


def test_garbage_and_truncated_requests(mir):
    rng = random.Random(7)
    attacks = [b"\x00\xff" * 100, b"GET\r\n\r\n", b"GET / HTTP/9.9\r\n\r\n", b"GET /" + b"a" * 70000 + b" HTTP/1.1\r\n\r\n",
               b"GET / HTTP/1.1\r\n" + b"X-A: b\r\n" * 200 + b"\r\n", b"GET /api/v2.0.0/status HTTP/1.1\r\nHost: x\r\n",
               head("/status", f"Authorization: {AUTH}", "Content-Type: application/json", "Content-Length: 100") + b"{",
               "GET /api/v2.0.0/st\u00e4tus HTTP/1.1\r\n\r\n".encode("latin-1"), b"\r\n" * 1000]
    attacks += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 2000))) for _ in range(20)]
    for attack in attacks:
        answer = raw(mir, attack)
        assert answer == b"" or answer.startswith(b"HTTP/1."), (attack[:40], answer[:80])
    mir.check("garbage and truncation", probe_of(mir))


def test_oversized_bodies_and_bad_lengths(mir):
    auth = (f"Authorization: {AUTH}", "Content-Type: application/json")
    for lines, status in [(("Content-Length: 1000000000000",), 413), (("Content-Length: -1",), 400),
                          (("Content-Length: abc",), 400), (("Transfer-Encoding: chunked",), 411)]:
        answer = raw(mir, head("/status", *auth, *lines) + b"{}")
        assert answer.startswith(f"HTTP/1.1 {status}".encode()) and b'"error_code"' in answer, answer[:200]
    with socket.create_connection(mir.address, timeout=5.0) as connection:  # refused before the 2 MB arrive
        connection.sendall(head("/status", *auth, f"Content-Length: {2 << 20}") + b"[0," * 1000)
        answer = read_until_closed(connection)
    assert answer.startswith(b"HTTP/1.1 413") and b"Connection: close" in answer
    mir.check("oversized bodies", probe_of(mir))


def test_credentials_are_checked_before_the_body_is_read(mir):
    for auth in (None, "Basic " + base64.b64encode(b"Distributor:wrong").decode(), "Basic !!!", "Bearer x" * 8000):
        lines = ("Content-Type: application/json", "Content-Length: 1000000") + ((f"Authorization: {auth}",) if auth else ())
        with socket.create_connection(mir.address, timeout=5.0) as connection:
            connection.sendall(head("/status", *lines))  # the announced megabyte never comes
            answer = read_until_closed(connection, timeout_s=2.0)
        assert answer.startswith(b"HTTP/1.1 401") and b'"error_code": "unauthorized"' in answer, answer[:200]
        assert b"Connection: close" in answer
    mir.check("bad credentials", probe_of(mir))


def test_bad_json_non_finite_numbers_and_positions_off_the_map(mir):
    before = request(mir, "GET", "/status")[1]["position"]
    guid = request(mir, "GET", "/positions")[1][0]["guid"]
    bodies = [b"{", b"[" * 100000 + b"]" * 100000, b"NaN", b'{"position": {"x": NaN, "y": 1, "orientation": 0}}',
              b'{"position": {"x": Infinity, "y": 1}}', b'{"position": {"x": 1e999, "y": 1}}', b"\xff\xfe{}",
              {"position": {"x": 1e308, "y": -1e308, "orientation": 0}}, {"position": {"x": -0.5, "y": 2.0}},
              {"position": {"x": 2.0, "y": 8.5, "orientation": 0}}, {"state_id": 1e308}, {"name": "x" * 100000}]
    for body in bodies:
        status, error = request(mir, "PUT", "/status", body)
        assert status == 400 and set(error) == {"error_code", "error_human"}, (body if isinstance(body, dict) else body[:40], error)
    status, error = request(mir, "PUT", "/status", {"position": {"x": 1e308, "y": -1e308, "orientation": 0}})
    assert error["error_code"] == "input_number_out_of_range" and "outside the map" in error["error_human"]
    position = {"name": "far", "pos_x": 1e308, "pos_y": 1.0, "orientation": 0.0, "type_id": 0,
                "map_id": request(mir, "GET", "/maps")[1][0]["guid"]}
    assert request(mir, "POST", "/positions", position)[0] == 400
    assert request(mir, "PUT", f"/positions/{guid}", {"pos_y": 1e308})[0] == 400
    assert request(mir, "PUT", f"/positions/{guid}", {"pos_x": -1.0})[0] == 400
    assert request(mir, "GET", "/status")[1]["position"] == before
    with socket.create_connection(tuple(mir.endpoints["modbus"]), timeout=5.0) as modbus:  # the status block still reads
        modbus.sendall(mbap(bytes([3]) + struct.pack(">HH", 40000, 19)))
        assert read_frame(modbus)[1][0] == 3
    mir.check("bad JSON and numbers", probe_of(mir))


def test_a_request_flood_on_one_connection_is_answered_in_order(mir):
    get = f"GET {API}/status HTTP/1.1\r\nHost: mir\r\nAuthorization: {AUTH}\r\n\r\n".encode()
    last = f"GET {API}/status HTTP/1.1\r\nHost: mir\r\nAuthorization: {AUTH}\r\nConnection: close\r\n\r\n".encode()
    answer = raw(mir, get * 299 + last, close_write=False)
    assert answer.count(b"HTTP/1.1 200 OK") == 300
    mir.check("request flood", probe_of(mir))


def test_sixty_clients_connecting_at_once_see_no_stall(mir):
    clients, barrier, connect_s, answered = 60, threading.Barrier(60), [], []

    def client():
        barrier.wait()
        started = time.perf_counter()
        connection = socket.create_connection(mir.address, timeout=5.0)
        connect_s.append(time.perf_counter() - started)
        connection.sendall(f"GET {API}/status HTTP/1.1\r\nHost: mir\r\nAuthorization: {AUTH}\r\nConnection: close\r\n\r\n".encode())
        answered.append(read_until_closed(connection).startswith(b"HTTP/1.1 200"))
        connection.close()

    threads = [threading.Thread(target=client) for _ in range(clients)]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    took = time.perf_counter() - started
    print(f"{clients} clients at once: all answered in {took:.2f} s ({clients / took:.0f} connections/s), slowest connect "
          f"{max(connect_s) * 1000:.1f} ms (a SYN retransmit would be 1000 ms); listen backlog {LIMITS.backlog}")
    assert all(answered) and len(answered) == clients
    assert max(connect_s) < SYN_RETRANSMIT_S  # no connection waited for a SYN retransmit
    mir.check("sixty clients", probe_of(mir))


def trickle(connection: socket.socket, data: bytes, period_s: float = 0.5) -> None:
    try:
        for byte in data:
            connection.sendall(bytes([byte]))
            time.sleep(period_s)
    except OSError:
        pass  # cut off


def test_a_trickling_client_is_cut_off_at_the_request_deadline(mir):
    slow = [socket.create_connection(mir.address, timeout=10.0) for _ in range(10)]
    started = time.monotonic()
    for connection in slow:
        threading.Thread(target=trickle, args=(connection, head("/status", f"Authorization: {AUTH}") * 10), daemon=True).start()
    time.sleep(1.0)
    answered(probe_of(mir), "during slowloris")
    answers, cut_s = [], []
    for connection in slow:
        answers.append(read_until_closed(connection, timeout_s=LIMITS.request_deadline_s + 5.0))
        cut_s.append(time.monotonic() - started)
        connection.close()
    print(f"request deadline {LIMITS.request_deadline_s:g} s: 10 clients trickling a byte every 0.5 s were cut off "
          f"after {min(cut_s):.2f}-{max(cut_s):.2f} s")
    assert all(a.startswith(b"HTTP/1.1 408") and b'"request_timeout"' in a for a in answers), answers[0][:200]
    assert all(LIMITS.request_deadline_s - 0.1 < t < LIMITS.request_deadline_s + 1.5 for t in cut_s), cut_s
    mir.check("slowloris", probe_of(mir))


def test_the_connection_cap_refuses_clearly_and_idle_connections_make_room(mir):
    idle = [socket.create_connection(mir.address, timeout=5.0) for _ in range(LIMITS.max_connections + 20)]
    wait_for(lambda: mir.fds() >= mir.baseline[1] + LIMITS.max_connections, what="the idle connections accepted")
    answered(probe_of(mir), "with idle connections at the cap")  # the oldest idle one made room
    for connection in idle:
        connection.close()
    mir.check("idle connections", probe_of(mir))
    busy = [socket.create_connection(mir.address, timeout=5.0) for _ in range(LIMITS.max_connections)]
    for connection in busy:
        connection.sendall(b"GET ")  # a request begun: not idle
    time.sleep(0.2)
    with socket.create_connection(mir.address, timeout=5.0) as extra:
        refusal = read_until_closed(extra, timeout_s=2.0)
    status_line, body = refusal.partition(b"\r\n")[0], refusal.rpartition(b"\r\n\r\n")[2]
    print(f"connection cap {LIMITS.max_connections}: the next client got {status_line.decode()!r} {body.decode()}")
    assert status_line == b"HTTP/1.1 503 Service Unavailable" and json.loads(body)["error_code"] == "service_unavailable"
    for connection in busy:
        read_until_closed(connection, timeout_s=LIMITS.request_deadline_s + 5.0)  # cut off at the deadline
        connection.close()
    mir.check("connection cap", probe_of(mir))


def test_a_failing_step_raises_the_error_state_and_the_robot_steps_on(caplog, monkeypatch):
    emulator = MirEmulator(MirConfig(http_port=0, modbus_port=0))
    try:
        monkeypatch.setattr(emulator.base, "step", lambda dt_s: float("inf") // 0)
        for _ in range(5):
            emulator.step(0.05)
        assert emulator.engine.errors == [STEP_FAILED] and emulator.state_dict()["state_id"] == 12
        assert emulator.engine.clock_s == pytest.approx(0.25)  # uptime moves on
        assert len([r for r in caplog.records if "step failed" in r.getMessage()]) == 1  # logged once, not every step
        monkeypatch.undo()
        emulator.engine.clear_error()
        emulator.step(0.05)
        assert not emulator.engine.errors
    finally:
        emulator.stop()
