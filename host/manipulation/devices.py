"""The mobile manipulator as the workflows use it: the cell file and the drivers (UR5e on ur_rtde, MiR
over REST, the 2F-85 over Modbus RTU, the stations over Modbus TCP), and the moves the tasks are
made of, in the arm's base frame, at the cell file's collaborative limits ([workpieces.arm]).

`connect_manipulator(cell, endpoints)` makes and connects the drivers at the emulator's endpoints (as
`floorloop sim` prints them) or at the cell file's addresses with the MiR's password from the secrets
file. The same attribute names as the operator interface's ManipulatorDevices (mir, ur, gripper,
stations), so the workflows run on either.

With `people` (a PeopleWatch on the MiR's scanners) the base drives round the people it tracks
(base_navigation.py), and the arm does not start a move while a person is within
human_stop_distance_m of its base: it waits (a message for the operator) up to reach_wait_s, then
refuses the move (PersonInReach); a person stepping within it stops a move under way (the UR's
asynchronous move, stopped to rest), which goes on once they have left.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import translate
from floorloop.host.drivers.gripper import RobotiqGripperDriver
from floorloop.host.drivers.mir import MirClient
from floorloop.host.drivers.station import ChargerDriver, JobStationDriver, connect_station
from floorloop.host.drivers.ur import UrDriver
from floorloop.host.geometry import pose_matrix
from floorloop.host.manipulation.base_navigation import HumanAwareBase
from floorloop.host.manipulation.cell_frames import arm_base_to_world, flange_pose, reach_problem, station_from_map
from floorloop.host.manipulation.people_watch import PeopleWatch

VACUUM_OUTPUT, VACUUM_SWITCH_INPUT = 0, 0  # the vacuum module's ejector valve and switch on the tool IO
SETTLE_S = 0.15
BATTERY_RESERVE_PERCENT = 5.0  # kept to drive to the charger from anywhere on the floor
REACH_WAIT_S = 60.0
REACH_POLL_S = 0.2

log = logging.getLogger(__name__)


class PersonInReach(RuntimeError):
    """A person stayed within the arm's stop distance for the whole wait: the arm did not move."""


