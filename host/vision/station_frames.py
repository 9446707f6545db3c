"""A station's frame in the arm's base frame from its chessboard (cells/sensor_specs.py: the board's
place on the station's top), seen by the hand-eye calibrated wrist camera from several views:
station -> base = flange -> base . camera -> flange . board -> camera . (board -> station)^-1 per view,
then averaged with outlier rejection (views whose station frame lies more than OUTLIER_M or
OUTLIER_RAD from the views' median are left out, and at least MIN_VIEWS must remain).

File (JSON, in the cell's calibration folder as station_<name>.json): name, date, views (used),
rejected, station_to_base (4x4 rows, m), residual_translation_m, residual_rotation_rad (RMS spread of
the views used), base_pose_hint (the base's pose the station was measured from, when known).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from floorloop.cells.sensor_specs import invert
from floorloop.host.vision.board_views import mean_transform, rotation_angle_rad
from floorloop.host.vision.calibration import CalibrationError
from floorloop.host.vision.hand_eye import now_iso

MIN_VIEWS = 3
OUTLIER_M = 0.001
OUTLIER_RAD = np.radians(0.2)


@dataclass(frozen=True, eq=False)
class StationFrame:
    name: str
    views: int
    rejected: int
    station_to_base: np.ndarray  # 4x4
    residual_translation_m: float
    residual_rotation_rad: float
    date: str = ""

    def to_json(self) -> dict:
        return {"name": self.name, "date": self.date, "views": self.views, "rejected": self.rejected,
                "station_to_base": self.station_to_base.tolist(), "residual_translation_m": self.residual_translation_m,
                "residual_rotation_rad": self.residual_rotation_rad}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> StationFrame:
        try:
            raw = json.loads(Path(path).read_text())
            return cls(str(raw["name"]), int(raw["views"]), int(raw["rejected"]),
                       np.array(raw["station_to_base"], float).reshape(4, 4), float(raw["residual_translation_m"]),
                       float(raw["residual_rotation_rad"]), str(raw.get("date", "")))
        except (OSError, KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"{path}: not a station frame ({error})") from error


def locate_station(name: str, flange_to_base: list[np.ndarray], board_to_camera: list[np.ndarray],
                   camera_to_flange: np.ndarray, board_to_station: np.ndarray) -> StationFrame:
    if len(board_to_camera) < MIN_VIEWS:
        raise CalibrationError(f"station {name}: {len(board_to_camera)} views of its board, at least {MIN_VIEWS} needed")
    each = [f @ camera_to_flange @ b @ invert(board_to_station) for f, b in zip(flange_to_base, board_to_camera)]
    median = np.median([e[:3, 3] for e in each], axis=0)
    reference = min(each, key=lambda e: np.linalg.norm(e[:3, 3] - median))
    kept = [e for e in each if np.linalg.norm(e[:3, 3] - median) <= OUTLIER_M
            and rotation_angle_rad(e[:3, :3].T @ reference[:3, :3]) <= OUTLIER_RAD]
    if len(kept) < MIN_VIEWS:
        raise CalibrationError(f"station {name}: only {len(kept)} of {len(each)} views agree within "
                               f"{OUTLIER_M * 1000:g} mm and {np.degrees(OUTLIER_RAD):g} deg")
    mean = mean_transform(kept)
    translation = float(np.sqrt(np.mean([np.sum((e[:3, 3] - mean[:3, 3]) ** 2) for e in kept])))
    rotation = float(np.sqrt(np.mean([rotation_angle_rad(e[:3, :3].T @ mean[:3, :3]) ** 2 for e in kept])))
    return StationFrame(name, len(kept), len(each) - len(kept), mean, translation, rotation, now_iso())
