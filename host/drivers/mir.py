"""The host's driver of a MiR base's REST API v2.0.0 (over httpx); its Modbus TCP map is mir_modbus.py.

    with MirClient("http://192.168.12.20", user, password) as mir:
        mir.status().battery_percent
        entry = mir.move_to("Station_A")          # queues a move mission and waits until Done
        mir.dock_and_charge("Charger_1", until_percent=90.0)

Units are SI at this interface (m, rad, s); the robot's degrees are converted here. The driver
keeps its own missions (group "floorloop") on the robot and creates them when they are missing,
as fleet managers do, so it needs nothing but a robot's stock setup.
"""
from __future__ import annotations

import base64
import hashlib
import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import httpx

from floorloop.host.drivers.errors import ConnectionLost, DeviceError, Fault, Refused, Timeout
from floorloop.host.geometry import wrap_angle

API_PREFIX = "/api/v2.0.0/"
TERMINAL_STATES = ("Done", "Aborted")
CHARGING_TEXT = "Charging... Waiting for new mission..."
MISSION_GROUP = "floorloop"
IDEMPOTENT = ("GET", "PUT", "DELETE")
KEEPALIVE_S = 2.0  # an idle pooled connection is dropped well before a robot's server closes it

log = logging.getLogger(__name__)


class MirError(DeviceError):
    """Base of the driver's errors (REST and Modbus)."""


class MirConnectionError(MirError, ConnectionLost):
    """The robot did not answer (refused, timed out, reset) after the retries."""


class MirApiError(MirError, Refused):
    """The robot answered with an error: HTTP status and its error_code / error_human."""

    def __init__(self, status: int, error_code: str, error_human: str, method: str, resource: str):
        super().__init__(f"{method} {resource}: HTTP {status} {error_code}: {error_human}")
        self.status, self.error_code, self.error_human = status, error_code, error_human


class MirMissionAborted(MirError, Fault):
    """A queued mission ended Aborted; message is the robot's reason."""

    def __init__(self, entry: "QueueEntry", robot_errors: tuple = ()):
        reason = entry.message or "; ".join(e.description for e in robot_errors) or "no reason given"
        super().__init__(f"mission queue entry {entry.id} aborted: {reason}")
        self.entry = entry


class MirUnknownName(MirError, Refused):
    """The robot has no mission, position or charger of that name."""


class MirTimeout(MirError, Timeout):
    """A mission did not end in the time given."""


# --- typed results ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RobotError:
    code: int
    module: str
    description: str


@dataclass(frozen=True)
class MirStatus:
    state_id: int
    state_text: str
    mode_id: int
    mission_text: str
    battery_percent: float
    battery_time_remaining_s: float
    x_m: float
    y_m: float
    heading_rad: float
    linear_m_s: float
    angular_rad_s: float
    mission_queue_id: int | None
    map_id: str
    robot_name: str
    uptime_s: float
    moved_m: float
    distance_to_next_target_m: float
    errors: tuple[RobotError, ...]

    @classmethod
    def from_json(cls, d: dict) -> "MirStatus":
        position, velocity = d.get("position") or {}, d.get("velocity") or {}
        return cls(state_id=int(d["state_id"]), state_text=str(d.get("state_text", "")), mode_id=int(d.get("mode_id", 0)),
                   mission_text=str(d.get("mission_text", "")), battery_percent=float(d.get("battery_percentage", 0.0)),
                   battery_time_remaining_s=float(d.get("battery_time_remaining", 0)),
                   x_m=float(position.get("x", 0.0)), y_m=float(position.get("y", 0.0)),
                   heading_rad=math.radians(float(position.get("orientation", 0.0))),
                   linear_m_s=float(velocity.get("linear", 0.0)), angular_rad_s=math.radians(float(velocity.get("angular", 0.0))),
                   mission_queue_id=d.get("mission_queue_id"), map_id=str(d.get("map_id", "")),
                   robot_name=str(d.get("robot_name", "")), uptime_s=float(d.get("uptime", 0)), moved_m=float(d.get("moved", 0.0)),
                   distance_to_next_target_m=float(d.get("distance_to_next_target", 0.0)),
                   errors=tuple(RobotError(int(e.get("code", 0)), str(e.get("module", "")), str(e.get("description", "")))
                                for e in d.get("errors") or []))

    @property
    def charging(self) -> bool:
        return self.mission_text == CHARGING_TEXT or self.state_id == 8

    @property
    def pose(self) -> tuple[float, float, float]:
        """x_m, y_m, heading_rad on the map (the robot's localisation)."""
        return self.x_m, self.y_m, self.heading_rad


