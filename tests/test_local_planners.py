"""The local planner interface: the fleet controller runs the one its settings (a flag) or the cell file's
[fleet] names; a bad name is refused with the choices; the barrier planner is the fleet's filter itself."""
from dataclasses import replace

import pytest

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.cells.laser_specs import FleetPlanning
from floorloop.host.fleet.collision_avoidance import AvoidanceSettings, RobotMotion, SafetyFilter
from floorloop.host.fleet.controller import FleetController, FleetSettings
from floorloop.host.fleet.local_planners import BarrierPlanner, Dwa, DwaPassing, make_local_planner


def test_the_fleet_runs_the_planner_of_the_cell_file_or_of_its_settings():
    cell = load_cell(DEFAULT_CELL)
    assert isinstance(FleetController(cell, None, {}, {}).safety, BarrierPlanner)
    dwa_cell = replace(cell, laser=replace(cell.laser, fleet=FleetPlanning("dwa_passing")))
    assert isinstance(FleetController(dwa_cell, None, {}, {}).safety, DwaPassing)
    flagged = FleetController(dwa_cell, None, {}, {}, FleetSettings(local_planner="dwa")).safety
    assert isinstance(flagged, Dwa) and not isinstance(flagged, DwaPassing)


def test_a_bad_planner_name_is_refused(tmp_path):
    with pytest.raises(ValueError, match="one of barrier, dwa, dwa_passing, not 'rrt'"):
        make_local_planner("rrt", 6.0, 3.0, [], AvoidanceSettings())
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_CELL.read_text().replace('local_planner = "barrier"', 'local_planner = "rrt"'))
    with pytest.raises(ValueError, match=r"\[fleet\] local_planner: one of barrier, dwa, dwa_passing"):
        load_cell(bad)


def test_the_barrier_planner_is_the_fleets_filter_unchanged():
    robots = {0: RobotMotion(1.0, 1.5, 0.0, 0.25, 0.0), 1: RobotMotion(1.3, 1.5, 3.14159, 0.25, 0.0)}
    wrapped = make_local_planner("barrier", 6.0, 3.0, [], AvoidanceSettings())
    assert wrapped.filter(robots, 0.0) == SafetyFilter(6.0, 3.0, []).filter(robots, 0.0)


def test_dwa_gives_way_to_a_robot_that_keeps_coming():
    """Head-on, 1.5 m apart, the other at 0.5 m/s straight at it: the twist chosen turns off the line."""
    planner = make_local_planner("dwa", 6.0, 3.0, [], AvoidanceSettings())
    robots = {0: RobotMotion(1.0, 1.5, 0.0, 0.25, 0.0), 1: RobotMotion(2.5, 1.5, 3.14159, driven=False)}
    twist = planner.filter(robots, 0.0, goals={0: (5.0, 1.5)}, velocities={1: (-0.5, 0.0)})[0]
    assert abs(twist[1]) > 0.0


@pytest.mark.parametrize("name", ["dwa", "dwa_passing"])
def test_as_the_fleets_filter_dwa_keeps_a_safe_wanted_twist_and_changes_one_that_is_not(name):
    """The fleet controller gives the planner each mission's wanted twist and no goals (as it gives the
    barrier filter): a safe one, turning on the spot to face a target included, comes back unchanged; one
    that drives into a robot standing ahead does not. (Before, DWA made a goal of the twist's straight line
    only, so robots asked to turn towards their targets stood still and every mission timed out.)"""
    planner = make_local_planner(name, 6.0, 3.0, [], AvoidanceSettings())
    alone = {0: RobotMotion(1.0, 1.5, 0.0, 0.0, 1.2)}
    assert planner.filter(alone, 0.0)[0] == (0.0, 1.2)
    assert planner.filter({0: RobotMotion(1.0, 1.5, 0.0, 0.2, 0.1)}, 0.1)[0] == (0.2, 0.1)
    blocked = {0: RobotMotion(1.0, 1.5, 0.0, 0.25, 0.0), 1: RobotMotion(1.35, 1.5, 0.0, driven=False)}
    assert planner.filter(blocked, 0.2)[0] != (0.25, 0.0)


