"""The reference experiment (1), reduced for make test: one robot driven to floor targets by the host
controller, in real time against the emulated cell. The host sees only what it would see of real
hardware: camera frames on zenoh, the robot on UDP. The final error is measured against the
world's ground truth."""
import math
import statistics
import time
import tomllib

import numpy as np
import zenoh

from floorloop.host.calibration import solve_pose_from_floor_markers
from floorloop.host.camera_source import ZenohCameraSource
from floorloop.host.go_to_target import GoToTargetGains, go_to_target
from floorloop.host.localization import RobotLocalizer, detect_markers, make_detector
from floorloop.host.robot_driver import RobotDriver
from floorloop.protocol.transport import UdpTransport
from floorloop.sim_bridge.cell import DEFAULT_CELL, load_cell
from floorloop.sim_bridge.runner import SimRunner, zenoh_config
from floorloop.sim_bridge.world import World

CELL_TOML = tomllib.loads(DEFAULT_CELL.read_text())  # the host reads the cell file, not the sim's model
GAINS = GoToTargetGains(tolerance_m=0.002)
TRIAL_TIMEOUT_S = 25.0


def camera_intrinsics(camera: dict):
    """The lab calibration of a camera of the cell (pinhole, principal point at the image centre)."""
    spec = {**CELL_TOML["camera_defaults"], **camera}
    matrix = np.array([[spec["fx_px"], 0, (spec["width_px"] - 1) / 2], [0, spec["fy_px"], (spec["height_px"] - 1) / 2],
                       [0, 0, 1]], float)
    return spec, matrix, np.array(spec["distortion"], float)


class Host:
    """The host side: calibrated localizers per camera, one robot driver, the go-to-target law."""

    def __init__(self, source: ZenohCameraSource, driver: RobotDriver):
        self.source = source
        self.driver = driver
        self.localizers = {}
        detector = make_detector()
        known = {t["id"]: (t["x_m"], t["y_m"]) for t in CELL_TOML["target"]}
        deadline = time.monotonic() + 15.0
        while len(self.localizers) < len(CELL_TOML["camera"]) and time.monotonic() < deadline:
            for camera in CELL_TOML["camera"]:
                frame = source.latest().get(camera["name"])
                if frame is None or camera["name"] in self.localizers:
                    continue
                spec, matrix, distortion = camera_intrinsics(camera)
                calibration = solve_pose_from_floor_markers(
                    camera["name"], spec["width_px"], spec["height_px"], matrix, distortion,
                    detect_markers(detector, frame.image), known, CELL_TOML["markers"]["floor_marker_size_m"])
                self.localizers[camera["name"]] = RobotLocalizer(
                    calibration, CELL_TOML["markers"]["robot_ids"], CELL_TOML["robot_defaults"]["height_m"])
            time.sleep(0.05)
        assert len(self.localizers) == len(CELL_TOML["camera"]), "cameras not calibrated"

    def robot_pose(self, robot_id: int, seen: dict):
        """The mean of the cameras' estimates from frames not seen before (None: nothing new)."""
        estimates = []
        for name, frame in self.source.latest().items():
            if seen.get(name) == frame.frame_id:
                continue
            seen[name] = frame.frame_id
            pose = self.localizers[name].robot_poses(frame.image).get(robot_id)
            if pose is not None:
                estimates.append(pose)
        if not estimates:
            return None
        x = statistics.fmean(p.x_m for p in estimates)
        y = statistics.fmean(p.y_m for p in estimates)
        heading = math.atan2(sum(math.sin(p.heading_rad) for p in estimates),
                             sum(math.cos(p.heading_rad) for p in estimates))
        return x, y, heading

    def drive_to(self, robot_id: int, target_xy) -> float | None:
        """Drives until arrived (returns the time taken) or the timeout (None)."""
        start = time.monotonic()
        seen = {}
        while time.monotonic() - start < TRIAL_TIMEOUT_S:
            self.driver.poll(0.005)
            pose = self.robot_pose(robot_id, seen)
            if pose is None:
                continue
            command = go_to_target(*pose, *target_xy, GAINS)
            if command.arrived:
                self.driver.stop()
                return time.monotonic() - start
            self.driver.set_twist(command.linear_m_s, command.angular_rad_s, lifetime_s=0.3)
        self.driver.stop()
        return None


def test_single_robot_reaches_three_targets(free_tcp_port):
    cell = load_cell()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    sim_session = zenoh.open(zenoh_config(listen=[endpoint]))
    world = World(cell, ports="any")
    runner = SimRunner(world, "hil", clock="realtime", session=sim_session, cameras=True)
    host_session = zenoh.open(zenoh_config(connect=[endpoint]))
    source = ZenohCameraSource(host_session, "floorloop/hil/camera/*/frame")
    robot_id = 0
    driver = RobotDriver(robot_id, cell.sim_robot_key(robot_id), UdpTransport(remote=world.robots[robot_id].link.address))
    runner.start()
    try:
        driver.connect()
        host = Host(source, driver)
        targets = {t.id: (t.x_m, t.y_m) for t in cell.targets}
        results = []
        for target_id in (11, 14, 17):
            took = host.drive_to(robot_id, targets[target_id])
            time.sleep(0.3)  # settled: measure where it really is
            truth = next(r for r in runner.control("truth", {})["robots"] if r["id"] == robot_id)
            error_mm = 1000 * math.hypot(truth["x_m"] - targets[target_id][0], truth["y_m"] - targets[target_id][1])
            results.append((target_id, took, error_mm))
            print(f"robot {robot_id} -> target {target_id}: "
                  f"{'reached in %.1f s' % took if took else 'TIMEOUT'}, final error {error_mm:.2f} mm (ground truth)")
        errors = [e for _, _, e in results]
        collisions = sum(1 for e in world.events if e.kind == "collision")
        print(f"final error mean {statistics.fmean(errors):.2f} mm, max {max(errors):.2f} mm, "
              f"success {sum(1 for _, t, _ in results if t)}/{len(results)}, collisions {collisions}")
        assert all(took is not None for _, took, _ in results)
        assert statistics.fmean(errors) <= 3.0 and collisions == 0
    finally:
        runner.stop()
        source.close()
        driver.transport.close()
        world.close()
        host_session.close()
        sim_session.close()
