"""The cell file's sections for people walking on the MiR's side and for the bases' safety fields (types
and checks; description.py loads them, as every other section):

- [[human_walk]]: a person on the MiR's floor, walking scripted waypoints at a speed, once (then standing
  at the last point; one point: standing there) or in a loop, or a seeded random walk inside an area.
  The same table is the payload of the manipulator's `human` control verb (walk_from_json), so a person
  placed at run time is checked exactly as a cell file's is:

      [[human_walk]]
      name = "visitor"
      waypoints = [[9.0, 3.0], [9.0, 6.0]]    # m on the MiR's map
      speed_m_s = 1.0
      start_after_s = 4.0                      # stands at the first point until then (sim time)

      [[human_walk]]
      name = "wanderer"
      random = { x_min_m = 7.0, x_max_m = 12.0, y_min_m = 3.5, y_max_m = 6.5 }
      speed_m_s = 0.8
      seed = 3

- [mir_safety]: the fields of every MiR base's safety scanners (SICK S300 class; a MiR switches field
  sets by its speed): the protective field reaches protective_length_m(v) = v * response_time_s +
  v^2 / (2 brake_decel_m_s2) + tolerance_m ahead of the front edge (the stopping distance, ISO 13855's
  S = K T + C shape), side_margin_m beside the body; the warning field warning_extra_m further and
  warning_side_margin_m beside. In the warning field the base slows to warning_speed_m_s; in the
  protective field it stops, and drives on resume_delay_s after the field is clear; it closes on an
  obstacle straight ahead no nearer than standoff_m; an obstacle that keeps it standing replan_after_s is
  planned around (0: never).

[[human]] (cells/sensor_specs.py: people walking a closed path) stays as it is; the emulator walks both.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from floorloop.cells.checks import Invalid, _positive
from floorloop.cells.mir_bases import _NAME  # a zenoh key chunk: in state keys and the scene's body names

if TYPE_CHECKING:
    from floorloop.cells.description import CellDescription

HUMAN_SECTIONS = frozenset({"human_walk", "mir_safety"})
MAX_WALK_SPEED_M_S = 3.0  # a person running; ISO 13855 takes 1.6 m/s for walking


@dataclass(frozen=True)
class WalkArea:
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class HumanWalk:
    name: str
    waypoints: tuple[tuple[float, ...], ...] = ()  # [[x_m, y_m], ...]; one point: standing
    loop: bool = False  # back to the first point and round again
    random: WalkArea | None = None  # instead of waypoints: a random walk inside this area
    speed_m_s: float = 1.0
    seed: int = 0  # the random walk's (added to the cell's [sim] seed)
    turn_every_s: float = 3.0  # the random walk's mean time between new headings
    start_after_s: float = 0.0  # stands at its start until this sim time
    width_m: float = 0.5  # the body, as sensor_specs.Human's
    depth_m: float = 0.3
    height_m: float = 1.75
    grey: float = 0.35


@dataclass(frozen=True)
class MirSafety:
    enabled: bool = True
    response_time_s: float = 0.2  # the scanner's (two 80 ms scans) and the brakes' reaction
    brake_decel_m_s2: float = 1.2  # a protective stop brakes harder than the base's 0.6 m/s^2 ramps
    tolerance_m: float = 0.1  # the scanner's measurement supplement: the field's length at standstill
    side_margin_m: float = 0.1
    warning_extra_m: float = 1.0
    warning_side_margin_m: float = 0.6  # wide: a base or a person crossing is seen before it is in the way
    warning_speed_m_s: float = 0.3
    resume_delay_s: float = 1.0
    replan_after_s: float = 5.0
    replan_margin_m: float = 0.15  # kept from a standing obstacle beyond the planner's own inflation
    standoff_m: float = 0.4  # the base stops this short of an obstacle straight ahead (room to turn on the spot)

    def protective_length_m(self, speed_m_s: float) -> float:
        """How far ahead of the front edge the protective field reaches at a speed (the stopping distance)."""
        v = abs(speed_m_s)
        return v * self.response_time_s + v * v / (2.0 * self.brake_decel_m_s2) + self.tolerance_m

    def warning_length_m(self, speed_m_s: float) -> float:
        return self.protective_length_m(speed_m_s) + self.warning_extra_m


@dataclass(frozen=True)
class HumanSections:
    walks: tuple[HumanWalk, ...] = ()  # [[human_walk]]
    safety: MirSafety = MirSafety()  # [mir_safety]


def human_sections(raw: dict, entries, optional) -> HumanSections:
    """The sections from the file's tables, built by the loader's own entries() and optional()."""
    return HumanSections(entries(raw, "human_walk", HumanWalk, "name"), optional(raw, "mir_safety", MirSafety) or MirSafety())


def check_walk(walk: HumanWalk, where: str, floor: tuple[float, float] | None) -> None:
    """Invalid(key, reason) unless the walk can be walked: a name, waypoints or an area (on the floor
    (width, height) when given), a person's speed and size."""
    if not _NAME.fullmatch(walk.name):
        raise Invalid(f"{where} name", "is letters, digits, _ and - (it names the person in the state and the scene)")
    if not walk.waypoints and walk.random is None:
        raise Invalid(f"{where} waypoints", "missing: give waypoints = [[x_m, y_m], ...] (one point: standing there) "
                                            "or random = { x_min_m, x_max_m, y_min_m, y_max_m }")
    if walk.waypoints and walk.random is not None:
        raise Invalid(f"{where} random", "waypoints or random, not both")
    for k, point in enumerate(walk.waypoints):
        if len(point) != 2:
            raise Invalid(f"{where} waypoints[{k}]", f"is [x_m, y_m], not {list(point)}")
        _on_floor(point[0], point[1], f"{where} waypoints[{k}]", floor)
    if walk.loop and len(walk.waypoints) < 2:
        raise Invalid(f"{where} loop", "a loop needs two or more waypoints")
    area = walk.random
    if area is not None:
        if not (area.x_max_m - area.x_min_m >= walk.width_m and area.y_max_m - area.y_min_m >= walk.width_m):
            raise Invalid(f"{where} random", f"the area must be at least the person's width ({walk.width_m} m) each way")
        _on_floor(area.x_min_m, area.y_min_m, f"{where} random", floor)
        _on_floor(area.x_max_m, area.y_max_m, f"{where} random", floor)
    if not 0.0 < walk.speed_m_s <= MAX_WALK_SPEED_M_S:
        raise Invalid(f"{where} speed_m_s", f"is a person's speed, 0 to {MAX_WALK_SPEED_M_S:g} m/s, not {walk.speed_m_s}")
    if not walk.turn_every_s > 0:
        raise Invalid(f"{where} turn_every_s", f"must be positive, not {walk.turn_every_s}")
    if walk.start_after_s < 0:
        raise Invalid(f"{where} start_after_s", f"must not be negative, not {walk.start_after_s}")
    for key in ("width_m", "depth_m", "height_m"):
        if not 0.0 < getattr(walk, key) <= 3.0:
            raise Invalid(f"{where} {key}", f"is a person's size, 0 to 3 m, not {getattr(walk, key)}")
    if not 0.0 <= walk.grey <= 1.0:
        raise Invalid(f"{where} grey", f"is 0 (black) to 1 (white), not {walk.grey}")


