"""The workpieces' physics (sim_bridge/workpieces/) with the real device models around them (the 2F-85's
finger model, the vacuum tool, the printer, the laser cutter and the charger), the fingertip moved along
straight lines in small steps as the arm's moveL moves it, everything stepped at the cell's 10 ms:
the vacuum module grasped and parked, a corner pick that holds and a centre pick the vacuum screen tears
off, a placed sheet that keeps its error unless pushed into the corner within its capture range, the
printed marks and cut holes from the sheet's error on the screen and in the cutter, the surplus that
spoils a sheet laid on it, the lid on its hinge, and the plug that seats inside the chamfer and jams
outside it."""
import dataclasses
import math

import numpy as np
import pytest

from floorloop.cells.description import load_cell
from floorloop.cells.sensor_specs import invert, tool_down, translate
from floorloop.sim_bridge.end_effectors.robotiq_2f85 import Robotiq2F85
from floorloop.sim_bridge.end_effectors.vacuum_tool import VacuumTool
from floorloop.sim_bridge.stations.charging_station import ChargingStation
from floorloop.sim_bridge.stations.job_stations import LaserCutter, PrintingMachine
from floorloop.sim_bridge.workpieces.planar import on_surface, planar
from floorloop.sim_bridge.workpieces.world import Workpieces

DT = 0.01
# four tags a sheet: the jobs' durations scale with it (2.4 s a tag), the physics does not
CELL = dataclasses.replace(load_cell(), workpieces=dataclasses.replace(
    load_cell().workpieces, sheet=dataclasses.replace(load_cell().workpieces.sheet, tags=4)))
SPEC = CELL.workpieces
PARK = next(p for p in CELL.mir.map.positions if p.name == "Printer")


class Rig:
    def __init__(self):
        self.tip = tool_down(on_surface(11.0, 6.6, 0.0, 1.0))
        self.base = on_surface(PARK.x_m, 6.5, PARK.heading_rad)
        self.gripper = Robotiq2F85()
        self.gripper.write_requests(0, [0x0100])
        self.vacuum = VacuumTool()
        self.stations = {"printer": PrintingMachine(), "laser_cutter": LaserCutter(), "charger": ChargingStation()}
        self.stops = []
        self.world = Workpieces(CELL, lambda: self.tip, lambda: self.base, self.gripper, self.vacuum,
                                self.stops.append, self.stations, seed=3)
        self.run(1.3)
        self.open()

    def run(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / DT))):
            self.gripper.step(DT)
            self.vacuum.step(DT)
            for station in self.stations.values():
                station.step(DT)
            self.world.step(DT)

    def move(self, target: np.ndarray, speed_m_s: float = 0.25) -> None:
        """Straight to target (a fingertip frame pointing down), its yaw turned on the way."""
        (x0, y0, yaw0), z0 = planar(tool_down(self.tip)), self.tip[2, 3]
        (x1, y1, yaw1), z1 = planar(tool_down(target)), target[2, 3]
        steps = max(1, math.ceil(math.dist((x0, y0, z0), (x1, y1, z1)) / (speed_m_s * DT)))
        for k in range(1, steps + 1):
            f = k / steps
            self.tip = tool_down(on_surface(x0 + (x1 - x0) * f, y0 + (y1 - y0) * f, yaw0 + (yaw1 - yaw0) * f,
                                            z0 + (z1 - z0) * f))
            self.run(DT)
            if self.stops:
                return

    def open(self) -> None:
        self.gripper.write_requests(0, [0x0900, 0, 255 << 8 | 100])
        self.run(0.8)

    def close(self) -> None:
        self.gripper.write_requests(0, [0x0900, 255, 255 << 8 | 100])
        self.run(0.8)

    def vacuum_on(self, on: bool) -> None:
        self.vacuum.set_tool_output(0, on)
        self.run(0.3)

    def above(self, frame: np.ndarray, height_m: float) -> np.ndarray:
        return frame @ translate(0, 0, -height_m)  # the tool frame's z points down

    def take_module(self) -> None:
        handle = tool_down(self.world.module_to_world() @ translate(0, 0, SPEC.vacuum_module.handle_height_m))
        self.move(self.above(handle, 0.05))
        self.move(handle, 0.05)
        self.close()
        assert self.world.module_state == "gripper" and self.gripper.holding_object
        self.move(self.above(handle, 0.1))

    def cups_over(self, support: str, x_m: float, y_m: float, yaw_rad: float = 0.0, height_m: float = 0.0) -> np.ndarray:
        """The fingertip with the module's cups centred at (x, y) of a support's corner frame, touching a
        sheet's face (plus height_m)."""
        stack = sum(1 for s in self.world.sheets if s.support == support and s is not self.world.held_sheet)
        face = (stack if self.world.held_sheet is None else stack + 1) * SPEC.sheet.thickness_m
        module = self.world.corner_to_world(support) @ on_surface(x_m, y_m, yaw_rad, face + height_m)
        tip_to_module = invert(self.tip) @ self.world.module_to_world()
        return module @ invert(tip_to_module)

    def pick(self, support: str, x_m: float, y_m: float, z_extra: float = 0.0) -> None:
        self.move(self.cups_over(support, x_m, y_m, height_m=0.05 + z_extra))
        self.move(self.cups_over(support, x_m, y_m, height_m=z_extra), 0.03)
        self.vacuum_on(True)
        self.move(self.cups_over(support, x_m, y_m, height_m=0.08 + z_extra), 0.1)

    def holding_sheet_at(self, support: str, error: np.ndarray, height_m: float = 0.0) -> np.ndarray:
        """The fingertip that puts the held sheet at error (its frame in the support's corner frame)."""
        sheet = self.world.held_sheet
        stack = sum(1 for s in self.world.sheets if s.support == support and s is not sheet)
        module = self.world.corner_to_world(support) @ translate(0, 0, stack * SPEC.sheet.thickness_m + height_m) \
            @ error @ invert(sheet.pose)
        return module @ invert(invert(self.tip) @ self.world.module_to_world())

    def sheet(self, sheet_id: str):
        return next(s for s in self.world.sheets if s.id == sheet_id)


