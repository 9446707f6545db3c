"""Camera calibration files and the camera's pose from floor markers at known positions.

A calibration is one JSON file per camera: image size, camera matrix and OpenCV distortion
(intrinsics, from a lab calibration), and the world-to-camera rotation and translation (from
`solve_pose_from_floor_markers`), with the reprojection error that solve reached.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


# OpenCV's default 5 iterations leave millimetres of error at the image corners under barrel distortion.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)


class CalibrationError(ValueError):
    """Too few markers, or a file that is not a calibration."""


@dataclass(frozen=True)
class CameraCalibration:
    name: str
    width_px: int
    height_px: int
    camera_matrix: np.ndarray  # 3x3
    distortion: np.ndarray  # k1 k2 p1 p2 k3
    rvec: np.ndarray  # world -> camera (Rodrigues)
    tvec: np.ndarray  # world -> camera, m
    reprojection_error_px: float = float("nan")

    @property
    def rotation(self) -> np.ndarray:
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def position_m(self) -> np.ndarray:
        """The camera's centre in the world frame."""
        return -self.rotation.T @ self.tvec.reshape(3)

    def project(self, points_world: np.ndarray) -> np.ndarray:
        pixels, _ = cv2.projectPoints(np.asarray(points_world, np.float64).reshape(-1, 1, 3), self.rvec, self.tvec,
                                      self.camera_matrix, self.distortion)
        return pixels.reshape(-1, 2)

    def pixels_to_plane(self, pixels: np.ndarray, z_m: float) -> np.ndarray:
        """The world points at height z_m that the pixels see (undistorted rays intersected with the plane)."""
        normalized = cv2.undistortPoints(np.asarray(pixels, np.float64).reshape(-1, 1, 2), self.camera_matrix,
                                         self.distortion, criteria=UNDISTORT_CRITERIA).reshape(-1, 2)
        rays_camera = np.column_stack([normalized, np.ones(len(normalized))])
        rays_world = rays_camera @ self.rotation  # R^T d, row-wise
        origin = self.position_m
        scale = (z_m - origin[2]) / rays_world[:, 2]
        return origin + rays_world * scale[:, None]

    def to_json(self) -> dict:
        return {"name": self.name, "width_px": self.width_px, "height_px": self.height_px,
                "camera_matrix": self.camera_matrix.tolist(), "distortion": self.distortion.tolist(),
                "rvec": self.rvec.reshape(3).tolist(), "tvec": self.tvec.reshape(3).tolist(),
                "reprojection_error_px": self.reprojection_error_px}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        try:
            raw = json.loads(Path(path).read_text())
            return cls(raw["name"], int(raw["width_px"]), int(raw["height_px"]),
                       np.array(raw["camera_matrix"], np.float64).reshape(3, 3),
                       np.array(raw["distortion"], np.float64).reshape(-1), np.array(raw["rvec"], np.float64),
                       np.array(raw["tvec"], np.float64), float(raw.get("reprojection_error_px", "nan")))
        except (KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"{path}: not a camera calibration ({error})") from error


def floor_marker_corners(x_m: float, y_m: float, size_m: float, heading_rad: float = 0.0, z_m: float = 0.0):
    """A flat marker's corners in cv2.aruco's order (top-left, top-right, bottom-right,
    bottom-left of the printed marker), its top pointing along heading_rad."""
    forward = np.array([np.cos(heading_rad), np.sin(heading_rad)]) * size_m / 2
    left = np.array([-np.sin(heading_rad), np.cos(heading_rad)]) * size_m / 2
    centre = np.array([x_m, y_m])
    corners = [centre + forward + left, centre + forward - left, centre - forward - left, centre - forward + left]
    return np.array([[c[0], c[1], z_m] for c in corners])


def solve_pose_from_floor_markers(name: str, width_px: int, height_px: int, camera_matrix: np.ndarray,
                                  distortion: np.ndarray, detected: dict[int, np.ndarray],
                                  known: dict[int, tuple[float, float]], marker_size_m: float) -> CameraCalibration:
    """The camera's pose from the corners of floor markers whose positions are known (heading 0)."""
    ids = sorted(set(detected) & set(known))
    if len(ids) < 2:
        raise CalibrationError(f"{name}: {len(ids)} known floor markers in view; the pose needs at least 2")
    world = np.vstack([floor_marker_corners(*known[i], marker_size_m) for i in ids])
    pixels = np.vstack([np.asarray(detected[i], np.float64).reshape(4, 2) for i in ids])
    ok, rvec, tvec = cv2.solvePnP(world, pixels, camera_matrix, distortion, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError(f"{name}: solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(world, pixels, camera_matrix, distortion, rvec, tvec)
    calibration = CameraCalibration(name, width_px, height_px, camera_matrix, distortion, rvec.reshape(3),
                                    tvec.reshape(3))
    residual = np.linalg.norm(calibration.project(world) - pixels, axis=1)
    return CameraCalibration(name, width_px, height_px, camera_matrix, distortion, rvec.reshape(3), tvec.reshape(3),
                             float(np.sqrt(np.mean(residual ** 2))))
