"""Hand-eye calibration of a camera on the arm's flange (AX = XB): from views of a chessboard fixed in
the arm's base frame, each with the flange's pose, the camera's pose in the flange frame, by each of
OpenCV's calibrateHandEye methods on the same views; and the ToF camera's pose in the 2D camera's
frame from the same board seen by both.

Checks before solving (each a CalibrationError naming the problem): at least MIN_VIEWS views; motions
that pin the transform down (the rotations between views about at least two clearly different axes
and large enough: with every rotation about one axis, the translation along it is unobservable).

Residuals: with the solved transform every view places the board in the arm's base frame; their
spread (RMS distance from the mean placement, and angle) says how consistent the views are.

File (JSON, in the cell's calibration folder as <camera>.hand_eye.json): name, date (ISO 8601, UTC),
views, method, camera_to_flange (4x4 rows, m), residual_translation_m, residual_rotation_rad,
reprojection_error_px (RMS over the views), methods (each method's camera_to_flange and residuals).
A ToF transform file (<tof>.to_<camera>.json): name, camera, date, views, tof_to_camera, residuals.
"""
from __future__ import annotations

import datetime
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from floorloop.cells.sensor_specs import invert
from floorloop.host.vision.board_views import mean_transform, rotation_angle_rad
from floorloop.host.vision.calibration import CalibrationError

METHODS = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
           "andreff": cv2.CALIB_HAND_EYE_ANDREFF, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
# From the five-method table of tests/test_manipulator_vision.py (15 views against ground truth).
DEFAULT_METHOD = "park"
MIN_VIEWS = 6
MIN_MOTION_RAD = np.radians(5.0)  # a rotation between two views that says something about the axes
MIN_AXIS_SPREAD_RAD = np.radians(15.0)  # the rotation axes must differ by at least this much


@dataclass(frozen=True, eq=False)
class HandEyeCalibration:
    name: str
    views: int
    method: str
    camera_to_flange: np.ndarray  # 4x4
    residual_translation_m: float
    residual_rotation_rad: float
    reprojection_error_px: float
    methods: dict[str, dict] = field(default_factory=dict)  # method -> camera_to_flange, residuals
    date: str = ""

    def to_json(self) -> dict:
        return {"name": self.name, "date": self.date, "views": self.views, "method": self.method,
                "camera_to_flange": self.camera_to_flange.tolist(),
                "residual_translation_m": self.residual_translation_m,
                "residual_rotation_rad": self.residual_rotation_rad,
                "reprojection_error_px": self.reprojection_error_px, "methods": self.methods}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> HandEyeCalibration:
        try:
            raw = json.loads(Path(path).read_text())
            matrix = np.array(raw["camera_to_flange"], float).reshape(4, 4)
            return cls(str(raw["name"]), int(raw["views"]), str(raw["method"]), matrix,
                       float(raw["residual_translation_m"]), float(raw["residual_rotation_rad"]),
                       float(raw["reprojection_error_px"]), dict(raw.get("methods", {})), str(raw.get("date", "")))
        except (OSError, KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"{path}: not a hand-eye calibration ({error})") from error


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def check_motions(flange_to_base: list[np.ndarray]) -> None:
    """CalibrationError unless the views' motions are well conditioned (module docstring)."""
    if len(flange_to_base) < MIN_VIEWS:
        raise CalibrationError(f"{len(flange_to_base)} views: the hand-eye calibration needs at least {MIN_VIEWS}")
    axes = []
    for a, b in itertools.combinations(flange_to_base, 2):
        relative = a[:3, :3].T @ b[:3, :3]
        angle = rotation_angle_rad(relative)
        if angle >= MIN_MOTION_RAD:
            axis = cv2.Rodrigues(relative)[0].ravel()
            axes.append(axis / np.linalg.norm(axis))
    if len(axes) < 2:
        raise CalibrationError(f"degenerate motions: the flange turns less than {np.degrees(MIN_MOTION_RAD):.0f} deg "
                               "between the views")
    spread = max(np.arccos(min(1.0, abs(float(a @ b)))) for a, b in itertools.combinations(axes, 2))
    if spread < MIN_AXIS_SPREAD_RAD:
        raise CalibrationError(f"degenerate motions: every rotation between the views is about one axis (within "
                               f"{np.degrees(spread):.1f} deg); tilt the camera about a second axis too")


