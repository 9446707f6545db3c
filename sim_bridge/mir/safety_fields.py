"""The MiR's safety scanners' fields, as the base's safety system acts on them (the cell's [mir_safety],
cells/human_specs.py): a protective field and a warning field ahead of the base, both as long as its
speed needs (a MiR switches its scanners' field sets by speed), and what the base does about what is in
them: slow down in the warning field, brake to a stop in the protective field, drive on once the
protective field has been clear for resume_delay_s. An obstacle straight ahead in the warning field is
one the base's navigation sees too: it closes on it no nearer than standoff_m (so it can still turn
on the spot) and stands there; what holds it replan_after_s is planned around (base.py).

What is in the fields is the truth of the floor (people and other bases as footprints, shapely polygons
in the world, given by the world's coupling: sim_bridge/cell_bases.py): what the scanners see of an
obstacle is its outline, and a field is violated when any part of an outline is inside it.

The protective field lies ahead of the front edge, as wide as the body and side_margin_m beside it, as
long as the larger of the base's speed and the speed it is about to drive at needs, so a stopped base
resumes only when the field of the speed it will reach is clear (no creeping up to a standing person).
A base turning on the spot stops for what its body would come within side_margin_m of as it turns on.
"""
from __future__ import annotations

import math

from shapely import affinity
from shapely.geometry import Polygon, box

from floorloop.cells.human_specs import MirSafety
from floorloop.sim_bridge.geometry import Pose

CLEAR, WARNING, PROTECTIVE = "clear", "warning", "protective"
STANDOFF_DECEL_M_S2 = 0.5  # how the base slows towards an obstacle ahead (within its 0.6 m/s^2 ramps)
STANDOFF_TOLERANCE_M = 0.01
TURNING_SPEED_M_S = 0.02  # below this (now and asked for) the base turns on the spot or stands
TURN_LOOKAHEAD_RAD = 0.35  # how far ahead a turn on the spot is checked (about 0.35 s at the base's 1 rad/s)


def footprint(pose: Pose, length_m: float, width_m: float) -> Polygon:
    """A box of length (along the heading) x width centred on the pose, in the world."""
    return _placed(box(-length_m / 2, -width_m / 2, length_m / 2, width_m / 2), pose)


def _placed(shape: Polygon, pose: Pose) -> Polygon:
    turned = affinity.rotate(shape, pose.heading_rad, origin=(0.0, 0.0), use_radians=True)
    return affinity.translate(turned, pose.x_m, pose.y_m)


