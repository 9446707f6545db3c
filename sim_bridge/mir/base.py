"""The MiR100-like base in the world: its map, its path follower (on path_planning.py's plans), localisation and battery,
and its safety scanners' fields (safety_fields.py): slower in the warning field, a protective stop in the protective
field, and a re-plan around what keeps it stopped.

Everything is SI (m, rad, s, W); the REST and Modbus servers convert to the robot's degrees and
percent at their interface. step(dt_s) is deterministic: the same calls give the same poses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from floorloop.cells.description import MirMapSpec, Obstacle
from floorloop.sim_bridge.geometry import Pose, advance, wrap_angle
from floorloop.sim_bridge.mir.errors import OutOfRange
from floorloop.sim_bridge.mir.path_planning import OccupancyGrid, plan_path
from floorloop.sim_bridge.mir.safety_fields import PROTECTIVE, SafetyFields

# Position type ids as MiR numbers them (GET /position_types).
ROBOT_POSITION = 0
CHARGING_STATION = 20
CHARGING_STATION_ENTRY = 21
CONTACT_REACH_M = 0.05  # how far the base may roll on a charger before its contacts separate
BACKOFF_M = 0.4  # reversed when planning around what holds it twice did not get it going (two bases nose to nose)
BACKOFF_SPEED_M_S = 0.15


@dataclass(frozen=True)
class NamedPosition:
    """A position on the map. An entry position names its parent (the charger it leads to)."""
    name: str
    x_m: float
    y_m: float
    heading_rad: float
    type_id: int = ROBOT_POSITION
    parent: str | None = None


@dataclass(frozen=True)
class MirMap:
    """The floor (x from 0 to width, y from 0 to height), its box obstacles and named positions."""
    name: str
    width_m: float
    height_m: float
    obstacles: tuple[Obstacle, ...] = ()
    positions: tuple[NamedPosition, ...] = ()
    resolution_m: float = 0.1

    def require_on_map(self, x_m: float, y_m: float) -> None:
        """OutOfRange unless (x, y) lies on the floor, as the robot refuses a position off its map."""
        if not (0.0 <= x_m <= self.width_m and 0.0 <= y_m <= self.height_m):
            raise OutOfRange(f"The position ({x_m:g}, {y_m:g}) is outside the map '{self.name}' "
                             f"(x 0 to {self.width_m:g} m, y 0 to {self.height_m:g} m)")

    def position(self, name: str) -> NamedPosition:
        for p in self.positions:
            if p.name == name:
                return p
        raise KeyError(f"no position named {name!r} on map {self.name!r}")


POSITION_TYPE_NAMES = {"robot_position": ROBOT_POSITION, "charger": CHARGING_STATION, "charger_entry": CHARGING_STATION_ENTRY}


def map_from_spec(spec: MirMapSpec) -> MirMap:
    """The base's map from the cell file's [mir.map] (which the cell loader has checked)."""
    positions = tuple(NamedPosition(p.name, p.x_m, p.y_m, p.heading_rad, POSITION_TYPE_NAMES[p.type], p.parent)
                      for p in spec.positions)
    return MirMap(spec.name, spec.width_m, spec.height_m, spec.obstacles, positions, spec.resolution_m)


def default_map() -> MirMap:
    """A 12 m x 8 m shop floor with two machine blocks, two stations and a charger in a corner."""
    return MirMap(
        name="Level 1", width_m=12.0, height_m=8.0,
        obstacles=(Obstacle("press", 4.0, 5.0, 1.5, 5.5), Obstacle("rack", 7.5, 8.5, 3.0, 8.0)),
        positions=(
            NamedPosition("Home", 2.0, 2.0, 0.0),
            NamedPosition("Station_A", 10.0, 2.0, 0.0),
            NamedPosition("Station_B", 10.0, 6.5, math.pi / 2),
            NamedPosition("Charger_1", 1.0, 7.45, math.pi / 2, CHARGING_STATION),
            NamedPosition("Charger_1_entry", 1.0, 6.4, math.pi / 2, CHARGING_STATION_ENTRY, parent="Charger_1"),
        ))


@dataclass(frozen=True)
class BaseLimits:
    """MiR100: 890 x 580 mm, 1.5 m/s top speed (it cruises slower under missions)."""
    width_m: float = 0.58
    length_m: float = 0.89
    cruise_speed_m_s: float = 1.0
    docking_speed_m_s: float = 0.15
    max_angular_rad_s: float = 1.0
    linear_accel_m_s2: float = 0.6
    angular_accel_rad_s2: float = 1.5
    inflation_m: float = 0.35  # inscribed radius (0.29 m) plus a margin the planner keeps from obstacles


@dataclass(frozen=True)
class BatteryModel:
    """24 V 40 Ah pack. Idle draw gives the ~960 s per percent a real idle MiR100 reports."""
    capacity_wh: float = 960.0
    idle_power_w: float = 36.0
    drive_power_w_per_m_s: float = 90.0
    turn_power_w_per_rad_s: float = 20.0
    charge_power_w: float = 630.0  # 26.4 A charger current at ~24 V
    taper_from_percent: float = 90.0  # constant-voltage phase: current falls towards full


class NavState:
    IDLE = "idle"
    MOVING = "moving"
    ARRIVED = "arrived"
    BLOCKED = "blocked"      # something lies on the planned path ahead; the base has stopped
    NO_PATH = "no_path"      # the goal is off the map, inside an obstacle or walled in


def _distance_to_box(x_m: float, y_m: float, box: Obstacle) -> float:
    return math.hypot(max(box.x_min_m - x_m, 0.0, x_m - box.x_max_m), max(box.y_min_m - y_m, 0.0, y_m - box.y_max_m))


@dataclass
class _Goal:
    x_m: float
    y_m: float
    heading_rad: float | None
    tolerance_m: float
    speed_m_s: float
    waypoints: list[tuple[float, float]] = field(default_factory=list)
    dock: NamedPosition | None = None  # the straight last leg onto a charger, not planned
    passed: tuple[float, float] = (0.0, 0.0)  # where the current leg of the plan starts


class MirBase:
    """Ground-truth pose and the base's belief of it, its navigation and its battery.

    The base drives by its estimate (what it reports); pose() is where it really is. They agree
    until a localisation fault shifts the estimate, and a relocalisation sets the estimate anew.
    """

    def __init__(self, floor: MirMap, start: Pose, battery_percent: float = 80.0,
                 limits: BaseLimits = BaseLimits(), battery: BatteryModel = BatteryModel()):
        self.map = floor
        self.limits = limits
        self.battery_model = battery
        self.truth = Pose(start.x_m, start.y_m, start.heading_rad)
        self.linear_m_s = 0.0
        self.angular_rad_s = 0.0
        self.moved_m = 0.0
        self.energy_wh = battery.capacity_wh * battery_percent / 100.0
        self.plug_charge_w = 0.0  # through a charging plug in a station's socket (the world sets it)
        self.power_w = battery.idle_power_w
        self.localized = True
        self._offset = Pose(0.0, 0.0, 0.0)  # estimate = offset applied to truth (a rigid transform)
        self.extra_obstacles: list[Obstacle] = []
        self._rebuild_grid()
        self.nav_state = NavState.IDLE
        self._goal: _Goal | None = None
        self._docked_at: NamedPosition | None = None
        self.hold = False  # paused, e-stopped or in error: the base brakes and keeps its goal
        self.safety: SafetyFields | None = None  # its scanners' fields (None: no safety system modelled)
        self.replans = 0  # around obstacles that kept it in a protective stop
        self.backoffs = 0  # times it backed away from what held it (a re-plan did not get it going)
        self._backoff_m = 0.0  # still to reverse
        self._held_replans = 0  # re-plans since it last drove forwards

    # --- localisation -------------------------------------------------------------------------
    def estimate(self) -> Pose:
        o, t = self._offset, self.truth
        c, s = math.cos(o.heading_rad), math.sin(o.heading_rad)
        return Pose(o.x_m + c * t.x_m - s * t.y_m, o.y_m + s * t.x_m + c * t.y_m, wrap_angle(t.heading_rad + o.heading_rad))

    def relocalize(self, estimate: Pose) -> None:
        """Sets the base's belief to estimate (what PUT /status position does)."""
        t = self.truth
        dth = wrap_angle(estimate.heading_rad - t.heading_rad)
        c, s = math.cos(dth), math.sin(dth)
        self._offset = Pose(estimate.x_m - (c * t.x_m - s * t.y_m), estimate.y_m - (s * t.x_m + c * t.y_m), dth)
        self.localized = True

    def lose_localization(self, shift_m: float = 0.8, turn_rad: float = 0.3) -> None:
        """AMCL loses the scan match: the estimate jumps and the base refuses to drive."""
        self.relocalize(Pose(self.estimate().x_m + shift_m, self.estimate().y_m, self.estimate().heading_rad + turn_rad))
        self.localized = False
        self.cancel()

    # --- battery ------------------------------------------------------------------------------
    @property
    def battery_percent(self) -> float:
        return 100.0 * self.energy_wh / self.battery_model.capacity_wh

    def battery_time_remaining_s(self) -> float:
        draw = max(self.power_w, self.battery_model.idle_power_w)
        return 3600.0 * self.energy_wh / draw

    # --- obstacles appearing on the floor -----------------------------------------------------
    def add_obstacle(self, box: Obstacle) -> None:
        self.extra_obstacles.append(box)
        self._rebuild_grid()

    def clear_obstacles(self) -> None:
        self.extra_obstacles.clear()
        self._rebuild_grid()

    def _rebuild_grid(self) -> None:
        self.grid = self._grid()

    def _grid(self, more: list[Obstacle] = ()) -> OccupancyGrid:
        """The map's obstacles, the added ones and more, each grown by inflation_m."""
        return OccupancyGrid(self.map.width_m, self.map.height_m, self.map.resolution_m,
                             [*self.map.obstacles, *self.extra_obstacles, *more], self.limits.inflation_m)

    # --- navigation ---------------------------------------------------------------------------
    def navigate_to(self, x_m: float, y_m: float, heading_rad: float | None, tolerance_m: float = 0.05) -> bool:
        """Plans around obstacles and starts driving. False (and NO_PATH) if there is no way."""
        here = self.estimate()
        if not self.localized:
            self.nav_state = NavState.NO_PATH
            return False
        waypoints = plan_path(self.grid, (here.x_m, here.y_m), (x_m, y_m))
        if waypoints is None:
            self._goal = None
            self.nav_state = NavState.NO_PATH
            return False
        self._goal = _Goal(x_m, y_m, heading_rad, tolerance_m, self.limits.cruise_speed_m_s, waypoints, passed=(here.x_m, here.y_m))
        self.nav_state = NavState.MOVING
        return True

    def dock_to(self, position: NamedPosition) -> None:
        """The last straight, slow leg onto a charger or marker (inside the planner's inflation)."""
        self._goal = _Goal(position.x_m, position.y_m, position.heading_rad, 0.02, self.limits.docking_speed_m_s,
                           [(position.x_m, position.y_m)], dock=position)
        self.nav_state = NavState.MOVING

    def cancel(self) -> None:
        self._goal = None
        self.nav_state = NavState.IDLE

    def distance_to_goal_m(self) -> float:
        if self._goal is None:
            return 0.0
        here = self.estimate()
        points = [(here.x_m, here.y_m)] + self._goal.waypoints
        return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(points, points[1:]))

    def docked_at(self) -> str | None:
        """The charger whose contacts the base sits on, or None."""
        return None if self._docked_at is None else self._docked_at.name

    def _path_ahead_blocked(self, lookahead_m: float = 1.5) -> bool:
        """Whether an obstacle that was not there when the path was planned lies on its next metres.

        The plan keeps inflation_m from everything it knew (less a grid cell of rounding); an
        obstacle closer to the planned line than that was not known, so the base is blocked."""
        if self._goal is None or self._goal.dock is not None or not self.extra_obstacles:
            return False
        points = [self._goal.passed] + self._goal.waypoints
        clearance = self.limits.inflation_m - self.map.resolution_m
        travelled = 0.0
        for a, b in zip(points, points[1:]):
            length = math.hypot(b[0] - a[0], b[1] - a[1])
            for i in range(int(length / 0.02) + 1):
                t = min(1.0, i * 0.02 / length) if length else 1.0
                x, y = a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t
                if any(_distance_to_box(x, y, box) < clearance for box in self.extra_obstacles):
                    return True
            travelled += length
            if travelled >= lookahead_m:
                break
        return False

    def _command(self, dt_s: float) -> tuple[float, float]:
        """The twist the follower wants now (before acceleration limits)."""
        goal, lim = self._goal, self.limits
        here = self.estimate()
        while len(goal.waypoints) > 1 and math.hypot(goal.waypoints[0][0] - here.x_m, goal.waypoints[0][1] - here.y_m) < 0.15:
            goal.passed = goal.waypoints.pop(0)
        tx, ty = goal.waypoints[0]
        distance = math.hypot(tx - here.x_m, ty - here.y_m)
        if len(goal.waypoints) == 1 and distance < goal.tolerance_m:
            if goal.heading_rad is None:
                return 0.0, 0.0
            error = wrap_angle(goal.heading_rad - here.heading_rad)
            return 0.0, max(-lim.max_angular_rad_s, min(lim.max_angular_rad_s, 2.0 * error))
        error = wrap_angle(math.atan2(ty - here.y_m, tx - here.x_m) - here.heading_rad)
        angular = max(-lim.max_angular_rad_s, min(lim.max_angular_rad_s, 2.5 * error))
        if abs(error) > 0.5:
            return 0.0, angular  # turn on the spot towards the next leg
        to_go = self.distance_to_goal_m()
        braking = math.sqrt(2.0 * lim.linear_accel_m_s2 * to_go)
        linear = max(0.03, min(goal.speed_m_s, braking)) * math.cos(error)
        return linear, angular

    def _arrived(self) -> bool:
        goal = self._goal
        here = self.estimate()
        if len(goal.waypoints) != 1:
            return False
        if math.hypot(goal.x_m - here.x_m, goal.y_m - here.y_m) >= goal.tolerance_m:
            return False
        return goal.heading_rad is None or abs(wrap_angle(goal.heading_rad - here.heading_rad)) < 0.01

    def _safety_cap(self, dt_s: float, want_linear: float, want_angular: float) -> float | None:
        """The fields' speed cap now (None: free; 0: protective stop), and the re-plan around what keeps
        the base stopped longer than replan_after_s."""
        if self.safety is None or not self.safety.spec.enabled:
            return None
        cap = self.safety.update(dt_s, self.truth, self.linear_m_s, want_linear, self._goal.speed_m_s, want_angular)
        spec = self.safety.spec
        if self.linear_m_s > 0.05:
            self._held_replans = 0
        if spec.replan_after_s > 0 and self.safety.held_s >= spec.replan_after_s and self._goal.dock is None:
            self.safety.held_s = 0.0  # planned around, or tried: the next try after as long again
            self._held_replans += 1
            if self._held_replans >= 2 and not self.safety.inside(self.safety.behind(self.truth, BACKOFF_SPEED_M_S)):
                self._backoff_m, self._held_replans = BACKOFF_M, 0  # re-planning alone did not help: make room
                self.backoffs += 1
            else:
                self._replan_around(self.safety.holding)
        return cap

    def _backing_off(self, dt_s: float) -> bool:
        """Reversing BACKOFF_M straight back (while the rear field is clear), then planning around what held it."""
        if self._backoff_m <= 0.0:
            return False
        self._backoff_m -= abs(self.linear_m_s) * dt_s
        if self._backoff_m <= 0.0 or self.safety.inside(self.safety.behind(self.truth, BACKOFF_SPEED_M_S)):
            self._backoff_m = 0.0
            self._replan_around(self.safety.holding)
            return False
        return True

    def _replan_around(self, blockers: list[str]) -> bool:
        """A new path to the goal that keeps off the standing obstacles (their outlines' boxes)."""
        boxes = []
        for name in blockers:
            outline = self.safety.obstacle(name)
            if outline is not None:
                x0, x1, y0, y1 = SafetyFields.bounds(outline, self.safety.spec.replan_margin_m)
                boxes.append(Obstacle(name, x0, x1, y0, y1))
        here = self.estimate()
        waypoints = plan_path(self._grid(boxes), (here.x_m, here.y_m), (self._goal.x_m, self._goal.y_m))
        if waypoints is None:
            return False
        self._goal.waypoints, self._goal.passed = waypoints, (here.x_m, here.y_m)
        self.replans += 1
        return True

    def step(self, dt_s: float) -> None:
        want_linear, want_angular = 0.0, 0.0
        braking = False
        if self._goal is not None and not self.hold and self.nav_state == NavState.MOVING:
            if self._path_ahead_blocked():
                self.nav_state = NavState.BLOCKED
            elif self._arrived():
                self.nav_state = NavState.ARRIVED
                dock = self._goal.dock
                if dock is not None and dock.type_id == CHARGING_STATION:
                    self._docked_at = dock
                self._goal = None
            elif self.safety is not None and self._backing_off(dt_s):
                want_linear = -BACKOFF_SPEED_M_S
            else:
                want_linear, want_angular = self._command(dt_s)
                cap = self._safety_cap(dt_s, want_linear, want_angular)
                if self.safety is not None and self.safety.state == PROTECTIVE:
                    want_linear = want_angular = 0.0
                    braking = True
                elif cap is not None:  # slower, or (an obstacle ahead) none forwards: it may still turn
                    braking = self.linear_m_s > cap  # the safety system's speed monitoring: down at once
                    want_linear = min(want_linear, cap)
        elif self.safety is not None:
            self.safety.idle()
        lim = self.limits
        accel = max(lim.linear_accel_m_s2, self.safety.spec.brake_decel_m_s2) if braking else lim.linear_accel_m_s2
        self.linear_m_s += max(-accel * dt_s, min(accel * dt_s, want_linear - self.linear_m_s))
        self.angular_rad_s += max(-lim.angular_accel_rad_s2 * dt_s, min(lim.angular_accel_rad_s2 * dt_s, want_angular - self.angular_rad_s))
        if self.hold:
            self.linear_m_s = self.angular_rad_s = 0.0  # brakes
        if self.linear_m_s or self.angular_rad_s:
            self.truth = advance(self.truth, self.linear_m_s, self.angular_rad_s, dt_s)
            self.moved_m += abs(self.linear_m_s) * dt_s
            dock = self._docked_at
            if dock is not None and math.hypot(self.truth.x_m - dock.x_m, self.truth.y_m - dock.y_m) > CONTACT_REACH_M:
                self._docked_at = None  # driven off the contacts
        self._step_battery(dt_s)

    def _step_battery(self, dt_s: float) -> None:
        model = self.battery_model
        self.power_w = (model.idle_power_w + model.drive_power_w_per_m_s * abs(self.linear_m_s)
                        + model.turn_power_w_per_rad_s * abs(self.angular_rad_s))
        self.energy_wh -= self.power_w * dt_s / 3600.0
        if self._docked_at is not None or self.plug_charge_w > 0:
            percent = self.battery_percent
            taper = 1.0 if percent < model.taper_from_percent else max(0.05, (100.0 - percent) / (100.0 - model.taper_from_percent))
            power_w = model.charge_power_w if self._docked_at is not None else self.plug_charge_w
            self.energy_wh += power_w * taper * dt_s / 3600.0
        self.energy_wh = max(0.0, min(model.capacity_wh, self.energy_wh))
