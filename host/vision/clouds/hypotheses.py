"""Coarse station poses for a cluster, the starting points every identification method shares, and the
floor-pose algebra (x, y, yaw) the methods and the evaluation use.

A cluster's footprint (the minimum-area rectangle of its points seen from above) gives its axes; for a
model, the yaw is one of the four axis directions, and along each axis where the cluster is shorter than
the model (one side hidden or occluded) the model is slid to either visible end.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from floorloop.host.geometry import wrap_angle
from floorloop.host.vision.clouds.models import StationModel


@dataclass(frozen=True)
class FloorPose:
    x_m: float
    y_m: float
    yaw_rad: float

    def matrix(self) -> np.ndarray:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, 0, self.x_m], [s, c, 0, self.y_m], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    @staticmethod
    def from_matrix(matrix: np.ndarray) -> FloorPose:
        """The floor pose nearest a 4x4 (its yaw, its x y; tilt and height dropped: stations stand)."""
        return FloorPose(float(matrix[0, 3]), float(matrix[1, 3]), math.atan2(matrix[1, 0], matrix[0, 0]))

    def to_model(self, points: np.ndarray) -> np.ndarray:
        """Cloud-frame points into the model frame of a model at this pose."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = points[:, 0] - self.x_m, points[:, 1] - self.y_m
        return np.column_stack([c * dx + s * dy, -s * dx + c * dy, points[:, 2]])


@dataclass(frozen=True)
class Footprint:
    centre: tuple[float, float]
    axes: tuple[float, float]  # extents along axis 0 (angle_rad) and axis 1 (angle_rad + pi/2)
    angle_rad: float
    top_m: float  # the cluster's highest point (robust)


def footprint(points: np.ndarray) -> Footprint:
    """The cluster's axes from its vertical faces' normals (a box's sides are at right angles: the mean of
    4 x the normals' azimuths), else from the minimum-area rectangle (which cannot tell an L of two seen
    sides from its hypotenuse); extents and centre along those axes."""
    angle = _face_axis(points)
    if angle is None:
        _, _, angle_deg = cv2.minAreaRect(points[:, :2].astype(np.float32))
        angle = math.radians(angle_deg)
    c, s = math.cos(angle), math.sin(angle)
    u = points[:, 0] * c + points[:, 1] * s
    v = -points[:, 0] * s + points[:, 1] * c
    (u0, u1), (v0, v1) = np.percentile(u, [0.5, 99.5]), np.percentile(v, [0.5, 99.5])
    cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
    return Footprint((cu * c - cv * s, cu * s + cv * c), (u1 - u0, v1 - v0), angle,
                     float(np.percentile(points[:, 2], 99)))


def _face_axis(points: np.ndarray, min_points: int = 30) -> float | None:
    if len(points) < min_points:
        return None
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
    normals = np.asarray(cloud.normals)
    vertical = normals[np.abs(normals[:, 2]) < 0.3]
    if len(vertical) < min_points:
        return None
    azimuth = 4 * np.arctan2(vertical[:, 1], vertical[:, 0])
    return math.atan2(np.sin(azimuth).sum(), np.cos(azimuth).sum()) / 4


def plausible(model: StationModel, print_: Footprint, tolerance_m: float = 0.12) -> bool:
    """Whether the cluster could be (part of) this model: not taller, not larger."""
    length, depth, height = model.size
    if print_.top_m > height + tolerance_m or print_.top_m < 0.5 * height:
        return False
    long_c, short_c = max(print_.axes), min(print_.axes)
    return bool(long_c <= max(length, depth) + tolerance_m and short_c <= min(length, depth) + tolerance_m)


def coarse_poses(model: StationModel, points: np.ndarray, print_: Footprint, sensor_xy=(0.0, 0.0)) -> list[FloorPose]:
    """Hypotheses: the model's x along each of the footprint's 4 directions, slid to fit the seen ends."""
    length, depth, _ = model.size
    lo_b, hi_b = model.bounds
    offset = (lo_b[:2] + hi_b[:2]) / 2  # the bounding box's centre in the model frame (features may shift it)
    poses = []
    for k in range(4):
        yaw = print_.angle_rad + k * math.pi / 2
        c, s = math.cos(yaw), math.sin(yaw)
        u = points[:, 0] * c + points[:, 1] * s
        v = -points[:, 0] * s + points[:, 1] * c
        centres_u = _centres(u, length)
        centres_v = _centres(v, depth)
        for cu in centres_u:
            for cv in centres_v:
                cu0, cv0 = cu - offset[0], cv - offset[1]
                poses.append(FloorPose(cu0 * c - cv0 * s, cu0 * s + cv0 * c, yaw))
    return poses


def _centres(values: np.ndarray, extent: float) -> list[float]:
    lo, hi = np.percentile(values, [1, 99])
    if hi - lo >= extent - 0.1:
        return [(lo + hi) / 2]
    return [lo + extent / 2, hi - extent / 2]


def yaw_difference(a_rad: float, b_rad: float, symmetric: bool = False) -> float:
    """|a - b| wrapped to [0, pi] (to [0, pi/2] for a model that looks the same turned by pi)."""
    d = abs(wrap_angle(a_rad - b_rad))
    return min(d, math.pi - d) if symmetric else d
