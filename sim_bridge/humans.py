"""People walking on the MiR's side of the cell, stepped on the sim clock: the cell file's [[human]] (a closed
path at a speed, cells/sensor_specs.py) and [[human_walk]] (waypoints once or in a loop, or a seeded random
walk inside an area; cells/human_specs.py), and anyone placed or removed at run time (the manipulator's
`human` and `human_remove` control verbs, whose payload is a [[human_walk]] table, checked as the loader
checks one).

People are not blind: a person does not walk into a base (a random walker turns away, a scripted one waits
for the way to clear, up to PATIENCE_S, then walks on regardless); cell_bases.py tells a base driving into
someone from someone walking into a base. Each step moves everybody,
then places them by name in the scenes the sensors render (sensors/scene.py's
place_human: the ToF and wrist cameras, every base's laser scanners), and outlines() gives their footprints
for the bases' safety fields (cell_bases.py couples them). Deterministic: the same steps give the same walks
(a random walk draws from its own seeded generator).

    humans = Humans(cell, seed=cell.sim.seed)
    humans.show_in(scene)
    humans.place({"name": "visitor", "waypoints": [[9.0, 3.0], [9.0, 6.0]], "speed_m_s": 1.0})
    humans.step(0.02)
    humans.remove("visitor")
"""
from __future__ import annotations

import math
import threading

import numpy as np
from shapely.geometry import Point

from floorloop.cells.description import CellDescription
from floorloop.cells.human_specs import HumanWalk, walk_from_json
from floorloop.cells.sensor_specs import Human
from floorloop.sim_bridge.geometry import Pose, along_legs, wrap_angle

PERSONAL_SPACE_M = 0.1  # people walk no nearer than this to a base (a moving base may still come nearer to them)
PATIENCE_S = 4.0  # a scripted person waits this long for a base in the way, then walks on regardless


class Walker:
    """One person: where they stand and how they move on."""

    def __init__(self, walk: HumanWalk, seed: int, obstacles: tuple = ()):
        self.walk = walk
        self.body = Human(walk.name, ((0.0, 0.0), (1.0, 0.0)), walk.speed_m_s, walk.width_m, walk.depth_m,
                          walk.height_m, walk.grey)
        self.age_s = 0.0
        self.waited_s = 0.0  # for a base in the way
        self._obstacles = obstacles  # the map's boxes a random walk keeps out of
        if walk.waypoints:
            self.points = np.array(walk.waypoints, float)
            legs = np.diff(np.vstack([self.points, self.points[:1]]) if walk.loop else self.points, axis=0)
            self.legs, self.lengths = legs, np.hypot(legs[:, 0], legs[:, 1])
            self.along_m = 0.0
            self.x_m, self.y_m = self.points[0]
            self.heading_rad = math.atan2(legs[0, 1], legs[0, 0]) if len(legs) else 0.0
        else:
            self.rng = np.random.default_rng(seed)
            area = walk.random
            for _ in range(100):  # a start off the map's obstacles
                self.x_m = float(self.rng.uniform(area.x_min_m + walk.width_m / 2, area.x_max_m - walk.width_m / 2))
                self.y_m = float(self.rng.uniform(area.y_min_m + walk.width_m / 2, area.y_max_m - walk.width_m / 2))
                if self._free(self.x_m, self.y_m):
                    break
            self.heading_rad = float(self.rng.uniform(-math.pi, math.pi))
            self.next_turn_s = float(self.rng.exponential(walk.turn_every_s))

    @property
    def kind(self) -> str:
        if self.walk.random is not None:
            return "random"
        return "standing" if len(self.walk.waypoints) == 1 else ("loop" if self.walk.loop else "path")

    @property
    def walking(self) -> bool:
        if self.age_s < self.walk.start_after_s:
            return False
        return self.walk.random is not None or self.walk.loop or self.along_m < float(self.lengths.sum())

    def pose(self) -> Pose:
        return Pose(float(self.x_m), float(self.y_m), float(self.heading_rad))

    def outline(self, x_m: float | None = None, y_m: float | None = None):
        """The circle round the body's box (a person turns on the spot: the outline does not), shapely, in the world."""
        here = Point(self.x_m if x_m is None else x_m, self.y_m if y_m is None else y_m)
        return here.buffer(math.hypot(self.walk.width_m / 2, self.walk.depth_m / 2), 16)

    def step(self, dt_s: float, bases: list = ()) -> None:
        """One step on; bases: the bases' outlines, which a person does not walk into (they wait, or turn away)."""
        self.age_s += dt_s
        if self.age_s <= self.walk.start_after_s:
            return
        before = (self.x_m, self.y_m, self.heading_rad, getattr(self, "along_m", 0.0))
        if self.walk.random is None:
            self._follow(dt_s)
        else:
            self._wander(dt_s)
        if bases and self._walks_into(before, bases):
            if self.walk.random is not None:  # turns away
                self.x_m, self.y_m = before[0], before[1]
                self.heading_rad = wrap_angle(before[2] + float(self.rng.uniform(math.pi / 2, 3 * math.pi / 2)))
            elif self.waited_s < PATIENCE_S:  # waits where they were for the way to clear
                self.x_m, self.y_m, self.heading_rad, self.along_m = before
                self.waited_s += dt_s
            return  # out of patience: walks on regardless (a person walking into a base)
        self.waited_s = 0.0

    def _walks_into(self, before: tuple, bases: list) -> bool:
        """Whether this step took the person nearer than PERSONAL_SPACE_M to a base they were not already nearer to."""
        now, then = self.outline(), self.outline(before[0], before[1])
        return any(now.distance(b) < PERSONAL_SPACE_M and now.distance(b) < then.distance(b) for b in bases)

    def _follow(self, dt_s: float) -> None:
        total = float(self.lengths.sum())
        if total <= 0.0:
            return  # standing
        self.along_m += self.walk.speed_m_s * dt_s
        s = self.along_m % total if self.walk.loop else min(self.along_m, total)
        self.x_m, self.y_m, self.heading_rad = along_legs(self.points, self.legs, self.lengths, s)

    def _wander(self, dt_s: float) -> None:
        walk, area = self.walk, self.walk.random
        if self.age_s - walk.start_after_s >= self.next_turn_s:
            self.heading_rad = wrap_angle(self.heading_rad + float(self.rng.normal(0.0, 1.0)))
            self.next_turn_s += float(self.rng.exponential(walk.turn_every_s))
        x = self.x_m + walk.speed_m_s * dt_s * math.cos(self.heading_rad)
        y = self.y_m + walk.speed_m_s * dt_s * math.sin(self.heading_rad)
        half = walk.width_m / 2
        inside = area.x_min_m + half <= x <= area.x_max_m - half and area.y_min_m + half <= y <= area.y_max_m - half
        if inside and self._free(x, y):
            self.x_m, self.y_m = x, y
        else:  # the area's edge or a machine ahead: turn back towards the middle, somewhat at random
            middle = ((area.x_min_m + area.x_max_m) / 2, (area.y_min_m + area.y_max_m) / 2)
            self.heading_rad = wrap_angle(math.atan2(middle[1] - self.y_m, middle[0] - self.x_m)
                                          + float(self.rng.uniform(-1.0, 1.0)))

    def _free(self, x_m: float, y_m: float) -> bool:
        half = self.walk.width_m / 2
        return not any(o.x_min_m - half < x_m < o.x_max_m + half and o.y_min_m - half < y_m < o.y_max_m + half
                       for o in self._obstacles)


