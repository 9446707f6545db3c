"""The laser cutter's lid: a panel on a hinge along the station's x axis, moved by its handle.

Hinge angle 0 is closed (the interlock's switch closes below closed_below_rad), open_rad fully open.
Held by the gripper at its handle, the lid turns with the fingertip's position about the hinge; a
fingertip that leaves the handle's arc by more than the tolerance (a straight pull on a hinged lid)
or a stuck lid that is pulled at makes the arm's force limit trip: the world raises a protective stop.
Let go, it stays at its angle (gas struts)."""
from __future__ import annotations

import math

import numpy as np

from floorloop.cells.sensor_specs import rot_x, translate
from floorloop.cells.workpiece_specs import LidSpec


class Lid:
    def __init__(self, spec: LidSpec, station_to_world: np.ndarray):
        self.spec = spec
        self.station_to_world = station_to_world
        self.angle_rad = 0.0
        self.stuck = False
        self.held = False
        self.forced = False  # a stop reported and not yet relieved
        self._closed_arm = (spec.handle.y_m - spec.hinge.y_m, spec.handle.z_m - spec.hinge.z_m)

    @property
    def closed(self) -> bool:
        return self.angle_rad < self.spec.closed_below_rad

    @property
    def radius_m(self) -> float:
        return math.hypot(*self._closed_arm)

    def handle_to_world(self) -> np.ndarray:
        """The handle's grasp frame (z up, x along the hinge) at the lid's angle."""
        hinge = translate(self.spec.handle.x_m, self.spec.hinge.y_m, self.spec.hinge.z_m)
        arm = translate(0.0, *self._closed_arm)
        return self.station_to_world @ hinge @ rot_x(self.angle_rad) @ arm

    def follow(self, fingertip_to_world: np.ndarray) -> str | None:
        """The held lid follows the fingertip; returns why the arm is stopped, or None. A stop is reported
        once: the arm stands still in it, so the force stays until the fingertip comes back (a clear
        of the stop and a move off the handle), as the arm's force limit latches its protective stop."""
        reason = self._follow(fingertip_to_world)
        if reason is None:
            self.forced = False
            return None
        if self.forced:
            return None
        self.forced = True
        return reason

    def _follow(self, fingertip_to_world: np.ndarray) -> str | None:
        local = np.linalg.inv(self.station_to_world) @ fingertip_to_world[:, 3]
        dy, dz = local[1] - self.spec.hinge.y_m, local[2] - self.spec.hinge.z_m
        radial = math.hypot(dy, dz) - self.radius_m
        along = local[0] - self.spec.handle.x_m
        if max(abs(radial), abs(along)) > self.spec.handle_tolerance_m:
            return f"lid handle pulled off its arc by {max(abs(radial), abs(along)) * 1000:.0f} mm"
        angle = math.atan2(dz, dy) - math.atan2(self._closed_arm[1], self._closed_arm[0])
        angle = min(max(angle, 0.0), self.spec.open_rad)
        if self.stuck and abs(angle - self.angle_rad) > 0.01:
            return "the lid does not move (stuck)"
        if not self.stuck:
            self.angle_rad = angle
        return None

    def state_dict(self) -> dict:
        return {"angle_rad": float(self.angle_rad), "closed": bool(self.closed), "stuck": self.stuck, "held": self.held}
