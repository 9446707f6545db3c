"""Camera rendering speed: frames per second for one camera of the default cell (1280 x 720) with
three moving robots, on one thread, rendering alone and rendering plus JPEG encoding of the frame
message. The target is two cameras at 30 Hz on one core: 60 frames/s."""
from __future__ import annotations

import math
import time

import cv2

from .camera import CameraRenderer, RobotView
from .cell import load_cell
from floorloop.protocol.camera_frames import CameraFrame, Encoding, encode_frame

CIRCLE_RADIUS_M = 0.5
SPEED_M_S = 0.5  # about the robots' top speed: motion blur on


def circling_robots(t_s: float, centres_m: list[tuple[float, float]]) -> list[RobotView]:
    """Robot i drives CCW round a circle about centres_m[i], heading along its velocity."""
    omega_rad_s = SPEED_M_S / CIRCLE_RADIUS_M
    robots = []
    for i, (cx_m, cy_m) in enumerate(centres_m):
        angle = omega_rad_s * t_s + i
        robots.append(RobotView(i, cx_m + CIRCLE_RADIUS_M * math.cos(angle), cy_m + CIRCLE_RADIUS_M * math.sin(angle),
                                angle + math.pi / 2, -SPEED_M_S * math.sin(angle), SPEED_M_S * math.cos(angle),
                                omega_rad_s))
    return robots


def measure_render_fps(seconds: float = 3.0) -> dict:
    """Frames per second over `seconds` in all: half rendering alone, half rendering and encoding
    each frame as a JPEG frame message (whose size is reported too). The renderer's setup (the static
    scene) is timed apart."""
    cell = load_cell()
    spec = cell.cameras[0]
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        start = time.perf_counter()
        renderer = CameraRenderer(cell, spec, seed=cell.sim.seed)
        setup_s = time.perf_counter() - start
        centres_m = [(spec.x_m + dx, spec.y_m + dy) for dx, dy in ((-1.2, -0.6), (0.0, 0.6), (1.5, -0.4))]

        def rate(step) -> float:
            frames, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds / 2:
                t_s = frames / spec.rate_hz
                step(frames, t_s, renderer.render(circling_robots(t_s, centres_m), t_s))
                frames += 1
            return frames / (time.perf_counter() - start)

        render_fps = rate(lambda i, t_s, image: None)
        jpeg_fps = rate(lambda i, t_s, image: encode_frame(CameraFrame(spec.name, i, t_s, image, Encoding.JPEG)))
        sample = renderer.render(circling_robots(0.0, centres_m), 0.0)
        jpeg_bytes = len(encode_frame(CameraFrame(spec.name, 0, 0.0, sample, Encoding.JPEG)))
    finally:
        cv2.setNumThreads(threads)
    return {"camera": spec.name, "width_px": spec.width_px, "height_px": spec.height_px, "robots": len(centres_m),
            "setup_s": setup_s, "render_fps": render_fps, "render_and_jpeg_fps": jpeg_fps,
            "jpeg_frame_bytes": jpeg_bytes}


def main() -> None:
    result = measure_render_fps()
    print(f"camera render ({result['camera']}, {result['width_px']} x {result['height_px']}, {result['robots']} "
          f"moving robots, one thread): {result['render_fps']:.0f} frames/s, with JPEG "
          f"{result['render_and_jpeg_fps']:.0f} frames/s (target 60), {result['jpeg_frame_bytes'] / 1000:.0f} kB a "
          f"frame; setup {result['setup_s']:.1f} s")


if __name__ == "__main__":
    main()
