"""Plug-in charging, the reference's way: drive to the charging station and park 20 cm from its long
side, localise it, take the charging plug from its holder, insert it into the socket (the station's
contacts say it is in), let go, charge (the station's current and the MiR's battery say it does),
then unplug and put the plug back.

Each step checks its result on a device: the gripper's object detection, the station's contacts and
current, the MiR's battery and pose, the arm's safety state. A jam at the socket (the arm's protective
stop) is retried once after the stop is cleared and the station localised again, with the plug still
in the gripper; anything else aborts safely: the arm stops, the plug goes back to its holder if the
gripper has it, the arm folds up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from floorloop.cells.sensor_specs import tool_down, translate
from floorloop.host.drivers.station import ChargerDriver
from floorloop.host.manipulation.cell_frames import place, reach_problem, station_from_map, working_pose
from floorloop.host.manipulation.detection import human_distance_m
from floorloop.host.manipulation.devices import Manipulator
from floorloop.host.manipulation.workflow import Step, wait_until


def detect_step(workflow, station: str, name: str) -> Step:
    """The station found by the ToF camera's cloud where the map has it, and no human within the arm's
    stop distance (a retry looks again: a person walking off clears it)."""
    def action() -> None:
        workflow.detected[station] = workflow.detect(station)

    def check() -> str | None:
        found, humans = workflow.detected[station]
        if found is None:
            return f"{station} not detected where the map has it"
        near = human_distance_m(humans, workflow.m.cell)
        if near < workflow.m.limits.human_stop_distance_m:
            return f"a human {near:.2f} m from the arm (it moves only with none within " \
                   f"{workflow.m.limits.human_stop_distance_m} m)"
        return None
    def recover() -> None:
        status = workflow.m.ur.status()
        if status.protective_stopped or not status.program_running:
            workflow.m.ur.clear_errors()
        wait_until(lambda: False, 2.0)  # a person walking by: look again a little later
    return Step(name, action, check=check, retries=2, recover=recover)


@dataclass
class ChargingOptions:
    station: str = "charger"
    park_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # added to the parking pose (trials of parking noise)
    charge_s: float = 5.0  # how long to charge before unplugging (a trial); None-like 0: leave it in
    unplug: bool = True


class Charging:
    name = "charging"
    title = "Plug-in charging"

    def __init__(self, m: Manipulator, options: ChargingOptions = ChargingOptions(), localise=None, detect=None):
        """localise(station) -> station frame in the arm base: by its chessboard
        (host/manipulation/localise.py); None: from the MiR's localisation and the cell file."""
        self.m, self.options = m, options
        self.localise = localise or m.locate
        # detect(station) -> (the station's detection or None, humans seen): issue 15's point-cloud detector
        # (host/manipulation/detection.py); None: no detection step
        self.detect = detect
        self.detected = {}
        self.park = working_pose(m.cell, options.station) if self._charger_known() else None

    # ----------------------------------------------------------------------------- frames
    def _charger_known(self) -> bool:
        return any(s.name == self.options.station and s.kind == "charger" for s in self.m.cell.stations) and \
            any(b.station == self.options.station for b in self.m.cell.station_bodies)

    def _station(self) -> np.ndarray:
        return self.m.station_frames[self.options.station]

    def holder(self, station: np.ndarray | None = None) -> np.ndarray:
        return tool_down(place(self._station() if station is None else station, self.m.cell.workpieces.plug.holder))

    def mouth(self, station: np.ndarray | None = None, depth_m: float = 0.0) -> np.ndarray:
        plug = self.m.cell.workpieces.plug
        socket = place(self._station() if station is None else station, plug.socket)
        return tool_down(socket @ translate(0, 0, plug.grasp_to_tip_m - depth_m))

    @property
    def charger(self) -> ChargerDriver:
        return self.m.stations[self.options.station]

    # ----------------------------------------------------------------------------- checks
    def refuse(self) -> str | None:
        """Why this cannot start (before anything moves), or None."""
        m, name = self.m, self.options.station
        if not self._charger_known():
            return f"the cell has no charging station {name!r} with a body ([[station]] and [[station_body]])"
        if not isinstance(m.stations.get(name), ChargerDriver):
            return f"station {name!r} does not answer as a charging station"
        if not m.gripper.status().activated:
            return "the gripper is not activated"
        problem = m.battery_problem()
        if problem:
            return problem
        x, y, heading = self.park
        planned = station_from_map(m.cell, name, (x, y, heading))
        for what, tool in (("the plug holder", self.holder(planned)), ("the socket", self.mouth(planned))):
            problem = reach_problem(m.cell, tool, what)
            if problem:
                return f"from the working position: {problem}"
        return None

    def _holding(self) -> str | None:
        return None if self.m.gripper.status().object_detected else "the gripper holds nothing"

    def _contacts(self) -> str | None:
        return None if self.charger.status().robot_on_contacts else "the station's contacts are open: the plug is not in"

    # ----------------------------------------------------------------------------- steps
    def steps(self) -> list[Step]:
        m, plug = self.m, self.m.cell.workpieces.plug
        return [
            Step("check the cell", lambda: None, preconditions=[self.refuse]),
            Step("drive to the charger", self._drive, check=self._parked),
            Step("arm to its ready pose", m.to_ready, check=lambda: None if m.ur.status().ready else "arm not ready"),
            *([] if self.detect is None else [detect_step(self, self.options.station, "detect the charger")]),
            Step("localise the charger", lambda: self.localise(self.options.station),
                 check=lambda: None if self.options.station in m.station_frames else "not localised", retries=1),
            Step("open the gripper", lambda: m.gripper.release(),
                 check=lambda: None if not m.gripper.status().object_detected else "still holding"),
            Step("grasp the plug", self._grasp_plug, check=self._holding),
            Step("carry the plug to the socket", self._to_socket, check=self._holding),
            Step("insert the plug", lambda: m.move_tool(self.mouth(depth_m=plug.insertion_depth_m), fine=True,
                                                        what="the socket"),
                 check=self._contacts, retries=1, recover=self._after_jam),
            Step("let go of the plug", self._let_go, check=self._contacts),
            Step("charge", self._charge, check=self._charging),
            *([] if not self.options.unplug else [
                Step("unplug", self._unplug, check=lambda: None if not self.charger.status().robot_on_contacts
                     else "the contacts are still closed"),
                Step("put the plug back", self._plug_back,
                     check=lambda: None if not m.gripper.status().object_detected else "the plug is still in the gripper"),
                Step("arm to its ready pose ", m.to_ready, check=lambda: None if m.ur.status().ready else "arm not ready")]),
        ]

    def _drive(self) -> None:
        x, y, heading = self.park
        dx, dy, dheading = self.options.park_offset
        self.m.drive_to(x + dx, y + dy, heading + dheading)

    def _parked(self) -> str | None:
        x, y, _ = self.m.mir_pose()
        off = float(np.hypot(x - self.park[0], y - self.park[1]))
        return None if off < 0.1 else f"the base is {off:.2f} m from the working position"

    def _grasp_plug(self) -> None:
        self.m.move_above(self.holder(), 0.06, what="above the plug")
        self.m.move_tool(self.holder(), fine=True, what="the plug")
        self.m.gripper.grip()

    def _to_socket(self) -> None:
        self.m.lift(0.06)
        self.m.move_above(self.mouth(), 0.03, what="above the socket")

    def _after_jam(self) -> None:
        self.m.ur.clear_errors()
        self.m.lift(0.03, fine=True)
        self.localise(self.options.station)
        self.m.move_above(self.mouth(), 0.03, fine=True, what="above the socket")

    def _let_go(self) -> None:
        self.m.gripper.release()
        self.m.lift(0.05)

    def _charge(self) -> None:
        self.charger.enable(True)
        before = self.m.mir.status().battery_percent
        self._battery_before = before
        wait_until(lambda: self.charger.status().charging, 10.0)
        wait_until(lambda: self.m.mir.status().battery_percent > before, max(self.options.charge_s, 15.0), 0.25)

    def _charging(self) -> str | None:
        status = self.charger.status()
        if not status.charging or status.current_a <= 0:
            return f"the station does not charge ({status.state.name})"
        if self.m.mir.status().battery_percent <= self._battery_before:
            return "the MiR's battery does not rise"
        return None

    def _unplug(self) -> None:
        plug = self.m.cell.workpieces.plug
        self.charger.enable(False)
        seated = self.mouth(depth_m=plug.insertion_depth_m)
        self.m.move_above(seated, 0.05, what="above the plug")
        self.m.move_tool(seated, fine=True, what="the plug")
        self.m.gripper.grip()
        self.m.move_above(seated, plug.insertion_depth_m + 0.01, fine=True, what="out of the socket")

    def _plug_back(self) -> None:
        self.m.move_above(self.holder(), 0.06, what="above the holder")
        self.m.move_tool(self.holder(), fine=True, what="the holder")
        self.m.gripper.release()
        self.m.lift(0.06)

    def abort(self) -> None:
        """The arm stopped and cleared, the plug back in its holder if the gripper has it, the arm folded."""
        m = self.m
        m.ur.stop()
        status = m.ur.status()
        if status.protective_stopped or not status.program_running:
            m.ur.clear_errors()
        if m.gripper.status().object_detected and self.options.station in m.station_frames:
            if self.charger.status().robot_on_contacts:
                self.charger.enable(False)
            try:
                m.lift(0.04, fine=True)
            except ValueError:
                m.back_off()
            self._plug_back()
        m.to_ready()
