"""The overhead cameras' incremental render (sim_bridge/cameras/renderer.py: each group of robots at
its own sub-pose count, still robots at one pose, unchanged windows kept) against the reference
render (every robot afresh at the frame's fastest robot's count), on the 30 robots of
cells/scale30.toml with a rolling shutter, mains flicker, a shadow patch, vignetting and sensor noise:
- robots that stand still, seen in any order and again in later frames: the same image, bit for bit;
- a moving fleet (standing, creeping, driving, turning on the spot, two robots side by side): pixel
  differences printed, and the markers' detected corners no farther from those of a finely blurred
  render (sub-poses 0.05 px apart) than the reference's;
- a frame is a function of the robots and its time, whatever was rendered before.
"""
import dataclasses
import math

import numpy as np
import pytest

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.host.vision.localization import detect_markers, make_detector
from floorloop.sim_bridge.cameras import renderer as renderer_module
from floorloop.sim_bridge.cameras.camera_model import RobotView, square_corners_world
from floorloop.sim_bridge.cameras.lighting import LightState, Patch
from floorloop.sim_bridge.cameras.renderer import CameraRenderer

CELL = load_cell(DEFAULT_CELL.parent / "scale30.toml")
CELL = dataclasses.replace(CELL, lighting=dataclasses.replace(CELL.lighting, flicker_depth=0.2))
SPEC = dataclasses.replace(CELL.cameras[0], readout_s=0.02)
FRAMES = 4