def board_spread(flange_to_base: list[np.ndarray], board_to_camera: list[np.ndarray],
                 camera_to_flange: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(RMS translation m, RMS rotation rad) of the board's placements in the base frame, and their mean."""
    placements = [f @ camera_to_flange @ b for f, b in zip(flange_to_base, board_to_camera)]
    mean = mean_transform(placements)
    translation = float(np.sqrt(np.mean([np.sum((p[:3, 3] - mean[:3, 3]) ** 2) for p in placements])))
    rotation = float(np.sqrt(np.mean([rotation_angle_rad(p[:3, :3].T @ mean[:3, :3]) ** 2 for p in placements])))
    return translation, rotation, mean


def solve_hand_eye(name: str, flange_to_base: list[np.ndarray], board_to_camera: list[np.ndarray],
                   reprojection_px: list[float], method: str = DEFAULT_METHOD) -> HandEyeCalibration:
    """camera -> flange from the views by every method; the result is method's, the others in .methods."""
    if len(flange_to_base) != len(board_to_camera):
        raise CalibrationError(f"{len(flange_to_base)} flange poses for {len(board_to_camera)} board views")
    check_motions(flange_to_base)
    solved = {}
    for label, flag in METHODS.items():
        try:
            rotation, translation = cv2.calibrateHandEye([f[:3, :3] for f in flange_to_base],
                                                         [f[:3, 3] for f in flange_to_base],
                                                         [b[:3, :3] for b in board_to_camera],
                                                         [b[:3, 3] for b in board_to_camera], method=flag)
        except cv2.error as error:  # a method that does not converge on these views
            solved[label] = {"error": str(error).strip().splitlines()[-1]}
            continue
        transform = np.eye(4)
        transform[:3, :3], transform[:3, 3] = rotation, translation.ravel()
        spread_m, spread_rad, _ = board_spread(flange_to_base, board_to_camera, transform)
        solved[label] = {"camera_to_flange": transform.tolist(), "residual_translation_m": spread_m,
                         "residual_rotation_rad": spread_rad}
    chosen = solved[method]
    if "error" in chosen:
        raise CalibrationError(f"hand-eye method {method} failed on these views: {chosen['error']}")
    return HandEyeCalibration(name, len(flange_to_base), method, np.array(chosen["camera_to_flange"]),
                              chosen["residual_translation_m"], chosen["residual_rotation_rad"],
                              float(np.sqrt(np.mean(np.square(reprojection_px)))), solved, now_iso())


@dataclass(frozen=True, eq=False)
class TofToCamera:
    name: str  # the ToF camera
    camera: str  # the 2D camera
    views: int
    tof_to_camera: np.ndarray  # 4x4
    residual_translation_m: float
    residual_rotation_rad: float
    date: str = ""

    def to_json(self) -> dict:
        return {"name": self.name, "camera": self.camera, "date": self.date, "views": self.views,
                "tof_to_camera": self.tof_to_camera.tolist(), "residual_translation_m": self.residual_translation_m,
                "residual_rotation_rad": self.residual_rotation_rad}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")


def solve_tof_to_camera(name: str, camera: str, board_to_camera: list[np.ndarray],
                        board_to_tof: list[np.ndarray], min_views: int = 3) -> TofToCamera:
    """The ToF camera's frame in the 2D camera's frame from simultaneous views of one board."""
    if len(board_to_camera) < min_views or len(board_to_camera) != len(board_to_tof):
        raise CalibrationError(f"{len(board_to_tof)} ToF views of the board with {len(board_to_camera)} 2D views: the "
                               f"ToF transform needs at least {min_views} pairs")
    each = [c @ invert(t) for c, t in zip(board_to_camera, board_to_tof)]
    mean = mean_transform(each)
    translation = float(np.sqrt(np.mean([np.sum((e[:3, 3] - mean[:3, 3]) ** 2) for e in each])))
    rotation = float(np.sqrt(np.mean([rotation_angle_rad(e[:3, :3].T @ mean[:3, :3]) ** 2 for e in each])))
    return TofToCamera(name, camera, len(each), mean, translation, rotation, now_iso())