CORNER = (SPEC.vacuum_module.cup_spacing_m[0] / 2 + 0.02, SPEC.vacuum_module.cup_spacing_m[1] / 2 + 0.02)


@pytest.fixture
def rig():
    return Rig()


def marks_error(sheet, nominal):
    return np.max(np.abs(np.array(sheet) - np.array(nominal)), axis=0)


def place_on_printer(rig, dx, dy, dyaw, push: bool):
    rig.take_module()
    rig.pick("mir", *CORNER)
    top = rig.world.held_sheet
    assert top is not None and top.support == "module"
    rig.move(rig.holding_sheet_at("printer", on_surface(dx, dy, dyaw), 0.05))
    rig.move(rig.holding_sheet_at("printer", on_surface(dx, dy, dyaw)), 0.03)
    if push:
        rig.move(rig.holding_sheet_at("printer", on_surface(-0.003, -0.003, 0.0)), 0.01)
    rig.vacuum_on(False)
    rig.move(rig.tip @ translate(0, 0, -0.05), 0.05)
    assert top.support == "printer"
    return top


def print_sheet(rig, sheet):
    rig.stations["printer"].start_job()
    rig.run(SPEC.sheet.tags * SPEC.printer_s_per_tag + 0.5)
    assert sheet.state == "printed"
    return marks_error(sheet.print_marks_m, SPEC.sheet.print_marks_m)


def test_a_sheet_pushed_into_the_corner_prints_true_and_one_left_where_released_prints_its_error(rig):
    placed = place_on_printer(rig, 0.003, 0.002, 0.01, push=False)
    x, y, yaw = planar(placed.pose)
    error = print_sheet(rig, placed)
    print(f"released 3/2 mm, 0.57 deg off, not pushed: sheet at ({x * 1000:.2f}, {y * 1000:.2f}) mm, "
          f"{math.degrees(yaw):.2f} deg; marks off by {error * 1000} mm")
    assert abs(x - 0.003) < 0.001 and abs(yaw - 0.01) < 0.002
    assert error.max() > 0.002
    assert rig.stations["printer"].job_duration_s == pytest.approx(SPEC.sheet.tags * SPEC.printer_s_per_tag)


def test_the_printed_sheet_taken_off_the_screen_clears_the_printers_tray_for_the_next_sheet(rig):
    placed = place_on_printer(rig, 0.0, 0.0, 0.0, push=True)
    print_sheet(rig, placed)
    printer = rig.stations["printer"]
    refused = printer.start_job()  # the printed sheet still lies on the screen
    rig.pick("printer", *CORNER)
    rig.run(0.05)
    print(f"a start with the printed sheet on the screen: {refused.name}; taken off: tray "
          f"{'occupied' if printer.part_in_tray else 'clear'}, printer {printer.state.name}")
    assert refused.name == "REFUSED_TRAY_OCCUPIED" and placed.support == "module"
    assert not printer.part_in_tray and printer.state.name == "IDLE"
    printer.set_part_in_tray(True)  # a part the world did not put there (the station_tray fault) stays
    rig.run(0.05)
    assert printer.part_in_tray


def test_pushing_into_the_corner_removes_the_error_within_the_capture_range():
    rig = Rig()
    pushed = place_on_printer(rig, 0.004, 0.003, 0.02, push=True)
    error = print_sheet(rig, pushed)
    print(f"pushed from 4/3 mm, 1.1 deg: marks off by {error * 1000} mm, sheet aligned={pushed.aligned}")
    assert pushed.aligned and error.max() < 0.0003
    outside = Rig()
    far = place_on_printer(outside, 0.009, 0.003, 0.0, push=True)  # the capture range is 6 mm
    x, _, _ = planar(far.pose)
    print(f"pushed from 9 mm: not aligned ({far.aligned}), left at x {x * 1000:.2f} mm")
    assert not far.aligned and abs(x) > 0.003


