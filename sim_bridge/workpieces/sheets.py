"""A wood sheet and what decides whether the vacuum module holds it and where it ends up.

Sheet frame: origin at its top-left corner on its lower face, x along its length, y along its width,
z up (the printed face is at z = thickness). A sheet lies on a support (the MiR's sheet fixture, the
printer's vacuum screen, the cutter's bed), in that support's corner frame (cells/workpiece_specs.py:
where an aligned sheet's corner sits); its pose there is its placement error.

- cups_sealed: a 25 mm cup seals when its whole lip is on the sheet, close to its face and parallel;
- peel_force_n: the printer's vacuum screen holds the whole sheet down; lifting it at a point peels the
  corner triangle in front of that point off the screen first (the sheet bends), so the force needed
  grows with the square of the distance from the nearest corner: a pick near a corner comes free, one
  at the centre does not (the reference's finding);
- Corner.push: a sheet pushed into a corner's two stops comes to rest against them when its error at
  touch-down was inside the capture range (the stops' chamfers guide it), to the stops' residual;
  outside it, its edge rides on a stop and it keeps its error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from floorloop.cells.sensor_specs import invert
from floorloop.cells.workpiece_specs import FixtureCorner, SheetSpec, VacuumModuleSpec
from floorloop.sim_bridge.workpieces.planar import on_surface, planar, tilt_rad

BLANK, PRINTED, CUT, SURPLUS = "blank", "printed", "cut", "surplus"


@dataclass
class Sheet:
    id: str
    spec: SheetSpec
    state: str = BLANK
    support: str = "mir"  # mir, printer, laser_cutter, module (held), waste, dropped
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))  # in the support's corner frame (module: in its frame)
    print_marks_m: list | None = None  # where the printed corner rectangles are, in the sheet frame
    cut_holes_m: list | None = None
    tags: int = 0
    touchdown_error: tuple[float, float, float] | None = None  # (x, y, yaw) when it last touched a corner's surface
    aligned: bool = False
    residual: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the stops' residual once aligned
    on_surplus: bool = False  # laid onto the last sheet's surplus: not in the cutter's fixture
    cut: bool = False  # it went through the cutter (its tags dropped out; what is left is surplus)
    events: list = field(default_factory=list)

    def corners(self) -> np.ndarray:
        """Its four outline corners in its own frame (x, y)."""
        length, width = self.spec.length_m, self.spec.width_m
        return np.array([[0, 0], [length, 0], [length, width], [0, width]], float)

    def to_dict(self, world: np.ndarray | None) -> dict:
        x, y, yaw = planar(self.pose)
        out = {"id": self.id, "state": self.state, "support": self.support, "tags": int(self.tags),
               "pose_in_support": [x, y, float(self.pose[2, 3]), yaw], "aligned": bool(self.aligned),
               "on_surplus": bool(self.on_surplus), "cut": bool(self.cut), "print_marks_m": self.print_marks_m, "cut_holes_m": self.cut_holes_m,
               "events": self.events[-20:]}
        if world is not None:
            wx, wy, wyaw = planar(world)
            out["pose_world"] = [wx, wy, float(world[2, 3]), wyaw]
        return out


def cup_centres(module: VacuumModuleSpec) -> np.ndarray:
    """The four cups' centres in the module frame (the cups' plane, its centre)."""
    half_x, half_y = module.cup_spacing_m[0] / 2, module.cup_spacing_m[1] / 2
    return np.array([[-half_x, -half_y, 0], [half_x, -half_y, 0], [half_x, half_y, 0], [-half_x, half_y, 0]], float)


def cups_sealed(module: VacuumModuleSpec, module_to_world: np.ndarray, sheet: Sheet,
                sheet_to_world: np.ndarray) -> int:
    """How many cups seal on the sheet's face (its lip whole on it, within seal height, parallel)."""
    relative = invert(sheet_to_world) @ module_to_world
    if tilt_rad(relative) > module.seal_tilt_rad:
        return 0
    radius = module.cup_diameter_m / 2
    sealed = 0
    for cup in cup_centres(module):
        x, y, z = (relative @ np.append(cup, 1.0))[:3]
        inside = radius <= x <= sheet.spec.length_m - radius and radius <= y <= sheet.spec.width_m - radius
        if inside and abs(z - sheet.spec.thickness_m) <= module.seal_height_m:
            sealed += 1
    return sealed


