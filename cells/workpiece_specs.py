"""The cell file's [workpieces] section: what the mobile manipulator's tasks handle and how it behaves
(types and checks; description.py loads it like every other section). The emulator
(sim_bridge/workpieces/) makes these the physics; the host (host/manipulation/) plans with the same
numbers, as an engineer plans with a fixture's drawing.

- the wood sheet (size, thickness, the test pattern of the reference: corner rectangles 32.5/527.5 mm x
  23/351 mm from the top-left corner for printing, holes 27.5/522.5 x 18/346 mm from the top-right for
  cutting), the tags per sheet, the blanks in the MiR's sheet fixture;
- the vacuum module (four 25 mm cups 238 x 166 mm apart, the handle the gripper holds it by, how many
  cups must seal), the printer's vacuum screen pull, the fixture corners' capture range;
- job durations (printer 2.4 s per tag, cutter per tag), the cutter's lid (hinge, handle, opening);
- the charging plug and socket (capture range from the chamfer: lateral and angular);
- the gripper's fingertip point on the flange (the TCP the tasks plan with);
- the arm's collaborative limits (speeds within the UR5e's, below them as a shared cell's risk
  assessment would set), and the human distance at which the arm must stand still.

Places are (x_m, y_m, yaw_rad) on a station's top (the station frame of cells/sensor_specs.py) or the
MiR's top (the MiR frame, x forward); a corner's frame is where the sheet's reference corner sits when
aligned, x along the sheet's length, y along its width.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from floorloop.cells.checks import Invalid, _positive


@dataclass(frozen=True)
class Place:
    x_m: float
    y_m: float
    yaw_rad: float = 0.0
    z_m: float = 0.0  # above the top it is on


@dataclass(frozen=True)
class SheetSpec:
    length_m: float = 0.56
    width_m: float = 0.374
    thickness_m: float = 0.004
    mass_kg: float = 0.5
    tags: int = 90
    blanks: int = 10  # in the MiR's sheet fixture at the start
    print_marks_m: tuple[tuple[float, ...], ...] = ((0.0325, 0.023), (0.5275, 0.023), (0.0325, 0.351),
                                                   (0.5275, 0.351))  # from the top-left corner
    cut_holes_m: tuple[tuple[float, ...], ...] = ((0.0275, 0.018), (0.5225, 0.018), (0.0275, 0.346),
                                                 (0.5225, 0.346))  # from the top-right corner
    loading_error_m: float = 0.002  # 1 sigma of how a person lays blanks in the MiR's fixture


@dataclass(frozen=True)
class VacuumModuleSpec:
    cup_diameter_m: float = 0.025
    cup_spacing_m: tuple[float, ...] = (0.238, 0.166)  # along the sheet's length, its width
    min_sealed_cups: int = 3
    cup_vacuum_pa: float = 60_000.0  # below atmosphere when sealed (the ejector's)
    seal_height_m: float = 0.002  # a cup seals within this of the surface
    seal_tilt_rad: float = 0.05
    handle_width_m: float = 0.03  # between the gripper's fingers
    handle_height_m: float = 0.09  # from the cups' plane to the grasp point
    fixture: Place = Place(-0.12, 0.215, 0.0, 0.05)  # on the MiR's top: the module's cups' centre when parked


@dataclass(frozen=True)
class FixtureCorner:
    """A corner two stops make: a sheet pushed into it within the capture range is aligned to it."""
    on: str  # a station name, or "mir"
    corner: Place
    capture_m: float = 0.006
    capture_rad: float = 0.04
    residual_m: float = 0.00005  # 1 sigma left by the stops (their machining, the sheet's edge)
    residual_rad: float = 0.0002


@dataclass(frozen=True)
class LidSpec:
    hinge: Place = Place(0.0, 0.0, 0.0, 0.03)  # the hinge axis runs along x through here
    handle: Place = Place(0.0, 0.43, 0.0, 0.07)  # closed lid, on its front edge
    handle_width_m: float = 0.02
    open_rad: float = 0.4  # fully open (its stops): the bed is clear below the raised front edge
    closed_below_rad: float = 0.02  # the interlock's switch
    handle_tolerance_m: float = 0.008  # off the handle's arc before the lid resists (a protective stop)


@dataclass(frozen=True)
class ConnectorSpec:
    """The plug's pins and the socket's slot holes: a simple 3-pin industrial connector (square pins in a
    row along the socket's x, the middle one the earth), the socket's slots centred on its mouth, the
    plug's pins on its face. The plug's face (body length x depth x height) is what the ToF camera sees
    in its holder: it rests there face up, pins pointing at the camera."""
    pins: int = 3
    pitch_m: float = 0.016  # between neighbouring pins (and slots), centre to centre
    pin_width_m: float = 0.006  # square pins
    pin_length_m: float = 0.018  # protruding from the plug's face
    slot_width_m: float = 0.008  # square slots: the pin's width plus clearance
    slot_depth_m: float = 0.02  # below the socket's mouth
    body_m: tuple[float, ...] = (0.05, 0.035, 0.04)  # the plug's body: length, depth, height (its face on top)

    def offsets_m(self) -> list[float]:
        """The pins' (and slots') centres along the connector's x, symmetric about its centre."""
        return [(k - (self.pins - 1) / 2) * self.pitch_m for k in range(self.pins)]