def test_the_vacuum_screen_tears_a_centre_pick_off_the_cups_and_a_corner_pick_comes_free(rig):
    placed = place_on_printer(rig, 0.0, 0.0, 0.0, push=True)
    centre = (SPEC.sheet.length_m / 2, SPEC.sheet.width_m / 2)
    rig.pick("printer", *centre)
    print("centre pick:", placed.events[-1])
    assert placed.support == "printer" and not rig.vacuum.switch_on and "torn off" in placed.events[-1]
    rig.vacuum_on(False)
    rig.pick("printer", *CORNER)
    print("corner pick:", placed.events[-1])
    assert placed.support == "module" and rig.vacuum.switch_on


def test_cups_that_do_not_seal_hold_nothing(rig):
    rig.take_module()
    rig.pick("mir", -0.09, CORNER[1])  # two cups off the sheet's edge
    assert rig.world.held_sheet is None and not rig.vacuum.switch_on
    assert all(s.support == "mir" for s in rig.world.sheets if s.id.startswith("sheet"))


def test_a_sheet_laid_on_the_surplus_is_spoilt_and_one_in_the_cleared_fixture_is_cut_true(rig):
    rig.take_module()
    rig.pick("mir", *CORNER)
    sheet = rig.world.held_sheet
    rig.world.lid.angle_rad = SPEC.lid.open_rad  # the lid's own test opens it by the handle
    rig.move(rig.cups_over("laser_cutter", *CORNER, height_m=0.05))
    rig.move(rig.cups_over("laser_cutter", *CORNER, height_m=SPEC.sheet.thickness_m), 0.03)
    rig.vacuum_on(False)
    assert sheet.support == "laser_cutter" and sheet.on_surplus
    rig.world.lid.angle_rad = 0.0
    rig.run(0.05)
    rig.stations["laser_cutter"].start_job()
    rig.run(SPEC.sheet.tags * SPEC.cutter_s_per_tag + 0.5)
    print("on the surplus:", sheet.events[-1])
    assert sheet.cut and sheet.tags == 0


def test_the_lid_opens_by_its_handle_on_its_arc_and_a_stuck_lid_stops_the_arm(rig):
    lid = rig.world.lid
    handle = tool_down(lid.handle_to_world())
    rig.move(rig.above(handle, 0.05))
    rig.move(handle, 0.05)
    rig.close()
    assert lid.held
    for angle in np.linspace(0, SPEC.lid.open_rad, 30)[1:]:
        lid_at = lid.angle_rad
        lid.angle_rad = angle
        target = tool_down(lid.handle_to_world())
        lid.angle_rad = lid_at
        rig.move(target, 0.1)
    print(f"lid at {math.degrees(lid.angle_rad):.1f} deg, cutter reads lid closed={rig.stations['laser_cutter'].lid_closed}")
    assert lid.angle_rad > SPEC.lid.open_rad - 0.02 and not rig.stations["laser_cutter"].lid_closed and not rig.stops
    stuck = Rig()
    stuck.world.inject("lid_stuck", {})
    handle = tool_down(stuck.world.lid.handle_to_world())
    stuck.move(stuck.above(handle, 0.05))
    stuck.move(handle, 0.05)
    stuck.close()
    stuck.world.lid.angle_rad = 0.1
    along_arc = tool_down(stuck.world.lid.handle_to_world())
    stuck.world.lid.angle_rad = 0.0
    stuck.move(along_arc, 0.05)
    print("stuck lid:", stuck.stops)
    assert stuck.stops and "stuck" in stuck.stops[0] and stuck.world.lid.angle_rad == 0.0
    reported = len(stuck.stops)
    stuck.run(0.5)  # the arm stands in its protective stop: reported once, so it can be unlocked
    assert len(stuck.stops) == reported
    stuck.open()
    assert not stuck.world.lid.held


@pytest.mark.parametrize("lateral_m, twist_rad, seats", [(0.0015, 0.02, True), (0.005, 0.0, False),
                                                         (0.0, 0.1, False)])
def test_the_plug_seats_inside_the_chamfers_capture_and_jams_outside_it(rig, lateral_m, twist_rad, seats):
    plug = rig.world.plug
    holder = tool_down(plug.holder_to_world)
    rig.move(rig.above(holder, 0.05))
    rig.move(holder, 0.05)
    rig.close()
    assert plug.held and plug.state == "gripper"
    rig.move(rig.above(holder, 0.1))
    socket_grip = tool_down(plug.socket_to_world @ translate(lateral_m, 0, SPEC.plug.grasp_to_tip_m)) @ \
        on_surface(0, 0, -twist_rad)
    rig.move(rig.above(socket_grip, 0.03))
    rig.move(rig.above(socket_grip, -SPEC.plug.insertion_depth_m), 0.01)
    print(f"lateral {lateral_m * 1000} mm, twist {math.degrees(twist_rad):.1f} deg: {plug.state}, "
          f"at the mouth {plug.contact_error}, stops {rig.stops}")
    if seats:
        assert plug.state == "seated" and not rig.stops and rig.world.plug_contacts
    else:
        assert plug.state == "jammed" and rig.stops and "jammed" in rig.stops[0] and plug.jams == 1
        rig.run(0.5)  # the arm stands (its protective stop): the jam is latched, not reported again
        assert plug.jams == 1 and len(rig.stops) == 1
