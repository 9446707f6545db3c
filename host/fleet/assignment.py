"""Which robot goes to which target: the assignment that minimises the total path length
(the Hungarian method, as scipy implements it), with path lengths around obstacles; optionally no
robot to a target closer than a given distance (an experiment's trials must drive)."""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from floorloop.host.path_planner import NoPathError, PathPlanner

UNREACHABLE_COST_M = 1e6


def assign_targets(planner: PathPlanner, robots: dict[int, tuple[float, float]],
                   targets: dict[int, tuple[float, float]], min_distance_m: float = 0.0) -> dict[int, int]:
    """robot id -> target id for min(len(robots), len(targets)) pairs, minimising the summed path length;
    a robot closer to a target than min_distance_m is never sent to it (so a pair may be missing)."""
    robot_ids, target_ids = sorted(robots), sorted(targets)
    cost = np.empty((len(robot_ids), len(target_ids)))
    for i, robot_id in enumerate(robot_ids):
        for j, target_id in enumerate(target_ids):
            if math.dist(robots[robot_id], targets[target_id]) < min_distance_m:
                cost[i, j] = UNREACHABLE_COST_M
                continue
            try:
                cost[i, j] = planner.path_length_m(robots[robot_id], targets[target_id])
            except NoPathError:
                cost[i, j] = UNREACHABLE_COST_M
    rows, cols = linear_sum_assignment(cost)
    return {robot_ids[i]: target_ids[j] for i, j in zip(rows, cols) if cost[i, j] < UNREACHABLE_COST_M}
