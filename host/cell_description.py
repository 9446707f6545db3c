"""What the host needs of a cell file (cells/*.toml): arena, obstacles, targets, markers, cameras
and the robots' addresses. The host reads the file itself and never imports the emulator's loader:
the same file describes a real cell."""
from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


class CellFileError(ValueError):
    """The cell file is missing something the host needs."""


@dataclass(frozen=True)
class CellDescription:
    name: str
    arena_length_m: float
    arena_width_m: float
    obstacles: list[tuple[float, float, float, float]]  # x_min, y_min, x_max, y_max
    targets: dict[int, tuple[float, float]]
    dictionary: str
    floor_marker_size_m: float
    robot_marker_ids: list[int]
    plate_height_m: float
    robots: dict[int, tuple[str, int]]  # robot id -> UDP address
    cameras: list[dict]  # each with the [camera_defaults] applied
    chessboard: tuple[float, float, float] | None = None  # x_m, y_m, yaw_rad of a board lying on the floor

    @property
    def arena(self) -> tuple[float, float, float, float]:
        """x_min, x_max, y_min, y_max."""
        return 0.0, self.arena_length_m, 0.0, self.arena_width_m

    @property
    def camera_yaw_rad(self) -> dict[str, float]:
        return {c["name"]: float(c.get("yaw_rad", 0.0)) for c in self.cameras}

    @classmethod
    def load(cls, path: str | Path) -> CellDescription:
        path = Path(path)
        try:
            with open(path, "rb") as f:
                raw = tomllib.load(f)
            defaults = raw.get("camera_defaults", {})
            dictionary = raw["markers"].get("dictionary", "DICT_5X5_100")
            if not str(dictionary).startswith("DICT_") or not hasattr(cv2.aruco, dictionary):
                raise ValueError(f"markers.dictionary {dictionary!r} is not an OpenCV ArUco dictionary")
            board = raw.get("calibration_target")
            robots = {}
            for robot in raw.get("robot", []):
                host, _, port = robot["udp"].rpartition(":")
                robots[int(robot["id"])] = (host, int(port))
            return cls(name=path.stem,
                       arena_length_m=float(raw["arena"]["length_m"]), arena_width_m=float(raw["arena"]["width_m"]),
                       obstacles=[(o["x_min_m"], o["y_min_m"], o["x_max_m"], o["y_max_m"])
                                  for o in raw.get("obstacle", [])],
                       targets={int(t["id"]): (float(t["x_m"]), float(t["y_m"])) for t in raw.get("target", [])},
                       dictionary=dictionary,
                       floor_marker_size_m=float(raw["markers"]["floor_marker_size_m"]),
                       robot_marker_ids=list(raw["markers"]["robot_ids"]),
                       plate_height_m=float(raw["robot_defaults"]["height_m"]),
                       robots=robots,
                       cameras=[{**defaults, **c} for c in raw.get("camera", [])],
                       chessboard=None if board is None else (float(board["x_m"]), float(board["y_m"]),
                                                              float(board.get("yaw_rad", 0.0))))
        except (OSError, KeyError, TypeError, ValueError, tomllib.TOMLDecodeError) as error:
            raise CellFileError(f"{path}: {type(error).__name__}: {error}") from error


def nominal_intrinsics(camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """A camera entry's camera matrix and distortion as the cell file states them (its data sheet or a
    past calibration); `floorloop calibrate intrinsics` measures them instead."""
    matrix = np.array([[camera["fx_px"], 0.0, (camera["width_px"] - 1) / 2],
                       [0.0, camera["fy_px"], (camera["height_px"] - 1) / 2],
                       [0.0, 0.0, 1.0]])
    return matrix, np.array(camera["distortion"], float)
