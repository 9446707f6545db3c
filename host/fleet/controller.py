"""The fleet controller: every robot of a cell driven to its target at once (or one after the
other, the reference's sequential mode), from calibrated cameras and the robots' odometry.

- Perception (a thread per camera, so cameras are searched in parallel: OpenCV lets go of the GIL):
  each new camera frame is searched around the robots' predicted positions (perception.py) and every
  robot seen becomes a fix, at the frame's capture time on the host's clock, of its track. The
  capture time is the frame's own stamp through its camera's clock (tracking.py): a ClockMapping
  of the frames' arrivals by default, or a ReferenceClock when the camera's clock is published apart.
- Tracking (tracking.py): fixes fused with odometry from telemetry; control runs on the track, so a
  missed frame or a camera dropout is ridden through; a track without fixes for max_fix_age_s
  holds its robot still until fixes return.
- Planning: optimal assignment of robots to targets (assignment.py) on path lengths around
  obstacles (path_planner.py); robots that are not moving are obstacles to the others' paths.
- Control at control_rate_hz at least, and at once when a frame has brought new fixes (so a
  frame's way to the commands it changes is not a wait for the next period): go-to-target towards
  the next waypoint (the fine approach at the target), then the barrier-certificate filter over all
  robots (collision_avoidance.py).
- A mission succeeds when its robot is inside the tolerance and stopped for settle_s; it fails on
  its timeout (the robot is stopped).
"""
from __future__ import annotations

import logging
import math
import select
import threading
import time
from dataclasses import dataclass, field, replace

import cv2

from floorloop.cells.description import CellDescription
from floorloop.host.drivers.errors import Timeout
from floorloop.host.drivers.robot import RobotDriver, RobotDriverError
from floorloop.host.fleet.assignment import assign_targets
from floorloop.host.fleet.collision_avoidance import AvoidanceSettings, RobotMotion
from floorloop.host.fleet.go_to_target import Command, GoToTargetGains, go_to_target
from floorloop.host.fleet.local_planners import make_local_planner
from floorloop.host.fleet.tracking import ClockMapping, Pose, RobotTrack, TrackGains
from floorloop.host.path_planner import Box, PathPlanner
from floorloop.host.vision.calibration import CameraCalibration
from floorloop.host.vision.camera_sources import CameraSource
from floorloop.host.vision.perception import CameraPerception
from floorloop.protocol.tables import Fault, ParamId

TELEMETRY_RATE_HZ = 50.0  # odometry for the tracks between camera frames
PERCEPTION_POLL_S = 0.001  # a perception thread's wait for its camera's next frame
PARKED_ROBOT_HALF_SIZE_M = 0.1  # a robot that is not moving, as an obstacle box for the planner
# Faults a mission cannot drive through: the robot refuses to move until a person acts.
BLOCKING_FAULTS = {Fault.ESTOP_LATCHED: "e-stop latched on the robot", Fault.LOW_BATTERY: "low battery"}

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FleetSettings:
    control_rate_hz: float = 50.0
    tolerance_m: float = 0.001
    settle_s: float = 0.25
    stopped_rad_s: float = 0.3       # both wheels below this: stopped
    waypoint_reached_m: float = 0.06  # an intermediate waypoint counts as passed this close
    mission_timeout_s: float = 60.0
    planner_clearance_m: float = 0.16
    gains: GoToTargetGains = GoToTargetGains(tolerance_m=0.001)
    avoidance: AvoidanceSettings = AvoidanceSettings()
    local_planner: str | None = None  # barrier, dwa, dwa_passing (local_planners.py); None: the cell's [fleet]
    tracking: TrackGains = TrackGains()
    record_period_s: float = 0.1     # estimates, commands and telemetry are recorded at this period


Goal = int | tuple[float, float]  # a target id of the cell, or a point (x_m, y_m)


