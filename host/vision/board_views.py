"""A chessboard's pose in one camera view (the wrist camera's image, or the ToF camera's amplitude
image), with the checks a calibration needs before it trusts a view: the whole board found, sharp
(not blurred by motion), its orientation unambiguous.

The board (cells/sensor_specs.py ChessboardSpec): squares[0] x squares[1] squares, one count odd and
one even, so a half turn changes its look; its frame has the origin at the first inner corner (the
one diagonally inward from the black corner square), x along the long side, z out of the face.
Poses are 4x4 matrices; board_to_camera maps board points into the camera frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from floorloop.cells.sensor_specs import invert
from floorloop.host.vision.calibration import CalibrationError, chessboard_object_points, find_chessboard

MAX_EDGE_WIDTH_PX = 3.2  # cv2.estimateChessboardSharpness: mean edge rise (10-90 %) above this is blur
MAX_REPROJECTION_PX = 1.0


class BlurredView(CalibrationError):
    """The board's edges are smeared (the camera or the board moved during the exposure)."""


class BoardNotVisible(CalibrationError):
    """No whole board in the view."""


@dataclass(frozen=True, eq=False)
class BoardView:
    board_to_camera: np.ndarray  # 4x4
    corners_px: np.ndarray  # (N, 2), the board's row-major order
    reprojection_px: float  # RMS
    edge_width_px: float  # sharpness: mean edge width


def to_matrix(rvec, tvec) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float).reshape(3))[0]
    matrix[:3, 3] = np.asarray(tvec, float).reshape(3)
    return matrix




def rotation_angle_rad(rotation: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(rotation) - 1) / 2, -1.0, 1.0)))


def board_pose(image: np.ndarray, squares: tuple[int, int], square_m: float, camera_matrix: np.ndarray,
               distortion: np.ndarray, what: str = "view", max_edge_width_px: float = MAX_EDGE_WIDTH_PX) -> BoardView:
    """The board's pose in the view; BoardNotVisible or BlurredView (CalibrationError) naming the view."""
    found = find_chessboard(image, squares)
    if found is None:
        raise BoardNotVisible(f"{what}: no whole {squares[0]}x{squares[1]} chessboard in the image")
    pattern = (squares[0] - 1, squares[1] - 1)
    sharpness = cv2.estimateChessboardSharpness(image, pattern, found.astype(np.float32).reshape(-1, 1, 2))
    edge_width = float(sharpness[0][0])
    if edge_width > max_edge_width_px:
        raise BlurredView(f"{what}: the board is blurred (edges {edge_width:.1f} px wide, at most "
                          f"{max_edge_width_px:g}): the camera moved during the exposure?")
    grid = found.reshape(pattern[1], pattern[0], 2)
    board = chessboard_object_points(squares, square_m).astype(np.float64)
    candidates = []
    for ordering in (grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]):
        corners = np.ascontiguousarray(ordering.reshape(-1, 2))
        ok, rvec, tvec = cv2.solvePnP(board, corners, camera_matrix, distortion, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(board, corners, camera_matrix, distortion, rvec, tvec)
        pose = to_matrix(rvec, tvec)
        if (invert(pose)[2, 3]) <= 0:  # the camera behind the board: a mirrored ordering
            continue
        projected = cv2.projectPoints(board, rvec, tvec, camera_matrix, distortion)[0].reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((projected - corners) ** 2, axis=1))))
        candidates.append((_corner_square_darkness(image, ordering), rms, pose, corners))
    if not candidates:
        raise CalibrationError(f"{what}: no board pose in front of the camera fits the corners")
    _, rms, pose, corners = max(candidates, key=lambda c: c[0])  # the black square at the first corner
    if rms > MAX_REPROJECTION_PX:
        raise CalibrationError(f"{what}: the board's corners fit its pose to {rms:.2f} px RMS (at most "
                               f"{MAX_REPROJECTION_PX:g}): a warped or partly hidden board?")
    return BoardView(pose, corners, rms, edge_width)


def _corner_square_darkness(image: np.ndarray, grid: np.ndarray) -> float:
    """How much darker the square diagonally outward of corner (0, 0) (black on the board) is than its
    neighbour outward along x only (white)."""
    along, across = grid[0, 1] - grid[0, 0], grid[1, 0] - grid[0, 0]

    def level(point) -> float:
        x, y = np.clip(np.rint(point).astype(int), 0, (image.shape[1] - 1, image.shape[0] - 1))
        return float(image[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2].mean())
    return level(grid[0, 0] - 0.5 * along + 0.5 * across) - level(grid[0, 0] - 0.5 * along - 0.5 * across)


def mean_transform(transforms: list[np.ndarray]) -> np.ndarray:
    """The mean of rigid transforms: the chordal mean of the rotations (SVD), the mean translation."""
    rotations = np.mean([t[:3, :3] for t in transforms], axis=0)
    u, _, vt = np.linalg.svd(rotations)
    mean = np.eye(4)
    mean[:3, :3] = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    mean[:3, 3] = np.mean([t[:3, 3] for t in transforms], axis=0)
    return mean


def transform_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) between two transforms."""
    return (float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3])),
            rotation_angle_rad(estimate[:3, :3].T @ truth[:3, :3]))
