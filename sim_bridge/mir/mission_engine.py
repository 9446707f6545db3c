"""The MiR mission engine: the robot state machine and the queue executor that drives one MirBase.

The queue runs one entry at a time, its actions in priority order, each as a generator stepped by
step(dt_s), so the whole engine is deterministic in simulated time. What is stored (missions,
positions, the queue's records, registers) is mir/mission_store.py's; refusals are mir/errors.py's
domain errors. Callers hold `lock` around every call (the REST and Modbus servers run in other
threads).
"""
from __future__ import annotations

import math
import threading
from datetime import datetime, timedelta
from typing import Callable, Iterator

from floorloop.sim_bridge.geometry import Pose, wrap_angle
from floorloop.sim_bridge.mir.action_catalogue import ACTION_CATALOGUE, parse_duration_s
from floorloop.sim_bridge.mir.base import CHARGING_STATION, CHARGING_STATION_ENTRY, MirBase, NamedPosition, NavState
from floorloop.sim_bridge.mir.errors import Conflict, InvalidArgument
from floorloop.sim_bridge.mir.mission_store import (
    ActionRecord,
    MissionStore,
    QueueEntry,
    queue_overrides,
    register_value,
)
from floorloop.sim_bridge.mir.safety_fields import CLEAR, PROTECTIVE, WARNING

# Robot states (state_id) and their texts as GET /status shows them.
STATE_TEXTS = {1: "Starting", 2: "ShuttingDown", 3: "Ready", 4: "Pause", 5: "Executing", 6: "Aborted",
               7: "Completed", 8: "Docked", 9: "Docking", 10: "EmergencyStop", 11: "ManualControl", 12: "Error"}
READY, PAUSE, EXECUTING, DOCKING, EMERGENCY_STOP, MANUAL_CONTROL, ERROR = 3, 4, 5, 9, 10, 11, 12
SETTABLE_STATES = (READY, PAUSE, MANUAL_CONTROL)
MODE_MISSION = 7

IDLE_TEXT = "Waiting for new missions..."
CHARGING_UNTIL_NEW_MISSION_TEXT = "Charging... Waiting for new mission..."
USER_ABORT_TEXT = "Aborted - User Request"
PAUSED_TEXT = "Mission was stopped.."
# The safety scanners' fields while a mission drives (the emulator's own texts: the state stays Executing, as
# the mission does, and the robot drives on by itself once the field is clear; mir/safety_fields.py).
PROTECTIVE_STOP_TEXT = "Protective stop: an obstacle is in the protective field. Waiting for it to clear..."
REDUCED_SPEED_TEXT = "(reduced speed: an obstacle is in the warning field)"
OBSTACLE_AHEAD_TEXT = "(stopped: an obstacle is in the way; planning around it if it stays)"

# errors[].code: AMCL 10201 is MiR's E_LOCALIZATION_FAILED; the others are this emulator's own
# (MiR's full code list is not public), under the module names real robots use.
LOCALIZATION_FAILED = {"code": 10201, "module": "AMCL", "description": "Localization failed"}
RETRY_WAIT_S = 3.0  # a blocked base waits this long before it replans


class ActionFailed(Exception):
    """An action could not finish; the mission aborts and the robot shows this error."""

    def __init__(self, description: str, module: str = "MissionController", code: int = 3100):
        super().__init__(description)
        self.error = {"code": code, "module": module, "description": description}