@dataclass(frozen=True)
class MirPosition:
    guid: str
    name: str
    x_m: float
    y_m: float
    heading_rad: float
    type_id: int
    map_id: str
    parent_id: str | None

    @classmethod
    def from_json(cls, d: dict) -> "MirPosition":
        return cls(str(d["guid"]), str(d["name"]), float(d["pos_x"]), float(d["pos_y"]), math.radians(float(d["orientation"])),
                   int(d["type_id"]), str(d.get("map_id", "")), d.get("parent_id"))


@dataclass(frozen=True)
class MirMission:
    guid: str
    name: str


@dataclass(frozen=True)
class QueueEntry:
    id: int
    state: str
    mission_id: str
    message: str
    ordered: str | None
    started: str | None
    finished: str | None

    @classmethod
    def from_json(cls, d: dict) -> "QueueEntry":
        return cls(int(d["id"]), str(d["state"]), str(d.get("mission_id", "")), str(d.get("message") or ""),
                   d.get("ordered"), d.get("started"), d.get("finished"))

    @property
    def finished_ok(self) -> bool:
        return self.state == "Done"


def auth_header(user: str, password: str) -> str:
    """MiR's Basic auth: base64(user:sha256hex(password))."""
    digest = hashlib.sha256(password.encode("utf-8")).hexdigest()
    return "Basic " + base64.b64encode(f"{user}:{digest}".encode("utf-8")).decode("ascii")


# The driver's own missions: (name, [(action_type, [(param id, value, variable or None)])]).
_MISSIONS = {
    "floorloop_move": [("move", [("position", None, "target"), ("retries", 10, None), ("distance_threshold", 0.1, None)])],
    "floorloop_move_to_coordinate": [("move_to_position", [("x", 0.0, "x"), ("y", 0.0, "y"), ("orientation", 0.0, "orientation"),
                                                           ("retries", 10, None), ("distance_threshold", 0.1, None)])],
    "floorloop_dock_and_charge": [
        ("move", [("position", None, "charger"), ("retries", 10, None), ("distance_threshold", 0.1, None)]),
        ("docking", [("marker", None, "charger"), ("marker_type", None, None), ("retries", 10, None)]),
        ("charging", [("minimum_time", None, None), ("minimum_percentage", None, "percent"),
                      ("charge_until_new_mission", False, "until_new_mission")])],
}


