"""The passing experiment (issue 17): a robot from (0, 0) to (5, 0) (both jittered by 0.1 m) meets an
opponent coming head-on from the goal's end at 0.2-0.6 m/s under a scripted policy (sim_bridge/opponents.py),
steered by one of the local planners (host/fleet/local_planners.py) at 10 Hz; both bodies move with their
speed and acceleration limits (20 ms steps). The truth is the bodies' poses. Success: at the goal (within
0.1 m; 0.2 m for bases) inside the time limit, never closer than the collision distance."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.host.fleet.collision_avoidance import AvoidanceSettings, RobotMotion, SafetyFilter
from floorloop.host.fleet.go_to_target import GoToTargetGains, go_to_target
from floorloop.host.fleet.local_planners import BarrierPlanner, Dwa, DwaPassing, DwaSettings, Kinematics
from floorloop.sim_bridge.geometry import Pose
from floorloop.sim_bridge.mir.base import BaseLimits
from floorloop.sim_bridge.opponents import POLICIES, BodyLimits, DiffDriveBody, ScriptedOpponent

PLANNERS = ("barrier", "dwa", "dwa_passing")
PLANNER_PERIOD_S = 0.1
STEP_S = 0.02
# Trial n of a family runs on seed 1000 n + the family's number. The planners' settings were chosen on
# "tuning" only; "held-out" was looked at once they were fixed; "fresh" found a flaw (a side switch in
# front of the opponent, 1 collision in 300), so "final" (run once, after the fix) is the last word.
SEED_FAMILIES = {"tuning": 7, "held-out": 999, "fresh": 271, "final": 613}


@dataclass(frozen=True)
class Kind:
    name: str
    kinematics: Kinematics
    goal_tolerance_m: float
    passing_offset_m: float
    time_limit_s: float
    offset: tuple[float, float]  # the experiment's frame in the planner's arena (its walls round it)
    arena: tuple[float, float]
    horizon_s: float = 2.0  # DWA's rollouts
    # The barrier filter's look-ahead point: a base turns at 1 rad/s, so only a point 0.5 m ahead of its axle
    # can move sideways at 0.5 m/s (the fleet's 0.05 m gives it 0.05 m/s: it is hit from the side).
    barrier_look_ahead_m: float = AvoidanceSettings().look_ahead_m


def kinds() -> dict[str, Kind]:
    cell = load_cell(DEFAULT_CELL)
    robot = cell.robots[0]
    wheel_top = robot.motor_no_load_speed_rad_s * robot.wheel_radius_m  # at 6 V
    small = Kinematics(0.75 * wheel_top, AvoidanceSettings().max_turn_rad_s, 1.0, 4.0, 0.45)  # the reference's 0.45 m
    base_limits = BaseLimits()
    # Two MiR bodies (0.89 m x 0.58 m) touch when their circumscribed circles do: 2 x 0.53 m.
    base = Kinematics(base_limits.cruise_speed_m_s, base_limits.max_angular_rad_s, base_limits.linear_accel_m_s2,
                      base_limits.angular_accel_rad_s2, 2 * math.hypot(0.445, 0.29), 0.15)
    return {"small robots": Kind("small robots", small, 0.1, 0.6, 40.0, (2.0, 3.0), (9.0, 6.0)),
            "two bases": Kind("two bases", base, 0.2, 1.4, 40.0, (3.0, 5.0), (11.0, 10.0), 3.0, 0.5)}


def make_planner(name: str, kind: Kind):
    k = kind.kinematics
    if name == "barrier":
        # Points l ahead of the axles: centres are at most 2 l closer than the points. The opponent may
        # change its velocity as our own body can (the same limits), within 2 s (chosen on the tuning seeds).
        look_ahead = kind.barrier_look_ahead_m
        settings = AvoidanceSettings(look_ahead_m=look_ahead, safety_distance_m=k.collision_distance_m + k.margin_m + 2 * look_ahead,
                                     max_turn_rad_s=k.max_angular_rad_s, others_accel_m_s2=k.linear_accel_m_s2, others_time_s=2.0)
        return BarrierPlanner(SafetyFilter(*kind.arena, [], settings))
    arena = (0.0, 0.0, *kind.arena)
    # A base needs more foresight than a small robot: it takes 1.7 s to stop from its cruise.
    settings = DwaSettings(horizon_s=kind.horizon_s)
    return (Dwa(k, arena, settings=settings) if name == "dwa"
            else DwaPassing(k, arena, settings=settings, passing_offset_m=kind.passing_offset_m))


@dataclass
class Trial:
    success: bool
    min_separation_m: float
    time_to_goal_s: float | None
    collided: bool
    own: np.ndarray
    other: np.ndarray


def run_trial(planner_name: str, policy: str, kind: Kind, seed: int) -> Trial:
    rng = np.random.default_rng(seed)
    k = kind.kinematics
    ox, oy = kind.offset
    start = (ox + rng.uniform(-0.1, 0.1), oy + rng.uniform(-0.1, 0.1))
    goal = (ox + 5.0 + rng.uniform(-0.1, 0.1), oy + rng.uniform(-0.1, 0.1))
    own = DiffDriveBody(Pose(*start, 0.0), BodyLimits(k.max_linear_m_s, k.max_angular_rad_s, k.linear_accel_m_s2,
                                                      k.angular_accel_rad_s2))
    opponent_start = (goal[0] + rng.uniform(-0.1, 0.1), goal[1] + rng.uniform(-0.1, 0.1))
    opponent = ScriptedOpponent(DiffDriveBody(Pose(*opponent_start, math.pi), own.limits),
                                (start[0] + rng.uniform(-0.1, 0.1), start[1] + rng.uniform(-0.1, 0.1)), policy,
                                float(rng.uniform(0.2, 0.6)), rng)
    planner = make_planner(planner_name, kind)
    gains = GoToTargetGains(cruise_m_s=k.max_linear_m_s, tolerance_m=kind.goal_tolerance_m / 2,
                            max_turn_rad_s=k.max_angular_rad_s)
    twist, t, arrived_s = (0.0, 0.0), 0.0, None
    own_path, other_path, separation = [], [], math.inf
    substeps = int(round(PLANNER_PERIOD_S / STEP_S))
    while t < kind.time_limit_s:
        p, q = own.pose, opponent.body.pose
        if math.hypot(goal[0] - p.x_m, goal[1] - p.y_m) < kind.goal_tolerance_m:
            arrived_s = t
            break
        command = go_to_target(p.x_m, p.y_m, p.heading_rad, *goal, gains)
        robots = {0: RobotMotion(p.x_m, p.y_m, p.heading_rad, command.linear_m_s, command.angular_rad_s),
                  1: RobotMotion(q.x_m, q.y_m, q.heading_rad, driven=False)}
        twist = planner.filter(robots, t, goals={0: goal}, velocities={1: opponent.body.velocity})[0]
        for _ in range(substeps):
            own.step(STEP_S, *twist)
            opponent.step(STEP_S, (own.pose.x_m, own.pose.y_m))
            t += STEP_S
            separation = min(separation, math.hypot(own.pose.x_m - opponent.body.pose.x_m,
                                                    own.pose.y_m - opponent.body.pose.y_m))
            own_path.append((own.pose.x_m - ox, own.pose.y_m - oy))
            other_path.append((opponent.body.pose.x_m - ox, opponent.body.pose.y_m - oy))
    collided = separation < k.collision_distance_m
    return Trial(arrived_s is not None and not collided, separation, arrived_s, collided, np.array(own_path),
                 np.array(other_path))


def run_table(trials: int, kind_names=None, family: str = "held-out") -> dict:
    results = {}
    for kind_name, kind in kinds().items():
        if kind_names and kind_name not in kind_names:
            continue
        for policy in POLICIES:
            for planner in PLANNERS:
                runs = [run_trial(planner, policy, kind, 1000 * n + SEED_FAMILIES[family]) for n in range(trials)]
                results[(kind_name, policy, planner)] = runs
    return results


def print_table(results: dict, trials: int, family: str = "held-out") -> None:
    print(f"\npassing, {trials} trials per planner and opponent policy, {family} seeds (1000 n + "
          f"{SEED_FAMILIES[family]}) (start (0,0), goal (5,0), jittered; opponent 0.2-0.6 m/s)")
    header = "".join(f"{p:>38}" for p in PLANNERS)
    print(f"{'robots':<13}{'opponent':<12}{header}")
    print(f"{'':<25}" + "".join(f"{'success  min sep m  collisions    t s':>38}" for _ in PLANNERS))
    for (kind_name, policy) in dict.fromkeys((k, p) for k, p, _ in results):
        cells = []
        for planner in PLANNERS:
            runs = results[(kind_name, policy, planner)]
            times = [r.time_to_goal_s for r in runs if r.success]
            cells.append(f"{np.mean([r.success for r in runs]):>8.0%} {min(r.min_separation_m for r in runs):>10.3f} "
                         f"{sum(r.collided for r in runs):>11d} {np.mean(times) if times else float('nan'):>6.1f}")
        print(f"{kind_name:<13}{policy:<12}" + "".join(f"{c:>38}" for c in cells))
    for kind_name, kind in kinds().items():
        print(f"  {kind_name}: collision below {kind.kinematics.collision_distance_m:.2f} m between centres, "
              f"passing point r = {kind.passing_offset_m} m")
