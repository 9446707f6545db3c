"""The barrier filter with robots it does not drive that move (issue 17): their measured twist enters each
pair constraint as the relative velocity; when every undriven robot stands (twist 0) the filter answers
exactly as it did before (the fleet, the demo and the experiments use it), checked against the filter as
it was at commit 91cc489 (read with `git show`) on random scenes."""
import math
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from floorloop.host.fleet.collision_avoidance import AvoidanceSettings, RobotMotion, SafetyFilter
from floorloop.host.path_planner import Box

BEFORE = "91cc48965afc236ddeb0303236c45d2ad5cdbc7b"  # the last commit of collision_avoidance.py before the change
REPO = Path(__file__).resolve().parents[1]


def _filter_before():
    shown = subprocess.run(["git", "-C", str(REPO), "show", f"{BEFORE}:host/fleet/collision_avoidance.py"],
                           capture_output=True, text=True)
    if shown.returncode != 0:  # a shallow copy of the project: the history the comparison needs is not here
        pytest.skip(f"commit {BEFORE[:7]} is not in this clone's history: {shown.stderr.strip()}")
    source = shown.stdout.replace("floorloop.host.fleet.path_planner", "floorloop.host.path_planner")  # moved since
    module = types.ModuleType("collision_avoidance_before")
    sys.modules[module.__name__] = module  # dataclasses look their module up
    exec(compile(source, "collision_avoidance_before.py", "exec"), module.__dict__)
    return module


def test_standing_undriven_robots_give_exactly_the_old_answer_on_random_scenes():
    old = _filter_before()
    rng = np.random.default_rng(17)
    worst, compared, binding = 0.0, 0, 0
    for scene in range(200):
        length, width = rng.uniform(2.0, 6.0), rng.uniform(1.5, 4.0)
        boxes = [Box(x, y, x + rng.uniform(0.1, 0.4), y + rng.uniform(0.1, 0.4))
                 for x, y in zip(rng.uniform(0.3, length - 0.6, 3), rng.uniform(0.3, width - 0.6, 3))][: rng.integers(0, 4)]
        settings = dict(safety_distance_m=float(rng.uniform(0.2, 0.5)), gamma_per_s=float(rng.uniform(1.0, 8.0)))
        # the new settings at non-default values too: they must not matter for robots that stand
        new = SafetyFilter(length, width, boxes, AvoidanceSettings(**settings, others_accel_m_s2=1.0, others_time_s=2.0))
        before = old.SafetyFilter(length, width, [old.Box(*b.__dict__.values()) for b in boxes], old.AvoidanceSettings(**settings))
        count = int(rng.integers(2, 16))
        pose = np.column_stack([rng.uniform(0, length, count), rng.uniform(0, width, count), rng.uniform(-math.pi, math.pi, count)])
        driven = rng.random(count) < 0.7
        for tick in range(5):  # a few calls in a row: the deadlock state must follow the same course
            now = 0.1 * tick
            twist = np.column_stack([rng.uniform(-0.3, 0.5, count), rng.uniform(-2, 2, count)])
            robots = {i: RobotMotion(*pose[i], *twist[i]) if driven[i] else RobotMotion(*pose[i], driven=False)
                      for i in range(count)}
            robots_before = {i: old.RobotMotion(m.x_m, m.y_m, m.heading_rad, m.linear_m_s, m.angular_rad_s, m.driven)
                             for i, m in robots.items()}
            a, b = new.filter(robots, now), before.filter(robots_before, now)
            assert a.keys() == b.keys()
            for i in a:
                worst = max(worst, abs(a[i][0] - b[i][0]), abs(a[i][1] - b[i][1]))
                assert np.allclose(new.velocities[i], before.velocities[i], rtol=0, atol=1e-12)
            assert new.stats.__dict__ == before.stats.__dict__
            compared += len(a)
            binding += new.stats.solved_constraints > 0
            pose[:, :2] += 0.1 * np.column_stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])]) * twist[:, :1]
    print(f"{compared} twists on 1000 calls ({binding} with binding constraints): largest difference {worst:.3g}")
    assert worst <= 1e-12
    assert binding > 100  # the scenes exercise the programme, not only free driving


def test_a_robot_coming_head_on_is_met_on_the_relative_velocity():
    """0.6 m apart, the undriven robot at 0.5 m/s straight at a driven robot that wants to stand: standing it
    would be let be; moving it must back away so the pair's condition on the relative velocity holds."""
    s = AvoidanceSettings(safety_distance_m=0.45, max_speed_m_s=1.0)
    here, there = RobotMotion(1.0, 1.5, 0.0, 0.0, 0.0), (1.6, 1.5, math.pi)
    standing = SafetyFilter(6.0, 3.0, [], s)
    assert standing.filter({0: here, 1: RobotMotion(*there, driven=False)}, 0.0)[0] == (0.0, 0.0)
    moving = SafetyFilter(6.0, 3.0, [], s)
    twist = moving.filter({0: here, 1: RobotMotion(*there, 0.5, 0.0, driven=False)}, 0.0)[0]
    p, q = moving.point(here), moving.point(RobotMotion(*there))
    d, v = p - q, np.array([-0.5, 0.0])
    h = d @ d - s.safety_distance_m ** 2
    u = moving.velocities[0]
    print(f"wanted 0, safe twist {twist[0]:.3f} m/s: -2 d.(u - v) = {-2 * d @ (u - v):.4f} <= gamma h = {s.gamma_per_s * h:.4f}")
    assert twist[0] < 0.0
    assert -2 * d @ (u - v) <= s.gamma_per_s * h + 1e-9
    # a bound on what it may do next (accelerate 1 m/s^2 over 0.5 s) asks for more room
    wary = SafetyFilter(6.0, 3.0, [], AvoidanceSettings(safety_distance_m=0.45, max_speed_m_s=1.0, others_accel_m_s2=1.0,
                                                         others_time_s=0.5))
    assert wary.filter({0: here, 1: RobotMotion(*there, 0.5, 0.0, driven=False)}, 0.0)[0][0] < twist[0]
