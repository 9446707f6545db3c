"""The cell's cameras as emulated devices: each renders the world at its rate (in sim time) and
publishes its frames on zenoh as a real camera's driver would, under
floorloop/<cell>/camera/<name>/frame (cells/zenoh_keys.py; protocol/camera_frames.py: JPEG, grayscale, 58-byte
header with the capture time and the rolling shutter's readout time; raw 8-bit grey instead where the
cell's camera says frame_encoding = "raw", as an industrial camera's mono8 stream).

Faults per camera: dropout for a duration, a lower frame rate, an exposure gain. Faults of the cell's light
(every camera sees them; lighting.py): its level (light_level) and a patch of shadow or light moving
across the floor (light_patch). And a person holding a
calibration chessboard in front of it (camera_board_sweep): the board at `count` poses spread over the
image, `hold_s` each, as `floorloop calibrate capture` expects. The held-board views take a while to
render, so a thread renders them and the camera shows them once they are ready; the world goes on."""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from floorloop.cells.zenoh_keys import camera_frame
from floorloop.protocol.camera_frames import CameraFrame, Encoding, encode_frame
from floorloop.sim_bridge.cameras.camera_model import RobotView
from floorloop.sim_bridge.cameras.chessboard_views import ChessboardViewRenderer, calibration_poses
from floorloop.sim_bridge.cameras.lighting import LightState, Patch
from floorloop.sim_bridge.cameras.renderer import CameraRenderer
from floorloop.sim_bridge.robots.world import World


@dataclass
class CameraState:
    renderer: CameraRenderer
    key: str
    rate_hz: float
    next_frame_s: float = 0.0
    frame_id: int = 0
    exposure_gain: float = 1.0
    dropout_until_s: float = -math.inf
    frames_sent: int = 0
    board_views: list[np.ndarray] = field(default_factory=list)  # a board sweep's views, once rendered
    board_hold_s: float = 1.0
    board_started_s: float | None = None
    board_rendering: threading.Thread | None = None


