"""`floorloop detect`: the 3D detector (host/vision/clouds/) on saved clouds or on a live ToF camera;
prints each detection and writes a top view (PNG: the clusters' points, each detection's box, label
and confidence).

    floorloop detect CLOUD.pcd|CLOUD.ply ... [--cell CELL] [--method counts|icp|fpfh]
                     [--viewpoint X,Y,Z] [--png top.png]
    floorloop detect --endpoint tcp/127.0.0.1:7447 --camera-pose camera_to_base.json [--frames N] ...

Clouds are in a floor-aligned frame (z up, floor at 0), the viewpoint the camera's position in it
(`python -m floorloop.sim_bridge.sensors.cloud_dataset` writes such files). Live: the newest frames of the cell's ToF camera on zenoh
(protocol/depth_frames.py), put in the base frame with the camera's pose there (a 4x4 in JSON: the
arm's flange pose times the hand-eye calibration's camera mount).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellFileError, load_cell
from floorloop.host.vision.clouds.detector import Detector
from floorloop.host.vision.clouds.files import frame_points, load_cloud
from floorloop.host.vision.clouds.models import UnknownClass, station_models
from floorloop.host.vision.clouds.preprocess import CloudError, prepare
from floorloop.host.vision.clouds.scoring import box_at


def top_view(path: Path, clouds: list[tuple[str, np.ndarray, list]], models, viewpoint) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon
    fig, axes = plt.subplots(1, len(clouds), figsize=(7 * len(clouds), 7), squeeze=False)
    for ax, (name, points, detections) in zip(axes[0], clouds):
        _, groups = prepare(points, viewpoint=viewpoint)
        for k, group in enumerate(groups):
            ax.scatter(group[:, 0], group[:, 1], s=1, color=plt.cm.tab10(k % 10))
        for d in detections:
            if d.kind == "station":
                box = box_at(d.pose, models[d.label].bounds)
                x, y, yaw, (length, depth, _) = box.x_m, box.y_m, box.yaw_rad, box.size
            else:
                x, y, yaw, (length, depth, _) = d.pose.x_m, d.pose.y_m, 0.0, d.size
            c, s = math.cos(yaw), math.sin(yaw)
            corners = [(x + c * u - s * v, y + s * u + c * v) for u, v in
                       ((-length / 2, -depth / 2), (length / 2, -depth / 2), (length / 2, depth / 2), (-length / 2, depth / 2))]
            ax.add_patch(Polygon(corners, fill=False, color="red" if d.kind == "human" else "black"))
            ax.annotate(f"{d.label} {d.confidence:.2f}", (x, y), ha="center", fontsize=9)
        ax.plot(viewpoint[0], viewpoint[1], "b^")
        ax.set_title(name)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def organised(points: np.ndarray, cell) -> np.ndarray:
    """A file of exactly the cell's ToF pixels, invalid ones kept as NaN (as the emulator's dataset writes
    them), is the camera's image again, so the detector can drop its flying pixels."""
    spec = cell.tof_camera
    if spec is not None and len(points) == spec.width_px * spec.height_px:
        return points.reshape(spec.height_px, spec.width_px, 3)
    return points


def live_clouds(endpoint: str, cell, camera_pose: np.ndarray, frames: int, secrets_path: str | None = None,
                timeout_s: float = 20.0):
    from floorloop.host.vision.depth_sources import ZenohDepthSource
    from floorloop.tools.cell_session import zenoh_client
    session = zenoh_client(endpoint, cell, secrets_path)
    source = ZenohDepthSource(session, zenoh_keys.depth_frame(cell.name, "*"))
    clouds, last = [], None
    try:
        deadline = time.monotonic() + timeout_s
        while len(clouds) < frames and time.monotonic() < deadline:
            for camera, frame in source.latest().items():
                if frame.frame_id != last:
                    last = frame.frame_id
                    clouds.append((f"{camera} frame {frame.frame_id}", frame_points(frame, camera_pose)))
            time.sleep(0.02)
    finally:
        source.close()
        session.close()
    return clouds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="floorloop detect", description=__doc__.split("\n\n")[0])
    parser.add_argument("clouds", nargs="*", type=Path, help="PCD or PLY files")
    parser.add_argument("--cell", default=str(DEFAULT_CELL))
    parser.add_argument("--method", default="counts", choices=("counts", "icp", "fpfh"))
    parser.add_argument("--classes", help="comma-separated station names (default: all the cell's)")
    parser.add_argument("--viewpoint", default="0,0,0.913", help="the camera's x,y,z in the clouds' frame (m)")
    parser.add_argument("--endpoint", help="live: the cell's zenoh endpoint")
    parser.add_argument("--camera-pose", type=Path, help="live: JSON 4x4 camera -> base")
    parser.add_argument("--frames", type=int, default=1)
    parser.add_argument("--secrets", help="live: the secrets file with this host's zenoh identity (a secured cell)")
    parser.add_argument("--png", type=Path, default=Path("detections.png"))
    args = parser.parse_args(argv)
    try:
        cell = load_cell(args.cell)
        models = station_models(cell, args.classes.split(",") if args.classes else None)
        viewpoint = tuple(float(v) for v in args.viewpoint.split(","))
        if len(viewpoint) != 3:
            raise ValueError("--viewpoint is x,y,z")
        if args.endpoint:
            if args.camera_pose is None:
                parser.error("--endpoint needs --camera-pose (the camera's 4x4 in the base frame)")
            pose = np.array(json.loads(args.camera_pose.read_text()), float).reshape(4, 4)
            viewpoint = tuple(pose[:3, 3])
            clouds = live_clouds(args.endpoint, cell, pose, args.frames, args.secrets)
            if not clouds:
                print(f"no ToF frame from {args.endpoint} in 20 s", file=sys.stderr)
                return 1
        elif args.clouds:
            clouds = [(str(path), organised(load_cloud(path), cell)) for path in args.clouds]
        else:
            parser.error("give cloud files, or --endpoint for a live camera")
        detector = Detector(models, args.method)
        shown = []
        for name, points in clouds:
            detections = detector.detect(points, viewpoint)
            valid = int(np.isfinite(points.reshape(-1, 3)).all(axis=1).sum())
            print(f"{name}: {valid} points, {len(detections) or 'nothing'} found")
            for d in detections:
                print(f"  {d.label:<14} x {d.pose.x_m:7.3f} m  y {d.pose.y_m:7.3f} m  yaw "
                      f"{math.degrees(d.pose.yaw_rad):7.2f} deg{' (mod 180)' if d.symmetric else ''}  "
                      f"confidence {d.confidence:.2f}  {d.points} points")
            shown.append((name, points, detections))
        top_view(args.png, shown[:4], models, viewpoint)
        print(f"top view: {args.png}")
    except (CloudError, UnknownClass, CellFileError, ValueError, OSError) as error:
        print(f"floorloop detect: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
