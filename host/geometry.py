"""Geometry the host's modules share: angles, 2D rigid fits, UR pose vectors."""
from __future__ import annotations

import math

import cv2
import numpy as np


def wrap_angle(angle_rad: float) -> float:
    """The same direction in [-pi, pi]."""
    return math.remainder(angle_rad, 2 * math.pi)


def kabsch_2d(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation (2x2) and shift, a proper rotation (no mirror), that best take the points source (n, 2)
    onto target (n, 2) in least squares: target ~ source @ rotation.T + shift."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - mu_s).T @ (target - mu_t))
    rotation = vt.T @ u.T
    if np.linalg.det(rotation) < 0:
        vt[-1] *= -1
        rotation = vt.T @ u.T
    return rotation, mu_t - rotation @ mu_s


def pose_matrix(pose) -> np.ndarray:
    """A UR pose vector (x, y, z, rx, ry, rz: a rotation vector) as its 4x4 matrix."""
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = cv2.Rodrigues(np.asarray(pose[3:6], float))[0], pose[:3]
    return matrix
