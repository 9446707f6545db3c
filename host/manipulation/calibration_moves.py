"""The arm-driving side of the manipulator's calibrations: where to put the wrist camera to look at a
chessboard (views well conditioned for hand-eye: tilted 15-30 deg about axes all round the board and
turned about the optical axis; or spread over a station's board from the robot's side), and the
procedures that drive the arm there through host/drivers/ur.py, take a view at each pose once the
arm is still, and solve (host/vision/hand_eye.py, station_frames.py).

Frames: the arm's base frame (URScript's), poses 4x4. A camera pose becomes a flange target through
the camera's nominal mount from the cell file ([wrist_camera] mount); the calibration measures the
true one. The TCP must be the flange (a zero TCP offset): the flange poses are read as the TCP pose.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import floor_matrix, invert, station_body
from floorloop.host.drivers.errors import DeviceError
from floorloop.host.geometry import pose_matrix
from floorloop.host.vision.board_views import BoardView, board_pose
from floorloop.host.vision.calibration import CalibrationError
from floorloop.host.vision.hand_eye import HandEyeCalibration, solve_hand_eye
from floorloop.host.vision.station_frames import StationFrame, locate_station

SETTLE_S = 0.3  # after a move, before the view: the frame's exposure must start after the arm stopped
HAND_EYE_BOARD = "calibration plate"


def look_at(target: np.ndarray, board: np.ndarray, distance_m: float, tilt_rad: float, azimuth_rad: float,
            roll_rad: float) -> np.ndarray:
    """The camera pose (camera -> base) distance_m from target (a point on the board), its optical axis
    through target, tilted by tilt_rad from the board's normal towards azimuth_rad (in the board's
    plane, from its x axis), turned by roll_rad about the optical axis."""
    x_b, y_b, normal = board[:3, 0], board[:3, 1], board[:3, 2]
    towards = math.cos(azimuth_rad) * x_b + math.sin(azimuth_rad) * y_b
    direction = math.cos(tilt_rad) * normal + math.sin(tilt_rad) * towards  # from the target to the camera
    z = -direction
    x = x_b - (x_b @ z) * z
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z]) @ cv2.Rodrigues(np.array([0.0, 0.0, roll_rad]))[0]
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, target + distance_m * direction
    return pose


def board_centre(board: np.ndarray, squares: tuple[int, ...], square_m: float) -> np.ndarray:
    return board[:3, 3] + board[:3, :2] @ (np.array([squares[0] - 2, squares[1] - 2]) * square_m / 2)


def hand_eye_camera_poses(board: np.ndarray, squares, square_m: float, count: int = 15,
                          distance_m: float = 0.32) -> list[np.ndarray]:
    """count camera poses round the board: azimuths all round, tilts 15-30 deg, rolls -40..40 deg."""
    centre = board_centre(board, squares, square_m)
    return [look_at(centre, board, distance_m + 0.04 * math.sin(1.7 * k),
                    math.radians(15 + 15 * ((k * 7) % count) / max(count - 1, 1)), 2 * math.pi * k / count,
                    math.radians(40 * math.sin(2.3 * k + 0.5))) for k in range(count)]


def intrinsics_camera_poses(board: np.ndarray, squares, square_m: float, count: int = 12,
                            distance_m: float = 0.33) -> list[np.ndarray]:
    """count camera poses for the lens's intrinsics: the board seen off the optical axis (the look-at point
    moved up to 6 cm along and 4 cm across it, so the board reaches the image's corners, where the
    distortion is), tilted 20-32 deg, from azimuths all round, turned -25..25 deg."""
    centre = board_centre(board, squares, square_m)
    return [look_at(centre + board[:3, :2] @ np.array([0.06 * math.cos(k), 0.04 * math.sin(1.3 * k)]), board,
                    distance_m, math.radians(20 + 3 * (k % 5)), 0.8 * k, math.radians(25 * math.sin(k)))
            for k in range(count)]


def station_camera_poses(board: np.ndarray, squares, square_m: float, towards_base: np.ndarray,
                         count: int = 5, distance_m: float = 0.32) -> list[np.ndarray]:
    """count views of a station's board from the robot's side (towards_base: a direction in the base
    frame), 20-30 deg off its normal, spread +-35 deg round that direction."""
    centre = board_centre(board, squares, square_m)
    local = board[:3, :3].T @ towards_base
    facing = math.atan2(local[1], local[0])
    spread = np.linspace(-1, 1, count) if count > 1 else np.zeros(1)
    return [look_at(centre, board, distance_m, math.radians(25 + 5 * s), facing + math.radians(35) * s,
                    math.radians(15) * s) for s in spread]


def arm_mount(cell: CellDescription) -> np.ndarray:
    mount = cell.ur.mount
    return floor_matrix(mount.x_m, mount.y_m, mount.yaw_rad, mount.z_m)


def hand_eye_board(cell: CellDescription) -> tuple[np.ndarray, tuple, float]:
    """The calibration plate's board in the arm's base frame (it rides on the MiR: fixed to the arm)."""
    for fixture in cell.mir_fixtures:
        if fixture.name == HAND_EYE_BOARD and fixture.board is not None:
            top = fixture.top_in_base(cell.ur.mount.z_m)
            return invert(arm_mount(cell)) @ top @ fixture.board.in_top(), fixture.board.squares, fixture.board.square_m
    raise CalibrationError(f"cell {cell.name}: no [[mir_fixture]] {HAND_EYE_BOARD!r} with a board")


def nominal_station_board(cell: CellDescription, station: str) -> tuple[np.ndarray, np.ndarray, tuple, float]:
    """(board -> base as the base parked exactly at the working position would see it, board -> station)."""
    body = station_body(cell, station)
    park = next(p for p in cell.mir.map.positions if p.name == body.working_position)
    base_to_world = floor_matrix(park.x_m, park.y_m, park.heading_rad) @ arm_mount(cell)
    board_to_station = body.board.in_top()
    return (invert(base_to_world) @ body.station_to_world() @ board_to_station, board_to_station,
            body.board.squares, body.board.square_m)


def flange_target(camera_to_base: np.ndarray, camera_to_flange: np.ndarray) -> np.ndarray:
    return camera_to_base @ invert(camera_to_flange)


def pose_vector(matrix: np.ndarray) -> list[float]:
    """A UR pose [x, y, z, rx, ry, rz] of a 4x4."""
    return [*map(float, matrix[:3, 3]), *map(float, cv2.Rodrigues(matrix[:3, :3])[0].ravel())]


@dataclass
class View:
    flange_to_base: np.ndarray
    image: np.ndarray


def collect_views(ur, frame_after: Callable[[float], np.ndarray], flange_targets: list[np.ndarray],
                  speed_rad_s: float = 1.5, acceleration_rad_s2: float = 3.0, settle_s: float = SETTLE_S) -> list[View]:
    """Moves the flange to each target (ur: a connected UrDriver, powered), waits settle_s, and takes
    frame_after(controller time): an image whose exposure began after that time.
    Joint moves (moveJ to the pose), not linear ones: the views turn the wrist by up to 100 deg between
    them, and a straight line with that turn passes near the wrist singularity (a protective stop)."""
    views = []
    for k, target in enumerate(flange_targets):
        try:
            ur.move_joints_to_pose(pose_vector(target), speed_rad_s, acceleration_rad_s2)
        except DeviceError as error:
            raise CalibrationError(f"view {k + 1} of {len(flange_targets)}: the arm did not reach its pose "
                                   f"({error})") from error
        time.sleep(settle_s)
        status = ur.status()
        views.append(View(pose_matrix(status.tcp_pose), frame_after(status.controller_time_s)))
    return views


def board_views(views: list[View], squares, square_m: float, camera_matrix, distortion) -> list[BoardView]:
    """Every view's board pose; the first bad view's CalibrationError (not visible, blurred) names it."""
    return [board_pose(v.image, squares, square_m, camera_matrix, distortion, f"view {k + 1}")
            for k, v in enumerate(views)]


def hand_eye_from_views(name: str, views: list[View], squares, square_m: float, camera_matrix,
                        distortion) -> HandEyeCalibration:
    seen = board_views(views, squares, square_m, camera_matrix, distortion)
    return solve_hand_eye(name, [v.flange_to_base for v in views], [s.board_to_camera for s in seen],
                          [s.reprojection_px for s in seen])


def station_from_views(station: str, views: list[View], squares, square_m: float, camera_matrix, distortion,
                       camera_to_flange: np.ndarray, board_to_station: np.ndarray) -> StationFrame:
    seen = board_views(views, squares, square_m, camera_matrix, distortion)
    return locate_station(station, [v.flange_to_base for v in views], [s.board_to_camera for s in seen],
                          camera_to_flange, board_to_station)
