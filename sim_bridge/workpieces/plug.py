"""The charging plug and the station's socket.

Plug frame: origin at its grasp point, z along its axis (up, away from the pins), x across its pins;
the pins' tips are grasp_to_tip_m below. Socket frame: origin at its mouth, z up out of it. When the
tips reach the mouth, the plug's error there decides: lateral (tips off the socket's axis), angle
(its axis off the socket's) and twist (pins off the slots, about the axis, modulo a half turn) all
inside the capture range (the chamfer guides it) and it slides in; any outside and it jams, which the
arm feels as a force over its limit (a protective stop). Seated (insertion_depth_m in), its contacts
close the charging circuit."""
from __future__ import annotations

import math

import numpy as np

from floorloop.cells.sensor_specs import invert, translate
from floorloop.cells.workpiece_specs import PlugSpec
from floorloop.sim_bridge.workpieces.planar import tilt_rad

HOLDER, GRIPPER, INSERTING, SEATED, DROPPED = "holder", "gripper", "inserting", "seated", "dropped"
JAMMED = "jammed"  # in the gripper, its pins against the socket's face: latched until lifted off it


class Plug:
    def __init__(self, spec: PlugSpec, holder_to_world: np.ndarray, socket_to_world: np.ndarray):
        self.spec = spec
        self.holder_to_world = holder_to_world  # the plug's frame when parked
        self.socket_to_world = socket_to_world
        self.state = HOLDER
        self.pose = holder_to_world.copy()  # plug -> world
        self.contact_error: dict | None = None  # at the mouth, the last time it got there
        self.insertions = self.jams = 0
        self.held = False
        self._jam_depth_m = 0.0

    @property
    def seated(self) -> bool:
        return self.state == SEATED

    def tip_in_socket(self, plug_to_world: np.ndarray) -> np.ndarray:
        return invert(self.socket_to_world) @ plug_to_world @ translate(0, 0, -self.spec.grasp_to_tip_m)

    def error_at_mouth(self, plug_to_world: np.ndarray) -> dict:
        tip = self.tip_in_socket(plug_to_world)
        twist = math.atan2(tip[1, 0], tip[0, 0])
        twist = (twist + math.pi / 2) % math.pi - math.pi / 2  # the pins look the same after a half turn
        return {"lateral_m": float(math.hypot(tip[0, 3], tip[1, 3])), "angle_rad": float(tilt_rad(tip)),
                "twist_rad": float(abs(twist))}

    def within_capture(self, error: dict) -> bool:
        s = self.spec
        return (error["lateral_m"] <= s.capture_lateral_m and error["angle_rad"] <= s.capture_angle_rad
                and error["twist_rad"] <= s.capture_twist_rad)

    def move_held(self, plug_to_world: np.ndarray) -> str | None:
        """The plug in the gripper goes where the fingertip takes it; returns a reason to stop the arm
        (a jam), or None."""
        tip = self.tip_in_socket(plug_to_world)
        near_axis = math.hypot(tip[0, 3], tip[1, 3]) < 0.02
        if self.state == JAMMED:
            if tip[2, 3] > 0.001 or not near_axis:
                self.state = GRIPPER  # lifted off the socket's face
            elif tip[2, 3] < self._jam_depth_m - 0.001:
                self._jam_depth_m = tip[2, 3]
                self.pose = plug_to_world
                return "plug pushed harder against the socket's face: force over the limit"
            self.pose = plug_to_world
            return None
        if self.state == GRIPPER and near_axis and tip[2, 3] <= 0.0:
            self.contact_error = self.error_at_mouth(plug_to_world)
            if not self.within_capture(self.contact_error):
                self.jams += 1
                self.state, self._jam_depth_m = JAMMED, tip[2, 3]
                self.pose = plug_to_world
                return ("plug jammed at the socket's mouth (lateral %.1f mm, angle %.2f deg, twist %.2f deg): "
                        "force over the limit" % (self.contact_error["lateral_m"] * 1000,
                                                   math.degrees(self.contact_error["angle_rad"]),
                                                   math.degrees(self.contact_error["twist_rad"])))
            self.state = INSERTING
        if self.state in (INSERTING, SEATED):
            if tip[2, 3] > 0.001:
                self.state = GRIPPER  # pulled out
            else:
                # the chamfer has centred it: it moves along the socket's axis only
                depth = max(tip[2, 3], -self.spec.insertion_depth_m)
                guided = self.socket_to_world @ translate(0, 0, depth + self.spec.grasp_to_tip_m)
                off = np.linalg.norm(guided[:3, 3] - plug_to_world[:3, 3])
                if off > self.spec.capture_lateral_m + 0.002 or tip[2, 3] < -self.spec.insertion_depth_m - 0.003:
                    self.jams += 1
                    return f"plug forced in the socket ({off * 1000:.1f} mm off its axis): force over the limit"
                plug_to_world = guided
                if depth <= -self.spec.insertion_depth_m + 0.0005 and self.state == INSERTING:
                    self.state = SEATED
                    self.insertions += 1
        self.pose = plug_to_world
        return None

    def state_dict(self) -> dict:
        return {"state": self.state, "held": self.held, "position_world": [float(v) for v in self.pose[:3, 3]],
                "contact_error": self.contact_error, "insertions": self.insertions, "jams": self.jams}