@dataclass
class FleetMission:
    """One robot sent to one goal by the fleet controller, and how it went."""
    robot_id: int
    target_id: int | None  # None: a point that is not a target (a robot sent home)
    goal: tuple[float, float]
    waypoints: list[tuple[float, float]]
    started_s: float
    goal_heading_rad: float | None = None  # the heading to arrive at (a target's), None: any
    holding: bool = False  # the last tick found it at its goal (noise must not set it moving again)
    state: str = "driving"  # driving, settling, done, failed
    settling_since_s: float | None = None
    finished_s: float | None = None
    reason: str = ""

    @property
    def label(self) -> str:
        return f"target {self.target_id}" if self.target_id is not None else "(%.3f, %.3f)" % self.goal

    @property
    def time_to_target_s(self) -> float | None:
        return None if self.finished_s is None or self.state != "done" else self.finished_s - self.started_s


@dataclass
class TrackedRobot:
    """What the controller keeps of a robot: its track and the mapping of its telemetry's clock."""
    track: RobotTrack
    odometry_clock: ClockMapping = field(default_factory=ClockMapping)
    last_telemetry_s: float | None = None


def parked_robot_box(position) -> Box:
    """A robot that is not moving (its (x, y, ...)), as an obstacle box for the path planner."""
    x, y, half = position[0], position[1], PARKED_ROBOT_HALF_SIZE_M
    return Box(x - half, y - half, x + half, y + half)


def follow_route(waypoints: list[tuple[float, float]], pose, settings: FleetSettings,
                 goal_heading_rad: float | None = None, holding: bool = False) -> Command:
    """go_to_target's twist along a route from pose (x, y, heading): waypoints passed within
    waypoint_reached_m are dropped from the list; through the others without braking or the fine approach,
    to the last with them (holding: standing at it already)."""
    while len(waypoints) > 1 and math.dist(pose[:2], waypoints[0]) < settings.waypoint_reached_m:
        waypoints.pop(0)
    if len(waypoints) > 1:
        return go_to_target(*pose, *waypoints[0], replace(settings.gains, braking_per_s=1e3, approach_distance_m=0.0))
    return go_to_target(*pose, *waypoints[0], settings.gains, goal_heading_rad, holding)


