"""Paths around obstacles, the optimal assignment, and collision avoidance between robots that all
move at once (unicycles integrated here, driven by the same go-to-target law as the robots)."""
import itertools
import math
import random

import numpy as np
import pytest

from floorloop.host.fleet.assignment import assign_targets
from floorloop.host.fleet.collision_avoidance import RobotMotion, SafetyFilter
from floorloop.host.fleet.go_to_target import GoToTargetGains, go_to_target
from floorloop.host.path_planner import Box, NoPathError, PathPlanner

PILLAR = Box(2.0, 1.35, 2.3, 1.65)


def path_clear_of(box: Box, start, path, samples: int = 200) -> bool:
    points = [start] + path
    for a, b in zip(points, points[1:]):
        for k in range(samples + 1):
            f = k / samples
            if box.contains(a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])):
                return False
    return True


def test_a_path_bends_round_the_grown_obstacle_and_is_shortest():
    planner = PathPlanner(6.0, 3.0, [PILLAR], clearance_m=0.16)
    start, goal = (1.0, 1.5), (3.5, 1.5)
    path = planner.plan(start, goal)
    assert path[-1] == goal and len(path) == 3  # round two corners of the grown pillar
    assert path_clear_of(PILLAR.grown(0.159), start, path)
    grown = PILLAR.grown(0.16)
    detour = (math.dist(start, (grown.x_min_m, grown.y_min_m)) + (grown.x_max_m - grown.x_min_m)
              + math.dist((grown.x_max_m, grown.y_min_m), goal))
    assert planner.path_length_m(start, goal) == pytest.approx(detour, abs=0.005)
    assert planner.plan((1.0, 0.5), (3.5, 0.5)) == [(3.5, 0.5)]  # nothing in the way: straight


def test_unreachable_goals_are_refused():
    planner = PathPlanner(6.0, 3.0, [PILLAR, Box(0.0, 1.0, 6.0, 1.2)], clearance_m=0.16)
    with pytest.raises(NoPathError):
        planner.plan((1.0, 0.5), (1.0, 2.5))  # a wall across the arena
    with pytest.raises(NoPathError):
        planner.plan((1.0, 0.5), (2.1, 1.5))  # inside the pillar
    with pytest.raises(NoPathError):
        planner.plan((1.0, 0.5), (0.05, 0.5))  # too close to the wall


def test_the_assignment_minimises_the_total_path_length():
    planner = PathPlanner(6.0, 3.0, [PILLAR], clearance_m=0.16)
    robots = {0: (0.5, 0.5), 1: (0.5, 1.5), 2: (0.5, 2.5)}
    targets = {11: (1.0, 0.75), 13: (5.0, 0.75), 14: (1.0, 2.25)}
    assignment = assign_targets(planner, robots, targets)
    best = min(itertools.permutations(targets), key=lambda order: sum(
        planner.path_length_m(robots[r], targets[t]) for r, t in zip(sorted(robots), order)))
    assert assignment == dict(zip(sorted(robots), best))


def simulate(starts, goals, obstacles=(), seconds=60.0, dt_s=0.02):
    """Unicycles under go-to-target and the safety filter; the closest approach of any two centres."""
    safety = SafetyFilter(6.0, 3.0, list(obstacles))
    gains = GoToTargetGains(tolerance_m=0.002)
    poses = {i: list(s) for i, s in enumerate(starts)}
    arrived = dict.fromkeys(poses, False)
    closest = math.inf
    for k in range(int(seconds / dt_s)):
        motions = {}
        for i, (x, y, heading) in poses.items():
            command = go_to_target(x, y, heading, *goals[i], gains)
            arrived[i] = arrived[i] or command.arrived
            motions[i] = (RobotMotion(x, y, heading, driven=False) if arrived[i] else
                          RobotMotion(x, y, heading, command.linear_m_s, command.angular_rad_s))
        if all(arrived.values()):
            break
        for i, (linear, angular) in safety.filter(motions, k * dt_s).items():
            x, y, heading = poses[i]
            poses[i] = [x + linear * math.cos(heading) * dt_s, y + linear * math.sin(heading) * dt_s,
                        heading + angular * dt_s]
        closest = min([closest] + [math.dist(poses[a][:2], poses[b][:2]) for a, b in itertools.combinations(poses, 2)])
    errors = [math.dist(poses[i][:2], goals[i]) for i in poses]
    return arrived, closest, errors, k * dt_s