class EmulatedCameras:
    def __init__(self, world: World, cell_name: str, session):
        self.world = world
        self.session = session
        board = world.cell.calibration_target
        chessboard = None if board is None else (board.x_m, board.y_m, board.yaw_rad)
        self.cameras = {spec.name: CameraState(CameraRenderer(world.cell, spec, world.seed, chessboard),
                                               camera_frame(cell_name, spec.name), spec.rate_hz)
                        for spec in world.cell.cameras}
        self._publishers = {name: session.declare_publisher(c.key) for name, c in self.cameras.items()}
        self.light = LightState()
        world.fault_handlers["camera"] = self.inject_fault
        world.fault_handlers["light"] = self.inject_light_fault

    def reset(self) -> None:
        """With the world's reset: frame times start again, faults end (frame ids keep counting)."""
        for camera in self.cameras.values():
            camera.next_frame_s = 0.0
            camera.rate_hz = camera.renderer.spec.rate_hz
            camera.exposure_gain = 1.0
            camera.dropout_until_s = -math.inf
            camera.board_views = []
        self.light = LightState()

    def robot_views(self) -> list[RobotView]:
        views = []
        for rid, robot in self.world.robots.items():
            pose, body = robot.body.pose, robot.body
            views.append(RobotView(rid, pose.x_m, pose.y_m, pose.heading_rad,
                                   body.linear_m_s * math.cos(pose.heading_rad),
                                   body.linear_m_s * math.sin(pose.heading_rad), body.angular_rad_s))
        for r in self.world.remote_robots():  # other shards' robots, where this shard has them
            views.append(RobotView(r["id"], r["x_m"], r["y_m"], r["heading_rad"],
                                   r["linear_m_s"] * math.cos(r["heading_rad"]),
                                   r["linear_m_s"] * math.sin(r["heading_rad"]), r["angular_rad_s"]))
        return views

    def publish_due(self) -> None:
        """Renders and publishes every frame whose time has come."""
        now = self.world.time_s
        views = None
        for name, camera in self.cameras.items():
            if now < camera.next_frame_s:
                continue
            # On the rate's grid, so coarse clock steps do not slow the rate; a late frame does not
            # make the next ones come in a burst.
            camera.next_frame_s = max(camera.next_frame_s + 1.0 / camera.rate_hz, now)
            camera.frame_id += 1
            if now < camera.dropout_until_s:
                continue  # the frame id still counts up: the host sees the gap
            image = self._board_view(camera, now)
            if image is None:
                views = views or self.robot_views()
                image = camera.renderer.render(views, now, camera.exposure_gain, self.light)
            spec = camera.renderer.spec
            encoding = Encoding.RAW_GRAY8 if spec.frame_encoding == "raw" else Encoding.JPEG
            self._publishers[name].put(encode_frame(CameraFrame(name, camera.frame_id, now, image, encoding,
                                                                readout_s=spec.readout_s)))
            camera.frames_sent += 1

    def inject_fault(self, fault: dict) -> None:
        """World.inject_fault's handler for kinds camera_dropout (duration_s), camera_rate (rate_hz),
        camera_exposure (gain), camera_board_sweep (count, hold_s), each with "camera": its name."""
        camera = self.cameras[fault["camera"]]
        kind = fault["kind"]
        if kind == "camera_dropout":
            camera.dropout_until_s = self.world.time_s + float(fault["duration_s"])
        elif kind == "camera_rate":
            rate = float(fault["rate_hz"])
            if not 0.0 < rate <= camera.renderer.spec.rate_hz:
                raise ValueError(f"rate_hz must be in (0, {camera.renderer.spec.rate_hz}]")
            camera.rate_hz = rate
        elif kind == "camera_exposure":
            camera.exposure_gain = float(fault["gain"])
        elif kind == "camera_board_sweep":
            self._start_board_sweep(camera, int(fault.get("count", 12)), float(fault.get("hold_s", 1.0)))
        else:
            raise ValueError(f"unknown camera fault {kind!r}")

    def inject_light_fault(self, fault: dict) -> None:
        """World.inject_fault's handler for kinds light_level (level: relative to the cell's [lighting]
        level) and light_patch (x_m, y_m, radius_m, depth, and optionally edge_m, vx_m_s, vy_m_s,
        duration_s: a disc of shadow, or of light with a negative depth, from now on; lighting.Patch)."""
        kind = fault["kind"]
        if kind == "light_level":
            level = float(fault["level"])
            if not 0.0 <= level <= 10.0:
                raise ValueError("a light level is from 0 to 10")
            self.light.level = level
        elif kind == "light_patch":
            now = self.world.time_s
            patch = Patch(float(fault["x_m"]), float(fault["y_m"]), float(fault["radius_m"]), float(fault["depth"]),
                          float(fault.get("edge_m", 0.2)), float(fault.get("vx_m_s", 0.0)),
                          float(fault.get("vy_m_s", 0.0)), now, now + float(fault.get("duration_s", math.inf)))
            if not (patch.radius_m > 0 and patch.edge_m > 0 and patch.depth <= 1 and patch.until_s > now
                    and all(map(math.isfinite, (patch.x_m, patch.y_m, patch.depth, patch.vx_m_s, patch.vy_m_s)))):
                raise ValueError("a light patch has a positive radius, edge and duration, finite numbers and depth <= 1")
            self.light.patches.append(patch)
        else:
            raise ValueError(f"unknown light fault {kind!r}")

    def _start_board_sweep(self, camera: CameraState, count: int, hold_s: float) -> None:
        if not 6 <= count <= 40 or not 0.1 <= hold_s <= 10.0:
            raise ValueError("a board sweep has 6 to 40 views held 0.1 to 10 s each")
        if camera.board_rendering is not None and camera.board_rendering.is_alive():
            raise ValueError(f"camera {camera.renderer.spec.name} is already rendering a board sweep")

        def render() -> None:
            renderer = ChessboardViewRenderer(self.world.cell, camera.renderer.spec, self.world.seed)
            views = [renderer.render(pose, k * hold_s)
                     for k, pose in enumerate(calibration_poses(renderer, count, self.world.seed))]
            camera.board_views, camera.board_hold_s, camera.board_started_s = views, hold_s, None

        camera.board_views = []
        camera.board_rendering = threading.Thread(target=render, name="board-sweep", daemon=True)
        camera.board_rendering.start()

    @staticmethod
    def _board_view(camera: CameraState, now: float) -> np.ndarray | None:
        """The held board's view at now, while a rendered sweep lasts."""
        if not camera.board_views:
            return None
        if camera.board_started_s is None:
            camera.board_started_s = now
        k = int((now - camera.board_started_s) / camera.board_hold_s)
        if k >= len(camera.board_views):
            camera.board_views = []
            return None
        return camera.board_views[k]
