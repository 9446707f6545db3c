"""A station's precise frame from its chessboard (issue 14: host/vision/station_frames.py) as a workflow
step: the wrist camera is put at a few poses looking at the board from the robot's side (planned from
the MiR's localisation and the cell file, which are only good to centimetres), a frame is taken at
each once the arm stands, and the station frame is solved in the arm's base frame.

The camera's mount on the flange is the hand-eye calibration's (a file from `floorloop calibrate`'s
hand-eye procedure), else the cell file's nominal [wrist_camera] mount; its lens is the cell file's
(or a measured intrinsics file)."""
from __future__ import annotations

import time

import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.cells.sensor_specs import station_body
from floorloop.host.manipulation.calibration_moves import (
    collect_views,
    flange_target,
    pose_vector,
    station_camera_poses,
    station_from_views,
)
from floorloop.host.manipulation.cell_frames import station_from_map
from floorloop.host.vision.calibration import CalibrationError, nominal_intrinsics
from floorloop.host.vision.camera_sources import ZenohCameraSource, grayscale

# How long an arm camera may give no new frame before it counts as gone. Generous: a healthy one gives
# several a second, but on a loaded 2-core machine the emulated cell once gave the wrist camera none for
# over 10 s (a test failed on it, 1 run in 8 with the machine loaded on purpose; cause not found).
FRAME_TIMEOUT_S = 30.0


class WristCamera:
    """The wrist camera's frames over zenoh, and a frame exposed after a given controller time."""

    def __init__(self, session, cell_name: str, camera: str = "wrist"):
        self.camera = camera
        self.source = ZenohCameraSource(session, zenoh_keys.arm_camera_frame(cell_name, camera))

    def frame_after(self, time_s: float) -> np.ndarray:
        deadline = time.monotonic() + FRAME_TIMEOUT_S
        while time.monotonic() < deadline:
            frame = self.source.latest().get(self.camera)
            if frame is not None and frame.timestamp_s > time_s:
                return grayscale(frame.image)
            time.sleep(0.01)
        last = self.source.latest().get(self.camera)
        raise CalibrationError(f"no frame from the {self.camera} camera exposed after t={time_s:.3f} s "
                               f"in {FRAME_TIMEOUT_S} s (" + ("none came" if last is None else
                               f"the last one, frame {last.frame_id}, at t={last.timestamp_s:.3f} s") + ")")

    def close(self) -> None:
        self.source.close()


def locate_by_board(m, station: str, camera: WristCamera, views: int = 4,
                    camera_to_flange: np.ndarray | None = None) -> np.ndarray:
    """station -> arm base from its chessboard (m: a host.manipulation.devices.Manipulator)."""
    cell = m.cell
    body = station_body(cell, station)
    prior = station_from_map(cell, station, m.mir_pose())
    board_to_station = body.board.in_top()
    board = prior @ board_to_station
    mount = camera_to_flange if camera_to_flange is not None else cell.wrist_camera.mount.matrix()
    towards_base = -board[:3, 3] / np.linalg.norm(board[:3, 3])
    poses = station_camera_poses(board, body.board.squares, body.board.square_m, towards_base, views)
    targets = [flange_target(c, mount) for c in poses]
    for target in targets:
        pose_vector(target)  # a matrix that is not a pose fails here, before anything moves
    matrix, distortion = nominal_intrinsics(cell.wrist_camera)
    seen = collect_views(m.ur, camera.frame_after, targets, speed_rad_s=m.limits.joint_speed_rad_s)
    frame = station_from_views(station, seen, body.board.squares, body.board.square_m, matrix, distortion, mount,
                               board_to_station)
    m.station_frames[station] = frame.station_to_base
    return frame.station_to_base