def test_the_reach_of_a_robot_covers_every_manoeuvre_within_its_limits():
    """reach_radius_m bounds how far a robot can get from its constant-velocity prediction: random
    bang-bang twists (the extremes of its limits, switched at random) never take it further."""
    import math

    import numpy as np

    from floorloop.host.fleet.local_planners import Kinematics, reach_radius_m
    from floorloop.sim_bridge.geometry import Pose
    from floorloop.sim_bridge.opponents import BodyLimits, DiffDriveBody

    limits = Kinematics(1.0, 1.0, 0.6, 1.5, 1.06)  # a MiR's
    rng = np.random.default_rng(3)
    times = np.arange(1, 151) * 0.02
    worst = 0.0
    for _ in range(200):
        speed = float(rng.uniform(0.0, 1.0))
        body = DiffDriveBody(Pose(0.0, 0.0, 0.0), BodyLimits(1.0, 1.0, 0.6, 1.5), linear_m_s=speed)
        radius = reach_radius_m(times, speed, 0.0, limits)
        twist = (0.0, 0.0)
        for k, t in enumerate(times):
            if k % int(rng.integers(5, 40)) == 0:
                twist = (float(rng.choice([0.0, 1.0])), float(rng.choice([-1.0, 0.0, 1.0])))
            body.step(0.02, *twist)
            off = math.hypot(body.pose.x_m - speed * t, body.pose.y_m)
            assert off <= radius[k] + 1e-9, (t, off, radius[k])
            worst = max(worst, off / radius[k])
    print(f"closest to the bound: {worst:.2f} of the reach")


@pytest.mark.parametrize("name", ["dwa", "dwa_passing"])
def test_as_the_fleets_filter_dwa_follows_a_route_past_a_parked_robot(name):
    """The single-robot experiment's case on the default cell: robot 2 from its start to target 16 while
    robot 1 stands on target 14. The route the controller plans passes the parked robot closer than the
    0.40 m DWA once kept, and the robot stood beside it until the mission timed out. Followed here with the
    controller's own route following (follow_route) through the planner, in 0.1 s steps: it must arrive,
    and its centre never comes within 0.2 m of the parked robot's (0.14 m bodies touch at 0.198 m)."""
    import math

    from floorloop.host.fleet.controller import follow_route, parked_robot_box
    from floorloop.host.path_planner import Box, PathPlanner

    cell, settings = load_cell(DEFAULT_CELL), FleetSettings()
    start, parked, goal = cell.robots[2], cell.target_positions_m[14], cell.target_positions_m[16]
    boxes = [Box(o.x_min_m, o.y_min_m, o.x_max_m, o.y_max_m) for o in cell.obstacles]
    arena = (cell.arena.length_m, cell.arena.width_m)
    route = PathPlanner(*arena, boxes + [parked_robot_box(parked)], settings.planner_clearance_m).plan(
        (start.x_m, start.y_m), goal)
    planner = make_local_planner(name, *arena, boxes, settings.avoidance)
    x, y, heading, closest, dt = start.x_m, start.y_m, start.heading_rad, math.inf, 0.1
    for step in range(600):
        command = follow_route(route, (x, y, heading), settings)
        if command.arrived and len(route) == 1:
            break
        robots = {2: RobotMotion(x, y, heading, command.linear_m_s, command.angular_rad_s),
                  1: RobotMotion(*parked, 0.0, driven=False)}
        v, w = planner.filter(robots, step * dt)[2]
        heading += w * dt
        x, y = x + v * dt * math.cos(heading), y + v * dt * math.sin(heading)
        closest = min(closest, math.dist((x, y), parked))
    print(f"{name}: {math.dist((x, y), goal) * 1000:.1f} mm from the target after {step * dt:.1f} s; "
          f"closest to the parked robot {closest:.3f} m")
    assert math.dist((x, y), goal) < 0.01 and closest > 0.2