def fleet(t_s: float, moving: bool) -> list[RobotView]:
    """The 30 robots in a 6 x 5 grid over cam0's view. Moving: a share standing, creeping (settling
    on a target), driving at 0.1 to 0.5 m/s on arcs, turning on the spot; robots 0 and 1 side by side."""
    robots = []
    for k, spec in enumerate(CELL.robots):
        x_m = SPEC.x_m + (k % 6 - 2.5) * 0.85
        y_m = SPEC.y_m + (k // 6 - 2) * 0.5
        heading_rad = 0.37 * k
        vx = vy = omega = 0.0
        if moving:
            kind = k % 5
            speed = (0.0, 0.004, 0.1 + 0.1 * (k % 4), 0.5, 0.0)[kind]
            omega = (0.0, 0.0, 0.5, -0.3, 2.0)[kind]
            heading_rad += omega * t_s
            vx, vy = speed * math.cos(heading_rad), speed * math.sin(heading_rad)
            x_m, y_m = x_m + vx * t_s, y_m + vy * t_s
        if k == 1:  # beside robot 0, their windows shared
            x_m, y_m = robots[0].x_m + 0.16, robots[0].y_m
        robots.append(RobotView(spec.id, x_m, y_m, heading_rad, vx, vy, omega))
    return robots


def light() -> LightState:
    return LightState(0.9, [Patch(SPEC.x_m - 0.5, SPEC.y_m, 0.6, 0.4, vx_m_s=0.3)])


@pytest.fixture(scope="module")
def renderers():
    return CameraRenderer(CELL, SPEC, seed=3), CameraRenderer(CELL, SPEC, seed=3, incremental=False)


def test_every_robot_is_placed_at_its_pose_in_one_projection(renderers):
    """Standing robots at one sub-pose (the rolling shutter then moves nothing): each robot's 12 points are
    its body's floor and top squares and its marker's (camera_model.square_corners_world), projected."""
    incremental, _ = renderers
    robots = fleet(0.0, moving=False)
    placed = incremental._place_all(robots, [1] * len(robots))
    assert [p.spec.id for p in placed] == [r.id for r in robots]  # all 30 in view
    marker_m = CELL.markers.robot_marker_size_m
    for p, r in zip(placed, robots):
        world = np.concatenate([square_corners_world(r.x_m, r.y_m, 0.0, r.heading_rad, p.spec.body_size_m),
                                square_corners_world(r.x_m, r.y_m, p.spec.height_m, r.heading_rad, p.spec.body_size_m),
                                square_corners_world(r.x_m, r.y_m, p.spec.height_m, r.heading_rad, marker_m)])
        np.testing.assert_allclose(p.marker.corners_world, world[8:], atol=1e-12)
        np.testing.assert_allclose(p.pixels[0], incremental.camera.project(world), atol=1e-9)


def test_standing_robots_are_the_reference_image_bit_for_bit(renderers):
    incremental, reference = renderers
    robots = fleet(0.0, moving=False)
    for k in range(FRAMES):  # the later frames come from the kept windows
        t_s = k / SPEC.rate_hz
        seen = robots if k % 2 == 0 else robots[::-1]
        image, expected = incremental.render(seen, t_s, light=light()), reference.render(seen, t_s, light=light())
        assert np.array_equal(image, expected), f"frame {k}: {np.count_nonzero(image != expected)} pixels differ"
    assert len(incremental._drawn) == 29  # robots 0 and 1 share a window


def test_a_moving_fleet_is_drawn_as_closely_as_by_the_reference(renderers, monkeypatch):
    incremental, reference = renderers
    fine = CameraRenderer(CELL, SPEC, seed=3, incremental=False)
    detector = make_detector(CELL.markers.dictionary)
    differences, errors = [], {"incremental": [], "reference": []}
    for k in range(FRAMES):
        t_s = 0.5 + k / SPEC.rate_hz
        robots = fleet(t_s, moving=True)
        image, expected = incremental.render(robots, t_s, light=light()), reference.render(robots, t_s, light=light())
        with monkeypatch.context() as patch:
            patch.setattr(renderer_module, "SUBPOSE_SPACING_PX", 0.05)
            patch.setattr(renderer_module, "MAX_SUBPOSES", 40)
            finest = detect_markers(detector, fine.render(robots, t_s, light=light()))
        differences.append(np.abs(image.astype(int) - expected.astype(int)))
        truth = incremental.ground_truth(robots)
        for name, corners in (("incremental", detect_markers(detector, image)),
                              ("reference", detect_markers(detector, expected))):
            for marker_id in set(truth) & set(finest) & {r.id for r in robots}:
                assert marker_id in corners, f"{name}: robot {marker_id} not found in frame {k}"
                errors[name].append(np.abs(corners[marker_id] - finest[marker_id]).max())
    d = np.concatenate([x.ravel() for x in differences])
    e = {name: np.array(v) for name, v in errors.items()}
    print(f"\nincremental vs reference, {FRAMES} frames: mean |difference| {d.mean():.4f} grey levels, "
          f"{np.count_nonzero(d) / FRAMES:.0f} pixels a frame differ, {np.count_nonzero(d > 2) / FRAMES:.0f} by more "
          f"than 2, largest {d.max()}; markers' corners against a fine blur's: " + ", ".join(
              f"{name} mean {v.mean():.4f} / max {v.max():.4f} px" for name, v in e.items()))
    assert len(e["incremental"]) >= 25 * FRAMES
    assert d.mean() < 0.05
    assert np.count_nonzero(d > 2) / d.size < 5e-4  # edges of slow robots blurred with fewer sub-poses
    assert e["incremental"].mean() <= e["reference"].mean() + 0.002
    assert e["incremental"].max() <= max(e["reference"].max(), 0.02) + 0.02


def test_a_frame_does_not_depend_on_the_frames_before():
    fresh, seasoned = CameraRenderer(CELL, SPEC, seed=3), CameraRenderer(CELL, SPEC, seed=3)
    for k in range(3):  # standing, then robot 7 driven off and back: its kept window must not come back stale
        seasoned.render(fleet(0.0, moving=False), k / SPEC.rate_hz)
    robots = fleet(0.0, moving=False)
    robots[7] = dataclasses.replace(robots[7], x_m=robots[7].x_m + 0.05, heading_rad=1.0)
    seasoned.render(robots, 0.1)
    for t_s, scene in ((0.2, fleet(0.0, moving=False)), (0.3, fleet(0.3, moving=True))):
        assert np.array_equal(seasoned.render(scene, t_s, light=light()), fresh.render(scene, t_s, light=light()))
