"""Frames for the workpieces: 4x4 homogeneous matrices (world, station, MiR), and a pose on a surface
(x, y, yaw) with the 4x4 it stands for."""
from __future__ import annotations

import math

import numpy as np

from floorloop.cells.sensor_specs import floor_matrix


def planar(matrix: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of a frame in its parent's xy plane (yaw of its x axis)."""
    return float(matrix[0, 3]), float(matrix[1, 3]), math.atan2(matrix[1, 0], matrix[0, 0])


def on_surface(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    return floor_matrix(x, y, yaw, z)


def tilt_rad(matrix: np.ndarray) -> float:
    """Angle between a frame's z axis and its parent's."""
    return math.acos(max(-1.0, min(1.0, float(matrix[2, 2]))))


