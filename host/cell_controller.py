"""The host controller of a robot cell, as it runs against real hardware or the emulated cell alike:
it reads the cell file (targets, cameras, robots), calibrates each camera's pose from the floor
targets it sees, localizes robots in the camera frames and drives them to targets.

Cameras arrive as frames on zenoh (`floorloop/<cell>/camera/*/frame`), robots on UDP.
"""
from __future__ import annotations

import math
import statistics
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .calibration import CalibrationError, solve_pose_from_floor_markers
from .camera_source import ZenohCameraSource
from .go_to_target import GoToTargetGains, go_to_target
from .localization import RobotLocalizer, detect_markers, make_detector
from .robot_driver import RobotDriver


@dataclass(frozen=True)
class CellDescription:
    """What the host needs of the cell file."""
    targets: dict[int, tuple[float, float]]
    cameras: list[dict]  # each with the [camera_defaults] applied
    floor_marker_size_m: float
    robot_ids: list[int]
    plate_height_m: float

    @classmethod
    def load(cls, path: str | Path) -> CellDescription:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
        defaults = raw.get("camera_defaults", {})
        return cls(targets={t["id"]: (t["x_m"], t["y_m"]) for t in raw.get("target", [])},
                   cameras=[{**defaults, **c} for c in raw.get("camera", [])],
                   floor_marker_size_m=raw["markers"]["floor_marker_size_m"],
                   robot_ids=list(raw["markers"]["robot_ids"]),
                   plate_height_m=raw["robot_defaults"]["height_m"])


def lab_intrinsics(camera: dict) -> tuple[np.ndarray, np.ndarray]:
    """The camera matrix and distortion of a camera entry (its lab calibration)."""
    matrix = np.array([[camera["fx_px"], 0.0, (camera["width_px"] - 1) / 2],
                       [0.0, camera["fy_px"], (camera["height_px"] - 1) / 2],
                       [0.0, 0.0, 1.0]])
    return matrix, np.array(camera["distortion"], float)


class CellController:
    def __init__(self, cell: CellDescription, source: ZenohCameraSource, drivers: dict[int, RobotDriver],
                 gains: GoToTargetGains = GoToTargetGains()):
        self.cell = cell
        self.source = source
        self.drivers = drivers
        self.gains = gains
        self.localizers: dict[str, RobotLocalizer] = {}

    def calibrate(self, timeout_s: float = 15.0) -> dict[str, float]:
        """Each camera's pose from the floor targets in its first frame; returns the reprojection errors."""
        detector = make_detector()
        deadline = time.monotonic() + timeout_s
        while len(self.localizers) < len(self.cell.cameras):
            if time.monotonic() > deadline:
                missing = [c["name"] for c in self.cell.cameras if c["name"] not in self.localizers]
                raise CalibrationError(f"no usable frame from {missing} within {timeout_s} s")
            frames = self.source.latest()
            for camera in self.cell.cameras:
                frame = frames.get(camera["name"])
                if frame is None or camera["name"] in self.localizers:
                    continue
                matrix, distortion = lab_intrinsics(camera)
                calibration = solve_pose_from_floor_markers(
                    camera["name"], camera["width_px"], camera["height_px"], matrix, distortion,
                    detect_markers(detector, frame.image), self.cell.targets, self.cell.floor_marker_size_m)
                self.localizers[camera["name"]] = RobotLocalizer(calibration, self.cell.robot_ids,
                                                                 self.cell.plate_height_m)
            time.sleep(0.02)
        return {name: loc.calibration.reprojection_error_px for name, loc in self.localizers.items()}

    def robot_pose(self, robot_id: int, seen: dict[str, int]) -> tuple[float, float, float] | None:
        """The mean of the cameras' estimates from frames not used before (None: nothing new)."""
        estimates = []
        for name, frame in self.source.latest().items():
            if seen.get(name) == frame.frame_id or name not in self.localizers:
                continue
            seen[name] = frame.frame_id
            pose = self.localizers[name].robot_poses(frame.image).get(robot_id)
            if pose is not None:
                estimates.append(pose)
        if not estimates:
            return None
        heading = math.atan2(sum(math.sin(p.heading_rad) for p in estimates),
                             sum(math.cos(p.heading_rad) for p in estimates))
        return statistics.fmean(p.x_m for p in estimates), statistics.fmean(p.y_m for p in estimates), heading

    def drive_to(self, robot_id: int, target_id: int, timeout_s: float = 30.0) -> float | None:
        """Drives one robot to a target; the time it took, or None when it timed out (then stopped)."""
        driver, target = self.drivers[robot_id], self.cell.targets[target_id]
        start = time.monotonic()
        seen: dict[str, int] = {}
        try:
            while time.monotonic() - start < timeout_s:
                driver.poll(0.005)
                pose = self.robot_pose(robot_id, seen)
                if pose is None:
                    continue
                command = go_to_target(*pose, *target, self.gains)
                if command.arrived:
                    return time.monotonic() - start
                driver.set_twist(command.linear_m_s, command.angular_rad_s, lifetime_s=0.3)
            return None
        finally:
            driver.stop()
