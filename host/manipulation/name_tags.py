"""Name-tag production, the reference's procedure, per sheet:
- at the printer (parked 20 cm from it, localised by its chessboard): take the vacuum module from its
  fixture on the base, pick a blank from the base's sheet rack at its top-left corner (a pick at the
  centre fails: the vacuum screen's pull), lay it on the printer's vacuum screen and push it into the
  screen's fixture corner, put the module back, start the print (the station's job, 2.4 s a tag),
  then take the printed sheet back to the rack;
- at the laser cutter: open the lid by its handle, take the last sheet's surplus out, insert the
  printed sheet into the cutter's fixture corner with the vacuum module, close the lid, cut.

Every step checks its result on a device: the gripper's object detection, the vacuum switch on the
arm's tool input, the stations' job state and lid switch (Modbus). The sheets are counted: a failed
step's safe abort lets go of nothing in the air (a held sheet is laid back where it came from, the
module goes back to its fixture), and the run's record says where each sheet and the module are.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from floorloop.cells.sensor_specs import rot_x, station_body, tool_down, translate
from floorloop.cells.workpiece_specs import FixtureCorner
from floorloop.host.manipulation.cell_frames import (
    mir_top_in_arm,
    place,
    reach_problem,
    station_from_map,
    working_pose,
)
from floorloop.host.manipulation.charging import detect_step
from floorloop.host.manipulation.devices import Manipulator
from floorloop.host.manipulation.workflow import Step


class SheetLost(RuntimeError):
    """The vacuum switch says the sheet left the cups."""


TOUCH_M = 0.0005  # the sheet's lower face this far above the surface when it is laid down
INSET_M = 0.0015  # laid this far from the stops, then pushed in
PUSH_M = 0.003  # past the stops: the sheet slides in the cups and rests against them
LID_WAYPOINTS = 6
# a sheet's steps other than the two jobs (drives, localising, transfers, the lid): a 4-tag sheet took 179 s in
# the emulated runs, 12 s of it the jobs; the battery check budgets more
HANDLING_S_PER_SHEET = 240.0


@dataclass
class NameTagOptions:
    sheets: int = 1
    printer: str = "printer"
    cutter: str = "laser_cutter"
    faults: dict = field(default_factory=dict)  # step name -> callable run before it (the scenarios' injections)


class NameTags:
    name = "name_tags"
    title = "Name tags: print and cut"

    def __init__(self, m: Manipulator, options: NameTagOptions = NameTagOptions(), localise=None, detect=None):
        self.m, self.options = m, options
        self.localise = localise or m.locate
        self.detect, self.detected = detect, {}  # as Charging's
        spec = m.cell.workpieces
        self.spec = spec
        self.blanks_in_rack = spec.sheet.blanks if spec else 0
        self.printed_in_rack = 0
        self.where = {}  # what the host believes: sheet number -> rack, printer, cutter, module; "module" -> fixture, gripper
        self.module_in_gripper = False
        half = spec.vacuum_module.cup_spacing_m if spec else (0.238, 0.166)
        self.corner_pick = (half[0] / 2 + 0.02, half[1] / 2 + 0.02)  # the cups' centre from the sheet's corner

    # ----------------------------------------------------------------------------- frames (arm base)
    def corner(self, fixture: FixtureCorner) -> np.ndarray:
        top = mir_top_in_arm(self.m.cell) if fixture.on == "mir" else self.m.station_frames[fixture.on]
        return place(top, fixture.corner)

    def module_on_fixture(self) -> np.ndarray:
        return place(mir_top_in_arm(self.m.cell), self.spec.vacuum_module.fixture)

    def tool_for_module(self, module: np.ndarray) -> np.ndarray:
        return tool_down(module @ translate(0, 0, self.spec.vacuum_module.handle_height_m))

    def tool_for_sheet(self, corner: np.ndarray, x_m: float, y_m: float, z_m: float) -> np.ndarray:
        """The fingertip that holds the sheet (picked at corner_pick) with its corner at (x, y, z) of corner."""
        cx, cy = self.corner_pick
        return self.tool_for_module(corner @ translate(x_m + cx, y_m + cy, z_m + self.spec.sheet.thickness_m))

    def lid_handle(self, angle_rad: float, station: np.ndarray | None = None) -> np.ndarray:
        lid = self.spec.lid
        frame = self.m.station_frames[self.options.cutter] if station is None else station
        hinge = translate(lid.handle.x_m, lid.hinge.y_m, lid.hinge.z_m)
        arm = translate(0.0, lid.handle.y_m - lid.hinge.y_m, lid.handle.z_m - lid.hinge.z_m)
        return tool_down(frame @ hinge @ rot_x(angle_rad) @ arm)

    def surplus_strip(self) -> np.ndarray:
        sheet = self.spec.sheet
        return tool_down(self.corner(self.spec.cutter_corner) @ translate(sheet.length_m / 2, 0.006, sheet.thickness_m))

    # ----------------------------------------------------------------------------- checks
    def job_s(self) -> float:
        """About how long the sheets asked take: the stations' jobs from the cell file and the handling."""
        spec = self.spec
        return self.options.sheets * (spec.sheet.tags * (spec.printer_s_per_tag + spec.cutter_s_per_tag)
                                      + HANDLING_S_PER_SHEET)

    def refuse(self) -> str | None:
        m, o = self.m, self.options
        if self.spec is None:
            return f"cell {m.cell.name} has no [workpieces] section"
        for name, kind in ((o.printer, "printer"), (o.cutter, "laser_cutter")):
            if not any(s.name == name and s.kind == kind for s in m.cell.stations) or name not in m.stations:
                return f"the cell has no {kind.replace('_', ' ')} {name!r} (or it does not answer)"
            if not any(b.station == name for b in m.cell.station_bodies):
                return f"station {name!r} has no [[station_body]] in the cell file"
        if not m.gripper.status().activated:
            return "the gripper is not activated"
        if o.sheets > self.blanks_in_rack:
            return f"{o.sheets} sheets asked, {self.blanks_in_rack} blanks in the rack"
        problem = m.battery_problem(self.job_s())
        if problem:
            return problem
        for name, fixture in ((o.printer, self.spec.printer_corner), (o.cutter, self.spec.cutter_corner)):
            station = station_from_map(m.cell, name, working_pose(m.cell, name))
            saved = m.station_frames.get(name)
            m.station_frames[name] = station
            try:
                targets = [("the fixture corner", self.tool_for_sheet(self.corner(fixture), 0, 0, 0))]
                if name == o.cutter:
                    targets += [("the lid's handle", self.lid_handle(0.0)),
                                ("the open lid's handle", self.lid_handle(self.spec.lid.open_rad))]
            finally:
                if saved is None:
                    m.station_frames.pop(name)
                else:
                    m.station_frames[name] = saved
            for what, tool in targets:
                problem = reach_problem(m.cell, tool, f"{what} of the {name.replace('_', ' ')}")
                if problem:
                    return f"from the working position: {problem}"
        return None

    def _holding(self) -> str | None:
        return None if self.m.gripper.status().object_detected else "the gripper holds nothing"

    def _empty(self) -> str | None:
        return None if not self.m.gripper.status().object_detected else "the gripper still holds something"

    def _vacuum(self, want: bool):
        def check() -> str | None:
            holds = self.m.vacuum_holds()
            return None if holds == want else ("the vacuum switch says no sheet" if want else "the vacuum still holds")
        return check

    def _job(self, station: str):
        def check() -> str | None:
            status = self.m.stations[station].status()
            return None if status.state.name == "DONE" else f"{station}: {status.state.name} (fault {status.fault_code})"
        return check

    def _lid(self, closed: bool):
        def check() -> str | None:
            lid_closed = self.m.stations[self.options.cutter].status().lid_closed
            return None if lid_closed == closed else f"the lid switch reads {'closed' if lid_closed else 'open'}"
        return check

    # ----------------------------------------------------------------------------- steps
    def steps(self) -> list[Step]:
        m, o = self.m, self.options
        ready = lambda: None if m.ur.status().ready else "the arm is not ready"  # noqa: E731
        steps = [Step("check the cell", lambda: None, preconditions=[self.refuse])]
        for k in range(1, o.sheets + 1):
            g = f"sheet {k}"
            steps += [
                Step("drive to the printer", lambda: self._drive(o.printer), check=lambda: self._parked(o.printer), group=g),
                Step("arm to its ready pose", m.to_ready, check=ready, group=g),
                *([] if self.detect is None else [detect_step(self, o.printer, "detect the printer")]),
                Step("localise the printer", lambda: self.localise(o.printer), group=g, retries=1,
                     check=lambda: None if o.printer in m.station_frames else "not localised"),
                Step("take the vacuum module", self._take_module, check=self._holding, group=g),
                Step("pick a blank from the rack", lambda k=k: self._pick_from_rack(k, printed=False),
                     check=self._vacuum(True), group=g, retries=1, recover=self._retry_pick),
                Step("lay it on the screen, push it in", lambda k=k: self._lay(k, self.spec.printer_corner, o.printer),
                     check=self._vacuum(False), group=g),
                Step("put the vacuum module back", self._module_back, check=self._empty, group=g),
                Step("print", lambda: self._job_run(o.printer), check=self._job(o.printer), group=g),
                Step("take the vacuum module ", self._take_module, check=self._holding, group=g),
                Step("pick the sheet off the screen", lambda k=k: self._pick_from(k, self.spec.printer_corner),
                     check=self._vacuum(True), group=g),
                Step("lay it in the rack", lambda k=k: self._to_rack(k), check=self._vacuum(False), group=g),
                Step("put the vacuum module back ", self._module_back, check=self._empty, group=g),
                Step("drive to the cutter", lambda: self._drive(o.cutter), check=lambda: self._parked(o.cutter), group=g),
                Step("arm to its ready pose ", m.to_ready, check=ready, group=g),
                *([] if self.detect is None else [detect_step(self, o.cutter, "detect the cutter")]),
                Step("localise the cutter", lambda: self.localise(o.cutter), group=g, retries=1,
                     check=lambda: None if o.cutter in m.station_frames else "not localised"),
                Step("open the lid", lambda: self._lid_move(0.0, self.spec.lid.open_rad), check=self._lid(False), group=g),
                Step("remove the surplus", self._remove_surplus, check=self._empty, group=g),
                Step("take the vacuum module  ", self._take_module, check=self._holding, group=g),
                Step("pick the printed sheet from the rack", lambda k=k: self._pick_from_rack(k, printed=True),
                     check=self._vacuum(True), group=g),
                Step("lay it in the cutter, push it in", lambda k=k: self._lay(k, self.spec.cutter_corner, o.cutter),
                     check=self._vacuum(False), group=g),
                Step("put the vacuum module back  ", self._module_back, check=self._empty, group=g),
                Step("close the lid", lambda: self._lid_move(self.spec.lid.open_rad, 0.0), check=self._lid(True), group=g),
                Step("cut", lambda: self._job_run(o.cutter), check=self._job(o.cutter), group=g),
            ]
        for step in steps:
            injection = o.faults.get(f"{step.group}/{step.name.strip()}")
            if injection is not None:
                step.action = _before(injection, step.action)
        return steps

    # ----------------------------------------------------------------------------- actions
    def _drive(self, station: str) -> None:
        x, y, heading = working_pose(self.m.cell, station)
        self.m.drive_to(x, y, heading)

    def _parked(self, station: str) -> str | None:
        x, y, _ = self.m.mir_pose()
        target = working_pose(self.m.cell, station)
        off = float(np.hypot(x - target[0], y - target[1]))
        return None if off < 0.1 else f"the base is {off:.2f} m from its working position at the {station}"

    def _take_module(self) -> None:
        tool = self.tool_for_module(self.module_on_fixture())
        self.m.gripper.release()
        self.m.move_above(tool, 0.05, what="above the vacuum module")
        self.m.move_tool(tool, fine=True, what="the vacuum module's handle")
        self.m.gripper.grip()
        self.module_in_gripper = True
        self.m.lift(0.05)

    def _module_back(self) -> None:
        tool = self.tool_for_module(self.module_on_fixture())
        self.m.move_above(tool, 0.05, what="above the module's fixture")
        self.m.move_tool(tool, fine=True, what="the module's fixture")
        self.m.gripper.release()
        self.module_in_gripper = False
        self.m.lift(0.05)

    def _rack_height(self) -> float:
        return (self.blanks_in_rack + self.printed_in_rack) * self.spec.sheet.thickness_m

    def _pick_at(self, corner: np.ndarray, z_m: float) -> None:
        tool = self.tool_for_sheet(corner, 0.0, 0.0, z_m)
        self.m.move_above(tool, 0.05, what="above the sheet's corner")
        self.m.move_tool(tool, fine=True, what="the sheet's corner")
        self.m.vacuum(True)
        self.m.ur.status()  # the switch follows within the ejector's build-up; the check reads it after the lift
        self.m.lift(0.05, fine=True)

    def _pick_from_rack(self, sheet: int, printed: bool) -> None:
        height = self._rack_height() - self.spec.sheet.thickness_m
        self._pick_at(self.corner(self.spec.sheet_fixture), height)
        if printed:
            self.printed_in_rack -= 1
        else:
            self.blanks_in_rack -= 1
        self.where[sheet] = "module"

    def _retry_pick(self) -> None:
        """A pick from the rack that failed holds nothing yet: clear the arm and go again."""
        m = self.m
        if m.ur.status().protective_stopped or not m.ur.status().program_running:
            m.ur.clear_errors()
        if not m.vacuum_holds():
            m.vacuum(False)  # the rack's count changes only once a pick is done

    def _pick_from(self, sheet: int, fixture: FixtureCorner) -> None:
        self._pick_at(self.corner(fixture), 0.0)
        self.where[sheet] = "module"

    def _still_holding(self, sheet: int, where: str) -> None:
        """After a transfer: the vacuum switch must still say the sheet is on the cups."""
        if not self.m.vacuum_holds():
            self.where[sheet] = f"dropped on the way to {where} (vacuum lost)"
            raise SheetLost(f"the vacuum let go of sheet {sheet} on the way to {where}")

    def _lay(self, sheet: int, fixture: FixtureCorner, station: str) -> None:
        corner = self.corner(fixture)
        self.m.move_above(self.tool_for_sheet(corner, INSET_M, INSET_M, TOUCH_M), 0.05, what="above the fixture")
        self._still_holding(sheet, station)
        self.m.move_tool(self.tool_for_sheet(corner, INSET_M, INSET_M, TOUCH_M), fine=True, what="the fixture")
        self.m.move_tool(self.tool_for_sheet(corner, -PUSH_M, -PUSH_M, TOUCH_M), fine=True, what="into the corner")
        self.m.vacuum(False)
        self.where[sheet] = station
        self.m.lift(0.05, fine=True)

    def _to_rack(self, sheet: int) -> None:
        corner = self.corner(self.spec.sheet_fixture)
        height = self._rack_height()
        self.m.move_above(self.tool_for_sheet(corner, 0.0, 0.0, height + TOUCH_M), 0.08, what="above the rack")
        if sheet >= 0:
            self._still_holding(sheet, "the rack")
        self.m.move_tool(self.tool_for_sheet(corner, 0.0, 0.0, height + TOUCH_M), fine=True, what="the rack")
        self.m.vacuum(False)
        self.printed_in_rack += 1
        self.where[sheet] = "rack"
        self.m.lift(0.05, fine=True)

    def _job_run(self, station: str) -> None:
        driver = self.m.stations[station]
        driver.start_job()
        timeout = self.spec.sheet.tags * max(self.spec.printer_s_per_tag, self.spec.cutter_s_per_tag) * 3 + 60
        driver.wait_until_done(timeout)

    def _lid_move(self, from_rad: float, to_rad: float) -> None:
        m = self.m
        m.gripper.release()
        start = self.lid_handle(from_rad)
        m.approach_from_base(start, what="the lid's handle")
        m.gripper.grip()
        for angle in np.linspace(from_rad, to_rad, LID_WAYPOINTS + 1)[1:]:
            m.move_tool(self.lid_handle(float(angle)), fine=True, what="the lid's handle on its arc")
        m.gripper.release()
        m.back_off()

    def _remove_surplus(self) -> None:
        m = self.m
        m.gripper.release()
        strip = self.surplus_strip()
        m.move_above(strip, 0.05, what="above the surplus")
        m.move_tool(strip, fine=True, what="the surplus's strip")
        m.gripper.grip()
        m.lift(0.12)
        # the waste bin: in front of the cutter, below its top
        body = station_body(m.cell, self.options.cutter)
        bin_ = tool_down(m.station_frames[self.options.cutter] @ translate(0.0, body.depth_m / 2 + 0.1, 0.02))
        m.move_above(bin_, 0.0, what="over the waste bin")  # a transfer in joint space
        m.gripper.release()

    # ----------------------------------------------------------------------------- the safe abort
    def abort(self) -> None:
        """Arm stopped and cleared; a sheet in the module laid back where it came from is not attempted
        (its place may be what failed): it is lowered onto the nearest free surface only when the arm
        stands over one; the vacuum stays on while it holds, the module goes back to its fixture."""
        m = self.m
        m.ur.stop()
        status = m.ur.status()
        if status.protective_stopped or not status.program_running:
            m.ur.clear_errors()
        holding_sheet = m.vacuum_holds()
        if not holding_sheet:
            m.vacuum(False)
        if m.gripper.status().object_detected and not self.module_in_gripper:
            m.gripper.release()  # a lid's handle or the surplus: let go before the arm moves
        try:
            m.lift(0.05, fine=True)
        except ValueError:
            m.back_off()
        if holding_sheet:
            # back to the rack with it, the one place on the base that takes it
            sheet = next((k for k, w in self.where.items() if w == "module"), None)
            self._to_rack(sheet if sheet is not None else -1)
        if m.gripper.status().object_detected and self.module_in_gripper:
            self._module_back()
        elif m.gripper.status().object_detected:
            m.gripper.release()
        m.to_ready()

    def accounting(self) -> dict:
        """What the host believes: each sheet's place and the module's."""
        return {"sheets": {str(k): w for k, w in self.where.items()},
                "module": "gripper" if self.module_in_gripper else "fixture",
                "blanks_in_rack": self.blanks_in_rack, "printed_in_rack": self.printed_in_rack}


def _before(injection, action):
    """action, with injection run once before its first attempt (a fault is injected once)."""
    pending = [injection]

    def run():
        while pending:
            pending.pop()()
        return action()
    return run


__all__ = ["NameTags", "NameTagOptions"]
