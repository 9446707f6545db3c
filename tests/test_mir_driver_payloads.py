"""The host's MiR driver on vendor-shaped payloads (tests/fixtures/mir_payloads.json) served through an
httpx.MockTransport: what it parses, what it sends, its error kinds, and its retry rules (backoff on
connection errors and 503, never a repeated POST that may have reached the robot); and its timeout on a
real socket that nobody answers."""
from __future__ import annotations

import copy
import json
import math
import socket
from pathlib import Path

import httpx
import pytest

from floorloop.host.drivers.errors import ConnectionLost, Fault, Refused, Timeout
from floorloop.host.drivers.mir import (
    CHARGING_TEXT,
    MirApiError,
    MirClient,
    MirConnectionError,
    MirMissionAborted,
    MirTimeout,
    auth_header,
)

PAYLOADS = json.loads((Path(__file__).parent / "fixtures" / "mir_payloads.json").read_text())


class Robot:
    """Answers each 'METHOD resource' from the fixtures (what a POST creates joins its collection's
    GET); failures[key] is a list of what to do first (an exception to raise or a status to answer)."""

    def __init__(self, failures: dict | None = None):
        self.failures = failures or {}
        self.requests: list[httpx.Request] = []
        self.payloads = copy.deepcopy(PAYLOADS)

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        key = f"{request.method} {request.url.path.removeprefix('/api/v2.0.0/')}"
        pending = self.failures.get(key) or []
        if pending:
            failure = pending.pop(0)
            if isinstance(failure, int):
                return httpx.Response(failure, json={"error_code": "service_unavailable", "error_human": "starting"})
            raise failure("simulated", request=request)
        answer = self.payloads.get(key)
        if answer is None:
            return httpx.Response(404, json={"error_code": "not_found", "error_human": f"no fixture for {key}"})
        collection = self.payloads.get("GET" + key.removeprefix("POST"))
        if request.method == "POST" and collection is not None:
            collection["body"].append(answer["body"])
        return httpx.Response(answer["status"], json=answer["body"]) if answer["body"] is not None else httpx.Response(204)

    def keys(self) -> list[str]:
        return [f"{r.method} {r.url.path.removeprefix('/api/v2.0.0/')}" for r in self.requests]


def client(robot: Robot, sleeps: list | None = None, **kwargs) -> MirClient:
    sleep = sleeps.append if sleeps is not None else (lambda s: None)
    return MirClient("http://mir.local", "Distributor", "distributor", sleep=sleep, transport=httpx.MockTransport(robot), **kwargs)


def test_status_is_parsed_into_si_units_and_the_request_carries_mirs_headers():
    robot = Robot()
    status = client(robot).status()
    assert status.state_text == "Executing" and status.mission_queue_id == 14026 and status.charging
    assert status.mission_text == CHARGING_TEXT and status.battery_percent == 93.5
    assert status.heading_rad == pytest.approx(math.radians(104.305)) and (status.x_m, status.y_m) == (9.52, 7.156)
    request = robot.requests[0]
    assert str(request.url) == "http://mir.local/api/v2.0.0/status"
    assert request.headers["Authorization"] == auth_header("Distributor", "distributor")
    assert request.headers["Accept-Language"] == "en_US"


def test_positions_chargers_and_registers():
    mir = client(Robot())
    cola = mir.position_by_name("ColaStation")
    assert cola.parent_id is None and cola.heading_rad == pytest.approx(math.radians(94.956))
    assert [p.name for p in mir.chargers()] == ["Charger"]
    assert mir.register(150) == 0.018
    with pytest.raises(MirApiError) as refused:
        mir.set_register(150, 1e308)
    assert refused.value.status == 400 and refused.value.error_code == "input_number_out_of_range"
    assert isinstance(refused.value, Refused)