@pytest.mark.parametrize("name, starts, goals", [
    ("head-on swap", [(1.0, 1.5, 0.0), (3.0, 1.5, math.pi)], [(3.0, 1.5), (1.0, 1.5)]),
    ("three-way crossing", [(1.0, 1.5, 0.0), (3.0, 1.5, math.pi), (2.0, 0.5, math.pi / 2)],
     [(3.0, 1.5), (1.0, 1.5), (2.0, 2.5)]),
    ("two swapping pairs", [(1.0, 1.0, 0.0), (3.0, 2.0, math.pi), (1.0, 2.0, 0.0), (3.0, 1.0, math.pi)],
     [(3.0, 2.0), (1.0, 1.0), (3.0, 1.0), (1.0, 2.0)]),
])
def test_symmetric_swaps_end_without_collision_or_deadlock(name, starts, goals):
    arrived, closest, errors, took = simulate(starts, goals)
    print(f"{name}: all arrived {all(arrived.values())} in {took:.1f} s, closest centres {closest * 1000:.0f} mm, "
          f"final errors {[round(e * 1000, 2) for e in errors]} mm")
    assert all(arrived.values())
    assert closest > 0.2  # 0.14 m bodies: at least 6 cm of air between them whatever their heading
    assert max(errors) <= 0.002


def test_a_parked_robot_is_passed_round():
    # A robot parked on the straight line to the goal (not driven: it takes no share of the effort).
    safety = SafetyFilter(6.0, 3.0, [])
    parked = RobotMotion(2.0, 1.5, 0.0, driven=False)
    x, y, heading = 1.0, 1.5, 0.0
    closest = math.inf
    for k in range(3000):
        command = go_to_target(x, y, heading, 3.0, 1.5, GoToTargetGains(tolerance_m=0.002))
        if command.arrived:
            break
        linear, angular = safety.filter({0: RobotMotion(x, y, heading, command.linear_m_s, command.angular_rad_s),
                                         1: parked}, k * 0.02)[0]
        x, y, heading = x + linear * math.cos(heading) * 0.02, y + linear * math.sin(heading) * 0.02, heading + angular * 0.02
        closest = min(closest, math.dist((x, y), (2.0, 1.5)))
    print(f"passed the parked robot at {closest * 1000:.0f} mm, ended {math.dist((x, y), (3.0, 1.5)) * 1000:.2f} mm off")
    assert command.arrived and closest > 0.2


def test_the_filter_leaves_free_robots_alone():
    safety = SafetyFilter(6.0, 3.0, [PILLAR])
    wanted = {0: RobotMotion(1.0, 0.5, 0.3, 0.2, 0.7), 1: RobotMotion(5.0, 2.5, 2.0, 0.1, -0.4)}
    assert safety.filter(wanted, 0.0) == {0: (0.2, 0.7), 1: (0.1, -0.4)}


@pytest.mark.parametrize("target_heading", [None, math.pi / 2, -2.5])
def test_the_final_approach_converges_on_the_target_and_its_heading(target_heading):
    # A unicycle whose pose is measured with 0.2 mm of noise: it stops inside the stop band along its
    # heading, not at the first reading inside the tolerance, and turns to the target's heading.
    rng = random.Random(4)
    gains = GoToTargetGains(tolerance_m=0.001)
    x, y, heading, holding = 2.0, 1.0, 0.3, False
    for k in range(3000):
        noisy = (x + rng.gauss(0, 0.0002), y + rng.gauss(0, 0.0002), heading + rng.gauss(0, 0.002))
        command = go_to_target(*noisy, 3.0, 1.5, gains, target_heading, holding)
        holding = command.arrived
        if command.arrived:
            break
        x, y = x + command.linear_m_s * math.cos(heading) * 0.02, y + command.linear_m_s * math.sin(heading) * 0.02
        heading += command.angular_rad_s * 0.02
    error_m = math.dist((x, y), (3.0, 1.5))
    heading_error = 0.0 if target_heading is None else abs(math.remainder(heading - target_heading, math.tau))
    print(f"target heading {target_heading}: arrived after {k * 0.02:.1f} s, {error_m * 1000:.2f} mm off, "
          f"heading {math.degrees(heading_error):.2f} deg off")
    assert command.arrived and error_m <= 0.001 and heading_error <= math.radians(1.5)


def test_no_robot_is_assigned_a_target_it_stands_near():
    planner = PathPlanner(6.0, 3.0, [], 0.16)
    robots = {0: (1.0, 1.0), 1: (3.0, 1.0)}  # each on a target: the cheapest assignment would keep them there
    targets = {11: (1.0, 1.0), 12: (3.0, 1.0)}
    assert assign_targets(planner, robots, targets, min_distance_m=0.3) == {0: 12, 1: 11}
    assert assign_targets(planner, robots, targets) == {0: 11, 1: 12}


