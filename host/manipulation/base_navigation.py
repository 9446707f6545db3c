"""Human-aware navigation of the MiR: the host plans the base's route round the people its scanners
track (people_watch.py) and sends the MiR along it leg by leg (the MiR plans each leg on its own map,
and its safety fields still slow and stop it: this comes on top); a person who steps onto the rest of
the route cancels the leg under way and the route is planned afresh from where the base stands; when
no route exists the base waits, with a message for the operator, until one does or wait_timeout_s.

The route: host/path_planner.py's shortest path among boxes, grown by the base's clearance: the
MiR map's obstacles and walls, a grid cell wider (but one that holds the goal or the start: a working
position close to a station is the MiR's own last leg), and per person a box round where they are and where they walk in the
next LOOK_AHEAD_S, PERSON_RADIUS_M + KEEP_M from their centre; KEEP_CLOSE_M for a person that close
to the start or the goal; a person closer to the start is left at the room the base has; one closer to
the goal, or touching the base's clearance, makes it wait. A route is given up under way only for a person GIVE_UP_KEEP_M from it, less than any route is
planned with, so a route planned a moment ago is not given up for the same person's measurement noise
(the centre of the returns on a person moves as the base sees them from another side).
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from floorloop.cells.description import CellDescription
from floorloop.host.drivers.mir import MirClient
from floorloop.host.manipulation.people_watch import WALKING_M_S, PeopleWatch
from floorloop.host.path_planner import CORNER_PUSH_M, Box, NoPathError, PathPlanner
from floorloop.host.vision.clouds.humans import Track

BASE_CLEARANCE_M = 0.35  # the MiR's inscribed radius (0.29 m) and a margin, as its own planner inflates
PERSON_RADIUS_M = 0.3  # a track's centre (of the returns on the person's near side) to their far outline
KEEP_M = 0.6  # room between a person and the base's clearance circle, planned with
KEEP_CLOSE_M = 0.2
GIVE_UP_KEEP_M = 0.0  # the person's radius touches the base's clearance circle
LOOK_AHEAD_S = 1.5
MAX_WALK_M_S = 2.0
CHECK_PERIOD_S = 0.25
WAIT_TIMEOUT_S = 60.0

log = logging.getLogger(__name__)
Point = tuple[float, float]


class NavigationBlocked(RuntimeError):
    """No route round the people to the goal for the whole wait; the base stands where it stopped."""


def person_box(track: Track, keep_m: float, look_ahead_s: float = LOOK_AHEAD_S) -> Box:
    """Where the person is and walks in look_ahead_s (a walker's: under WALKING_M_S the track's velocity
    is its noise), grown by their radius and keep_m."""
    ahead = look_ahead_s * min(1.0, MAX_WALK_M_S / track.speed_m_s) if track.speed_m_s >= WALKING_M_S else 0.0
    ax, ay = track.x_m + track.vx_m_s * ahead, track.y_m + track.vy_m_s * ahead
    grow = PERSON_RADIUS_M + keep_m
    return Box(min(track.x_m, ax) - grow, min(track.y_m, ay) - grow, max(track.x_m, ax) + grow, max(track.y_m, ay) + grow)


@dataclass
class HumanAwareBase:
    mir: MirClient
    people: PeopleWatch
    cell: CellDescription
    on_message: Callable[[str], None] = field(default=log.warning)
    wait_timeout_s: float = WAIT_TIMEOUT_S
    replans: int = 0  # routes given up under way, over this navigator's drives
    waits: int = 0  # times the base waited for a route

    def plan(self, start: Point, goal: Point, keep_m: float = KEEP_M) -> list[Point]:
        """Waypoints to goal (included) round the people; NoPathError naming who blocks it."""
        free = [box for box in self._map_boxes() if not (box.grown(BASE_CLEARANCE_M).contains(*goal)
                                                        or box.grown(BASE_CLEARANCE_M).contains(*start))]
        people = self.people.people()
        boxes = [person_box(person, self._keep_for(person, start, goal, keep_m)) for person in people]
        planner = PathPlanner(self.cell.mir.map.width_m, self.cell.mir.map.height_m, free + boxes, BASE_CLEARANCE_M)
        try:
            return planner.plan(start, goal)
        except NoPathError as exc:
            near = ", ".join(f"({p.x_m:.1f}, {p.y_m:.1f}) m" for p in people) or "none seen"
            raise NoPathError(f"{exc}; people at {near}") from None

    @staticmethod
    def _keep_for(person: Track, start: Point, goal: Point, keep_m: float) -> float:
        """The room to keep from this person: keep_m, KEEP_CLOSE_M near the start or the goal, and beside
        the base the room it has (it leaves them at that); NoPathError when they are on the goal or
        touching the base's clearance."""
        core = person_box(person, -PERSON_RADIUS_M)  # where they are and walk to, without their size

        def room(p: Point) -> float:
            outside = max(core.x_min_m - p[0], p[0] - core.x_max_m, core.y_min_m - p[1], p[1] - core.y_max_m)
            return outside - PERSON_RADIUS_M - BASE_CLEARANCE_M

        keep = keep_m if min(room(start), room(goal)) > keep_m else KEEP_CLOSE_M
        if room(start) <= keep:
            keep = room(start) - CORNER_PUSH_M
        for point, what in ((goal, "the goal"), (start, "the base")):
            if room(point) <= max(keep, 0.0):
                walking = f", walking at {person.speed_m_s:.1f} m/s" if person.speed_m_s >= WALKING_M_S else ""
                raise NoPathError(f"a person at ({person.x_m:.1f}, {person.y_m:.1f}) m, "
                                  f"{math.dist(point, (person.x_m, person.y_m)):.2f} m from {what}{walking}")
        return keep

    def _map_boxes(self) -> list[Box]:
        """The map's obstacles and a strip along its walls, a grid cell wider: the MiR plans on a grid
        whose cells are blocked by their centres, so a waypoint closer than a cell to its inflation
        may be one it cannot plan to."""
        m = self.cell.mir.map
        cell = m.resolution_m
        walls = [Box(0.0, 0.0, m.width_m, cell), Box(0.0, m.height_m - cell, m.width_m, m.height_m),
                 Box(0.0, 0.0, cell, m.height_m), Box(m.width_m - cell, 0.0, m.width_m, m.height_m)]
        return walls + [Box(o.x_min_m, o.y_min_m, o.x_max_m, o.y_max_m).grown(cell) for o in m.obstacles]

    def blocked(self, position: Point, rest: Sequence[Point]) -> Track | None:
        """The person close to the rest of the route from position (one whose box the base is already in
        does not count: the base is leaving it, and its safety fields guard that range), or None."""
        line = [position, *rest]
        for person in self.people.people():
            box = person_box(person, GIVE_UP_KEEP_M).grown(BASE_CLEARANCE_M)
            if box.contains(*position):
                continue
            if any(box.crosses(a, b) or box.contains(*b) for a, b in zip(line, line[1:])):
                return person
        return None

    def drive(self, x_m: float, y_m: float, heading_rad: float, timeout_s: float = 300.0) -> None:
        """To (x, y, heading) on the map round the people; NavigationBlocked after waiting for a route,
        the MiR driver's errors (an aborted mission, a timeout) as they come."""
        deadline = time.monotonic() + timeout_s
        goal = (x_m, y_m)
        while True:
            x, y, _ = self.mir.status().pose
            try:
                route = self.plan((x, y), goal)
            except NoPathError as exc:
                self._wait_for_route(goal, str(exc))
                continue
            if self._follow(route, heading_rad, deadline):
                return
            self.replans += 1

    def _follow(self, route: list[Point], heading_rad: float, deadline: float) -> bool:
        """Leg by leg; False when a person stepped onto the rest of it (the leg under way cancelled)."""
        for k, point in enumerate(route):
            last = k == len(route) - 1
            leg_heading = heading_rad if last else math.atan2(route[k + 1][1] - point[1], route[k + 1][0] - point[0])
            queue_id = self.mir.queue_move_to_coordinate(point[0], point[1], leg_heading)
            crossing: list[Track] = []

            def someone_on_the_way(status, rest=route[k:]) -> bool:
                person = self.blocked((status.x_m, status.y_m), rest)
                if person is not None:
                    crossing.append(person)
                return person is not None

            entry = self.mir.wait_for_mission(queue_id, max(deadline - time.monotonic(), 0.0), CHECK_PERIOD_S,
                                              until=someone_on_the_way)
            if entry.state != "Done":
                self.mir.cancel(queue_id)
                p = crossing[-1]
                log.info("base: a person at (%.2f, %.2f) m stepped onto the route; planning afresh", p.x_m, p.y_m)
                return False
        return True

    def _wait_for_route(self, goal: Point, why: str) -> None:
        self.waits += 1
        self.on_message(f"the base waits: no route to ({goal[0]:.2f}, {goal[1]:.2f}) m round the people "
                        f"({why}); it drives on when one clears, for up to {self.wait_timeout_s:.0f} s")
        until = time.monotonic() + self.wait_timeout_s
        while time.monotonic() < until:
            time.sleep(CHECK_PERIOD_S)
            x, y, _ = self.mir.status().pose
            try:
                self.plan((x, y), goal)
            except NoPathError as exc:
                why = str(exc)
                continue
            self.on_message("the way is clear: the base drives on")
            return
        raise NavigationBlocked(f"no route to ({goal[0]:.2f}, {goal[1]:.2f}) m for {self.wait_timeout_s:.0f} s: {why}")
