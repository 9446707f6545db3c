"""Shortest paths on the floor around obstacles, for a robot of a given clearance.

Obstacles are axis-aligned boxes; each is grown by the clearance (the robot's half-diagonal plus a
margin), and the arena shrinks by it. The shortest path among grown boxes bends only at their
corners, so the planner searches the visibility graph of start, goal and the corners (Dijkstra).
Corners are pushed out by a millimetre so a path may touch a grown box but never cut into it.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

CORNER_PUSH_M = 0.001


class NoPathError(RuntimeError):
    """The goal cannot be reached without crossing an obstacle or leaving the arena."""


@dataclass(frozen=True)
class Box:
    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float

    def grown(self, by_m: float) -> Box:
        return Box(self.x_min_m - by_m, self.y_min_m - by_m, self.x_max_m + by_m, self.y_max_m + by_m)

    def contains(self, x_m: float, y_m: float) -> bool:
        return self.x_min_m < x_m < self.x_max_m and self.y_min_m < y_m < self.y_max_m

    def corners(self) -> list[tuple[float, float]]:
        return [(self.x_min_m, self.y_min_m), (self.x_max_m, self.y_min_m), (self.x_max_m, self.y_max_m),
                (self.x_min_m, self.y_max_m)]

    def crosses(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Whether the open segment a-b passes through the box's interior (Liang-Barsky clipping)."""
        t0, t1 = 0.0, 1.0
        dx, dy = b[0] - a[0], b[1] - a[1]
        for p, q in ((-dx, a[0] - self.x_min_m), (dx, self.x_max_m - a[0]),
                     (-dy, a[1] - self.y_min_m), (dy, self.y_max_m - a[1])):
            if p == 0:
                if q <= 0:
                    return False
                continue
            t = q / p
            if p < 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
            if t0 >= t1:
                return False
        return t1 - t0 > 1e-9


class PathPlanner:
    def __init__(self, arena_length_m: float, arena_width_m: float, obstacles: list[Box], clearance_m: float):
        self.clearance_m = clearance_m
        self.free = Box(clearance_m, clearance_m, arena_length_m - clearance_m, arena_width_m - clearance_m)
        self.boxes = [box.grown(clearance_m) for box in obstacles]
        pushed = [box.grown(CORNER_PUSH_M) for box in self.boxes]
        self._corners = [c for box in pushed for c in box.corners() if self._is_free(c)]

    def _is_free(self, point: tuple[float, float]) -> bool:
        x, y = point
        inside_arena = self.free.x_min_m <= x <= self.free.x_max_m and self.free.y_min_m <= y <= self.free.y_max_m
        return inside_arena and not any(box.contains(x, y) for box in self.boxes)

    def _visible(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        # A robot that has ended up inside a grown box (pushed, or parked close) may leave it.
        return not any(box.crosses(a, b) and not box.contains(*a) for box in self.boxes)

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> list[tuple[float, float]]:
        """Waypoints from start (excluded) to goal (included)."""
        if not self._is_free(goal):
            raise NoPathError(f"goal {goal} is inside an obstacle or too close to a wall")
        nodes = [start, goal] + self._corners
        best = {0: 0.0}
        previous: dict[int, int] = {}
        queue = [(0.0, 0)]
        while queue:
            cost, i = heapq.heappop(queue)
            if i == 1:
                break
            if cost > best[i]:
                continue
            for j in range(1, len(nodes)):
                if j == i or not self._visible(nodes[i], nodes[j]):
                    continue
                candidate = cost + math.dist(nodes[i], nodes[j])
                if candidate < best.get(j, math.inf):
                    best[j], previous[j] = candidate, i
                    heapq.heappush(queue, (candidate, j))
        if 1 not in best:
            raise NoPathError(f"no path from {start} to {goal}")
        path, node = [], 1
        while node != 0:
            path.append(nodes[node])
            node = previous[node]
        return path[::-1]

    def path_length_m(self, start: tuple[float, float], goal: tuple[float, float]) -> float:
        points = [start] + self.plan(start, goal)
        return sum(math.dist(a, b) for a, b in zip(points, points[1:]))