class MirClient:
    """One robot's REST API. Retries with exponential backoff when the robot does not answer or is
    still booting (503); never on other HTTP errors, which raise MirApiError with the robot's text. A
    request that may have reached the robot (sent, then the connection failed) is repeated only if
    repeating it is harmless: a POST is repeated only when its connection was never made.
    timeout_s bounds each phase of a request (connect, each read, each write). Requests share
    keep-alive connections; connect() checks that the robot answers, close() releases them.
    transport: an httpx transport in place of the network (tests serve captured payloads with it)."""

    def __init__(self, url: str, user: str, password: str, timeout_s: float = 5.0, retries: int = 3, backoff_s: float = 0.5,
                 sleep: Callable[[float], None] = time.sleep, transport: httpx.BaseTransport | None = None):
        url = url.rstrip("/")
        if url.endswith("/api/v2.0.0"):
            url = url[: -len("/api/v2.0.0")]
        self.base_url = url + API_PREFIX
        headers = {"Authorization": auth_header(user, password), "Accept-Language": "en_US", "Accept": "application/json"}
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=httpx.Timeout(timeout_s),
                                  limits=httpx.Limits(keepalive_expiry=KEEPALIVE_S), transport=transport)
        self.timeout_s, self.retries, self.backoff_s = timeout_s, retries, backoff_s
        self._sleep = sleep
        self._mission_guids: dict[str, str] = {}

    # --- life cycle ------------------------------------------------------------------------
    def connect(self) -> MirStatus:
        status = self.status()
        log.info("MiR %s connected: %s, state %s", self.base_url, status.robot_name, status.state_text)
        return status

    def close(self) -> None:
        """Closes the kept-alive connections."""
        self._http.close()

    def __enter__(self) -> MirClient:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- transport -------------------------------------------------------------------------
    def request(self, method: str, resource: str, body: Any = None) -> Any:
        attempt = 0
        while True:
            try:
                response = self._http.request(method, resource.lstrip("/"), json=body)
            except httpx.TransportError as error:
                never_sent = isinstance(error, (httpx.ConnectError, httpx.ConnectTimeout))
                if attempt >= self.retries or not (never_sent or method in IDEMPOTENT):
                    raise MirConnectionError(f"{method} {self.base_url}{resource}: {error or type(error).__name__}") from None
            else:
                if response.is_success:
                    return _payload(response, method, resource)
                if response.status_code != 503 or attempt >= self.retries:
                    error = _error_payload(response)
                    raise MirApiError(response.status_code, error.get("error_code", ""),
                                      error.get("error_human", response.reason_phrase), method, resource)
            log.warning("MiR %s: %s %s not answered, retry %d of %d", self.base_url, method, resource, attempt + 1,
                        self.retries)
            self._sleep(self.backoff_s * 2 ** attempt)
            attempt += 1

    # --- status ----------------------------------------------------------------------------
    def status(self) -> MirStatus:
        return MirStatus.from_json(self.request("GET", "status"))

    def pause(self) -> MirStatus:
        return MirStatus.from_json(self.request("PUT", "status", {"state_id": 4}))

    def resume(self) -> MirStatus:
        return MirStatus.from_json(self.request("PUT", "status", {"state_id": 3}))

    def clear_error(self) -> MirStatus:
        """Clears the robot's errors; it then waits in Pause until resume()."""
        return MirStatus.from_json(self.request("PUT", "status", {"clear_error": True}))

    def relocalize(self, x_m: float, y_m: float, heading_rad: float) -> MirStatus:
        position = {"x": x_m, "y": y_m, "orientation": math.degrees(wrap_angle(heading_rad))}
        return MirStatus.from_json(self.request("PUT", "status", {"position": position}))

    # --- missions and positions ------------------------------------------------------------
    def missions(self) -> list[MirMission]:
        return [MirMission(m["guid"], m["name"]) for m in self.request("GET", "missions")]

    def mission_guid(self, name: str) -> str:
        for mission in self.missions():
            if mission.name == name:
                return mission.guid
        raise MirUnknownName(f"the robot has no mission named {name!r}")

    def positions(self) -> list[MirPosition]:
        return [self.position(p["guid"]) for p in self.request("GET", "positions")]

    def position(self, guid: str) -> MirPosition:
        return MirPosition.from_json(self.request("GET", f"positions/{guid}"))

    def position_by_name(self, name: str) -> MirPosition:
        for summary in self.request("GET", "positions"):
            if summary["name"] == name:
                return self.position(summary["guid"])
        raise MirUnknownName(f"the robot has no position named {name!r}")

    def chargers(self) -> list[MirPosition]:
        return [p for p in self.positions() if p.type_id in (7, 20)]

    # --- the queue -------------------------------------------------------------------------
    def queue_mission(self, mission: str, parameters: dict[str, Any] | None = None, message: str = "") -> int:
        """Queues a mission (by name or guid) with values for its variables; returns the queue id."""
        guid = mission if mission in {m.guid for m in self.missions()} else self.mission_guid(mission)
        body = {"mission_id": guid, "priority": 0, "message": message,
                "parameters": [{"id": k, "value": v} for k, v in (parameters or {}).items()]}
        queue_id = int(self.request("POST", "mission_queue", body)["id"])
        log.info("MiR %s: mission %s queued as %d %s", self.base_url, mission, queue_id, parameters or "")
        return queue_id

    def queue_entry(self, queue_id: int) -> QueueEntry:
        return QueueEntry.from_json(self.request("GET", f"mission_queue/{queue_id}"))

    def queue(self) -> list[tuple[int, str]]:
        return [(int(e["id"]), str(e["state"])) for e in self.request("GET", "mission_queue")]

    def cancel(self, queue_id: int) -> None:
        self.request("DELETE", f"mission_queue/{queue_id}")

    def cancel_all(self) -> None:
        self.request("DELETE", "mission_queue")

    def wait_for_mission(self, queue_id: int, timeout_s: float = 300.0, poll_s: float = 0.5,
                         until: Callable[[MirStatus], bool] | None = None) -> QueueEntry:
        """Polls until the entry is Done (returned) or Aborted (MirMissionAborted); with until, also
        returns once until(status) holds while the entry runs (e.g. charging has begun)."""
        deadline = time.monotonic() + timeout_s
        while True:
            entry = self.queue_entry(queue_id)
            if entry.state == "Done":
                log.info("MiR %s: mission queue entry %d done", self.base_url, queue_id)
                return entry
            if entry.state == "Aborted":
                aborted = MirMissionAborted(entry, self.status().errors)
                log.info("MiR %s: %s", self.base_url, aborted)
                raise aborted
            if until is not None and entry.state == "Executing" and until(self.status()):
                return entry
            if time.monotonic() > deadline:
                raise MirTimeout(f"mission queue entry {queue_id} still {entry.state} after {timeout_s:g} s")
            self._sleep(poll_s)

    def run_mission(self, mission: str, parameters: dict[str, Any] | None = None, timeout_s: float = 300.0) -> QueueEntry:
        return self.wait_for_mission(self.queue_mission(mission, parameters), timeout_s)

    # --- the driver's own missions ---------------------------------------------------------
    def ensure_missions(self) -> dict[str, str]:
        """Creates the group and missions this driver queues, if the robot lacks them; returns name -> guid."""
        if self._mission_guids:
            return self._mission_guids
        groups = {g["name"]: g["guid"] for g in self.request("GET", "mission_groups")}
        group = groups.get(MISSION_GROUP) or self.request(
            "POST", "mission_groups", {"name": MISSION_GROUP, "priority": 0, "feature": "default", "icon": ""})["guid"]
        existing = {m.name: m.guid for m in self.missions()}
        positions = self.request("GET", "positions")
        offsets = self.request("GET", "docking_offsets")
        for name, actions in _MISSIONS.items():
            if name in existing:
                continue
            guid = self.request("POST", "missions", {"name": name, "group_id": group, "hidden": False})["guid"]
            for priority, (action_type, params) in enumerate(actions, start=1):
                body = []
                for param_id, value, variable in params:
                    if value is None and param_id in ("position", "marker") and positions:
                        value = positions[0]["guid"]  # a placeholder: the queue entry gives the real one
                    if value is None and param_id == "marker_type" and offsets:
                        value = offsets[0]["guid"]
                    body.append({"id": param_id, "value": value, "input_name": variable})
                self.request("POST", f"missions/{guid}/actions",
                             {"action_type": action_type, "mission_id": guid, "priority": priority, "parameters": body})
            existing[name] = guid
        self._mission_guids = {name: existing[name] for name in _MISSIONS}
        return self._mission_guids

    def move_to(self, position_name: str, timeout_s: float = 300.0) -> QueueEntry:
        """Drives to a named position (the robot plans its path) and waits until it is there."""
        target = self.position_by_name(position_name)
        return self.run_mission(self.ensure_missions()["floorloop_move"], {"target": target.guid}, timeout_s)

    def move_to_coordinate(self, x_m: float, y_m: float, heading_rad: float, timeout_s: float = 300.0) -> QueueEntry:
        return self.wait_for_mission(self.queue_move_to_coordinate(x_m, y_m, heading_rad), timeout_s)

    def queue_move_to_coordinate(self, x_m: float, y_m: float, heading_rad: float) -> int:
        """Queues the drive to a pose on the map (the robot plans its path); returns the queue id."""
        heading_deg = math.degrees(wrap_angle(heading_rad))
        return self.queue_mission(self.ensure_missions()["floorloop_move_to_coordinate"],
                                  {"x": x_m, "y": y_m, "orientation": heading_deg})

    def dock_and_charge(self, charger_name: str | None = None, until_percent: float | None = None,
                        timeout_s: float = 600.0) -> QueueEntry:
        """Drives to a charger, docks and charges. With until_percent it waits until the battery is there
        (the mission is Done); without, it returns once charging has begun (the robot then charges until
        the next mission)."""
        charger = self.position_by_name(charger_name) if charger_name else next(iter(self.chargers()), None)
        if charger is None:
            raise MirUnknownName("the robot knows no charging station")
        parameters = {"charger": charger.guid, "percent": until_percent, "until_new_mission": until_percent is None}
        queue_id = self.queue_mission(self.ensure_missions()["floorloop_dock_and_charge"], parameters)
        return self.wait_for_mission(queue_id, timeout_s, until=None if until_percent is not None else (lambda s: s.charging))

    # --- PLC registers ---------------------------------------------------------------------
    def register(self, number: int) -> float:
        return float(self.request("GET", f"registers/{number}")["value"])

    def set_register(self, number: int, value: float, label: str | None = None) -> float:
        body = {"value": value} if label is None else {"value": value, "label": label}
        return float(self.request("PUT", f"registers/{number}", body)["value"])


def _payload(response: httpx.Response, method: str, resource: str) -> Any:
    """The JSON of a success, its text if it is not JSON (the metrics), None if empty."""
    if not response.content:
        return None
    if "json" not in response.headers.get("Content-Type", ""):
        return response.text
    try:
        return response.json()
    except ValueError:
        raise MirApiError(response.status_code, "invalid_response", "the body is not valid JSON", method, resource) from None


def _error_payload(response: httpx.Response) -> dict:
    try:
        payload = response.json()
    except ValueError:
        return {}
    return payload if isinstance(payload, dict) else {}
