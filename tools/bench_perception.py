"""The host's perception on the emulated cell's camera frames: window searches round the predicted
robots (host/vision/perception.py, as the fleet controller runs it) against a full-frame ArUco search of
every frame (the baseline), both measured here on the same frames. Frames come over zenoh from
`floorloop sim`, as the controller gets them.

On the default cell, on the reference's six-robot cell (two cameras at 30 frames/s) and on the wide
cell of three tilted 1080p cameras at 15 frames/s, each against issue 13's bar: perception of every
camera at its rate on at most 25 % of one core (CPU time of this thread, so other processes' load
does not inflate it). The experiments (tools/experiments.py) print the same share from the running
fleet controller; the bar is checked here, not in tests. Exit status 1 when a cell misses it.

    python -m floorloop.tools.bench_perception [CELL ...]"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.host.vision.calibration import nominal_intrinsics
from floorloop.host.vision.camera_sources import ZenohCameraSource
from floorloop.host.vision.extrinsics import calibrate_from_floor_targets
from floorloop.host.vision.localization import detect_markers, make_detector, marker_pose
from floorloop.host.vision.perception import CameraPerception
from floorloop.tools.cell_session import emulated_cell

FRAMES_PER_CAMERA = 60
BAR_PERCEPTION_CORE_SHARE = 0.25  # issue 13's: every camera at its rate on a quarter of one core
CELLS = [DEFAULT_CELL, DEFAULT_CELL.with_name("reference_six.toml"), DEFAULT_CELL.with_name("tilted_three.toml")]


def collect_frames(source: ZenohCameraSource, count: int) -> dict[str, list]:
    frames: dict[str, list] = {}
    deadline = time.monotonic() + 60
    while min((len(v) for v in frames.values()), default=0) < count and time.monotonic() < deadline:
        for name, frame in source.latest().items():
            if not frames.get(name) or frames[name][-1].frame_id != frame.frame_id:
                frames.setdefault(name, []).append(frame)
        time.sleep(0.005)
    return frames


def main(argv: list[str] | None = None) -> int:
    cells = [Path(c) for c in (sys.argv[1:] if argv is None else argv)] or CELLS
    cv2.setNumThreads(1)  # one core, and this thread's CPU time is all of OpenCV's work
    return max(measure(cell_file) for cell_file in cells)


def measure(cell_file: Path) -> int:
    """Prints the cell's figures; 1 if its window search misses the core-share bar."""
    with emulated_cell(cell_file) as (sim, cell_file):
        cell = load_cell(cell_file)
        source = ZenohCameraSource(sim.session, zenoh_keys.camera_frame(cell.name))
        try:
            calibrations = calibrate_from_floor_targets(
                cell, source, {c.name: nominal_intrinsics(c) for c in cell.cameras})
            frames = collect_frames(source, FRAMES_PER_CAMERA)
        finally:
            source.close()
    robot_ids = frozenset(cell.robot_ids)
    total = sum(len(v) for v in frames.values())
    detector = make_detector(cell.markers.dictionary)
    start = time.perf_counter()
    for name, sequence in frames.items():
        for frame in sequence:
            for robot_id, corners in detect_markers(detector, frame.image).items():
                if robot_id in robot_ids:
                    marker_pose(calibrations[name], robot_id, corners, cell.plate_height_m)
    full_frame_s = time.perf_counter() - start
    start, cpu_start = time.perf_counter(), time.thread_time()
    seen = 0
    for name, sequence in frames.items():
        perception = CameraPerception(calibrations[name], robot_ids, cell.plate_height_m, cell.markers.dictionary)
        predicted: dict[int, tuple[float, float]] = {}
        for frame in sequence:
            found = perception.robot_poses(frame, predicted)
            predicted.update({i: (p.x_m, p.y_m) for i, p in found.items()})
            seen += len(found)
    windowed_s, windowed_cpu_s = time.perf_counter() - start, time.thread_time() - cpu_start
    baseline, ours = total / full_frame_s, total / windowed_s
    rate = sum(c.rate_hz for c in cell.cameras)
    share = windowed_cpu_s / max(total, 1) * rate
    print(f"perception on {cell_file.stem}: {total} frames of {len(frames)} cameras ({cell.cameras[0].width_px}x"
          f"{cell.cameras[0].height_px}), {len(robot_ids)} robots, {seen} robot poses; frames per second on one core")
    print(f"  {'full-frame search (baseline)':30s} {baseline:8.1f} /s   1.00x   {rate / baseline:6.1%} of a core "
          f"for every camera at its rate ({rate:.0f} frames/s)")
    print(f"  {'window search (floorloop)':30s} {ours:8.1f} /s   {ours / baseline:.2f}x   {rate / ours:6.1%} of a core")
    print(f"  window search CPU time: {share:.1%} of one core for every camera at its rate (bar "
          f"{BAR_PERCEPTION_CORE_SHARE:.0%}): {'meets it' if share <= BAR_PERCEPTION_CORE_SHARE else 'MISSES IT'}")
    return 0 if share <= BAR_PERCEPTION_CORE_SHARE else 1


if __name__ == "__main__":
    raise SystemExit(main())
