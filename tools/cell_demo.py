"""The emulated-cell part of the demo: `floorloop sim` runs the cell in its own process (robots with
their firmware, rendered cameras); the host controller, here, sees only what it would see of real
hardware (camera frames on zenoh, robots on UDP), calibrates the cameras from the floor targets and
sends the robots to targets one after the other (the reference's sequential mode). The final errors
come from the emulator's ground truth."""
from __future__ import annotations

import json
import math
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import zenoh

from floorloop.host.camera_source import ZenohCameraSource
from floorloop.host.cell_controller import CellController, CellDescription
from floorloop.host.go_to_target import GoToTargetGains
from floorloop.host.robot_driver import RobotDriver
from floorloop.protocol.transport import UdpTransport

REPO = Path(__file__).resolve().parents[1]
CELL = REPO / "cells" / "default.toml"
# (robot, target), in order; chosen so that no path crosses a parked robot or the pillar: collision
# avoidance between robots is not built yet.
MISSIONS = [(0, 12), (1, 11), (2, 15)]
TOLERANCE_M = 0.002


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(config)


def main(argv: list[str] | None = None) -> int:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as scratch:
        cell_file = Path(scratch) / "demo.toml"
        cell_file.write_text(CELL.read_text().replace('zenoh_listen = ["tcp/127.0.0.1:7447"]',
                                                      f'zenoh_listen = ["{endpoint}"]'))
        sim = subprocess.Popen([sys.executable, "-m", "floorloop.tools.cli", "sim", str(cell_file), "--json",
                                "--ports", "any"], stdout=subprocess.PIPE, text=True)
        try:
            return run_missions(json.loads(sim.stdout.readline()), cell_file, endpoint)
        finally:
            sim.terminate()
            sim.wait(timeout=20)


def run_missions(endpoints: dict, cell_file: Path, endpoint: str) -> int:
    session = zenoh_client(endpoint)
    source = ZenohCameraSource(session, "floorloop/demo/camera/*/frame")
    drivers = {}
    for robot_id, _ in MISSIONS:
        host, _, port = endpoints["robots"][str(robot_id)].rpartition(":")
        drivers[robot_id] = RobotDriver(robot_id, bytes.fromhex(endpoints["robot_keys"][str(robot_id)]),
                                        UdpTransport(remote=(host, int(port))))
    controller = CellController(CellDescription.load(cell_file), source, drivers,
                                GoToTargetGains(tolerance_m=TOLERANCE_M))
    print(f"emulated cell in its own process (floorloop sim), zenoh {endpoint}; host controller here")
    try:
        for driver in drivers.values():
            identity = driver.connect()
            print(f"  robot {identity.robot_id}: firmware {identity.firmware_major}.{identity.firmware_minor}."
                  f"{identity.firmware_patch}, protocol {identity.protocol_version}, boot {identity.boot_count}")
        reprojection = controller.calibrate()
        print("  cameras calibrated from the floor targets: " +
              ", ".join(f"{name} {error:.2f} px" for name, error in reprojection.items()))
        print(f"\n{'robot':>5} {'target':>6} {'time s':>7} {'final error mm (ground truth)':>30}")
        errors = []
        for robot_id, target_id in MISSIONS:
            took = controller.drive_to(robot_id, target_id)
            truth = query(session, "floorloop/demo/sim/control/truth")
            robot = next(r for r in truth["robots"] if r["id"] == robot_id)
            target = controller.cell.targets[target_id]
            error_mm = 1000 * math.hypot(robot["x_m"] - target[0], robot["y_m"] - target[1])
            errors.append(error_mm if took is not None else math.inf)
            print(f"{robot_id:>5} {target_id:>6} {took if took else float('nan'):>7.1f} {error_mm:>30.2f}")
        collisions = query(session, "floorloop/demo/sim/control/truth")["collisions"]
        reached = sum(1 for e in errors if math.isfinite(e))
        print(f"\nsequential dispatch: {reached}/{len(MISSIONS)} reached (tolerance {TOLERANCE_M * 1000:.0f} mm), "
              f"final error mean {statistics.fmean(errors):.2f} mm, max {max(errors):.2f} mm, collisions {collisions}")
        ok = reached == len(MISSIONS) and collisions == 0
        print("emulated-cell demo passed" if ok else "emulated-cell demo FAILED")
        return 0 if ok else 1
    finally:
        source.close()
        for driver in drivers.values():
            driver.transport.close()
        session.close()


def query(session: zenoh.Session, key: str) -> dict:
    for reply in session.get(key, timeout=5.0):
        return json.loads(reply.ok.payload.to_bytes())
    raise RuntimeError(f"no answer from {key}")
