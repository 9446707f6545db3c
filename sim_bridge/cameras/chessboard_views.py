"""A calibration chessboard held up in front of an emulated camera, at any 3D pose: the views a lab
intrinsics calibration takes, rendered through the cell camera's own model (sim_bridge/cameras/camera_model.py's
CameraModel: the same pinhole and OpenCV distortion), so that a calibration from them recovers the
camera's true intrinsics.

The board: squares_along x squares_across squares of square_m (8 x 6 of 35 mm by default, as the
floor board), black at its first corner, with a white margin of one square. Board frame: origin at
the board's centre, a along its long side, b across, normal c = a x b; inner corners row-major, the
squares_along - 1 along a first.

Rendering: every pixel of the board's bounding box is sampled 4 x 4 times; each sample's ray comes
from the exact undistortion of the pixel grid (interpolated bilinearly between pixel centres, as the
static scene is) and meets the board's plane, where the square it falls in gives its albedo. The
board's coverage of each pixel blends it over the camera's view of the floor behind it; vignetting
and sensor noise are applied to the board's share (the floor frame has its own).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from floorloop.cells.description import CameraSpec, CellDescription
from floorloop.sim_bridge.cameras.camera_model import UNDISTORT_CRITERIA, CameraModel
from floorloop.sim_bridge.cameras.floor_scene import (
    BLACK_GREY,
    CHESSBOARD_SQUARE_M,
    CHESSBOARD_SQUARES,
    WHITE_GREY,
    vignette,
)
from floorloop.sim_bridge.cameras.renderer import CameraRenderer

SUPERSAMPLING = 4  # per pixel side
OUTLINE_SAMPLES = 16  # per board edge, for its (curved) outline in the image
BOARD_GREY_SCALE = 0.9  # the held board is lit less than the floor below the lights
BOARD_NOISE_STREAM = 0xB0A2D  # the board's sensor noise: its own random stream, per seed and frame index


@dataclass(frozen=True)
class BoardPose:
    """Board frame -> world: x_world = rotation @ x_board + centre_m."""
    rotation: np.ndarray  # 3x3
    centre_m: np.ndarray  # (3,)


class ChessboardViewRenderer:
    """Frames of one cell camera with a chessboard held in front of it (see the module docstring)."""

    def __init__(self, cell: CellDescription, spec: CameraSpec, seed: int, squares: tuple[int, int] = CHESSBOARD_SQUARES,
                 square_m: float = CHESSBOARD_SQUARE_M):
        self.camera = CameraModel(spec)
        self.spec = spec
        self.squares = squares
        self.square_m = square_m
        self.floor = CameraRenderer(cell, spec, seed)  # the camera's view of the floor behind the board
        self._vignette = vignette(self.camera, spec.vignetting)
        self._seed = seed
        # Normalized image coordinates of every pixel centre, one pixel wider all round (for interpolation).
        v, u = np.mgrid[-1:spec.height_px + 1, -1:spec.width_px + 1]
        normalized = cv2.undistortPoints(np.column_stack([u.ravel(), v.ravel()]).astype(np.float64).reshape(-1, 1, 2),
                                         self.camera.K, self.camera.distortion, criteria=UNDISTORT_CRITERIA)
        self._rays_x, self._rays_y = (normalized[:, 0, axis].reshape(u.shape).astype(np.float32) for axis in (0, 1))
        along, across = squares
        checks = np.indices((along, across)).sum(axis=0).T % 2  # rows across, columns along
        self._cells = np.pad(np.where(checks == 0, BLACK_GREY, WHITE_GREY), 1,
                             constant_values=WHITE_GREY).astype(np.float32) * BOARD_GREY_SCALE

    @property
    def pattern_size(self) -> tuple[int, int]:
        """Inner corners (along, across), as cv2.findChessboardCorners wants them."""
        return self.squares[0] - 1, self.squares[1] - 1

    def inner_corners_board(self) -> np.ndarray:
        along, across = self.pattern_size
        b, a = np.mgrid[0:across, 0:along]
        return np.column_stack([(a.ravel() - (along - 1) / 2) * self.square_m,
                                (b.ravel() - (across - 1) / 2) * self.square_m, np.zeros(a.size)])

    def inner_corners_px(self, pose: BoardPose) -> np.ndarray:
        """Ground truth: the inner corners' pixels, in the board's row-major order."""
        return self.camera.project(self.inner_corners_board() @ pose.rotation.T + pose.centre_m)

    def outline_world(self, pose: BoardPose) -> np.ndarray:
        """Points along the board's outer edge, white margin included."""
        half_a, half_b = (np.array(self.squares) + 2) * self.square_m / 2
        t = np.linspace(-1.0, 1.0, OUTLINE_SAMPLES, endpoint=False)
        edges = np.concatenate([np.column_stack([t * half_a, np.full_like(t, -half_b)]),
                                np.column_stack([np.full_like(t, half_a), t * half_b]),
                                np.column_stack([-t * half_a, np.full_like(t, half_b)]),
                                np.column_stack([np.full_like(t, -half_a), -t * half_b])])
        return np.column_stack([edges, np.zeros(len(edges))]) @ pose.rotation.T + pose.centre_m

    def fully_visible(self, pose: BoardPose) -> bool:
        """The whole board, margin included, in front of the camera and inside the image."""
        outline = self.outline_world(pose)
        return bool(self.camera.in_view(outline).all() and self.camera.in_image(self.camera.project(outline)).all())

    def render(self, pose: BoardPose, t_s: float = 0.0) -> np.ndarray:
        """The frame at t_s (the floor behind the board as the cell camera sees it then): a function of
        the seed, the pose and the frame index round(t_s * rate_hz)."""
        frame = self.floor.render([], t_s).astype(np.float32)
        outline = self.outline_world(pose)
        if not self.camera.in_view(outline).all():
            raise ValueError("the board is not wholly in front of the camera")
        pixels = self.camera.project(outline)
        x0, y0 = np.maximum(np.floor(pixels.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(pixels.max(axis=0)).astype(int) + 3, (self.spec.width_px, self.spec.height_px))
        if x1 <= x0 or y1 <= y0:
            return np.rint(frame).astype(np.uint8)
        coverage, albedo = self._board_window(pose, x0, y0, x1, y1)
        rng = np.random.default_rng([self._seed, BOARD_NOISE_STREAM, round(t_s * self.spec.rate_hz)])
        noise = rng.normal(0.0, self.spec.noise_sigma, coverage.shape).astype(np.float32)
        board = albedo * self._vignette[y0:y1, x0:x1] + noise
        window = frame[y0:y1, x0:x1]
        window[...] = window * (1 - coverage) + board * coverage
        return np.rint(frame).clip(0, 255).astype(np.uint8)

    def _board_window(self, pose: BoardPose, x0: int, y0: int, x1: int, y1: int) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel of the window: the share of its samples on the board and their mean albedo there."""
        n = SUPERSAMPLING
        offsets = (np.arange(n) + 0.5) / n - 0.5
        u = (np.repeat(np.arange(x0, x1), n) + np.tile(offsets, x1 - x0)).astype(np.float32)
        v = (np.repeat(np.arange(y0, y1), n) + np.tile(offsets, y1 - y0)).astype(np.float32)
        map_u, map_v = np.meshgrid(u + 1, v + 1)  # the ray grid starts one pixel outside the image
        rays = [cv2.remap(r, map_u, map_v, cv2.INTER_LINEAR) for r in (self._rays_x, self._rays_y)]
        # The board in the camera frame: x_cam = R_cb x_board + t_cb; rays are (x, y, 1) per sample.
        R_cb = self.camera.R @ pose.rotation
        t_cb = self.camera.R @ pose.centre_m + self.camera.t
        normal = R_cb[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = float(normal @ t_cb) / (normal[0] * rays[0] + normal[1] * rays[1] + normal[2])
        # Board coordinates of each ray's hit, R_cb^T (depth * ray - t_cb), in squares from the margin's corner.
        hit = (depth * rays[0] - t_cb[0], depth * rays[1] - t_cb[1], depth - t_cb[2])
        a = sum(R_cb[i, 0] * hit[i] for i in range(3)) / self.square_m + self._cells.shape[1] / 2
        b = sum(R_cb[i, 1] * hit[i] for i in range(3)) / self.square_m + self._cells.shape[0] / 2
        on_board = (depth > 0) & (a >= 0) & (a < self._cells.shape[1]) & (b >= 0) & (b < self._cells.shape[0])
        column = np.floor(np.where(on_board, a, 0)).astype(np.intp)
        row = np.floor(np.where(on_board, b, 0)).astype(np.intp)
        samples = np.where(on_board, self._cells[row, column], 0.0).astype(np.float32)
        shape = (x1 - x0, y1 - y0)
        coverage = cv2.resize(on_board.astype(np.float32), shape, interpolation=cv2.INTER_AREA)
        total = cv2.resize(samples, shape, interpolation=cv2.INTER_AREA)
        return coverage, np.divide(total, coverage, out=np.zeros_like(total), where=coverage > 0)


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle_rad)[0]


def pose_in_front_of(camera: CameraModel, pixel: tuple[float, float], distance_m: float, tilt_axis_rad: float,
                     tilt_rad: float, roll_rad: float) -> BoardPose:
    """A board held distance_m from the camera, its centre on the ray through pixel, facing the camera
    (its normal along that ray), turned by roll_rad about its normal and tilted by tilt_rad about an
    in-plane axis at tilt_axis_rad from the image's x axis."""
    ray = cv2.undistortPoints(np.array([[pixel]], float), camera.K, camera.distortion,
                              criteria=UNDISTORT_CRITERIA).reshape(2)
    ray = np.append(ray, 1.0) / np.linalg.norm(np.append(ray, 1.0))
    tilt = rotation_about(np.array([math.cos(tilt_axis_rad), math.sin(tilt_axis_rad), 0.0]), tilt_rad)
    optical_axis = np.array([0.0, 0.0, 1.0])
    facing = rotation_about(np.cross(optical_axis, ray), math.acos(ray[2])) if ray[2] < 1.0 else np.eye(3)
    R_cb = facing @ tilt @ rotation_about(optical_axis, roll_rad)  # board frame -> camera frame
    centre_camera = ray * distance_m
    return BoardPose(camera.R.T @ R_cb, camera.R.T @ (centre_camera - camera.t))


def calibration_poses(renderer: ChessboardViewRenderer, count: int, seed: int,
                      distance_range_m: tuple[float, float] = (0.4, 0.9),
                      tilt_range_rad: tuple[float, float] = (0.35, 0.9)) -> list[BoardPose]:
    """count board poses a careful operator would hold: centres spread over the image (a jittered
    grid, corners included), at various distances, each tilted 20-50 degrees from facing the camera
    about a varying axis; only poses with the whole board in the image."""
    rng = np.random.default_rng(seed)
    w, h = renderer.spec.width_px, renderer.spec.height_px
    columns = max(1, round(math.sqrt(count * w / h)))
    rows = max(1, math.ceil(count / columns))
    poses: list[BoardPose] = []
    for k in range(count):
        cell_u, cell_v = (k % columns + 0.5) / columns, (k // columns % rows + 0.5) / rows
        for _ in range(200):  # shrink towards the centre until the board fits
            jitter = rng.uniform(-0.3, 0.3, 2) / (columns, rows)
            pixel = ((cell_u + jitter[0]) * w, (cell_v + jitter[1]) * h)
            pose = pose_in_front_of(renderer.camera, pixel, rng.uniform(*distance_range_m),
                                    rng.uniform(0, math.pi), rng.uniform(*tilt_range_rad) * rng.choice([-1, 1]),
                                    rng.uniform(-0.5, 0.5))
            if renderer.fully_visible(pose):
                poses.append(pose)
                break
            cell_u, cell_v = 0.5 + (cell_u - 0.5) * 0.97, 0.5 + (cell_v - 0.5) * 0.97
    return poses
