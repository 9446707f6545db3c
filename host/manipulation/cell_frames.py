"""Where the tasks' things are, from the cell file (the drawings: [[station_body]], [workpieces]) and
a station's measured frame: fixture corners, the vacuum module's fixture, the plug's holder and the
socket, the lid's handle on its arc, and the flange poses the arm is sent to.

Frames are 4x4 (m). A station's frame in the arm's base frame comes from its chessboard
(host/vision/station_frames.py, issue 14) when the wrist camera has seen it, else from the MiR's
localisation and the cell file (`station_from_map`); everything on the station follows from it. The
tool frame points down (z into the surface it works on); the fingertip is fingertip_z_m along the
flange's z axis.
"""
from __future__ import annotations

import math

import numpy as np

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import floor_matrix, invert, station_body, translate
from floorloop.host.manipulation.calibration_moves import arm_mount, pose_vector

UR5E_REACH_M = 0.85  # from the shoulder, the data sheet's
UR5E_SHOULDER_M = 0.1625


def base_to_world(x_m: float, y_m: float, heading_rad: float) -> np.ndarray:
    return floor_matrix(x_m, y_m, heading_rad)


def arm_base_to_world(cell: CellDescription, mir_pose: tuple[float, float, float]) -> np.ndarray:
    return base_to_world(*mir_pose) @ arm_mount(cell)


def station_from_map(cell: CellDescription, station: str, mir_pose: tuple[float, float, float]) -> np.ndarray:
    """station -> arm base, from where the MiR believes it is and the cell file's station body."""
    return invert(arm_base_to_world(cell, mir_pose)) @ station_body(cell, station).station_to_world()


def place(frame: np.ndarray, p) -> np.ndarray:
    """A cells.workpiece_specs.Place in frame."""
    return frame @ floor_matrix(p.x_m, p.y_m, p.yaw_rad, p.z_m)


def mir_top_in_arm(cell: CellDescription) -> np.ndarray:
    """The MiR's top (MiR frame at the mount's height) in the arm's base frame."""
    return invert(arm_mount(cell)) @ translate(0, 0, cell.ur.mount.z_m)


def working_pose(cell: CellDescription, station: str, gap_m: float = 0.2) -> tuple[float, float, float]:
    """The base's pose gap_m from the station's long side that faces its map working position, facing it."""
    body = station_body(cell, station)
    park = next(p for p in cell.mir.map.positions if p.name == body.working_position)
    top = body.station_to_world()
    local = invert(top) @ np.array([park.x_m, park.y_m, top[2, 3], 1.0])
    side = 1.0 if local[1] >= 0 else -1.0  # the long side towards the working position
    half_mir = 0.445  # the MiR's half length: its front edge gap_m from the station
    distance = body.depth_m / 2 + gap_m + half_mir
    at = top @ np.array([0.0, side * distance, 0.0, 1.0])
    facing = math.atan2(-side * top[1, 1], -side * top[0, 1])
    return float(at[0]), float(at[1]), facing


def flange_pose(cell: CellDescription, tool_in_arm: np.ndarray) -> list[float]:
    """The UR pose (arm base frame) that puts the fingertip at tool_in_arm."""
    return pose_vector(tool_in_arm @ translate(0, 0, -cell.workpieces.fingertip_z_m))


def reach_problem(cell: CellDescription, tool_in_arm: np.ndarray, what: str) -> str | None:
    """Why the arm cannot put its fingertip there, or None (the wrist centre inside the reach sphere)."""
    flange = tool_in_arm @ translate(0, 0, -cell.workpieces.fingertip_z_m)
    wrist = flange @ translate(0, 0, -0.0996)  # the last link
    distance = float(np.linalg.norm(wrist[:3, 3] - [0, 0, UR5E_SHOULDER_M]))
    horizontal = float(np.hypot(*wrist[:2, 3]))
    if distance > UR5E_REACH_M - 0.02:
        return f"{what} is {distance:.2f} m from the arm's shoulder (reach {UR5E_REACH_M} m)"
    if horizontal < 0.1:
        return f"{what} is {horizontal:.2f} m from the arm's axis: inside the arm's own base"
    return None