@dataclass(frozen=True)
class PlugSpec:
    holder: Place = Place(-0.22, -0.1, 0.0, 0.06)  # on the charger's top: the plug's grasp point when parked
    socket: Place = Place(0.22, -0.12, 0.0, 0.01)  # the socket's mouth
    grip_width_m: float = 0.025
    grasp_to_tip_m: float = 0.06  # from the grasp point down to the pins' tips
    insertion_depth_m: float = 0.02
    capture_lateral_m: float = 0.003  # the socket's chamfer
    capture_angle_rad: float = 0.05  # tilt of the plug's axis from the socket's
    capture_twist_rad: float = 0.06  # about the axis: the pins against the slots
    charge_power_w: float = 600.0
    connector: ConnectorSpec = ConnectorSpec()


@dataclass(frozen=True)
class ArmLimits:
    """Collaborative settings (the UR5e's own limits: joints 180 deg/s, TCP about 1 m/s)."""
    joint_speed_rad_s: float = 1.0
    joint_acceleration_rad_s2: float = 1.4
    tcp_speed_m_s: float = 0.25
    tcp_acceleration_m_s2: float = 1.0
    fine_speed_m_s: float = 0.03  # pushing, inserting, the last centimetres
    human_stop_distance_m: float = 1.0  # the arm does not move with a human closer than this to its base


@dataclass(frozen=True)
class WorkpieceSpec:
    sheet: SheetSpec = SheetSpec()
    vacuum_module: VacuumModuleSpec = VacuumModuleSpec()
    # the MiR's sheet rack (over the calibration plate, on posts), the printer's screen corner near its
    # front edge, the cutter's bed corner under its lid (turned: the sheet's width runs into the cutter)
    sheet_fixture: FixtureCorner = FixtureCorner("mir", Place(-0.44, -0.27, 0.0, 0.03), 0.01, 0.05)
    printer_corner: FixtureCorner = FixtureCorner("printer", Place(-0.30, -0.38, 0.0, 0.002))
    cutter_corner: FixtureCorner = FixtureCorner("laser_cutter", Place(0.28, 0.42, 3.141592653589793, 0.01))
    screen_vacuum_pa: float = 2500.0  # the printer's vacuum screen, under the whole sheet
    printer_s_per_tag: float = 2.4
    cutter_s_per_tag: float = 0.6
    lid: LidSpec = LidSpec()
    surplus_in_cutter: bool = True  # the last sheet's surplus lies in the cutter at the start
    plug: PlugSpec = PlugSpec()
    fingertip_z_m: float = 0.16  # the gripper's fingertip point on the flange's z axis
    arm: ArmLimits = ArmLimits()


UR5E_MAX_JOINT_SPEED_RAD_S = math.pi
UR5E_MAX_TCP_SPEED_M_S = 1.0


