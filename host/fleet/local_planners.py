"""Local planners for the small robots' fleet controller and for mobile bases, behind one interface:

    planner.filter(robots, now_s, goals=None, velocities=None) -> {robot id: (linear m/s, angular rad/s)}

robots: every robot (collision_avoidance.RobotMotion: pose, the twist its go-to-target wants, driven or
not); goals: where each driven robot is heading (its next waypoint), when known; velocities: the measured
(vx, vy) of robots that move on their own (an opponent, another fleet's base), when known. The twist of
each driven robot comes back.

- "barrier": the fleet's barrier-certificate safety filter (collision_avoidance.SafetyFilter): it changes
  the wanted twists as little as it must; an undriven robot with a measured velocity is handed to it with
  that twist (speed along its heading, turn rate from its heading a call ago), so each pair condition is on
  the relative velocity; without one it counts as standing.
- "dwa": the dynamic window approach: target twists over the whole range (reverse limit to top speed,
  every turn rate) are each reached from the present twist at the acceleration limits and rolled out over a
  horizon against the other robots. A robot that moves on its own is predicted at its velocity and grown
  by its reach (reach_radius_m: how far its speed, acceleration and turn limits can take it from that
  prediction, growing with look-ahead up to reach_window_s); a twist whose rollout comes within the
  collision distance plus a margin of that is out; the best of the rest by progress to the goal,
  clearance and speed is taken; with none left, the twist whose worst moment keeps the most room (braking,
  or turning off the line, whichever that is). The twist commanded is the first period's step towards it.
- "dwa_passing": DWA steered, while an opponent is ahead and closing, through the passing point at
  (l/2, r) from it: half way along the line between the two robots (l their distance) and r to its right,
  unless the opponent is heading there (the left then leaves more room where it will be); once within
  reach of the opponent the side taken is kept (going over would cross in front of it). Past the
  opponent, to the goal again. Against an opponent that does not yield it gives way; if the way is shut
  it brakes or turns away, as plain DWA does.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from floorloop.cells.laser_specs import LOCAL_PLANNERS
from floorloop.host.fleet.collision_avoidance import AvoidanceSettings, RobotMotion, SafetyFilter
from floorloop.host.geometry import wrap_angle
from floorloop.host.path_planner import Box

Twist = tuple[float, float]


class LocalPlanner(Protocol):
    name: str

    def filter(self, robots: dict[int, RobotMotion], now_s: float, goals: dict[int, tuple[float, float]] | None = None,
               velocities: dict[int, tuple[float, float]] | None = None) -> dict[int, Twist]: ...


@dataclass
class TurnRates:
    """The turn rate of each robot that moves on its own, from its heading a call ago (0 at first sight)."""
    _seen: dict[int, tuple[float, float]] = field(default_factory=dict)  # id -> (time, heading)

    def update(self, robots: dict[int, RobotMotion], ids, now_s: float) -> dict[int, float]:
        rates = {}
        for i in ids:
            then = self._seen.get(i)
            rates[i] = (wrap_angle(robots[i].heading_rad - then[1]) / (now_s - then[0])
                        if then is not None and now_s > then[0] else 0.0)
            self._seen[i] = (now_s, robots[i].heading_rad)
        return rates


@dataclass
class BarrierPlanner:
    safety: SafetyFilter
    name: str = "barrier"
    _turn_rates: TurnRates = field(default_factory=TurnRates)

    def filter(self, robots, now_s, goals=None, velocities=None) -> dict[int, Twist]:
        if velocities:
            moving = [i for i in velocities if i in robots and not robots[i].driven]
            turning = self._turn_rates.update(robots, moving, now_s)
            robots = dict(robots)
            for i in moving:
                m, (vx, vy) = robots[i], velocities[i]
                speed = vx * math.cos(m.heading_rad) + vy * math.sin(m.heading_rad)
                robots[i] = RobotMotion(m.x_m, m.y_m, m.heading_rad, speed, turning[i], driven=False)
        return self.safety.filter(robots, now_s)

    def __getattr__(self, name: str):  # the filter's own state (stats, keeping_right) stays reachable
        if name == "safety":
            raise AttributeError(name)
        return getattr(self.safety, name)


@dataclass(frozen=True)
class Kinematics:
    """A differential-drive robot's limits and size for DWA."""
    max_linear_m_s: float
    max_angular_rad_s: float
    linear_accel_m_s2: float
    angular_accel_rad_s2: float
    collision_distance_m: float  # centres closer than this collide
    margin_m: float = 0.08  # kept beyond the collision distance
    max_reverse_m_s: float = 0.0  # backing away is an escape too (0: never reverses)
    wall_distance_m: float | None = None  # centres kept this far from walls and boxes (None: half the
    # collision distance plus the margin)

    @property
    def from_walls_m(self) -> float:
        return self.collision_distance_m / 2 + self.margin_m if self.wall_distance_m is None else self.wall_distance_m