@dataclass
class Manipulator:
    cell: CellDescription
    ur: UrDriver
    mir: MirClient
    gripper: RobotiqGripperDriver
    stations: dict[str, JobStationDriver | ChargerDriver] = field(default_factory=dict)
    station_frames: dict[str, np.ndarray] = field(default_factory=dict)  # station -> arm base, as last localised
    people: PeopleWatch | None = None
    on_message: Callable[[str], None] = field(default=log.warning)  # for the operator: why the cell waits
    reach_wait_s: float = REACH_WAIT_S
    reach_waits: int = 0  # moves that waited for a person to leave the arm's reach
    reach_stops: int = 0  # moves stopped under way for a person stepping within it
    _navigator: HumanAwareBase | None = field(default=None, repr=False)

    @property
    def limits(self):
        return self.cell.workpieces.arm

    def close(self) -> None:
        for driver in (self.ur, self.mir, self.gripper, *self.stations.values(), *([self.people] if self.people else [])):
            try:
                driver.close()
            except Exception:  # closing what may already be gone
                pass

    # ----------------------------------------------------------------------------- state
    def sim_time_s(self) -> float:
        """The controller's clock (the emulated cell's sim clock): what durations are measured on."""
        return self.ur.status().controller_time_s

    def mir_pose(self) -> tuple[float, float, float]:
        return self.mir.status().pose

    def battery_problem(self, job_s: float = 0.0) -> str | None:
        """Why the battery cannot carry a job of about job_s and keep the reserve to reach the charger, or
        None. The MiR reports its time remaining at the present draw; the share above the reserve must
        cover the job."""
        s = self.mir.status()
        if s.battery_percent < BATTERY_RESERVE_PERCENT:
            return (f"the battery is at {s.battery_percent:.1f} %: under the {BATTERY_RESERVE_PERCENT:.0f} % "
                    f"kept to reach the charger")
        above_reserve_s = s.battery_time_remaining_s * (1.0 - BATTERY_RESERVE_PERCENT / s.battery_percent)
        if job_s > above_reserve_s:
            return (f"the battery ({s.battery_percent:.1f} %, {s.battery_time_remaining_s / 60:.0f} min at the present "
                    f"draw) cannot finish a job of about {job_s / 60:.0f} min and keep "
                    f"{BATTERY_RESERVE_PERCENT:.0f} % to reach the charger")
        return None

    def vacuum_holds(self) -> bool:
        return self.ur.status().tool_inputs[VACUUM_SWITCH_INPUT]

    def locate(self, station: str) -> np.ndarray:
        """The station's frame in the arm's base frame, from the MiR's localisation and the cell file."""
        frame = station_from_map(self.cell, station, self.mir_pose())
        self.station_frames[station] = frame
        return frame

    # ----------------------------------------------------------------------------- the base
    @property
    def navigator(self) -> HumanAwareBase | None:
        if self._navigator is None and self.people is not None:
            self._navigator = HumanAwareBase(self.mir, self.people, self.cell, self.on_message)
        return self._navigator

    def drive_to(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """The base to a pose on the map: round the people the scanners track, when watched."""
        if self.navigator is None:
            self.mir.move_to_coordinate(x_m, y_m, heading_rad)
        else:
            self.navigator.drive(x_m, y_m, heading_rad)

    def _arm_on_floor(self) -> tuple[float, float]:
        arm = arm_base_to_world(self.cell, self.mir_pose())[:2, 3]
        return float(arm[0]), float(arm[1])

    def person_in_reach(self, arm: tuple[float, float] | None = None) -> tuple[float, object] | None:
        """(distance, track) of the nearest person within the stop distance of the arm's base (on the
        floor at arm, else where the base stands now), or None."""
        if self.people is None:
            return None
        distance, person = self.people.nearest(*(arm or self._arm_on_floor()))
        return (distance, person) if distance < self.limits.human_stop_distance_m else None

    def wait_for_clear_reach(self, arm: tuple[float, float] | None = None) -> None:
        """Returns when no person is within the stop distance; PersonInReach after reach_wait_s."""
        near = self.person_in_reach(arm)
        if near is None:
            return
        self.reach_waits += 1
        self.on_message(f"the arm waits: a person {near[0]:.2f} m from its base (it moves only with none within "
                        f"{self.limits.human_stop_distance_m} m), for up to {self.reach_wait_s:.0f} s")
        deadline = time.monotonic() + self.reach_wait_s
        while near is not None:
            if time.monotonic() > deadline:
                raise PersonInReach(f"a person {near[0]:.2f} m from the arm's base for {self.reach_wait_s:.0f} s "
                                    f"(the stop distance is {self.limits.human_stop_distance_m} m): the arm did not move")
            time.sleep(REACH_POLL_S)
            near = self.person_in_reach(arm)
        self.on_message("the arm's reach is clear: it moves on")

    def _guarded(self, move: Callable[[Callable[[], bool] | None], bool]) -> None:
        """Runs move(until) (a UrDriver move) so that the arm does not move while a person is within its
        reach: it starts once none is, stops (decelerated to rest) when one steps in, and goes on to
        the same target once they have left."""
        if self.people is None:
            move(None)
            return
        arm = self._arm_on_floor()  # the base stands while the arm moves
        self.wait_for_clear_reach(arm)
        while not move(lambda: self.person_in_reach(arm) is not None):
            self.reach_stops += 1
            self.on_message("the arm stopped: a person stepped within its reach")
            self.wait_for_clear_reach(arm)

    # ----------------------------------------------------------------------------- moves
    def move_tool(self, tool_in_arm: np.ndarray, fine: bool = False, what: str = "the target") -> None:
        problem = reach_problem(self.cell, tool_in_arm, what)
        if problem:
            raise ValueError(problem)
        speed = self.limits.fine_speed_m_s if fine else self.limits.tcp_speed_m_s
        pose = flange_pose(self.cell, tool_in_arm)
        self._guarded(lambda until: self.ur.move_linear(pose, speed, self.limits.tcp_acceleration_m_s2, until))

    def move_above(self, tool_in_arm: np.ndarray, height_m: float, fine: bool = False, what: str = "") -> None:
        """A transfer to height_m above tool_in_arm, within the arm's reach."""
        target = tool_in_arm @ translate(0, 0, -height_m)
        problem = reach_problem(self.cell, target, what or "above the target")
        if problem:
            raise ValueError(problem)
        self.transfer(target)

    def transfer(self, tool_in_arm: np.ndarray) -> None:
        """In joint space (the controller's IK nearest the joints now), so no singularity lies on the way,
        as a straight line from one side of the base to the other would cross."""
        pose = flange_pose(self.cell, tool_in_arm)
        self._guarded(lambda until: self.ur.move_joints_to_pose(pose, self.limits.joint_speed_rad_s,
                                                                self.limits.joint_acceleration_rad_s2, until))

    def tool_now(self) -> np.ndarray:
        """The fingertip's frame in the arm's base frame, from the controller."""
        return pose_matrix(self.ur.status().tcp_pose) @ translate(0, 0, self.cell.workpieces.fingertip_z_m)

    def lift(self, height_m: float, fine: bool = False) -> None:
        self.move_tool(self.tool_now() @ translate(0, 0, -height_m), fine, "straight up")

    def back_off(self, distance_m: float = 0.06, up_m: float = 0.03) -> None:
        """Straight towards the arm's base (level) and up, keeping the tool's orientation."""
        tool = self.tool_now()
        towards = -tool[:2, 3] / max(np.linalg.norm(tool[:2, 3]), 1e-6)
        target = translate(towards[0] * distance_m, towards[1] * distance_m, up_m) @ tool
        self.move_tool(target, True, "backing off")

    def approach_from_base(self, tool_in_arm: np.ndarray, distance_m: float = 0.06, up_m: float = 0.03,
                           what: str = "") -> None:
        """To tool_in_arm from a point distance_m nearer the arm's base and up_m higher (a target near the
        edge of the reach, where the way in from above is out of it)."""
        towards = -tool_in_arm[:2, 3] / max(np.linalg.norm(tool_in_arm[:2, 3]), 1e-6)
        start = translate(towards[0] * distance_m, towards[1] * distance_m, up_m) @ tool_in_arm
        self.move_above(start, 0.0, what=f"before {what}")
        self.move_tool(tool_in_arm, True, what)

    def retreat_safely(self) -> None:
        """Up if the arm can, then folded: the abort's way out (reach limits near a station's far side)."""
        try:
            self.lift(0.05, fine=True)
        except ValueError:
            self.back_off()
        self.to_ready()

    def vacuum(self, on: bool) -> None:
        self.ur.set_tool_output(VACUUM_OUTPUT, on)

    def ready_pose(self) -> list[float]:
        """Joints of the arm folded over the base, tool down: the safe pose."""
        # the forearm raised: the fingertip 0.4 m ahead and 0.4 m over the arm's base, clear of a station's
        # top when the base is parked 20 cm from it
        return [math.pi, -math.radians(100), math.radians(90), -math.radians(80), -math.radians(90), 0.0]

    def to_ready(self) -> None:
        self._guarded(lambda until: self.ur.move_joints(self.ready_pose(), self.limits.joint_speed_rad_s,
                                                        self.limits.joint_acceleration_rad_s2, until))


def connect_manipulator(cell: CellDescription, endpoints: dict | None = None, mir_password: str | None = None) -> Manipulator:
    """Drivers at the emulator's endpoints (its manipulator section), or at the cell file's addresses."""
    if endpoints is not None:
        ur_host, rest, user, password = (endpoints["ur_host"], endpoints["mir_rest"], endpoints["mir_user"],
                                         endpoints["mir_password"])
        serial, stations = endpoints["gripper_serial"], dict(endpoints["stations"])
    else:
        ur_host, rest = cell.ur.host, cell.mir.rest_url
        user, password = cell.mir.user, mir_password
        serial = cell.gripper.serial_link
        stations = {s.name: s.modbus for s in cell.stations}
    ur = UrDriver(ur_host)
    ur.connect()
    mir = MirClient(rest, user, password)
    gripper = RobotiqGripperDriver(serial, cell.gripper.slave_id)
    gripper.connect()
    drivers = {}
    for name, address in stations.items():
        host, _, port = address.rpartition(":")
        drivers[name] = connect_station(host, int(port))
    return Manipulator(cell, ur, mir, gripper, drivers)