def check_workpieces(spec: WorkpieceSpec | None, station_names: set[str]) -> None:
    """What the types cannot say about [workpieces]."""
    if spec is None:
        return
    sheet, module, arm = spec.sheet, spec.vacuum_module, spec.arm
    for name in ("length_m", "width_m", "thickness_m", "mass_kg"):
        if not getattr(sheet, name) > 0:
            raise Invalid(f"[workpieces.sheet] {name}", "must be positive")
    if sheet.tags < 1 or sheet.blanks < 0:
        raise Invalid("[workpieces.sheet] tags", "at least 1 tag a sheet, and blanks >= 0")
    for key, marks in (("print_marks_m", sheet.print_marks_m), ("cut_holes_m", sheet.cut_holes_m)):
        if len(marks) != 4 or any(len(m) != 2 or not (0 < m[0] < sheet.length_m and 0 < m[1] < sheet.width_m)
                                  for m in marks):
            raise Invalid(f"[workpieces.sheet] {key}", "four [x_m, y_m] inside the sheet")
    if len(module.cup_spacing_m) != 2 or not 1 <= module.min_sealed_cups <= 4:
        raise Invalid("[workpieces.vacuum_module]", "cup_spacing_m is [along, across]; min_sealed_cups 1-4")
    if module.cup_spacing_m[0] + module.cup_diameter_m > sheet.length_m or \
            module.cup_spacing_m[1] + module.cup_diameter_m > sheet.width_m:
        raise Invalid("[workpieces.vacuum_module] cup_spacing_m", "the cups do not fit on the sheet")
    for key in ("sheet_fixture", "printer_corner", "cutter_corner"):
        corner = getattr(spec, key)
        if corner.on != "mir" and corner.on not in station_names:
            raise Invalid(f"[workpieces.{key}] on", f"{corner.on!r} is not a [[station]] (or \"mir\")")
        if not (corner.capture_m > 0 and corner.capture_rad > 0):
            raise Invalid(f"[workpieces.{key}]", "capture_m and capture_rad must be positive")
    plug = spec.plug
    if not (plug.capture_lateral_m > 0 and plug.capture_angle_rad > 0 and plug.capture_twist_rad > 0):
        raise Invalid("[workpieces.plug]", "the capture range must be positive")
    _check_connector(plug.connector)
    if not 0 < arm.joint_speed_rad_s <= UR5E_MAX_JOINT_SPEED_RAD_S:
        raise Invalid("[workpieces.arm] joint_speed_rad_s", f"within the UR5e's {UR5E_MAX_JOINT_SPEED_RAD_S:.2f} rad/s")
    if not 0 < arm.fine_speed_m_s <= arm.tcp_speed_m_s <= UR5E_MAX_TCP_SPEED_M_S:
        raise Invalid("[workpieces.arm] tcp_speed_m_s", f"0 < fine <= tcp <= the UR5e's {UR5E_MAX_TCP_SPEED_M_S} m/s")
    for key in ("printer_s_per_tag", "cutter_s_per_tag", "screen_vacuum_pa"):
        if not getattr(spec, key) > 0:
            raise Invalid(f"[workpieces] {key}", "must be positive")


def _check_connector(c: ConnectorSpec) -> None:
    where = "[workpieces.plug.connector]"
    if c.pins < 1:
        raise Invalid(f"{where} pins", "at least one pin")
    _positive(c, where, "pitch_m", "pin_width_m", "pin_length_m", "slot_width_m", "slot_depth_m")
    if not c.pin_width_m < c.slot_width_m:
        raise Invalid(f"{where} pin_width_m", "a pin must be narrower than its slot")
    if c.pins > 1 and not c.slot_width_m < c.pitch_m:
        raise Invalid(f"{where} slot_width_m", "neighbouring slots overlap (slot_width_m >= pitch_m)")
    if len(c.body_m) != 3 or min(c.body_m) <= 0:
        raise Invalid(f"{where} body_m", "is [length, depth, height], positive")
    if (c.pins - 1) * c.pitch_m + c.pin_width_m > c.body_m[0]:
        raise Invalid(f"{where} pitch_m", "the pins do not fit on the plug's face")
    if not c.pin_length_m <= c.slot_depth_m:
        raise Invalid(f"{where} pin_length_m", "the pins are longer than the slots are deep")