def reach_radius_m(times_s: np.ndarray, speed_m_s: float, angular_rad_s: float, limits: Kinematics,
                   step_s: float = 0.02) -> np.ndarray:
    """How far a robot with these limits, now at speed_m_s turning at angular_rad_s, can be after each of
    times_s from where its present velocity would take it: along the track it speeds up or brakes at its
    linear acceleration (to its top speed or to its reverse limit); its heading turns away at its angular
    acceleration (to its top rate), which takes it off the track sideways and short of the straight line.
    A bound on its reachable set, a disc round the constant-velocity prediction that grows with look-ahead."""
    k = limits
    tau = np.arange(1, int(np.ceil(times_s.max() / step_s)) + 1) * step_s
    speed = abs(speed_m_s)
    faster = np.minimum(speed + k.linear_accel_m_s2 * tau, max(k.max_linear_m_s, speed))
    slower = np.maximum(speed - k.linear_accel_m_s2 * tau, -k.max_reverse_m_s)
    turned = np.minimum(np.minimum(abs(angular_rad_s) * tau + 0.5 * k.angular_accel_rad_s2 * tau ** 2,
                                   k.max_angular_rad_s * tau), math.pi)
    ahead = np.cumsum(faster - speed) * step_s
    short = np.cumsum(speed - slower * np.cos(turned)) * step_s
    sideways = np.cumsum(faster * np.sin(np.minimum(turned, math.pi / 2))) * step_s
    radius = np.hypot(np.maximum(ahead, short), sideways)
    return np.interp(times_s, tau, radius)


@dataclass
class DwaSettings:
    period_s: float = 0.1
    horizon_s: float = 2.0
    rollout_step_s: float = 0.1
    linear_samples: int = 9
    angular_samples: int = 15
    progress_weight: float = 1.0
    clearance_weight: float = 0.4
    speed_weight: float = 0.15
    clearance_cap_m: float = 1.0  # clearance beyond this earns no more
    # Robots that move on their own are given the reach of their limits (reach_radius_m) up to this
    # look-ahead, and that reach beyond it: a worst case over the whole horizon would leave no twist.
    reach_window_s: float = 1.0