def holding_force_n(module: VacuumModuleSpec, sealed: int) -> float:
    return sealed * math.pi * (module.cup_diameter_m / 2) ** 2 * module.cup_vacuum_pa


def peel_force_n(sheet: SheetSpec, screen_vacuum_pa: float, grip_x_m: float, grip_y_m: float) -> float:
    """The screen's pull to overcome when lifting at (x, y) of the sheet frame: the corner triangle
    cut off by the line through that point across the nearest corner's bisector."""
    best = math.inf
    for cx, cy in ((0, 0), (sheet.length_m, 0), (sheet.length_m, sheet.width_m), (0, sheet.width_m)):
        along = (abs(grip_x_m - cx) + abs(grip_y_m - cy)) / math.sqrt(2)
        best = min(best, along)
    area = min(best ** 2, sheet.length_m * sheet.width_m)  # legs of along * sqrt(2): area along^2
    return screen_vacuum_pa * area


@dataclass
class Corner:
    """A fixture corner (cells/workpiece_specs.py FixtureCorner) with the stops' residual drawn from rng."""
    spec: FixtureCorner
    rng: np.random.Generator
    surface_tolerance_m: float = 0.0015

    def touching(self, sheet_in_corner: np.ndarray) -> bool:
        """The sheet's lower face is on the corner's surface, its corner near the corner's stops."""
        return (abs(sheet_in_corner[2, 3]) <= self.surface_tolerance_m and tilt_rad(sheet_in_corner) < 0.05
                and float(np.hypot(sheet_in_corner[0, 3], sheet_in_corner[1, 3])) < 0.05)

    def within_capture(self, error: tuple[float, float, float]) -> bool:
        x, y, yaw = error
        return max(abs(x), abs(y)) <= self.spec.capture_m and abs(yaw) <= self.spec.capture_rad

    def push(self, sheet: Sheet, sheet_in_corner: np.ndarray) -> np.ndarray:
        """Where the sheet is when the module holds it at sheet_in_corner on this corner's surface:
        pressed into both stops (past them by the module's travel) it rests against them, if its
        touch-down error was within the capture range; else where the module holds it."""
        x, y, yaw = planar(sheet_in_corner)
        if sheet.touchdown_error is None:
            sheet.touchdown_error = (x, y, yaw)
            sheet.events.append(f"touched down on {self.spec.on} at ({x * 1000:.2f}, {y * 1000:.2f}) mm, "
                                f"{math.degrees(yaw):.3f} deg")
        if sheet.on_surplus or not self.within_capture(sheet.touchdown_error):
            return sheet_in_corner
        if sheet.aligned:
            # against the stops: it cannot go into them, it follows the module away from them
            rx, ry, ryaw = sheet.residual
            pressed = x <= rx and y <= ry
            return on_surface(max(x, rx), max(y, ry), ryaw if pressed else yaw)
        # The sheet's corner and the end of each edge along the stops: both edges in contact.
        corners = (on_surface(x, y, yaw) @ np.column_stack([sheet.corners(), np.zeros(4), np.ones(4)]).T)[:2].T
        into_x = min(corners[0, 0], corners[3, 0])  # the edge along y against the stop at x = 0
        into_y = min(corners[0, 1], corners[1, 1])
        if into_x < -0.0003 and into_y < -0.0003:
            if not sheet.aligned:
                sheet.aligned = True
                sheet.residual = (self.rng.normal(0, self.spec.residual_m), self.rng.normal(0, self.spec.residual_m),
                                  self.rng.normal(0, self.spec.residual_rad))
                sheet.events.append(f"pushed against the {self.spec.on} stops")
            rx, ry, ryaw = sheet.residual
            return on_surface(rx, ry, ryaw)
        return sheet_in_corner


def marks_in_sheet(error_in_corner: np.ndarray, nominal_m) -> list[list[float]]:
    """Where a station that marks at nominal_m of its corner frame puts them on a sheet lying with
    error_in_corner (the sheet frame in the corner frame): in the sheet frame."""
    to_sheet = invert(error_in_corner)
    return [[float(v) for v in (to_sheet @ np.array([mx, my, 0.0, 1.0]))[:2]] for mx, my in nominal_m]