def crowd(count: int, spacing_m: float, seed: int) -> dict[int, RobotMotion]:
    """count robots on a grid spacing_m apart round the arena's middle, all driving at it (a few parked)."""
    rng = random.Random(seed)
    columns = math.ceil(math.sqrt(count))
    robots = {}
    for k in range(count):
        x = 3.0 + (k % columns - (columns - 1) / 2) * spacing_m + rng.gauss(0, 0.01)
        y = 1.5 + (k // columns - (columns - 1) / 2) * spacing_m + rng.gauss(0, 0.01)
        heading = math.atan2(1.5 - y, 3.0 - x) + rng.gauss(0, 0.3)
        driven = rng.random() < 0.85
        robots[k] = RobotMotion(x, y, heading, 0.25 if driven else 0.0, rng.uniform(-1, 1) if driven else 0.0, driven)
    return robots


def test_the_filter_solves_the_whole_programme_over_the_clusters_that_bind():
    # Against SLSQP on every constraint at once: constraint generation over clusters gives the same
    # velocities, and keeps every constraint, while it solves only a few of them.
    from scipy.optimize import minimize
    safety = SafetyFilter(6.0, 3.0, [])
    s = safety.settings
    for seed in range(3):
        robots = crowd(16, 0.36, seed)
        safe = safety.filter(robots, 0.0)
        ids = sorted(robots)
        driven = [i for i in ids if robots[i].driven]
        point = {i: safety.point(robots[i]) for i in ids}

        def velocity(i, v, w):
            c, sn = math.cos(robots[i].heading_rad), math.sin(robots[i].heading_rad)
            return np.array([v * c - w * s.look_ahead_m * sn, v * sn + w * s.look_ahead_m * c])

        preferred = np.concatenate([velocity(i, robots[i].linear_m_s, robots[i].angular_rad_s) for i in driven])
        slot = {i: 2 * k for k, i in enumerate(driven)}
        constraints = []
        for a, i in enumerate(driven):
            for j in ids:
                if j == i or (j in slot and slot[j] < slot[i]):
                    continue
                d = point[i] - point[j]
                h = d @ d - s.safety_distance_m ** 2

                def keep(u, i=i, j=j, d=d, h=h):
                    relative = u[slot[i]:slot[i] + 2] - (u[slot[j]:slot[j] + 2] if j in slot else 0.0)
                    return s.gamma_per_s * h + 2 * d @ relative
                constraints.append({"type": "ineq", "fun": keep})
        limits = [{"type": "ineq", "fun": lambda u, k=k, sign=sign: s.max_speed_m_s - sign * u[k]}
                  for k in range(len(preferred)) for sign in (1.0, -1.0)]
        reference = minimize(lambda u: np.sum((u - preferred) ** 2), preferred, jac=lambda u: 2 * (u - preferred),
                             constraints=constraints + limits, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500}).x
        assert set(safe) == set(driven)
        ours = np.concatenate([safety.velocities[i] for i in driven])  # before the turn limit, as solved
        worst_break = min(c["fun"](ours) for c in constraints)
        print(f"crowd {seed}: {safety.stats}; largest difference from SLSQP "
              f"{np.abs(ours - reference).max() * 1000:.4f} mm/s, worst constraint {worst_break:.1e}")
        assert safety.stats.solved_constraints < len(constraints) / 2
        assert np.abs(ours - reference).max() < 1e-4
        assert worst_break > -1e-8 and np.abs(ours).max() <= s.max_speed_m_s + 1e-9


def test_two_rows_of_robots_swap_through_each_other():
    # Eight robots on each side of the arena, each to the place across, half a row's step aside: every
    # one arrives, no two bodies meet.
    rows = [0.35 + 0.33 * k for k in range(8)]
    starts = [(1.0, y, 0.0) for y in rows] + [(5.0, y + 0.165, math.pi) for y in rows]
    goals = [(5.0, y + 0.165) for y in rows] + [(1.0, y) for y in rows]
    arrived, closest, errors, took = simulate(starts, goals, seconds=120.0)
    print(f"two rows of eight swapped: all arrived {all(arrived.values())} in {took:.1f} s, closest centres "
          f"{closest * 1000:.0f} mm, worst final error {max(errors) * 1000:.2f} mm")
    assert all(arrived.values()) and closest > 0.2 and max(errors) <= 0.002
