"""The mobile manipulator's side of the operator's interface: the MiR, the UR5e, the gripper, the
vacuum tool and the stations, each read by its own driver on a poller thread (a few times a second:
their own interfaces are slower than the page), and the MiR's commands (go to a position, dock,
pause, continue) on a worker thread, since a MiR mission takes minutes. A cell without the
manipulator has no panel (ManipulatorDevices.empty()), and the page says so.

Every driver is shared with the workflows (host/ui/workflows.py): the gripper's and the stations'
(one Modbus request at a time on a line) are read under the per-device locks the workflows' drivers
take (workflows.Locked), so a status read never lands inside a command; a device busy with a command
keeps its last state on the page until the next read.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from floorloop.host.drivers.errors import DeviceError
from floorloop.host.drivers.gripper import RobotiqGripperDriver
from floorloop.host.drivers.mir import MirClient
from floorloop.host.drivers.station import ChargerDriver, JobStationDriver
from floorloop.host.drivers.ur import UrDriver
from floorloop.host.manipulation.people_watch import PeopleWatch
from floorloop.host.manipulation.workflows import ArmCameras
from floorloop.host.ui.events import EventLog
from floorloop.host.ui.fleet_ops import CommandError

POLL_PERIOD_S = 0.25
UNLOCKED = ("mir", "ur")
LOCK_WAIT_S = 0.02  # a status read skips a device busy with a command (its last state stays shown)
VACUUM_OUTPUT = 0  # the vacuum tool: on the arm's tool output 0, its part switch on tool input 0


@dataclass
class ManipulatorDevices:
    """The drivers of the cell's manipulator and stations (any of them None or absent)."""
    mir: MirClient | None = None
    ur: UrDriver | None = None
    gripper: RobotiqGripperDriver | None = None
    stations: dict[str, JobStationDriver | ChargerDriver] = field(default_factory=dict)
    positions: list[str] = field(default_factory=list)  # the MiR map's named positions
    chargers: list[str] = field(default_factory=list)
    locks: dict[str, threading.Lock] = field(default_factory=dict)
    people: PeopleWatch | None = None  # the MiR's scanners watched for people (workflows go round them)
    cameras: ArmCameras | None = None  # the wrist and ToF cameras (workflows localise and detect with them)

    def __post_init__(self):
        for name in ["mir", "ur", "gripper"] + [f"station:{s}" for s in self.stations]:
            self.locks.setdefault(name, threading.Lock())

    @classmethod
    def empty(cls) -> ManipulatorDevices:
        return cls()

    @property
    def present(self) -> bool:
        return any((self.mir, self.ur, self.gripper, self.stations))

    def lock(self, device: str) -> threading.Lock:
        """The lock of "mir", "ur", "gripper" or "station:<name>": hold it around a driver call."""
        return self.locks[device]

    def close(self) -> None:
        for driver in [self.mir, self.ur, self.gripper, *self.stations.values(), self.people, self.cameras]:
            if driver is not None:
                try:
                    driver.close()
                except (DeviceError, OSError, RuntimeError):
                    pass


def _mir_state(mir: MirClient) -> dict:
    s = mir.status()
    return {"state": s.state_text, "mission": s.mission_text, "battery_percent": round(s.battery_percent, 1),
            "x_m": s.x_m, "y_m": s.y_m, "heading_rad": s.heading_rad, "charging": s.charging,
            "errors": [f"{e.module}: {e.description}" for e in s.errors]}


def _ur_state(ur: UrDriver) -> dict:
    s = ur.status()
    return {"robot_mode": s.robot_mode, "safety_mode": s.safety_mode, "program_running": s.program_running,
            "protective_stop": s.protective_stopped, "emergency_stop": s.emergency_stopped,
            "joints_deg": [round(math.degrees(q), 1) for q in s.joints_rad],
            "tcp_pose": [round(v, 4) for v in s.tcp_pose], "tool_outputs": list(s.tool_outputs),
            "tool_inputs": list(s.tool_inputs)}


def _gripper_state(gripper: RobotiqGripperDriver) -> dict:
    s = gripper.status()
    return {"activated": s.activated, "width_mm": round(s.width_m * 1000, 1), "object": s.object_state.name,
            "fault": s.fault_text if s.fault_code else ""}


def _station_state(station) -> dict:
    s = station.status()
    if isinstance(station, ChargerDriver):
        return {"kind": "charger", "state": s.state.name, "robot_on_contacts": s.robot_on_contacts,
                "charging": s.charging, "current_a": s.current_a, "fault": s.fault_code}
    return {"kind": "job", "state": s.state.name, "progress": round(s.progress, 3), "ready": s.ready,
            "part_in_tray": s.part_in_tray, "jobs": s.job_counter, "fault": s.fault_code}