@dataclass
class Dwa:
    kinematics: Kinematics
    arena: tuple[float, float, float, float] | None = None  # x_min, y_min, x_max, y_max (walls), or open floor
    obstacles: Sequence[Box] = ()
    settings: DwaSettings = field(default_factory=DwaSettings)
    name: str = "dwa"
    others: Kinematics | None = None  # the limits of robots that move on their own (None: our own)
    _current: dict[int, Twist] = field(default_factory=dict)
    _turn_rates: TurnRates = field(default_factory=TurnRates)

    def filter(self, robots, now_s, goals=None, velocities=None) -> dict[int, Twist]:
        goals, velocities = goals or {}, velocities or {}
        turning = self._turn_rates.update(robots, [j for j in velocities if j in robots], now_s)
        result = {}
        for i, robot in robots.items():
            if not robot.driven:
                continue
            goal, wanted = goals.get(i), None
            if goal is None:  # a filter of the caller's twist (the fleet's missions): kept while it is safe
                h, wanted = self.settings.horizon_s, (robot.linear_m_s, robot.angular_rad_s)
                goal = (robot.x_m + robot.linear_m_s * h * math.cos(robot.heading_rad),
                        robot.y_m + robot.linear_m_s * h * math.sin(robot.heading_rad))
            others = [(j, r) for j, r in robots.items() if j != i]
            steered = self.steer_goal(i, robot, goal, others, velocities)
            result[i] = self._choose(i, robot, steered, others, velocities, turning, wanted)
        self._current.update(result)
        return result

    def steer_goal(self, robot_id, robot, goal, others, velocities) -> tuple[float, float]:
        return goal

    def _other_paths(self, others, velocities, turning, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(others, steps, 2) positions of the other robots over the horizon at their velocities, and
        (others, steps) how far from there each can be (its reach; 0 for the robots we drive)."""
        paths, reach = [], []
        limits = self.others or self.kinematics
        window = np.minimum(times, self.settings.reach_window_s)
        for j, other in others:
            spread = np.zeros(len(times))
            if j in velocities:
                vx, vy = velocities[j]
                spread = reach_radius_m(window, math.hypot(vx, vy), turning.get(j, 0.0), limits)
            elif j in self._current:  # one we drive: its chosen twist of the last period
                v, _ = self._current[j]
                vx, vy = v * math.cos(other.heading_rad), v * math.sin(other.heading_rad)
            else:
                vx = vy = 0.0
            paths.append(np.column_stack([other.x_m + vx * times, other.y_m + vy * times]))
            reach.append(spread)
        return np.array(paths).reshape(len(paths), len(times), 2), np.array(reach).reshape(len(paths), len(times))

    def _rollouts(self, i, robot: RobotMotion, wanted: Twist | None = None):
        """Target twists (S,) over the whole range (reverse to top speed, every turn rate), each reached from
        the present twist at the acceleration limits and then held; the twist commanded for the next period
        (S,) and the arcs (S, T) at the horizon's times (T,). Ramping to a target shows what braking hard,
        or speeding off the line, does within the horizon (a window of constant twists round the present
        one does not: from standstill, none of them gets anywhere). With wanted (the caller's twist) among the
        targets, also its index (-1: none)."""
        k, s = self.kinematics, self.settings
        v0, w0 = self._current.get(i, (0.0, 0.0))
        extra_v, extra_w = ([0.0, v0], [0.0, w0]) if wanted is None else ([0.0, v0, wanted[0]], [0.0, w0, wanted[1]])
        v = np.union1d(np.linspace(-k.max_reverse_m_s, k.max_linear_m_s, s.linear_samples), extra_v)
        w = np.union1d(np.linspace(-k.max_angular_rad_s, k.max_angular_rad_s, s.angular_samples), extra_w)
        vt, wt = (a.ravel() for a in np.meshgrid(v, w))
        dt = s.rollout_step_s / 2
        fine = dt * np.arange(1, 2 * int(round(s.horizon_s / s.rollout_step_s)) + 1)
        lin = v0 + np.clip(vt[:, None] - v0, -k.linear_accel_m_s2 * fine, k.linear_accel_m_s2 * fine)
        ang = w0 + np.clip(wt[:, None] - w0, -k.angular_accel_rad_s2 * fine, k.angular_accel_rad_s2 * fine)
        heading = robot.heading_rad + np.cumsum(ang, axis=1) * dt
        mid = heading - ang * dt / 2  # each step's mean heading
        x = robot.x_m + np.cumsum(lin * np.cos(mid), axis=1) * dt
        y = robot.y_m + np.cumsum(lin * np.sin(mid), axis=1) * dt
        dv, dw = k.linear_accel_m_s2 * s.period_s, k.angular_accel_rad_s2 * s.period_s
        command_v, command_w = v0 + np.clip(vt - v0, -dv, dv), w0 + np.clip(wt - w0, -dw, dw)
        kept = -1 if wanted is None else int(np.flatnonzero((vt == wanted[0]) & (wt == wanted[1]))[0])
        return command_v, command_w, fine[1::2], x[:, 1::2], y[:, 1::2], kept

    def _choose(self, i, robot: RobotMotion, goal, others, velocities, turning, wanted: Twist | None = None) -> Twist:
        k, s = self.kinematics, self.settings
        vv, ww, times, x, y, kept = self._rollouts(i, robot, wanted)
        limit = k.collision_distance_m + k.margin_m
        # slack: how far each twist's arc stays outside every other robot's reach grown by the collision
        # distance and the margin, at its worst moment of the horizon (negative: it may meet it).
        slack = np.full(len(vv), np.inf)
        clearance = np.full(len(vv), np.inf)
        if others:
            paths, reach = self._other_paths(others, velocities, turning, times)
            gaps = np.hypot(x[:, None, :] - paths[None, :, :, 0], y[:, None, :] - paths[None, :, :, 1])
            slack = (gaps - reach[None] - limit).min(axis=(1, 2))
            clearance = gaps.min(axis=(1, 2))
        wall = self._wall_distance(x, y)
        clear_of_walls = wall >= k.from_walls_m
        clearance = np.minimum(clearance, wall - k.collision_distance_m / 2)
        # Clear of every robot's reach over the whole horizon: "could stop before it" is no safety against
        # a robot that keeps coming, so a twist whose arc may meet another inside the horizon is out.
        admissible = (slack >= 0) & clear_of_walls
        if kept >= 0 and admissible[kept]:
            return wanted
        if not admissible.any():
            # Nothing is sure to stay clear: the twist whose worst moment is least bad (braking, backing
            # away or turning off the line, whichever keeps the most room), among those clear of the walls.
            least_bad = np.lexsort((clearance, slack, clear_of_walls))[-1]
            return float(vv[least_bad]), float(ww[least_bad])
        end = np.column_stack([x[:, -1], y[:, -1]])
        start_to_goal = math.hypot(goal[0] - robot.x_m, goal[1] - robot.y_m)
        progress = start_to_goal - np.hypot(goal[0] - end[:, 0], goal[1] - end[:, 1])
        score = (s.progress_weight * progress / max(k.max_linear_m_s * s.horizon_s, 1e-6)
                 + s.clearance_weight * np.minimum(np.minimum(clearance, slack + limit), s.clearance_cap_m)
                 / s.clearance_cap_m
                 + s.speed_weight * vv / k.max_linear_m_s)
        near_goal = start_to_goal < k.max_linear_m_s * s.period_s * 2
        if near_goal:  # arriving: slow down rather than orbit
            score -= np.abs(vv)
        best = int(np.argmax(np.where(admissible, score, -np.inf)))
        return float(vv[best]), float(ww[best])

    def _wall_distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The closest each arc (rows of x, y) comes to a wall or a box, centre to surface."""
        distance = np.full(len(x), np.inf)
        if self.arena is not None:
            x0, y0, x1, y1 = self.arena
            distance = np.minimum(distance, np.minimum.reduce([x - x0, x1 - x, y - y0, y1 - y]).min(axis=1))
        for box in self.obstacles:
            dx = np.maximum(np.maximum(box.x_min_m - x, 0), x - box.x_max_m)
            dy = np.maximum(np.maximum(box.y_min_m - y, 0), y - box.y_max_m)
            distance = np.minimum(distance, np.hypot(dx, dy).min(axis=1))
        return distance


@dataclass
class DwaPassing(Dwa):
    passing_offset_m: float = 0.6  # r
    lookout_m: float = 4.0  # opponents further than this are not passed yet
    keep_right_m: float = 0.3  # the right is taken unless the left leaves this much more room; a side once
    # taken is kept unless the other leaves this much more room again (no dithering between the two)
    name: str = "dwa_passing"
    _side: dict[int, int] = field(default_factory=dict)  # robot: +1 passing on the right, -1 on the left

    def steer_goal(self, robot_id, robot, goal, others, velocities):
        to_goal = np.array(goal) - (robot.x_m, robot.y_m)
        if not others or np.hypot(*to_goal) < 1e-6:
            return goal
        forward = to_goal / np.hypot(*to_goal)
        best = None
        for j, other in others:
            offset = np.array([other.x_m - robot.x_m, other.y_m - robot.y_m])
            ahead = offset @ forward
            distance = float(np.hypot(*offset))
            v = np.array(velocities.get(j, (0.0, 0.0)))
            closing = (v @ -forward) > -0.05 or distance < 2 * self.kinematics.collision_distance_m
            if 0.0 < ahead < self.lookout_m and closing and ahead < np.hypot(*to_goal) + 0.5 and (
                    best is None or distance < best[0]):
                best = (distance, offset, j, other)
        if best is None:
            self._side.pop(robot_id, None)
            return goal
        distance, offset, j, other = best
        line = offset / distance
        right = np.array([line[1], -line[0]])
        here = np.array([robot.x_m, robot.y_m])
        velocity = np.array(velocities.get(j, (0.0, 0.0)))
        room = {}
        for side in (1, -1):
            # The right of the line unless the opponent is heading there: the room each side leaves is the
            # distance from its point to where the opponent will be when this robot gets there.
            point = here + line * distance / 2 + side * right * self.passing_offset_m
            arrive_s = float(np.hypot(*(point - here))) / self.kinematics.max_linear_m_s
            then = np.array([other.x_m, other.y_m]) + velocity * arrive_s
            walls = float(self._wall_distance(point[None, None, 0], point[None, None, 1])[0])
            room[side] = (float(np.hypot(*(point - then))) + self.keep_right_m * ((side == 1) + (side == self._side.get(robot_id)))
                          - (np.inf if walls < self.kinematics.from_walls_m else 0.0), point)
        side = max(room, key=lambda k: room[k][0])
        # Within reach of the opponent the side is kept: going over to the other one now would cross in
        # front of it (the opponent may speed up or turn into the crossing).
        commit = 2 * (self.kinematics.collision_distance_m + self.kinematics.margin_m) + self.passing_offset_m
        if robot_id in self._side and distance < commit:
            side = self._side[robot_id]
        self._side[robot_id] = side
        point = room[side][1]
        return float(point[0]), float(point[1])


def make_local_planner(name: str, arena_length_m: float, arena_width_m: float, obstacles: list[Box],
                       avoidance: AvoidanceSettings, kinematics: Kinematics | None = None,
                       passing_offset_m: float = 0.6) -> LocalPlanner:
    """The planner the cell file ([fleet] local_planner) or a flag names, on the fleet's arena."""
    if name not in LOCAL_PLANNERS:
        raise ValueError(f"local planner is one of {', '.join(LOCAL_PLANNERS)}, not {name!r}")
    if name == "barrier":
        return BarrierPlanner(SafetyFilter(arena_length_m, arena_width_m, obstacles, avoidance))
    # The fleet's robots keep what the barrier filter guarantees at worst: its safety distance is between
    # points look_ahead_m ahead of the centres, so centres 2 look_ahead_m closer (bodies 0.14 m square still
    # clear); and its obstacle clearance from walls and boxes. The path planner's routes pass parked robots
    # and boxes farther off than that, so a route is never shut to DWA.
    kinematics = kinematics or Kinematics(0.25, avoidance.max_turn_rad_s, 1.0, 4.0,
                                          avoidance.safety_distance_m - 2 * avoidance.look_ahead_m, margin_m=0.0,
                                          wall_distance_m=avoidance.obstacle_clearance_m)
    arena = (0.0, 0.0, arena_length_m, arena_width_m)
    if name == "dwa":
        return Dwa(kinematics, arena, obstacles)
    return DwaPassing(kinematics, arena, obstacles, passing_offset_m=passing_offset_m)