def test_move_creates_the_drivers_missions_once_then_queues_and_waits_until_done():
    robot = Robot()
    mir = client(robot)
    entry = mir.move_to("ColaStation")
    assert entry.finished_ok and entry.id == 14027
    posts = [r for r in robot.requests if r.method == "POST"]
    assert [r.url.path.rsplit("/", 1)[-1] for r in posts][:2] == ["mission_groups", "missions"]
    queued = json.loads(posts[-1].content)
    assert posts[-1].headers["Content-Type"] == "application/json"
    assert queued["parameters"] == [{"id": "target", "value": "4300e514-e113-11e8-b57c-f44d3061d5d6"}]
    before = len(robot.requests)
    mir.ensure_missions()
    assert len(robot.requests) == before  # known now: nothing is created twice


def test_an_aborted_mission_raises_a_fault_with_the_robots_reason_and_a_pending_one_times_out():
    mir = client(Robot())
    with pytest.raises(MirMissionAborted) as aborted:
        mir.wait_for_mission(14028)
    assert isinstance(aborted.value, Fault) and "Giving up after 10 retries" in str(aborted.value)
    with pytest.raises(MirTimeout) as late:
        mir.wait_for_mission(14029, timeout_s=0.0)
    assert isinstance(late.value, Timeout)


def test_503_and_connection_errors_are_retried_with_exponential_backoff():
    sleeps = []
    robot = Robot({"GET status": [503, httpx.ConnectError, httpx.ReadTimeout]})
    assert client(robot, sleeps).status().state_id == 5
    assert sleeps == [0.5, 1.0, 2.0] and robot.keys() == ["GET status"] * 4
    sleeps.clear()
    robot = Robot({"GET status": [503] * 4})
    with pytest.raises(MirApiError) as booting:
        client(robot, sleeps).status()
    assert booting.value.status == 503 and len(robot.requests) == 4 and len(sleeps) == 3
    robot = Robot({"GET status": [httpx.ConnectError] * 4})
    with pytest.raises(MirConnectionError) as gone:
        client(robot).status()
    assert isinstance(gone.value, ConnectionLost) and len(robot.requests) == 4


def test_a_post_is_repeated_only_when_it_never_reached_the_robot():
    robot = Robot({"POST mission_queue": [httpx.ReadTimeout]})
    with pytest.raises(MirConnectionError):
        client(robot).request("POST", "mission_queue", {"mission_id": "x"})
    assert robot.keys() == ["POST mission_queue"]  # it may have been queued: not sent again
    robot = Robot({"POST mission_queue": [httpx.RemoteProtocolError]})
    with pytest.raises(MirConnectionError):
        client(robot).request("POST", "mission_queue", {"mission_id": "x"})
    assert robot.keys() == ["POST mission_queue"]
    robot = Robot({"POST mission_queue": [httpx.ConnectError, httpx.ConnectTimeout, 503]})
    assert client(robot).request("POST", "mission_queue", {"mission_id": "x"})["id"] == 14027
    assert robot.keys() == ["POST mission_queue"] * 4


def test_other_http_errors_are_not_retried_and_carry_the_robots_error():
    robot = Robot()
    with pytest.raises(MirApiError) as missing:
        client(robot).register(0)
    assert missing.value.status == 404 and "registers are 1 to 200" in str(missing.value) and len(robot.requests) == 1
    assert client(Robot()).request("DELETE", "mission_queue") is None


def test_close_releases_the_connections_and_the_client_works_as_a_context_manager():
    robot = Robot()
    with client(robot) as mir:
        assert mir.status().robot_name == "Miriam"
    with pytest.raises(RuntimeError):
        mir.status()


def test_a_robot_that_accepts_and_never_answers_times_out_and_is_retried():
    """The timeout on a real socket: the kernel accepts the connection (listen backlog), nobody reads the
    request or answers it; each attempt ends at timeout_s as a read timeout, a GET is retried."""
    with socket.create_server(("127.0.0.1", 0)) as silent:
        sleeps: list[float] = []
        mir = MirClient(f"http://127.0.0.1:{silent.getsockname()[1]}", "Distributor", "distributor", timeout_s=0.3,
                        retries=2, backoff_s=0.01, sleep=sleeps.append)
        with pytest.raises(MirConnectionError) as silence:
            mir.status()
        mir.close()
    assert "ReadTimeout" in str(silence.value) or "timed out" in str(silence.value), silence.value
    assert sleeps == [0.01, 0.02]  # three attempts, each ended by its timeout