class Humans:
    def __init__(self, cell: CellDescription, seed: int = 0):
        self.floor = (cell.mir.map.width_m, cell.mir.map.height_m) if cell.mir is not None else None
        self._obstacles = tuple(cell.mir.map.obstacles) if cell.mir is not None else ()
        self._seed = seed
        self._lock = threading.Lock()
        self._walkers: dict[str, Walker] = {}
        self._scenes: list = []
        for h in cell.humans:  # [[human]]: a closed path from its first point at t = 0
            self._walkers[h.name] = Walker(HumanWalk(h.name, h.path, True, None, h.speed_m_s, width_m=h.width_m,
                                                     depth_m=h.depth_m, height_m=h.height_m, grey=h.grey), seed)
        for walk in cell.people.walks:
            self._walkers[walk.name] = Walker(walk, seed + walk.seed, self._obstacles)

    def show_in(self, scene) -> None:
        """Place everybody in this scene (a sensors/scene.py Scene) at every step from now on."""
        with self._lock:
            if all(s is not scene for s in self._scenes):
                self._scenes.append(scene)
            self._show()

    def place(self, payload) -> HumanWalk:
        """Adds (or replaces) a person from a [[human_walk]] table (a dict); ValueError naming what is wrong."""
        walk = walk_from_json(payload, self.floor)
        with self._lock:
            self._walkers[walk.name] = Walker(walk, self._seed + walk.seed, self._obstacles)
            self._show()
        return walk

    def remove(self, name: str) -> None:
        with self._lock:
            if name not in self._walkers:
                raise ValueError(f"no human {name!r} on the floor (people: {', '.join(self._walkers) or 'none'})")
            del self._walkers[name]
            for scene in self._scenes:
                scene.remove_human(name)

    def step(self, dt_s: float, bases: list = ()) -> None:
        """Everybody one step on (bases: the bases' outlines, which people do not walk into), then shown."""
        with self._lock:
            for walker in self._walkers.values():
                walker.step(dt_s, bases)
            self._show()

    def _show(self) -> None:
        for scene in self._scenes:
            for name, walker in self._walkers.items():
                pose = walker.pose()
                scene.place_human(name, pose.x_m, pose.y_m, pose.heading_rad, human=walker.body)

    def outlines(self) -> list[tuple[str, object]]:
        """[("human/<name>", its outline: the circle round the body, a shapely polygon in the world)]."""
        with self._lock:
            return [(f"human/{name}", w.outline()) for name, w in self._walkers.items()]

    def state_dict(self) -> dict:
        with self._lock:
            return {name: {"x_m": w.x_m, "y_m": w.y_m, "heading_rad": w.heading_rad, "kind": w.kind,
                           "walking": w.walking, "speed_m_s": w.walk.speed_m_s}
                    for name, w in self._walkers.items()}