class FleetController:
    def __init__(self, cell: CellDescription, source: CameraSource, drivers: dict[int, RobotDriver],
                 calibrations: dict[str, CameraCalibration], settings: FleetSettings = FleetSettings(),
                 recorder=None, camera_clocks: dict | None = None):
        """camera_clocks: camera name -> its clock (to_host(stamp_s, arrival_s)), e.g. a ReferenceClock;
        a camera not named gets a ClockMapping of its frames' arrivals."""
        self.cell = cell
        self.source = source
        self.drivers = drivers
        self.settings = settings
        self.recorder = recorder
        obstacles = [Box(o.x_min_m, o.y_min_m, o.x_max_m, o.y_max_m) for o in cell.obstacles]
        self.obstacles = obstacles
        self.planner = PathPlanner(cell.arena.length_m, cell.arena.width_m, obstacles, settings.planner_clearance_m)
        self.safety = make_local_planner(settings.local_planner or cell.laser.fleet.local_planner, cell.arena.length_m,
                                         cell.arena.width_m, obstacles, settings.avoidance)
        self.perception = {name: CameraPerception(calibration, frozenset(drivers), cell.plate_height_m,
                                                  cell.markers.dictionary)
                           for name, calibration in calibrations.items()}
        self.robots = {robot_id: TrackedRobot(RobotTrack(settings.tracking)) for robot_id in drivers}
        self.camera_clocks = {name: (camera_clocks or {}).get(name) or ClockMapping() for name in calibrations}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._abort = threading.Event()
        self._threads: list[threading.Thread] = []
        self._fresh_fixes = threading.Event()  # perception has put fixes in the tracks since the last tick
        self._idle_thread: threading.Thread | None = None
        self._poll_lock = threading.Lock()  # one thread polls the drivers at a time
        self._missions_running = 0
        self._last_record_s = -math.inf
        self._reboots_handled = {robot_id: 0 for robot_id in drivers}

    # ------------------------------------------------------------------------------ life cycle

    def start(self) -> None:
        """Connects every robot, raises their telemetry rate and starts perception."""
        for robot_id, driver in self.drivers.items():
            driver.connect()
            driver.set_param(ParamId.TELEMETRY_RATE_HZ, TELEMETRY_RATE_HZ)
        self._threads = [threading.Thread(target=self._perceive, args=(name,), name=f"perception-{name}", daemon=True)
                         for name in self.perception]
        for thread in self._threads:
            thread.start()
        self._idle_thread = threading.Thread(target=self._poll_while_idle, name="robots-idle", daemon=True)
        self._idle_thread.start()

    def abort(self) -> None:
        """Ends the running missions (failed, "aborted") at the next control tick; safe from any thread."""
        self._abort.set()

    def close(self) -> None:
        self._stop.set()
        if self._idle_thread is not None:
            self._idle_thread.join(timeout=5)
        for thread in self._threads:
            thread.join(timeout=5)

    def wait_for_fixes(self, timeout_s: float = 10.0) -> None:
        """Until every robot has been seen by a camera."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll_robots()
            if all(pose is not None for pose in self.poses().values()):
                return
            time.sleep(0.02)
        unseen = [i for i, pose in self.poses().items() if pose is None]
        raise Timeout(f"robots {unseen} not seen by any camera within {timeout_s} s")

    # ------------------------------------------------------------------------------ perception

    def _perceive(self, camera: str) -> None:
        # OpenCV's own worker threads would put detection outside this thread's CPU time, which is how
        # perception's share of a core is measured (PerceptionStats.busy_s); the cameras' threads run
        # in parallel instead.
        cv2.setNumThreads(1)
        seen = None
        while not self._stop.is_set():
            frame = self.source.latest().get(camera)
            if frame is None or frame.frame_id == seen:
                time.sleep(PERCEPTION_POLL_S)
                continue
            seen = frame.frame_id
            self._take_frame(frame, time.monotonic())

    def _take_frame(self, frame, arrival_s: float) -> None:
        capture_s = self.camera_clocks[frame.camera].to_host(frame.timestamp_s, arrival_s)
        predicted = {i: pose[:2] for i, pose in self.poses().items() if pose is not None}
        found = self.perception[frame.camera].robot_poses(frame, predicted)
        with self._lock:
            for robot_id, marker in found.items():
                # A rolling shutter exposed the marker's rows after or before the frame's middle row.
                marker_s = capture_s + float(frame.row_offset_s(marker.corners_px[:, 1].mean()))
                self.robots[robot_id].track.add_fix(marker_s, (marker.x_m, marker.y_m, marker.heading_rad))
        self._fixes_taken(frame, capture_s, arrival_s)
        if found:
            self._fresh_fixes.set()
        for robot_id, marker in found.items():
            self._record("estimate", robot_id=robot_id, x_m=marker.x_m, y_m=marker.y_m,
                         heading_rad=marker.heading_rad, source="camera", cameras=[frame.camera])

    def _fixes_taken(self, frame, capture_s: float, arrival_s: float) -> None:
        """A frame's fixes are in the tracks (capture_s: its capture time on the host's clock); for timing."""

    def poses(self) -> dict[int, Pose | None]:
        with self._lock:
            return {robot_id: state.track.pose() for robot_id, state in self.robots.items()}

    # ------------------------------------------------------------------------------ robots

    def _poll_while_idle(self) -> None:
        """Between missions the drivers are serviced all the same, so the link state, battery and round
        trip stay true at idle: each is polled as soon as a frame arrives (a round trip is then the
        protocol's, not a wait for the next tick), and at the control rate for the heartbeat; a recording
        gets their state (estimates, telemetry, link) at record_period_s, as during missions."""
        sockets = [s for s in (getattr(d.transport, "sock", None) for d in self.drivers.values()) if s is not None]
        period = 1.0 / self.settings.control_rate_hz
        while not self._stop.is_set():
            if self._missions_running or not sockets:
                time.sleep(period)
            else:
                select.select(sockets, [], [], period)
            if not self._missions_running:
                self.poll_robots()
                now = time.monotonic()
                if now - self._last_record_s >= self.settings.record_period_s:
                    self._last_record_s = now
                    self._record_state(self.poses())

    def poll_robots(self) -> None:
        """Telemetry into the tracks; after a robot's reboot, its telemetry rate again."""
        with self._poll_lock:
            self._poll_robots()

    def _poll_robots(self) -> None:
        for robot_id, driver in self.drivers.items():
            driver.poll(0.0)
            state = self.robots[robot_id]
            telemetry = driver.telemetry
            if telemetry is not None and driver.telemetry_time_s != state.last_telemetry_s:
                state.last_telemetry_s = driver.telemetry_time_s
                t_s = state.odometry_clock.to_host(telemetry.uptime_s, driver.telemetry_time_s)
                with self._lock:
                    state.track.add_odometry(t_s, (telemetry.pose_x_m, telemetry.pose_y_m, telemetry.heading_rad))
            if driver.reboots_seen != self._reboots_handled[robot_id]:
                self._reboots_handled[robot_id] = driver.reboots_seen
                self._event(f"robot {robot_id} rebooted", robot_id)
                try:
                    driver.set_param(ParamId.TELEMETRY_RATE_HZ, TELEMETRY_RATE_HZ, timeout_s=0.3)
                except RobotDriverError:
                    self._reboots_handled[robot_id] -= 1  # try again on the next poll

    def stopped(self, robot_id: int) -> bool:
        telemetry = self.drivers[robot_id].telemetry
        limit = self.settings.stopped_rad_s
        return (telemetry is not None and abs(telemetry.measured_left_rad_s) < limit
                and abs(telemetry.measured_right_rad_s) < limit)

    def stop_all(self) -> None:
        for driver in self.drivers.values():
            try:
                driver.stop()
            except RobotDriverError as error:
                self._event(f"stop: {error}", driver.robot_id, logging.WARNING)

    def estop_all(self) -> None:
        for driver in self.drivers.values():
            try:
                driver.estop()
            except RobotDriverError as error:
                self._event(f"estop: {error}", driver.robot_id, logging.ERROR)

    # ------------------------------------------------------------------------------ missions

    def assign(self, target_ids: list[int], robot_ids: list[int] | None = None,
               min_distance_m: float = 0.0) -> dict[int, int]:
        """robot -> target, minimising the summed path length; none to a target closer than min_distance_m."""
        robot_ids = list(self.drivers) if robot_ids is None else robot_ids
        poses = self.poses()
        robots = {i: poses[i][:2] for i in robot_ids if poses[i] is not None}
        return assign_targets(self.planner, robots, {t: self.cell.target_positions_m[t] for t in target_ids},
                              min_distance_m)

    def _plan(self, robot_id: int, goal: tuple[float, float], moving: set[int]) -> list[tuple[float, float]]:
        """Around obstacles and around the robots that are not moving."""
        poses = self.poses()
        parked = [parked_robot_box(p) for i, p in poses.items() if i not in moving and p is not None]
        planner = PathPlanner(self.cell.arena.length_m, self.cell.arena.width_m, self.obstacles + parked,
                              self.settings.planner_clearance_m)
        return planner.plan(poses[robot_id][:2], goal)

    def run(self, goals: dict[int, Goal]) -> list[FleetMission]:
        """Drives the robots to their goals at once; returns when every mission is done or failed."""
        now = time.monotonic()
        missions = []
        for robot_id, goal in goals.items():
            target_id, point = (goal, self.cell.target_positions_m[goal]) if isinstance(goal, int) else (None, tuple(goal))
            heading = self.cell.target(target_id).heading_rad if target_id is not None else None
            mission = FleetMission(robot_id, target_id, point, self._plan(robot_id, point, set(goals)), now, heading)
            missions.append(mission)
            self._event(f"robot {robot_id} to {mission.label}", robot_id, detail={"waypoints": mission.waypoints})
        period = 1.0 / self.settings.control_rate_hz
        self._abort.clear()
        self._missions_running += 1
        try:
            self._drive(missions, period)
        finally:
            self._missions_running -= 1
        return missions

    def _drive(self, missions: list[FleetMission], period: float) -> None:
        """Ticks when fresh fixes are in, and at the latest a period after the last tick."""
        while any(m.state in ("driving", "settling") for m in missions):
            if self._abort.is_set():
                for mission in missions:
                    if mission.state in ("driving", "settling"):
                        self._finish(mission, "failed", time.monotonic(), "aborted")
                break
            self._fresh_fixes.clear()  # fixes that come during the tick call the next one at once
            start = time.monotonic()
            self._tick(missions, start)
            self._fresh_fixes.wait(max(0.0, start + period - time.monotonic()))
        for mission in missions:
            self.drivers[mission.robot_id].set_twist(0.0, 0.0)

    def run_sequential(self, goals: dict[int, Goal]) -> list[FleetMission]:
        """The reference's mode: one robot at a time, in the order given."""
        missions = []
        for robot_id, goal in goals.items():
            if self._abort.is_set():
                break
            missions += self.run({robot_id: goal})
        return missions

    def _tick(self, missions: list[FleetMission], now: float) -> None:
        self.poll_robots()
        poses = self.poses()
        wanted: dict[int, RobotMotion] = {}
        for robot_id, pose in poses.items():
            if pose is not None:
                wanted[robot_id] = RobotMotion(*pose, driven=False)
        for mission in missions:
            if mission.state in ("driving", "settling"):
                command = self._mission_step(mission, poses[mission.robot_id], now)
                if command is not None:
                    wanted[mission.robot_id] = RobotMotion(*poses[mission.robot_id], *command)
        safe = self.safety.filter(wanted, now)
        record = now - self._last_record_s >= self.settings.record_period_s
        for mission in missions:
            if mission.state not in ("driving", "settling"):
                continue
            linear, angular = safe.get(mission.robot_id, (0.0, 0.0))
            self.drivers[mission.robot_id].set_twist(linear, angular)
            if record:
                self._record("command", robot_id=mission.robot_id, v_m_s=linear, omega_rad_s=angular)
        if record:
            self._last_record_s = now
            self._record_state(poses)

    def _mission_step(self, mission: FleetMission, pose: Pose | None, now: float) -> tuple[float, float] | None:
        """The twist this mission's robot wants; None to hold it still."""
        track = self.robots[mission.robot_id].track
        if now - mission.started_s > self.settings.mission_timeout_s:
            self._finish(mission, "failed", now, "timeout")
            return None
        telemetry = self.drivers[mission.robot_id].telemetry
        for fault, reason in BLOCKING_FAULTS.items():
            if telemetry is not None and telemetry.fault_flags & fault:
                self._finish(mission, "failed", now, reason)
                return None
        if pose is None or track.stale(now):
            return None
        command = follow_route(mission.waypoints, pose, self.settings, mission.goal_heading_rad, mission.holding)
        final = len(mission.waypoints) == 1
        if final:
            mission.holding = command.arrived
        if not command.arrived or not final:
            mission.state, mission.settling_since_s = "driving", None
            return command.linear_m_s, command.angular_rad_s
        if not self.stopped(mission.robot_id):
            return 0.0, 0.0
        if mission.state == "driving":
            mission.state, mission.settling_since_s = "settling", now
        elif now - mission.settling_since_s >= self.settings.settle_s:
            self._finish(mission, "done", now)
        return 0.0, 0.0

    def _finish(self, mission: FleetMission, state: str, now: float, reason: str = "") -> None:
        mission.state, mission.finished_s, mission.reason = state, now, reason
        self._event(f"robot {mission.robot_id} {state} at {mission.label}" + (f": {reason}" if reason else ""),
                    mission.robot_id, logging.INFO if state == "done" else logging.WARNING,
                    detail={"mission_end": state, "reason": reason})

    # ------------------------------------------------------------------------------ recording

    def _record(self, kind: str, **fields) -> None:
        if self.recorder is not None:
            self.recorder.record(kind, **fields)

    def _event(self, text: str, robot_id: int, level: int = logging.INFO, **fields) -> None:
        """An event, in the log and in the recording."""
        log.log(level, text)
        self._record("event", text=text, robot_id=robot_id, **fields)

    def _record_state(self, poses: dict[int, Pose | None]) -> None:
        for robot_id, pose in poses.items():
            if pose is not None:
                self._record("estimate", robot_id=robot_id, x_m=pose[0], y_m=pose[1], heading_rad=pose[2],
                             source="filter", cameras=[])
            driver = self.drivers[robot_id]
            if driver.telemetry is not None:
                t = driver.telemetry
                self._record("telemetry", robot_id=robot_id, battery_v=t.battery_v, left_rad_s=t.measured_left_rad_s,
                             right_rad_s=t.measured_right_rad_s, fault_flags=t.fault_flags)
            self._record("link", robot_id=robot_id, loss=driver.stats.ping_loss, rtt_s=driver.stats.last_rtt_s)