class SafetyFields:
    """The field shapes of a base of length x width (its centre is its pose) and what is in them, and the
    state of its safety system: CLEAR, WARNING (slow), PROTECTIVE (stopped until clear)."""

    def __init__(self, spec: MirSafety, length_m: float, width_m: float):
        self.spec = spec
        self.length_m, self.width_m = length_m, width_m
        self.state = CLEAR
        self.clear_for_s = 0.0  # how long the protective field has been clear while stopped
        self.protective_stops = 0
        self.blockers: list[str] = []  # what is in the protective field now
        self.held = False  # standing still for what is in the fields (a protective stop, or an obstacle ahead)
        self.held_s = 0.0  # for how long
        self.holds = 0  # how many times it came to stand for something
        self.holding: list[str] = []  # what holds it
        self.obstacles: list[tuple[str, Polygon]] = []  # the floor's people and other bases (the coupling sets it)
        self.protective_length_m = spec.tolerance_m
        self.warning_length_m = spec.warning_length_m(0.0)

    def field(self, pose: Pose, ahead_m: float, side_m: float, behind: bool = True) -> Polygon:
        """From the rear edge along the body's sides (side_m beside it) to ahead_m beyond the front edge
        (behind=False: only the part ahead of the front edge)."""
        half_l, half_w = self.length_m / 2, self.width_m / 2 + side_m
        return _placed(box(-half_l if behind else half_l, -half_w, half_l + ahead_m, half_w), pose)

    def turning_into(self, pose: Pose, turn_rad_s: float) -> list[str]:
        """What the body would come closer to than side_margin_m as it turns on the spot the way it is turning
        (TURN_LOOKAHEAD_RAD ahead); something it is already as close to and turns away from does not count."""
        if abs(turn_rad_s) < 1e-3:
            return []
        now = footprint(pose, self.length_m, self.width_m)
        sweep = [footprint(Pose(pose.x_m, pose.y_m, pose.heading_rad + math.copysign(TURN_LOOKAHEAD_RAD * k / 4, turn_rad_s)),
                           self.length_m, self.width_m) for k in (1, 2, 3, 4)]
        margin = self.spec.side_margin_m
        return [name for name, outline in self.obstacles
                if min(s.distance(outline) for s in sweep) < min(margin, now.distance(outline) - 1e-3)]

    def behind(self, pose: Pose, speed_m_s: float) -> Polygon:
        """The rear scanner's protective field for reversing at a speed."""
        half_l, half_w = self.length_m / 2, self.width_m / 2 + self.spec.side_margin_m
        return _placed(box(-half_l - self.spec.protective_length_m(speed_m_s), -half_w, -half_l, half_w), pose)

    def inside(self, field: Polygon) -> list[str]:
        return [name for name, outline in self.obstacles if field.intersects(outline)]

    def obstacle(self, name: str) -> Polygon | None:
        return next((outline for n, outline in self.obstacles if n == name), None)

    def update(self, dt_s: float, pose: Pose, speed_m_s: float, next_speed_m_s: float, mission_speed_m_s: float,
               turn_rad_s: float = 0.0) -> float | None:
        """One step of the safety system while the base drives (speed: now; next_speed and turn: what its
        follower asks for; mission_speed: what it cruises at). Returns the speed cap: None (free), at most the warning
        speed (less, down to 0, as it closes on an obstacle straight ahead: it stops standoff_m short of it),
        or 0.0 in a protective stop (brake)."""
        spec = self.spec
        self.warning_length_m = spec.warning_length_m(mission_speed_m_s)
        warned = bool(self.inside(self.field(pose, self.warning_length_m, spec.warning_side_margin_m)))
        if warned or self.state != CLEAR:  # it drives on at the warning speed at most
            next_speed_m_s = min(abs(next_speed_m_s), spec.warning_speed_m_s)
        self.protective_length_m = spec.protective_length_m(max(abs(speed_m_s), abs(next_speed_m_s)))
        if max(abs(speed_m_s), abs(next_speed_m_s)) < TURNING_SPEED_M_S:  # turning on the spot: the corners sweep
            self.blockers = self.turning_into(pose, turn_rad_s)
        else:  # driving forwards: ahead of the front edge
            self.blockers = self.inside(self.field(pose, self.protective_length_m, spec.side_margin_m, behind=False))
        warned = warned or bool(self.blockers)
        if self.blockers:
            if self.state != PROTECTIVE:
                self.protective_stops += 1
            self.state, self.clear_for_s = PROTECTIVE, 0.0
        elif self.state == PROTECTIVE:
            self.clear_for_s += dt_s
            if self.clear_for_s >= spec.resume_delay_s:
                self.state = WARNING if warned else CLEAR
        else:
            self.state = WARNING if warned else CLEAR
        cap, holding = None, []
        if self.state == PROTECTIVE:
            cap, holding = 0.0, self.blockers
        elif self.state == WARNING:
            cap = spec.warning_speed_m_s
            ahead = self.inside(self.field(pose, self.warning_length_m, spec.side_margin_m, behind=False))
            if ahead:
                body = footprint(pose, self.length_m, self.width_m)
                room = min(body.distance(self.obstacle(name)) for name in ahead) - spec.standoff_m
                cap = min(cap, math.sqrt(2.0 * STANDOFF_DECEL_M_S2 * room) if room > STANDOFF_TOLERANCE_M else 0.0)
                holding = ahead if cap == 0.0 else []
        held = bool(holding) and abs(speed_m_s) < 0.01
        self.holds += held and not self.held
        self.held = held
        self.held_s = self.held_s + dt_s if self.held else 0.0
        self.holding = holding
        return cap

    def idle(self) -> None:
        """Not driving: no field acts (the state clears with the goal)."""
        self.state, self.blockers, self.clear_for_s = CLEAR, [], 0.0
        self.held, self.held_s, self.holding = False, 0.0, []

    def state_dict(self) -> dict:
        return {"state": self.state, "protective_length_m": self.protective_length_m,
                "warning_length_m": self.warning_length_m, "protective_stops": self.protective_stops,
                "blockers": list(self.blockers), "held": self.held, "held_s": self.held_s, "holds": self.holds, "holding": list(self.holding)}

    @staticmethod
    def bounds(outline: Polygon, margin_m: float) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of an outline grown by margin_m: the box the planner keeps away from."""
        x0, y0, x1, y1 = outline.bounds
        return x0 - margin_m, x1 + margin_m, y0 - margin_m, y1 + margin_m


def contact(a: Polygon, b: Polygon) -> bool:
    return bool(a.intersects(b)) and not math.isclose(a.intersection(b).area, 0.0, abs_tol=1e-9)
