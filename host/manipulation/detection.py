"""The workflows' "detect the station" step, on issue 15's point-cloud detector (host/vision/clouds/):
the arm turns the ToF camera towards where the MiR's map says the station is, a depth frame exposed
after the arm stood still becomes a cloud in the MiR's floor-aligned frame (base pose, arm mount,
flange, the ToF camera's mount), and `detect(cloud, models)` must find that station within
DETECTED_WITHIN_M of the cell file's footprint (as the MiR's localisation places it), and report any
human it sees (their distance to the arm's base is a precondition of arm moves)."""
from __future__ import annotations

import math
import time

import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.cells.sensor_specs import floor_matrix, invert, station_body, translate
from floorloop.host.geometry import pose_matrix
from floorloop.host.manipulation.calibration_moves import arm_mount
from floorloop.host.manipulation.cell_frames import arm_base_to_world
from floorloop.host.manipulation.localise import FRAME_TIMEOUT_S
from floorloop.host.vision.clouds.detector import Detection, detect
from floorloop.host.vision.clouds.files import frame_points
from floorloop.host.vision.clouds.models import station_models
from floorloop.host.vision.depth_sources import ZenohDepthSource

DETECTED_WITHIN_M = 0.25
LOOK_HEIGHT_M = 0.35  # the fingertip above the arm's base when looking
LOOK_OUT_M = 0.4  # and this far out from its axis (short of a station 20 cm from the base)


class DepthCamera:
    def __init__(self, session, cell_name: str, camera: str = "tof"):
        self.camera = camera
        self.source = ZenohDepthSource(session, zenoh_keys.depth_frame(cell_name, camera))

    def frame_after(self, time_s: float):
        deadline = time.monotonic() + FRAME_TIMEOUT_S
        while time.monotonic() < deadline:
            frame = self.source.latest().get(self.camera)
            if frame is not None and frame.timestamp_s > time_s:
                return frame
            time.sleep(0.01)
        raise TimeoutError(f"no frame from the {self.camera} camera after t={time_s:.3f} s in {FRAME_TIMEOUT_S} s")

    def close(self) -> None:
        self.source.close()


def look_towards(m, target_in_arm: np.ndarray) -> np.ndarray:
    """A fingertip pose LOOK_OUT_M out from the arm's base towards target (a point), the tool's z axis
    (and the ToF camera's optical axis with it) pointing at it."""
    direction = target_in_arm[:2] / max(np.linalg.norm(target_in_arm[:2]), 1e-6)
    at = np.array([LOOK_OUT_M * direction[0], LOOK_OUT_M * direction[1], LOOK_HEIGHT_M])
    z = target_in_arm[:3] - at
    z /= np.linalg.norm(z)
    x = np.array([0.0, 0.0, -1.0]) - z * (-z[2])
    x /= np.linalg.norm(x)
    tool = np.eye(4)
    tool[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    tool[:3, 3] = at
    return tool


def detect_station(m, station: str, camera: DepthCamera) -> tuple[Detection | None, list[Detection]]:
    """(the station's detection where the map says it is, or None; the humans seen)."""
    cell = m.cell
    body = station_body(cell, station)
    pose = m.mir_pose()
    arm_to_world = arm_base_to_world(cell, pose)
    centre = invert(arm_to_world) @ np.array([body.x_m, body.y_m, body.height_m / 2, 1.0])
    m.transfer(look_towards(m, centre[:3]))
    time.sleep(0.2)
    status = m.ur.status()
    frame = camera.frame_after(status.controller_time_s)
    flange = pose_matrix(status.tcp_pose)
    camera_to_base = arm_mount(cell) @ flange @ cell.tof_camera.mount.matrix()
    cloud = frame_points(frame, camera_to_base)
    found = detect(cloud, station_models(cell), viewpoint=tuple(camera_to_base[:3, 3]))
    base_to_world = floor_matrix(*pose)
    expected = invert(base_to_world) @ np.array([body.x_m, body.y_m, 0.0, 1.0])
    match = [d for d in found if d.label == station and
             math.hypot(d.pose.x_m - expected[0], d.pose.y_m - expected[1]) <= DETECTED_WITHIN_M]
    humans = [d for d in found if d.kind == "human"]
    return (match[0] if match else None), humans


def human_distance_m(humans: list[Detection], cell) -> float:
    """The nearest human's distance from the arm's base (inf: none), humans in the MiR's frame."""
    mount = arm_mount(cell)[:3, 3]
    return min((math.hypot(h.pose.x_m - mount[0], h.pose.y_m - mount[1]) for h in humans), default=math.inf)


__all__ = ["DepthCamera", "detect_station", "human_distance_m", "translate"]