class ManipulatorPanel:
    def __init__(self, devices: ManipulatorDevices, events: EventLog, period_s: float = POLL_PERIOD_S):
        self.devices, self.events, self.period_s = devices, events, period_s
        self._state: dict = {}
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mir_worker: threading.Thread | None = None
        self.mir_task: str | None = None  # what the MiR was last told, while it runs

    def start(self) -> None:
        if self.devices.present:
            self._thread = threading.Thread(target=self._poll, name="ui-manipulator", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def state(self) -> dict | None:
        if not self.devices.present:
            return None
        with self._state_lock:
            return {**self._state, "mir_task": self.mir_task}

    def _poll(self) -> None:
        readers = [("mir", self.devices.mir, _mir_state), ("ur", self.devices.ur, _ur_state),
                   ("gripper", self.devices.gripper, _gripper_state)]
        readers += [(f"station:{n}", d, _station_state) for n, d in self.devices.stations.items()]
        errors: dict[str, str] = {}
        while not self._stop.is_set():
            started = time.monotonic()
            with self._state_lock:
                fresh: dict = {**self._state, "stations": dict(self._state.get("stations", {}))}
            for name, driver, read in readers:
                if driver is None:
                    continue
                try:
                    if name in UNLOCKED:  # RTDE's receive buffer and the MiR's HTTP client take concurrent reads
                        value = read(driver)
                    else:
                        lock = self.devices.lock(name)
                        if not lock.acquire(timeout=LOCK_WAIT_S):  # a workflow's command holds the line
                            continue
                        try:
                            value = read(driver)
                        finally:
                            lock.release()
                    if name in errors:
                        self.events.add("manipulator", f"{name}: answering again")
                        del errors[name]
                except (DeviceError, OSError, RuntimeError, ValueError) as error:
                    value = {"error": str(error)}
                    if errors.get(name) != str(error):
                        errors[name] = str(error)
                        self.events.add("manipulator", f"{name}: {error}", "error")
                if name.startswith("station:"):
                    fresh["stations"][name.split(":", 1)[1]] = value
                else:
                    fresh[name] = value
            ur = fresh.get("ur")
            if ur and "tool_outputs" in ur:
                fresh["vacuum"] = {"on": ur["tool_outputs"][VACUUM_OUTPUT], "part": ur["tool_inputs"][VACUUM_OUTPUT]}
            fresh["polled_s"] = round(time.monotonic() - started, 3)
            with self._state_lock:
                self._state = fresh
            self._stop.wait(max(0.0, self.period_s - (time.monotonic() - started)))

    # ------------------------------------------------------------------ the MiR's commands

    def _mir(self) -> MirClient:
        if self.devices.mir is None:
            raise CommandError(503, "this cell has no MiR")
        return self.devices.mir

    def mir_go(self, position: str | None = None, x_m: float | None = None, y_m: float | None = None,
               heading_rad: float = 0.0) -> str:
        mir = self._mir()
        if position is not None:
            if position not in self.devices.positions:
                raise CommandError(404, f"no position {position!r} on the MiR's map (positions: "
                                   f"{', '.join(self.devices.positions)})")
            return self._mir_mission(f"to {position}", lambda: mir.move_to(position))
        if x_m is None or y_m is None or not all(math.isfinite(v) for v in (x_m, y_m, heading_rad)):
            raise CommandError(400, "MiR go: a position name, or finite x_m and y_m (and heading_rad)")
        return self._mir_mission(f"to ({x_m:.2f}, {y_m:.2f})", lambda: mir.move_to_coordinate(x_m, y_m, heading_rad))

    def mir_dock(self, charger: str | None = None) -> str:
        mir = self._mir()
        if charger is not None and charger not in self.devices.chargers:
            raise CommandError(404, f"no charger {charger!r} on the MiR's map (chargers: {', '.join(self.devices.chargers)})")
        return self._mir_mission(f"dock at {charger or 'the charger'}", lambda: mir.dock_and_charge(charger))

    def mir_pause(self) -> str:
        return self._mir_call("pause", self._mir().pause)

    def mir_continue(self) -> str:
        return self._mir_call("continue", self._mir().resume)

    def _mir_call(self, what: str, call) -> str:
        try:
            with self.devices.lock("mir"):
                call()
        except DeviceError as error:
            self.events.add("manipulator", f"MiR {what}: {error}", "error")
            raise CommandError(502, f"MiR {what}: {error}") from None
        self.events.add("manipulator", f"MiR {what}")
        return f"MiR {what}"

    def _mir_mission(self, what: str, run) -> str:
        if self._mir_worker is not None and self._mir_worker.is_alive():
            raise CommandError(409, f"the MiR is still on its way {self.mir_task}: pause it, or wait")

        def work():
            self.events.add("manipulator", f"MiR {what}: started")
            try:
                run()  # waits on the MiR's queue: the lock is not held, pause and status go on meanwhile
                self.events.add("manipulator", f"MiR {what}: done")
            except DeviceError as error:
                self.events.add("manipulator", f"MiR {what}: {error}", "error")
            finally:
                self.mir_task = None
        self.mir_task = what
        self._mir_worker = threading.Thread(target=work, name="ui-mir", daemon=True)
        self._mir_worker.start()
        return f"MiR {what}"