class MissionEngine:
    """The robot's state and its queue executor over one MissionStore, driving one MirBase."""

    def __init__(self, store: MissionStore, base: MirBase):
        self.lock = threading.RLock()
        self.store = store
        self.base = base
        self.clock_s = 0.0
        self._epoch = datetime.now().replace(microsecond=0)
        self.errors: list[dict] = []
        self.paused = False
        self.manual = False
        self.estop = False
        self.current: QueueEntry | None = None
        self._runner: Iterator | None = None
        self._action_text = IDLE_TEXT
        self._docking_action = False
        self._next_action_run_id = 1

    def timestamp(self) -> str:
        """MiR timestamps: local time, no zone, whole seconds."""
        return (self._epoch + timedelta(seconds=self.clock_s)).isoformat(timespec="seconds")

    # --- queue -----------------------------------------------------------------------------
    def enqueue(self, mission_id: str, parameters: list[dict] = (), priority: int = 0, message: str = "",
                description: str = "", fleet_schedule_guid: str = "") -> QueueEntry:
        """Queues a mission; InvalidArgument if it does not exist or a queued value is refused."""
        return self.store.add_entry(mission_id, list(parameters), priority, message, description, fleet_schedule_guid,
                                    self.timestamp())

    def abort(self, entry: QueueEntry, message: str = USER_ABORT_TEXT) -> None:
        """DELETE /mission_queue/{id}: a pending entry never runs, the executing one stops now."""
        if entry.state not in ("Pending", "Executing"):
            return
        if entry is self.current:
            self._finish_current("Aborted", message)
        else:
            entry.state, entry.message, entry.finished = "Aborted", message, self.timestamp()

    def abort_current(self) -> None:
        if self.current is not None:
            self.abort(self.current)

    def abort_all(self) -> None:
        for entry in list(self.store.queue):
            self.abort(entry)

    def pending_count(self) -> int:
        return sum(1 for e in self.store.queue if e.state in ("Pending", "Executing"))

    def _finish_current(self, state: str, message: str = "") -> None:
        entry = self.current
        if self._runner is not None:
            self._runner.close()
        self._runner = None
        if entry.actions and entry.actions[-1].finished is None:
            record = entry.actions[-1]
            record.state, record.finished = ("Done" if state == "Done" else "Aborted"), self.timestamp()
            record.message = message
        entry.state, entry.finished = state, self.timestamp()
        if message:
            entry.message = message
        self.current = None
        self.base.cancel()
        self._docking_action = False
        self._action_text = IDLE_TEXT if state == "Done" else (message or IDLE_TEXT)

    # --- robot state -----------------------------------------------------------------------
    @property
    def state_id(self) -> int:
        if self.estop:
            return EMERGENCY_STOP
        if self.errors:
            return ERROR
        if self.manual:
            return MANUAL_CONTROL
        if self.paused:
            return PAUSE
        if self.current is not None:
            return DOCKING if self._docking_action else EXECUTING
        return READY

    @property
    def mission_text(self) -> str:
        if self.estop:
            return "Emergency stop active"
        if self.errors:
            return self.errors[-1]["description"]
        if self.paused:
            return PAUSED_TEXT
        safety = self.base.safety if self.current is not None else None
        fields = safety.state if safety is not None else CLEAR
        if fields == PROTECTIVE:
            return PROTECTIVE_STOP_TEXT
        if fields == WARNING:
            return f"{self._action_text} {OBSTACLE_AHEAD_TEXT if safety.held else REDUCED_SPEED_TEXT}"
        return self._action_text

    def set_state(self, state_id: int) -> None:
        """PUT /status state_id: 3 continue, 4 pause, 11 manual control; Conflict during an e-stop or an error."""
        if isinstance(state_id, bool) or state_id not in SETTABLE_STATES:
            raise InvalidArgument(f"Invalid state_id {state_id!r}: choices are 3, 4, 11")
        if self.estop or self.errors:
            raise Conflict(f"The robot is in {STATE_TEXTS[self.state_id]}; "
                           + ("release the emergency stop first" if self.estop else "clear the error first"))
        self.paused = state_id == PAUSE
        self.manual = state_id == MANUAL_CONTROL

    def clear_error(self) -> None:
        """Errors go; the robot waits in Pause for a continue, as a real one does."""
        if self.errors:
            self.errors.clear()
            self.paused = True
            if self.current is None:
                self._action_text = IDLE_TEXT

    def fail(self, error: dict) -> None:
        if error not in self.errors:
            self.errors.append(error)

    def relocalize(self, estimate: Pose) -> None:
        """PUT /status position: the base believes it is at estimate, and AMCL's errors go."""
        self.base.relocalize(estimate)
        self.errors[:] = [x for x in self.errors if x["module"] != "AMCL"]

    # --- faults ----------------------------------------------------------------------------
    def set_emergency_stop(self, pressed: bool) -> None:
        if self.estop and not pressed:
            self.paused = True  # released: the robot waits in Pause
        self.estop = pressed

    def fail_localization(self) -> None:
        self.base.lose_localization()
        self.fail(dict(LOCALIZATION_FAILED))

    # --- stepping --------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        self.clock_s += dt_s
        runnable = not (self.estop or self.errors or self.paused or self.manual)
        if runnable and self.current is None:
            self._start_next()
        if runnable and self._runner is not None:
            try:
                self._runner.send(dt_s)
            except StopIteration:
                self._finish_current("Done")
            except ActionFailed as failure:
                self.fail(failure.error)
                self._finish_current("Aborted", failure.error["description"])
        self.base.hold = not runnable
        self.base.step(dt_s)

    def _start_next(self) -> None:
        pending = [e for e in self.store.queue if e.state == "Pending"]
        if not pending:
            return
        entry = min(pending, key=lambda e: (-e.priority, e.id))  # higher priority first, then queue order
        entry.state, entry.started = "Executing", self.timestamp()
        self.current = entry
        self._runner = self._run_mission(entry)
        self._runner.send(None)

    def _run_mission(self, entry: QueueEntry) -> Iterator:
        yield  # primed by _start_next
        mission = self.store.missions.get(entry.mission_id)
        if mission is None:
            raise ActionFailed("The mission was deleted")
        overrides = queue_overrides(entry.parameters)
        for action in mission.ordered_actions():
            specs = {s.id: s for s in ACTION_CATALOGUE[action.action_type][1]}
            params = {}
            for p in action.parameters:
                value = overrides[p["input_name"]] if p["input_name"] in overrides else p["value"]
                try:
                    params[p["id"]] = self.store.coerce(specs[p["id"]], value)
                except InvalidArgument as invalid:
                    raise ActionFailed(f"{action.action_type}: {invalid}") from None
            record = ActionRecord(self._next_action_run_id, action.guid, action.action_type, entry.id, params, self.timestamp())
            self._next_action_run_id += 1
            entry.actions.append(record)
            yield from _ACTION_RUNNERS[action.action_type](self, params)
            record.state, record.finished = "Done", self.timestamp()
            self._docking_action = False

    # --- actions (generators: each yield waits one step) ----------------------------------
    def _drive(self, goal: Callable[[], bool], retries: int, text: str) -> Iterator:
        """Starts the base towards a goal and retries (replanning) when the path is blocked."""
        attempts = 0
        while True:
            if not self.base.localized:
                raise ActionFailed("Localization lost, cannot move", "AMCL", LOCALIZATION_FAILED["code"])
            self._action_text = text
            if goal():
                while self.base.nav_state == NavState.MOVING:
                    yield
                if self.base.nav_state == NavState.ARRIVED:
                    return
            attempts += 1
            reason = "The path is blocked" if self.base.nav_state == NavState.BLOCKED else "Failed to find a path to the goal"
            self.base.cancel()
            if attempts > retries:
                raise ActionFailed(f"{reason}. Giving up after {retries} retries")
            self._action_text = f"{reason}. Retrying ({attempts}/{retries})..."
            waited = 0.0
            while waited < RETRY_WAIT_S:
                waited += yield

    def _move_to(self, params: dict) -> Iterator:
        target = self.store.positions[params["position"]]
        if target.type_id == CHARGING_STATION:  # a charger is driven to through its entry position; docking does the rest
            target = next((p for p in self.store.positions.values() if p.parent_id == target.guid and p.type_id == CHARGING_STATION_ENTRY), target)
        tolerance = min(0.05, params["distance_threshold"])
        yield from self._drive(lambda: self.base.navigate_to(target.x_m, target.y_m, target.heading_rad, tolerance),
                               params["retries"], f"Moving to '{target.name}'...")

    def _move_to_coordinate(self, params: dict) -> Iterator:
        x, y, heading = params["x"], params["y"], math.radians(params["orientation"])
        tolerance = min(0.05, params["distance_threshold"])
        yield from self._drive(lambda: self.base.navigate_to(x, y, heading, tolerance), params["retries"], "Moving to target...")

    def _relative_move(self, params: dict) -> Iterator:
        here = self.base.estimate()
        c, s = math.cos(here.heading_rad), math.sin(here.heading_rad)
        x, y = here.x_m + c * params["x"] - s * params["y"], here.y_m + s * params["x"] + c * params["y"]
        heading = wrap_angle(here.heading_rad + math.radians(params["orientation"]))
        yield from self._drive(lambda: self.base.navigate_to(x, y, heading, 0.05), 0, "Relative move...")

    def _docking(self, params: dict) -> Iterator:
        marker = self.store.positions[params["marker"]]
        here = self.base.estimate()
        if math.hypot(marker.x_m - here.x_m, marker.y_m - here.y_m) > 2.0:
            raise ActionFailed(f"Docking to '{marker.name}' failed: the marker is not in view")
        self._docking_action = True
        self._action_text = f"Docking to '{marker.name}'..."
        self.base.dock_to(NamedPosition(marker.name, marker.x_m, marker.y_m, marker.heading_rad, marker.type_id))
        while self.base.nav_state == NavState.MOVING:
            yield

    def _charging(self, params: dict) -> Iterator:
        if self.base.docked_at() is None:
            raise ActionFailed("Charging failed: the robot is not docked to a charger")
        minimum_time_s = parse_duration_s(params["minimum_time"]) if params["minimum_time"] is not None else 0.0
        minimum_percent = params["minimum_percentage"]
        charged_s = 0.0
        while True:
            percent = self.base.battery_percent
            short = minimum_percent is not None and percent < minimum_percent
            if not short and charged_s >= minimum_time_s:
                if not params["charge_until_new_mission"] or any(e.state == "Pending" for e in self.store.queue):
                    return
                self._action_text = CHARGING_UNTIL_NEW_MISSION_TEXT
            elif short:
                self._action_text = f"Charging until battery reaches {minimum_percent:g}% (Current: {percent:.0f}%)..."
            else:
                self._action_text = f"Charging for {params['minimum_time']}..."
            charged_s += yield

    def _wait(self, params: dict) -> Iterator:
        duration_s = parse_duration_s(params["time"])
        self._action_text = f"Waiting for {params['time']}..."
        waited = 0.0
        while waited < duration_s:
            waited += yield

    def _set_plc_register(self, params: dict) -> Iterator:
        register, value = params["register"], params["value"]
        current = self.store.registers[register]
        new = {"set": value, "add": current + value, "subtract": current - value}[params["action"]]
        try:
            self.store.set_register(register, new)
        except InvalidArgument as overflow:  # an add or subtract past what the register holds
            raise ActionFailed(f"set_plc_register: {overflow}") from None
        self._action_text = f"Setting PLC register {register} to {self.store.registers[register]:g}..."
        return
        yield

    def _wait_for_plc_register(self, params: dict) -> Iterator:
        register, value = params["register"], register_value(params["register"], params["value"])
        timeout_s = parse_duration_s(params["timeout"]) if params["timeout"] is not None else math.inf
        self._action_text = f"Waiting for PLC register {register} to be {value:g}..."
        waited = 0.0
        while self.store.registers[register] != value:
            if waited >= timeout_s:
                raise ActionFailed(f"Timeout waiting for PLC register {register} to be {value:g}")
            waited += yield

    def _adjust_localization(self, params: dict) -> Iterator:
        self._action_text = "Adjusting localization..."
        yield

    def _switch_map(self, params: dict) -> Iterator:
        position = self.store.positions[params["entry_position"]]
        self.store.map_id = position.map_id
        self.base.relocalize(Pose(position.x_m, position.y_m, position.heading_rad))
        self._action_text = f"Switching map at '{position.name}'..."
        yield

    def _throw_error(self, params: dict) -> Iterator:
        raise ActionFailed(params["message"])
        yield


_ACTION_RUNNERS: dict[str, Callable[[MissionEngine, dict], Iterator]] = {
    "move": MissionEngine._move_to,
    "move_to_position": MissionEngine._move_to_coordinate,
    "relative_move": MissionEngine._relative_move,
    "docking": MissionEngine._docking,
    "charging": MissionEngine._charging,
    "wait": MissionEngine._wait,
    "set_plc_register": MissionEngine._set_plc_register,
    "wait_for_plc_register": MissionEngine._wait_for_plc_register,
    "adjust_localization": MissionEngine._adjust_localization,
    "switch_map": MissionEngine._switch_map,
    "throw_error": MissionEngine._throw_error,
}
