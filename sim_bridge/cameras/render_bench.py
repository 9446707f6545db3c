"""The overhead camera's render cost (make bench): CPU time a frame (the rendering thread's, so other
processes' load does not count; OpenCV on one thread) of the incremental render against the
reference render (renderer.py: every robot afresh at the frame's fastest robot's sub-pose count),
both in the same run, frame for frame alternately, with 6 and 30 robots of cells/scale30.toml in
cam0's view (1280 x 720), in three scenes:
- standing: every robot still (at its target, waiting), the same poses frame after frame;
- fleet: as a fleet on its way (tools/bench_fleet.py's robots mostly look like this): a fifth each
  standing, creeping (settling on a target, 4 mm/s), driving arcs at 0.1-0.4 m/s, driving at 0.5 m/s,
  turning on the spot at 2 rad/s;
- driving: every robot driving an arc at 0.25 m/s.

    python -m floorloop.sim_bridge.cameras.render_bench [--frames N]
"""
from __future__ import annotations

import argparse
import math
import time

import cv2

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.sim_bridge.cameras.camera_model import RobotView
from floorloop.sim_bridge.cameras.renderer import CameraRenderer

SCALE_CELL = DEFAULT_CELL.parent / "scale30.toml"
SCENES = ("standing", "fleet", "driving")
FLEET_SIZES = (6, 30)


def scene(cell, spec, robots: int, kind: str, t_s: float) -> list[RobotView]:
    """The first `robots` robots of the cell in a 6 x 5 grid over the camera's view, moving as kind says."""
    views = []
    for k, robot in enumerate(cell.robots[:robots]):
        x_m, y_m, heading_rad = spec.x_m + (k % 6 - 2.5) * 0.85, spec.y_m + (k // 6 - 2) * 0.5, 0.37 * k
        speed_m_s, omega_rad_s = {"standing": (0.0, 0.0), "driving": (0.25, 0.5 if k % 2 else -0.5),
                                  "fleet": [(0.0, 0.0), (0.004, 0.0), (0.1 + 0.1 * (k % 4), 0.5), (0.5, -0.3),
                                            (0.0, 2.0)][k % 5]}[kind]
        heading_rad += omega_rad_s * t_s
        vx, vy = speed_m_s * math.cos(heading_rad), speed_m_s * math.sin(heading_rad)
        views.append(RobotView(robot.id, x_m + vx * t_s, y_m + vy * t_s, heading_rad, vx, vy, omega_rad_s))
    return views


def measure(frames: int = 30) -> list[dict]:
    cell = load_cell(SCALE_CELL)
    spec = cell.cameras[0]
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        rows = []
        for robots in FLEET_SIZES:
            for kind in SCENES:
                renderers = {"reference": CameraRenderer(cell, spec, cell.sim.seed, incremental=False),
                             "incremental": CameraRenderer(cell, spec, cell.sim.seed)}
                cpu_s = dict.fromkeys(renderers, 0.0)
                for k in range(frames + 1):  # the first frame of each (no windows kept yet) not counted
                    t_s = 0.0 if kind == "standing" else k / spec.rate_hz
                    views = scene(cell, spec, robots, kind, t_s)
                    for name, renderer in renderers.items():
                        start = time.thread_time()
                        renderer.render(views, t_s)
                        if k:
                            cpu_s[name] += time.thread_time() - start
                rows.append({"robots": robots, "scene": kind, **{name: s / frames for name, s in cpu_s.items()}})
    finally:
        cv2.setNumThreads(threads)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args(argv)
    print("overhead camera render, CPU a frame, 1280 x 720, one thread (baseline: the reference render, every "
          "robot afresh at the frame's fastest robot's sub-poses, in the same run)")
    print(f"  {'robots':>6s} {'scene':10s} {'reference':>12s} {'incremental':>13s} {'ratio':>7s}")
    for row in measure(args.frames):
        print(f"  {row['robots']:6d} {row['scene']:10s} {row['reference'] * 1000:9.2f} ms {row['incremental'] * 1000:10.2f} ms "
              f"{row['reference'] / row['incremental']:6.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
