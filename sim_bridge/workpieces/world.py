"""The workpieces coupled to the devices, stepped on the cell's clock (manipulator.py builds it).

What it is handed (no device family is imported; manipulator.py passes its objects):
- fingertip(): the gripper's fingertip frame in the world (base, mount, arm, flange, fingertip offset);
- base(): the MiR's frame in the world;
- gripper: the Robotiq model (place_object, remove_object, holding_object, width_m);
- vacuum: the vacuum tool on the arm's tool IO (vacuum_on, place_part_under_cup, clear_part_under_cup,
  lose_seal, attached_part): the vacuum module's ejector, connected while the module is in the gripper;
- protective_stop(reason): the arm's force limit;
- stations: name -> station model (printer, laser cutter: job state and counter, lid; the charger);
- the cell's corner frames, lid and plug from [workpieces] and [[station_body]].

Grasps: an object lies between the fingers when the fingertip is at its grasp point (within
GRASP_TOLERANCE_M, tool pointing down within GRASP_TILT_RAD) and the fingers are open wider than it;
closing on it holds it; opening lets it go where it is.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import floor_matrix, invert, station_body, tool_down, translate
from floorloop.sim_bridge.workpieces import plug as plug_states
from floorloop.sim_bridge.workpieces.lid import Lid
from floorloop.sim_bridge.workpieces.planar import on_surface, planar, tilt_rad
from floorloop.sim_bridge.workpieces.plug import Plug
from floorloop.sim_bridge.workpieces.sheets import (
    PRINTED,
    SURPLUS,
    Corner,
    Sheet,
    cups_sealed,
    holding_force_n,
    marks_in_sheet,
    peel_force_n,
)

GRASP_TOLERANCE_M = 0.006
GRASP_TILT_RAD = math.radians(6)
SURPLUS_STRIP_M = 0.012  # the surplus's border strip the gripper takes it by
LIFT_M = 0.002  # the module this far above where the sheet was picked: the sheet is off the surface
RELEASE_HEIGHT_M = 0.03  # a sheet let go higher than this above a support falls (dropped)
LID_CLEAR_FRACTION = 0.9  # of the lid's opening: below it the lid is in the way of anything reaching in


class Workpieces:
    def __init__(self, cell: CellDescription, fingertip: Callable[[], np.ndarray], base: Callable[[], np.ndarray],
                 gripper, vacuum, protective_stop: Callable[[str], None], stations: dict, seed: int = 0):
        spec = cell.workpieces
        self.spec = spec
        self.lock = threading.RLock()
        self.rng = np.random.default_rng(seed)
        self._fingertip, self._base, self.gripper, self.vacuum = fingertip, base, gripper, vacuum
        self._protective_stop = protective_stop
        self.stations = stations
        self.mount_z_m = cell.ur.mount.z_m if cell.ur else 0.35
        self.station_tops = {b.station: b.station_to_world() for b in cell.station_bodies}
        self.corners = {c.on: Corner(c, self.rng) for c in (spec.sheet_fixture, spec.printer_corner, spec.cutter_corner)}
        self.printer = spec.printer_corner.on
        self.cutter = spec.cutter_corner.on
        self.lid = Lid(spec.lid, self.station_tops[self.cutter]) if self.cutter in self.station_tops else None
        self.plug = None
        self.charger = None
        for station in cell.stations:
            if station.kind == "charger" and station.name in self.station_tops:
                top = self.station_tops[station.name]
                p = spec.plug
                self.plug = Plug(p, top @ floor_matrix(p.holder.x_m, p.holder.y_m, p.holder.yaw_rad, p.holder.z_m),
                                 top @ floor_matrix(p.socket.x_m, p.socket.y_m, p.socket.yaw_rad, p.socket.z_m))
                self.charger = station.name
        self.sheets: list[Sheet] = []
        for k in range(spec.sheet.blanks):
            error = self.rng.normal(0, spec.sheet.loading_error_m, 2)
            self.sheets.append(Sheet(f"sheet-{k + 1}", spec.sheet, support="mir",
                                     pose=on_surface(error[0], error[1], self.rng.normal(0, 0.005),
                                                     k * spec.sheet.thickness_m)))
        self.sheets.reverse()  # the last one on top is picked first: number them in the order they are used
        for k, sheet in enumerate(self.sheets):
            sheet.id = f"sheet-{len(self.sheets) - k}"
        if spec.surplus_in_cutter and self.cutter in self.station_tops:
            self.sheets.append(Sheet("surplus-0", spec.sheet, state=SURPLUS, support=self.cutter,
                                     pose=on_surface(0.0005, 0.0004, 0.001)))
        self.module_state = "fixture"  # fixture, gripper, dropped
        self.module_pose = self._module_fixture()  # world, while not on the fixture
        self.held: tuple[str, object] | None = None  # (kind, thing): the gripper's load
        self._grip_offset = np.eye(4)
        self.held_sheet: Sheet | None = None
        self._pick_height = None
        self._pick_support = None
        self._job_seen: dict[str, tuple[str, int]] = {}
        self.stops: list[str] = []
        self._between = None  # what lies between the open fingers
        self._against_lid = False
        self._sealed = 0
        self._job_sheet: dict[str, Sheet | None] = {}
        self._product: dict[str, Sheet | None] = {}  # station -> the sheet its last job finished, while it lies there
        self.plug_contacts = False
        if self.cutter in self.station_tops:
            body = station_body(cell, self.cutter)
            self._cutter_size = (body.length_m, body.depth_m)

    # ------------------------------------------------------------------------------- frames
    def corner_to_world(self, support: str) -> np.ndarray:
        corner = self.corners[support].spec.corner
        top = self._base() @ translate(0, 0, self.mount_z_m) if support == "mir" else self.station_tops[support]
        return top @ floor_matrix(corner.x_m, corner.y_m, corner.yaw_rad, corner.z_m)

    def _module_fixture(self) -> np.ndarray:
        f = self.spec.vacuum_module.fixture
        return self._base() @ floor_matrix(f.x_m, f.y_m, f.yaw_rad, self.mount_z_m + f.z_m)

    def module_to_world(self) -> np.ndarray:
        if self.module_state == "fixture":
            return self._module_fixture()
        if self.module_state == "gripper":
            return self._fingertip() @ self._grip_offset
        return self.module_pose

    def sheet_to_world(self, sheet: Sheet) -> np.ndarray:
        if sheet.support == "module":
            return self.module_to_world() @ sheet.pose
        if sheet.support in self.corners:
            return self.corner_to_world(sheet.support) @ sheet.pose
        return sheet.pose

    def _top_sheet(self, support: str) -> Sheet | None:
        on = [s for s in self.sheets if s.support == support]
        return max(on, key=lambda s: s.pose[2, 3]) if on else None

    # ------------------------------------------------------------------------------- grasps
    def _graspables(self):
        """(kind, thing, grasp frame in the world, width) of everything the gripper could take now."""
        module = self.spec.vacuum_module
        if self.module_state != "gripper":
            yield "module", None, tool_down(self.module_to_world() @ translate(0, 0, module.handle_height_m)), \
                module.handle_width_m
        if self.lid is not None:
            yield "lid", self.lid, tool_down(self.lid.handle_to_world()), self.spec.lid.handle_width_m
        if self.plug is not None and self.plug.state in (plug_states.HOLDER, plug_states.SEATED, plug_states.DROPPED):
            yield "plug", self.plug, tool_down(self.plug.pose), self.spec.plug.grip_width_m
        for sheet in self.sheets:
            if sheet.state == SURPLUS and sheet.support == self.cutter:
                strip = translate(sheet.spec.length_m / 2, SURPLUS_STRIP_M / 2, sheet.spec.thickness_m)
                yield "surplus", sheet, tool_down(self.sheet_to_world(sheet) @ strip), SURPLUS_STRIP_M

    def _couple_grasp(self) -> None:
        tip = self._fingertip()
        if self.held is None:
            between = None
            for kind, thing, frame, width in self._graspables():
                relative = invert(frame) @ tip
                already = self._between is not None and self._between[0] == kind and self._between[1] is thing
                if np.linalg.norm(relative[:3, 3]) <= GRASP_TOLERANCE_M and tilt_rad(relative) <= GRASP_TILT_RAD \
                        and (already or self.gripper.width_m > width + 0.002):
                    between = (kind, thing, frame, width)
                    break
            if between is not None and self._between is None:
                self.gripper.place_object(between[3])
            elif between is None and self._between is not None:
                self.gripper.remove_object()
            self._between = between
            if between is not None and self.gripper.holding_object:
                kind, thing, frame, _ = between
                self.held = (kind, thing)
                if kind == "module":
                    self._grip_offset = invert(tip) @ self.module_to_world()
                    self.module_state = "gripper"
                elif kind == "lid":
                    self.lid.held = True
                elif kind == "plug":
                    self._grip_offset = invert(tip) @ thing.pose
                    thing.held = True
                    if thing.state in (plug_states.HOLDER, plug_states.DROPPED):
                        thing.state = plug_states.GRIPPER
                elif kind == "surplus":
                    self._grip_offset = invert(tip) @ self.sheet_to_world(thing)
                    thing.support = "gripper"
                    thing.events.append("taken out of the cutter")
            return
        if not self.gripper.holding_object:
            self._let_go(tip)

    def _let_go(self, tip: np.ndarray) -> None:
        kind, thing = self.held
        self.held, self._between = None, None
        self.gripper.remove_object()
        if kind == "module":
            self.vacuum.clear_part_under_cup()
            module = tip @ self._grip_offset
            parked = invert(self._module_fixture()) @ module
            if np.linalg.norm(parked[:3, 3]) < 0.01 and tilt_rad(parked) < 0.1:
                self.module_state = "fixture"
            else:
                self.module_state, self.module_pose = "dropped", module
        elif kind == "lid":
            self.lid.held = self.lid.forced = False
        elif kind == "plug":
            thing.held = False
            if thing.state in (plug_states.GRIPPER, plug_states.JAMMED):
                parked = invert(thing.holder_to_world) @ thing.pose
                thing.state = plug_states.HOLDER if np.linalg.norm(parked[:3, 3]) < 0.01 else plug_states.DROPPED
                if thing.state == plug_states.HOLDER:
                    thing.pose = thing.holder_to_world.copy()
        elif kind == "surplus":
            world = tip @ self._grip_offset
            over = invert(self.corner_to_world(self.cutter)) @ world
            if -0.05 < over[0, 3] < 0.6 and -0.05 < over[1, 3] < 0.4 and over[2, 3] < 0.05:
                thing.support, thing.pose = self.cutter, on_surface(*planar(over))
            else:
                thing.support, thing.pose = "waste", world
                thing.events.append("in the waste bin")

    def _couple_held(self) -> None:
        if self.held is None:
            return
        kind, thing = self.held
        tip = self._fingertip()
        reason = None
        if kind == "lid":
            reason = self.lid.follow(tip)
        elif kind == "plug":
            reason = thing.move_held(tip @ self._grip_offset)
        if reason is not None:
            self._stop(reason)

    def _check_lid_clearance(self, tip: np.ndarray) -> None:
        if self.lid is None or self.lid.angle_rad >= LID_CLEAR_FRACTION * self.spec.lid.open_rad or \
                (self.held and self.held[0] == "lid"):
            self._against_lid = False
            return
        if np.linalg.norm(self.lid.handle_to_world()[:3, 3] - tip[:3, 3]) < 0.04:
            self._against_lid = False
            return  # at the handle, above the lid
        local = invert(self.station_tops[self.cutter]) @ tip
        length, depth = self._cutter_size
        inside = abs(local[0, 3]) < length / 2 and abs(local[1, 3]) < depth / 2 and local[2, 3] < 0.08
        if inside and not self._against_lid:
            self._stop("collision with the laser cutter's lid")  # once: the arm stands against it
        self._against_lid = inside

    def _stop(self, reason: str) -> None:
        if not self.stops or self.stops[-1] != reason:
            self.stops.append(reason)
        self._protective_stop(reason)

    # ------------------------------------------------------------------------------- the vacuum
    def _couple_vacuum(self) -> None:
        module = self.spec.vacuum_module
        if self.module_state != "gripper":
            return
        module_world = self.module_to_world()
        sheet = self.held_sheet
        if sheet is None:
            candidate, sealed = None, 0
            for support in self.corners:
                top = self._top_sheet(support)
                if top is not None and top.state != SURPLUS:
                    n = cups_sealed(module, module_world, top, self.sheet_to_world(top))
                    if n > sealed:
                        candidate, sealed = top, n
            if candidate is not None and sealed >= module.min_sealed_cups:
                self.vacuum.place_part_under_cup(candidate.id)
            else:
                self.vacuum.clear_part_under_cup()
            if candidate is not None and self.vacuum.attached_part == candidate.id:
                self._pick_support, self._pick_height = candidate.support, module_world[2, 3]
                self._sealed = sealed
                candidate.pose = invert(module_world) @ self.sheet_to_world(candidate)
                candidate.support, candidate.touchdown_error, candidate.aligned = "module", None, False
                candidate.on_surplus = False
                candidate.events.append(f"picked from {self._pick_support} by {sealed} cups")
                self.held_sheet = candidate
            return
        if self.vacuum.attached_part != sheet.id:
            self._release_sheet(sheet, module_world)
            return
        if self._pick_support == self.printer and module_world[2, 3] > self._pick_height + LIFT_M:
            centroid = invert(sheet.pose)[:3, 3]  # the cups' centre (the module's origin) on the sheet
            pull = peel_force_n(sheet.spec, self.spec.screen_vacuum_pa, centroid[0], centroid[1])
            hold = holding_force_n(module, self._sealed)
            self._pick_support = None
            if pull > hold:
                sheet.events.append(f"torn off the cups by the vacuum screen ({pull:.0f} N > {hold:.0f} N)")
                self.vacuum.lose_seal()
                sheet.support, sheet.pose = self.printer, self._surface_pose(sheet, module_world, self.printer)
                self.held_sheet = None
                return
        self._push(sheet, module_world)

    def _surface_pose(self, sheet: Sheet, module_world: np.ndarray, support: str) -> np.ndarray:
        relative = invert(self.corner_to_world(support)) @ module_world @ sheet.pose
        x, y, yaw = planar(relative)
        return on_surface(x, y, yaw, self._stack_height(support, sheet))

    def _stack_height(self, support: str, sheet: Sheet) -> float:
        below = [s for s in self.sheets if s.support == support and s is not sheet]
        return max((s.pose[2, 3] + s.spec.thickness_m for s in below), default=0.0)

    def _push(self, sheet: Sheet, module_world: np.ndarray) -> None:
        """The held sheet against a corner: it may slide in the cups to rest against the stops."""
        for support in (self.printer, self.cutter):
            if support not in self.station_tops:
                continue
            relative = invert(self.corner_to_world(support)) @ module_world @ sheet.pose
            height = self._stack_height(support, sheet)
            relative_surface = relative.copy()
            relative_surface[2, 3] -= height
            corner = self.corners[support]
            if not corner.touching(relative_surface):
                continue
            sheet.on_surplus = bool(height > 0)
            placed = corner.push(sheet, relative_surface)
            if placed is not relative_surface:
                placed = placed.copy()
                placed[2, 3] = relative[2, 3]
                sheet.pose = invert(module_world) @ self.corner_to_world(support) @ placed
            return
        sheet.touchdown_error = None

    def _release_sheet(self, sheet: Sheet, module_world: np.ndarray) -> None:
        self.held_sheet = None
        world = module_world @ sheet.pose
        for support in self.corners:
            if support != "mir" and support not in self.station_tops:
                continue
            relative = invert(self.corner_to_world(support)) @ world
            height = self._stack_height(support, sheet)
            x, y, yaw = planar(relative)
            if -0.1 < x < 0.1 and -0.1 < y < 0.1 and -0.002 < relative[2, 3] - height < RELEASE_HEIGHT_M:
                sheet.support, sheet.pose = support, on_surface(x, y, yaw, height)
                sheet.on_surplus = bool(support == self.cutter and height > 0)
                sheet.events.append(f"placed on {support} at ({x * 1000:.2f}, {y * 1000:.2f}) mm, "
                                    f"{math.degrees(yaw):.3f} deg")
                return
        sheet.support, sheet.pose = "dropped", world
        sheet.events.append("dropped")

    # ------------------------------------------------------------------------------- stations
    def _couple_stations(self) -> None:
        for name, kind in ((self.printer, "print"), (self.cutter, "cut")):
            model = self.stations.get(name)
            if model is None:
                continue
            state = model.state.name
            counter = model.job_counter
            seen_state, seen_counter = self._job_seen.get(name, ("IDLE", counter))
            sheet = self._top_sheet(name)
            if sheet is not None and sheet.state != SURPLUS:
                per_tag = self.spec.printer_s_per_tag if kind == "print" else self.spec.cutter_s_per_tag
                if state != "BUSY":
                    model.job_duration_s = sheet.spec.tags * per_tag
            if state == "BUSY" and seen_state != "BUSY":
                self._job_sheet[name] = sheet
            if counter != seen_counter:
                done = self._job_sheet.get(name)
                if done is not None and done.support == name:
                    self._finish(kind, done)
                    self._product[name] = done
            product = self._product.get(name)
            if product is not None and product.support != name:  # the finished sheet taken off: the tray is clear
                model.set_part_in_tray(False)
                self._product[name] = None
            self._job_seen[name] = (state, counter)
        if self.lid is not None and self.cutter in self.stations:
            model = self.stations[self.cutter]
            if model.lid_closed != self.lid.closed:
                model.set_lid_closed(self.lid.closed)
        if self.plug is not None and self.charger in self.stations:
            self.plug_contacts = bool(self.plug.seated)

    def _finish(self, kind: str, sheet: Sheet) -> None:
        spec = sheet.spec
        error = sheet.pose.copy()
        error[2, 3] = 0.0
        if kind == "print":
            sheet.print_marks_m = marks_in_sheet(error, spec.print_marks_m)
            sheet.state = PRINTED
            sheet.events.append("printed")
        else:
            nominal = [(spec.length_m - hx, hy) for hx, hy in spec.cut_holes_m]
            sheet.cut_holes_m = marks_in_sheet(error, nominal)
            sheet.tags = spec.tags if not sheet.on_surplus else 0
            sheet.state = SURPLUS
            sheet.events.append(f"cut into {sheet.tags} tags" + (" (lay on the surplus: spoilt)" if sheet.on_surplus else ""))
            sheet.cut = True

    # ------------------------------------------------------------------------------- time
    def step(self, _dt_s: float) -> None:
        with self.lock:
            self._couple_grasp()
            self._couple_held()
            self._check_lid_clearance(self._fingertip())
            self._couple_vacuum()
            self._couple_stations()

    def inject(self, kind: str, params: dict) -> None:
        with self.lock:
            if kind == "vacuum_lost":
                self.vacuum.lose_seal()
            elif kind == "lid_stuck":
                self.lid.stuck = bool(params.get("stuck", True))
            else:
                raise ValueError(f"unknown workpiece fault {kind!r}")

    def state_dict(self) -> dict:
        with self.lock:
            module_world = self.module_to_world()
            return {"sheets": [s.to_dict(self.sheet_to_world(s) if s.support not in ("waste",) else None)
                               for s in self.sheets],
                    "module": {"state": self.module_state, "position_world": [float(v) for v in module_world[:3, 3]]},
                    "held": None if self.held is None else self.held[0],
                    "lid": None if self.lid is None else self.lid.state_dict(),
                    "plug": None if self.plug is None else self.plug.state_dict(),
                    "stops": self.stops[-10:]}