def _on_floor(x_m: float, y_m: float, where: str, floor: tuple[float, float] | None) -> None:
    if floor is not None and not (0.0 <= x_m <= floor[0] and 0.0 <= y_m <= floor[1]):
        raise Invalid(where, f"({x_m:g}, {y_m:g}) is off the MiR's map (0-{floor[0]:g} x 0-{floor[1]:g} m)")


def check_humans(cell: CellDescription) -> None:
    """Every [[human_walk]] walkable, one name per person ([[human]] and [[human_walk]] together), the
    safety fields' numbers physical."""
    floor = (cell.mir.map.width_m, cell.mir.map.height_m) if cell.mir is not None else None
    names = {h.name for h in cell.humans}
    for walk in cell.people.walks:
        where = f"[[human_walk]] {walk.name}"
        if walk.name in names:
            raise Invalid(f"{where} name", "another [[human]] or [[human_walk]] has this name")
        names.add(walk.name)
        check_walk(walk, where, floor)
    safety = cell.people.safety
    _positive(safety, "[mir_safety]", "response_time_s", "brake_decel_m_s2", "tolerance_m", "warning_speed_m_s")
    for key in ("side_margin_m", "warning_extra_m", "warning_side_margin_m", "resume_delay_s", "replan_after_s",
                "replan_margin_m", "standoff_m"):
        if getattr(safety, key) < 0:
            raise Invalid(f"[mir_safety] {key}", f"must not be negative, not {getattr(safety, key)}")
    if safety.warning_side_margin_m < safety.side_margin_m:
        raise Invalid("[mir_safety] warning_side_margin_m", "the warning field is at least as wide as the protective one")


def walk_from_json(value, floor: tuple[float, float] | None) -> HumanWalk:
    """A [[human_walk]] table from a control verb's JSON object (a dict), checked as the loader checks the
    file's; ValueError naming the key and the reason."""
    from floorloop.cells.description import _build  # description.py imports this module

    if not isinstance(value, dict):
        raise ValueError(f"a human is a JSON object (a [[human_walk]] table), not {type(value).__name__}")
    name = value.get("name")
    where = f"human {name!r}" if isinstance(name, str) else "human"
    try:
        walk = _build(HumanWalk, value, where)
        check_walk(walk, where, floor)
    except Invalid as error:
        raise ValueError(f"{error.key}: {error.reason}") from None
    if any(not math.isfinite(c) for p in walk.waypoints for c in p):
        raise ValueError(f"{where} waypoints: finite numbers only")
    return walk
