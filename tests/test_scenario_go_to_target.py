"""The reference experiment (1), reduced for make test: one robot driven to floor targets by the host
controller, in real time against the emulated cell. The host sees only what it would see of real
hardware: camera frames on zenoh, the robot on UDP. The final error is measured against the
world's ground truth."""
import math
import statistics
import time

import zenoh

from floorloop.host.camera_source import ZenohCameraSource
from floorloop.host.cell_controller import CellController, CellDescription
from floorloop.host.go_to_target import GoToTargetGains
from floorloop.host.robot_driver import RobotDriver
from floorloop.protocol.transport import UdpTransport
from floorloop.sim_bridge.cell import DEFAULT_CELL, load_cell
from floorloop.sim_bridge.runner import SimRunner, zenoh_config
from floorloop.sim_bridge.world import World


def test_single_robot_reaches_three_targets(free_tcp_port):
    cell = load_cell()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    sim_session = zenoh.open(zenoh_config(listen=[endpoint]))
    world = World(cell, ports="any")
    runner = SimRunner(world, "hil", clock="realtime", session=sim_session, cameras=True)
    host_session = zenoh.open(zenoh_config(connect=[endpoint]))
    source = ZenohCameraSource(host_session, "floorloop/hil/camera/*/frame")
    robot_id = 0
    driver = RobotDriver(robot_id, cell.sim_robot_key(robot_id),
                         UdpTransport(remote=world.robots[robot_id].link.address))
    controller = CellController(CellDescription.load(DEFAULT_CELL), source, {robot_id: driver},
                                GoToTargetGains(tolerance_m=0.002))
    runner.start()
    try:
        driver.connect()
        reprojection = controller.calibrate()
        print(f"\ncameras calibrated from the floor targets: reprojection {reprojection} px")
        results = []
        for target_id in (11, 14, 17):
            took = controller.drive_to(robot_id, target_id)
            time.sleep(0.3)  # settled: measure where it really is
            truth = next(r for r in runner.control("truth", {})["robots"] if r["id"] == robot_id)
            target = controller.cell.targets[target_id]
            error_mm = 1000 * math.hypot(truth["x_m"] - target[0], truth["y_m"] - target[1])
            results.append((target_id, took, error_mm))
            print(f"robot {robot_id} -> target {target_id}: "
                  f"{'reached in %.1f s' % took if took else 'TIMEOUT'}, final error {error_mm:.2f} mm (ground truth)")
        errors = [e for _, _, e in results]
        collisions = world.collisions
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
