"""Seeded close-range sets of the charging socket and the plug (issue 15): several ToF views of each,
taken by moving the arm, the camera about 79.6 cm above the floor (the reference's), from the emulator's
ToF renderer and scene (connector_scene.py cuts the slots and adds the plug).

A set: the MiR parked 20 cm from the charger's long side on the socket's side (parking noise), the arm's camera over the
socket (then over the plug) from `views` poses 0-6 cm off the vertical above it, looking at it. What
the host gets per view is what a real cell gives it: the depth frame (millimetres on the wire), the TCP
pose the arm reports (the true one with a UR's error: UR_TRANSLATION_M / UR_ROTATION_RAD per view), and
the hand-eye mount it was calibrated with (the true one with a residual per set); and the nominal
socket / plug frames from the station's pose as detected (DETECTION_M / DETECTION_RAD of error). Truth:
the slot centres and pin tips in the arm's base frame, from the scene's geometry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import floor_matrix, transform
from floorloop.protocol.depth_frames import DepthFrame
from floorloop.sim_bridge.sensors import connector_scene
from floorloop.sim_bridge.sensors.scene import MIR_BODY_M, Scene
from floorloop.sim_bridge.sensors.tof_camera import TofRenderer

CAMERA_HEIGHT_M = 0.796  # the reference's camera height for the socket and plug
AMBIENT = {"low": 0.05, "medium": 0.4, "high": 0.9}
PARKING_M, PARKING_RAD = 0.03, math.radians(2.0)  # the base's parking noise (issue 16's bar), uniform
DETECTION_M, DETECTION_RAD = 0.005, math.radians(0.5)  # the station's pose from its detection, 1 sigma
UR_TRANSLATION_M, UR_ROTATION_RAD = 0.0001, math.radians(0.01)  # reported vs true TCP pose, 1 sigma per view
HAND_EYE_M, HAND_EYE_RAD = 0.0001, math.radians(0.01)  # calibration residual, 1 sigma per set
OFFSET_M = 0.06
PARK_GAP_M = 0.2


@dataclass
class ConnectorSet:
    index: int
    ambient: str
    socket_views: list[tuple[DepthFrame, np.ndarray]]  # (frame, reported TCP pose vector)
    plug_views: list[tuple[DepthFrame, np.ndarray]]
    camera_in_flange: np.ndarray  # the hand-eye calibration the host uses
    socket_nominal: np.ndarray  # 4x4 in the arm's base frame
    plug_nominal: np.ndarray
    slot_truth: np.ndarray  # (pins, 3) arm base frame
    pin_truth: np.ndarray


def _perturb(matrix: np.ndarray, rng, metres: float, radians: float) -> np.ndarray:
    error = np.eye(4)
    error[:3, :3] = Rotation.from_rotvec(rng.normal(0, radians, 3)).as_matrix()
    error[:3, 3] = rng.normal(0, metres, 3)
    return matrix @ error


def _look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float) -> np.ndarray:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    x = math.cos(roll_rad) * x + math.sin(roll_rad) * np.cross(z, x)
    return transform(np.column_stack([x, np.cross(z, x), z]), eye)


def _pose_vector(matrix: np.ndarray) -> np.ndarray:
    return np.concatenate([matrix[:3, 3], Rotation.from_matrix(matrix[:3, :3]).as_rotvec()])


class ConnectorSets:
    def __init__(self, cell: CellDescription, seed: int, views: int = 6):
        chargers = connector_scene.charger_bodies(cell)
        if not chargers or cell.tof_camera is None or cell.mir is None or cell.ur is None:
            raise ValueError(f"cell {cell.name} has no charger with [workpieces], ToF camera, MiR and arm")
        self.cell, self.seed, self.views = cell, seed, views
        self.body = chargers[0]
        self.scene = Scene(cell)
        self.top = self.scene.station_frames[self.body.station]
        self.tof = TofRenderer(cell.tof_camera, seed)
        self.plug = cell.workpieces.plug
        self.mount = cell.tof_camera.mount.matrix()
        # Parked along the charger's long side, 20 cm off it (issue 16's charging procedure), on the socket's
        # side; the map's "Charger" position is the docking one, where the MiR's body covers the socket.
        side = -1.0 if self.plug.socket.y_m <= 0 else 1.0
        off = self.body.depth_m / 2 + PARK_GAP_M + MIR_BODY_M[1] / 2
        self.parked = floor_matrix(self.body.x_m, self.body.y_m, self.body.yaw_rad) @ floor_matrix(0.0, side * off, 0.0)
        m = cell.ur.mount
        self.arm_in_mir = floor_matrix(m.x_m, m.y_m, m.yaw_rad, m.z_m)

    def sample(self, index: int) -> ConnectorSet:
        rng = np.random.default_rng([self.seed, index])
        dx, dy = rng.uniform(-PARKING_M, PARKING_M, 2)
        base = self.parked @ floor_matrix(dx, dy, rng.uniform(-PARKING_RAD, PARKING_RAD))
        arm_to_world = base @ self.arm_in_mir
        to_arm = np.linalg.inv(arm_to_world)
        ambient = str(rng.choice(list(AMBIENT)))
        bodies = self.scene.bodies(0.0, base)
        calibrated = _perturb(self.mount, rng, HAND_EYE_M, HAND_EYE_RAD)
        socket_world = connector_scene.socket_frame(self.plug, self.top)
        plug_world = connector_scene.plug_face_frame(self.plug, self.body, self.top)
        detected = np.eye(4)
        detected[:2, 3] = rng.normal(0, DETECTION_M, 2)
        detected[:3, :3] = Rotation.from_rotvec([0, 0, rng.normal(0, DETECTION_RAD)]).as_matrix()
        station_seen = self.top @ detected @ np.linalg.inv(self.top)  # the station as detected, in the world

        def views(target: np.ndarray, first: int) -> list[tuple[DepthFrame, np.ndarray]]:
            out = []
            for k in range(self.views):
                r, bearing = OFFSET_M * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
                eye = target + [r * math.cos(bearing), r * math.sin(bearing), 0.0]
                eye[2] = CAMERA_HEIGHT_M + rng.normal(0, 0.005)
                camera = _look_at(eye, target, rng.uniform(-math.pi, math.pi))
                flange = camera @ np.linalg.inv(self.mount)
                reported = _perturb(to_arm @ flange, rng, UR_TRANSLATION_M, UR_ROTATION_RAD)
                depth, amplitude = self.tof.render(bodies, camera, first + k, AMBIENT[ambient])
                spec = self.tof.spec
                frame = DepthFrame("tof", first + k, 0.0, np.rint(depth * 1000).astype(np.uint16),
                                   np.clip(amplitude * 1000, 0, 65535).astype(np.uint16),
                                   self.tof.lens.K, self.tof.lens.distortion, spec.min_range_m, spec.max_range_m)
                out.append((frame, _pose_vector(reported)))
            return out

        return ConnectorSet(
            index, ambient, views(socket_world[:3, 3], 1000 * index), views(plug_world[:3, 3], 1000 * index + 500),
            calibrated, to_arm @ station_seen @ socket_world, to_arm @ station_seen @ plug_world,
            _to(to_arm, connector_scene.slot_centres(self.plug, self.top)),
            _to(to_arm, connector_scene.pin_tips(self.plug, self.body, self.top)))


def _to(matrix: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ matrix[:3, :3].T + matrix[:3, 3]
