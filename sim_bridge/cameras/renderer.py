"""The overhead cameras' renderer: 8-bit grayscale frames (0 black, 255 white, one channel, row-major,
rows top to bottom) of the camera model and ground-truth views in camera_model.py.

Frames. A camera looking straight down (-z) with yaw 0 has its image columns (rightwards) along world
+x and its rows (downwards) along world -y; yaw turns the camera CCW about world z, then pitch and
roll tilt its optical axis towards the image's top or right edge (CameraModel). The pinhole has
fx, fy and its principal point at the image centre ((width-1)/2, (height-1)/2 in OpenCV's
convention, where integer coordinates are pixel centres), then OpenCV distortion (k1 k2 p1 p2 k3).

Markers. A marker of edge s (the black square, without its white quiet zone) lies flat, face up,
centred at (x, y, z), with its "up" (the top edge of the image as cv2.aruco generates it) along
the heading h: forward f = (cos h, sin h), right r = (sin h, -cos h). Its corners, in the order
cv2.aruco reports them, are top-left c + s/2 (f - r), top-right c + s/2 (f + r), bottom-right
c + s/2 (r - f), bottom-left c - s/2 (f + r). A floor target has its cell file's heading (0, up along
+x, when it has none); a robot's marker has the robot's heading and sits on its top plate, at z = height_m.

Robots. A robot is a dark box of body_size_m x body_size_m x height_m (its sides show away from
the nadir); its top plate is white to the edge with the marker in the middle, so the marker's quiet
zone is what the plate leaves around it.

Rendering. The static scene (floor texture, arena edge, floor targets each with a one-cell white
quiet zone, optionally a chessboard) is rendered once: every pixel is sampled 4 x 4 times, each
sample's floor point found exactly through the distortion (undistortion of the pixel grid, ray meets
z = 0), a 1 mm top-down image of the floor sampled there and the samples averaged. Robots are drawn
per frame into small windows, 4 x 4 supersampled: the box as the outline of its projected corners,
then the top plate, warped from its own image by the homography that takes the marker's corners to
their exact projections (the lens is that close to linear over a plate: see
MarkerView.homography_residual_px). Motion blur averages sub-poses spread over the exposure; a
rolling shutter (readout_s) moves each projected point on to when its row is exposed (rows in
protocol/camera_frames.py's timing), so a moving plate is displaced and leans. Vignetting, the
light (lighting.py: level, patches, flicker), the exposure gain and the sensor noise follow, in that order.

Incremental rendering (the default; CameraRenderer(incremental=False) is the reference it is tested
and benchmarked against). Only the robots' windows are drawn over the static scene, as in the
reference, but: every robot's sub-poses are placed in one vectorised projection; each group of
robots sharing a window gets the sub-poses its own fastest robot needs (the reference gives every
robot the frame's fastest robot's; see OWN_SUBPOSE_SPACING_PX), and a robot whose corners move less
than STILL_PX over the exposure is drawn at its mid-exposure pose alone; a group placed exactly as in the previous frame
(same pixels, same window) keeps its drawn window, since it would be drawn the same. So a frame is
still a function of the seed, the robots and the frame index. What differs from the reference is
the blur of slow robots, sampled with fewer sub-poses (tests/test_incremental_render.py: pixel
differences and the markers' detected corners).
"""
from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from floorloop.cells.description import CameraSpec, CellDescription, RobotSpec
from floorloop.protocol.camera_frames import row_offsets_s
from floorloop.sim_bridge.cameras.camera_model import CameraModel, MarkerView, RobotView, square_corners_world
from floorloop.sim_bridge.cameras.floor_scene import (
    QUIET_ZONE_CELLS,
    WHITE_GREY,
    Chessboard,
    TopDownImage,
    aruco_dictionary,
    marker_cell_count,
    marker_cells,
    render_static_scene,
    vignette,
)
from floorloop.sim_bridge.cameras.lighting import CameraLight, LightState
from floorloop.sim_bridge.cameras.raster import fill_convex, overlap, overlapping_groups, warp_image, window_of

BODY_GREY = 45.0  # the robot's sides, seen away from the nadir (grey levels, before vignetting and gain)
ROBOT_SUPERSAMPLING = 4  # per pixel side, robots
STICKER_TEXELS_PER_CELL = 16  # a robot plate's image: about its supersampled size on screen
SUBPOSE_SPACING_PX = 0.5  # motion between blur sub-poses
MAX_SUBPOSES = 5
NOISE_BANK_FRAMES = 4
NOISE_BANK_MARGIN_PX = 64  # each frame's noise is a randomly offset window of a bank frame
# Incremental rendering: a robot's corners moving less than STILL_PX over the exposure are drawn at one
# pose; a moving robot's sub-poses at most OWN_SUBPOSE_SPACING_PX apart (half the frame-wide rule's) and
# no more of them than the frame-wide rule's, so that its blur is as close to a fine one's as the
# reference renderer's (tests/test_incremental_render.py).
STILL_PX = 0.05
OWN_SUBPOSE_SPACING_PX = 0.25


@dataclass(frozen=True, eq=False)
class _Sticker:
    """A robot's top plate: white, its marker in the middle, as an image in the robot's frame
    (heading 0), with the image coordinates of the marker's corners (cv2.aruco's order)."""
    image: np.ndarray
    marker_corners: np.ndarray  # (4, 2) float32

    @classmethod
    def of(cls, dictionary: cv2.aruco.Dictionary, robot_id: int, plate_m: float, marker_m: float) -> _Sticker:
        cells = marker_cells(dictionary, robot_id)
        cell_m = marker_m / len(cells)
        texels = math.ceil(plate_m / cell_m * STICKER_TEXELS_PER_CELL)
        plate = TopDownImage(-plate_m / 2, -plate_m / 2, plate_m / texels,
                              np.full((texels, texels), WHITE_GREY, dtype=np.float32))
        plate.paint(cells, cell_m, 0.0, 0.0, 0.0)
        corners = square_corners_world(0.0, 0.0, 0.0, 0.0, marker_m)
        marker_corners = np.column_stack(plate.texel_coordinates(corners[:, 0], corners[:, 1]))
        return cls(plate.albedo, marker_corners.astype(np.float32))

@dataclass(frozen=True, eq=False)
class _DrawnWindow:
    """A group's window as drawn in a frame, and the placement it was drawn from."""
    window: tuple[tuple[int, int], tuple[int, int]]
    pixels: np.ndarray  # the group's placements' pixels, in drawing order
    image: np.ndarray  # uint8, before the light and noise


@dataclass(frozen=True, eq=False)
class _Placement:
    """One robot in one frame: its shape's pixels at each blur sub-pose, and the window they span."""
    spec: RobotSpec
    marker: MarkerView  # at the middle of the exposure
    pixels: np.ndarray  # (sub-poses, 12, 2): 4 base corners, 4 plate corners, 4 marker corners
    lo: tuple[int, int]  # window (x, y), inclusive
    hi: tuple[int, int]  # exclusive

    @property
    def silhouette(self) -> np.ndarray:
        """The body's outline at the middle of the exposure (what hides the floor)."""
        middle = self.pixels[len(self.pixels) // 2]
        return cv2.convexHull(middle[:8].astype(np.float32))


class CameraRenderer:
    """Frames of one camera of the cell: 8-bit grayscale, width_px x height_px (see the module docstring).

    The seed (non-negative) and the camera's name choose the sensor noise: a frame is a function of
    the seed, the robots and the frame index round(t_s * rate_hz), nothing else. chessboard, if
    given as (x_m, y_m, yaw_rad), lays a calibration board on the floor (see Chessboard). incremental
    False: the reference render (see the module docstring)."""

    def __init__(self, cell: CellDescription, spec: CameraSpec, seed: int,
                 chessboard: tuple[float, float, float] | None = None, incremental: bool = True):
        self.cell = cell
        self.incremental = incremental
        self._drawn: dict[tuple[int, ...], _DrawnWindow] = {}  # the last frame's groups (incremental)
        self.spec = spec
        self.camera = CameraModel(spec)
        self._seed = [seed, zlib.crc32(spec.name.encode())]
        self._robots = {r.id: r for r in cell.robots}
        self._dictionary = aruco_dictionary(cell.markers.dictionary)
        self._scene = render_static_scene(self.camera, cell, None if chessboard is None else Chessboard(*chessboard))
        self._vignette = vignette(self.camera, spec.vignetting)
        self._light = CameraLight(self.camera, spec, cell.lighting)
        self._background = np.rint(self._scene * self._vignette).clip(0, 255).astype(np.uint8)
        self._targets = self._visible_targets()
        self._stickers = {r.id: _Sticker.of(self._dictionary, r.id, r.body_size_m, cell.markers.robot_marker_size_m)
                          for r in cell.robots}
        rng = np.random.default_rng(self._seed)
        shape = (NOISE_BANK_FRAMES, spec.height_px + NOISE_BANK_MARGIN_PX, spec.width_px + NOISE_BANK_MARGIN_PX)
        self._noise_bank = np.rint(rng.normal(0.0, spec.noise_sigma, shape)).astype(np.int16)

    def render(self, robots: Sequence[RobotView], t_s: float, exposure_gain: float = 1.0,
               light: LightState | None = None) -> np.ndarray:
        """The frame whose middle row's exposure is centred on t_s (protocol/camera_frames.py), robots
        at their poses at t_s (each row sees them at its own time); exposure_gain scales the light (a
        fault to inject: 0 is a dead camera, 3 a blown-out one), and so does the cell's light
        (lighting.py) with light's level and patches."""
        frame = self._background.copy()
        if self.incremental:
            self._draw_incremental(frame, robots)
        else:
            subposes = self._subpose_count(robots)
            placements = [p for p in (self._place(r, subposes) for r in robots) if p is not None]
            for group in overlapping_groups(placements):
                self._draw(frame, group, subposes)
        gain = self._light.gain(light or LightState(), t_s) * exposure_gain
        if isinstance(gain, np.ndarray):
            frame = cv2.convertScaleAbs(frame * gain)
        elif gain != 1.0:
            frame = cv2.convertScaleAbs(frame, alpha=gain)
        return cv2.add(frame, self._noise(round(t_s * self.spec.rate_hz)), dtype=cv2.CV_8U)

    def ground_truth(self, robots: Sequence[RobotView]) -> dict[int, np.ndarray]:
        """Marker id -> (4, 2) corner pixels (cv2.aruco's order) of every floor target and robot
        marker that lies, with its white margin, inside the image and that no robot's body covers
        (at the middle of the exposure, each corner at its row's time): a floor target's quiet zone
        counts, and only a higher robot can hide a robot's marker."""
        placements = [p for p in (self._place(r, 1) for r in robots) if p is not None]
        bodies = [p.silhouette for p in placements]
        truth = {t.marker_id: t.corners_px for t, outline in self._targets
                 if not any(overlap(outline, body) for body in bodies)}
        for p in placements:
            margin_m = (p.spec.body_size_m - self.cell.markers.robot_marker_size_m) / 2
            above = [q for q in placements if q.spec.height_m > p.spec.height_m]
            hidden = any(overlap(p.marker.corners_px, q.silhouette) for q in above)
            if p.marker.visible_in(self.camera, margin_m) and not hidden:
                truth[p.marker.marker_id] = p.marker.corners_px
        return truth

    def _visible_targets(self) -> list[tuple[MarkerView, np.ndarray]]:
        """The floor targets in view, each with its outline including the quiet zone."""
        size_m = self.cell.markers.floor_marker_size_m
        margin_m = QUIET_ZONE_CELLS * size_m / marker_cell_count(self._dictionary)
        visible = []
        for t in self.cell.targets:
            heading_rad = self.cell.target_marker_poses[t.id][2]
            view = MarkerView.of(self.camera, t.id, t.x_m, t.y_m, 0.0, heading_rad, size_m)
            if view.visible_in(self.camera, margin_m):
                outline = self.camera.project(
                    square_corners_world(t.x_m, t.y_m, 0.0, heading_rad, size_m + 2 * margin_m))
                visible.append((view, outline))
        return visible

    def _subpose_count(self, robots: Sequence[RobotView]) -> int:
        """Enough sub-poses that the fastest robot's corners move at most SUBPOSE_SPACING_PX between two."""
        return _frame_subposes([self._motion_px(r) for r in robots])

    def _robot(self, robot_id: int) -> RobotSpec:
        try:
            return self._robots[robot_id]
        except KeyError:
            raise KeyError(f"robot {robot_id} is not in the cell") from None

    def _place(self, robot: RobotView, subposes: int) -> _Placement | None:
        """The robot's shape at each sub-pose, evenly spread over the exposure, each point where it is
        when its row is exposed; None if out of view."""
        placed = self._place_all([robot], [subposes])
        return placed[0] if placed else None

    def _draw_incremental(self, frame: np.ndarray, robots: Sequence[RobotView]) -> None:
        """The robots over the scene in frame, each group at its own sub-pose count, unchanged groups
        from the last frame's windows (see the module docstring)."""
        counts = self._subpose_counts(robots)
        while True:  # a group's members all get its largest count (windows grow: group again)
            placements = self._place_all(robots, counts)
            groups = overlapping_groups(placements)
            grouped = {p.spec.id: max(len(q.pixels) for q in group) for group in groups for p in group}
            if all(grouped[p.spec.id] == len(p.pixels) for p in placements):
                break
            counts = [grouped.get(r.id, n) for r, n in zip(robots, counts)]
        drawn = {}
        for group in groups:
            key = tuple(p.spec.id for p in group)  # in drawing order
            window, subposes = window_of(group), len(group[0].pixels)
            pixels = np.concatenate([p.pixels for p in group])
            last = self._drawn.get(key)
            if last is not None and last.window == window and np.array_equal(last.pixels, pixels):
                (x0, y0), (x1, y1) = window
                frame[y0:y1, x0:x1] = last.image
            else:
                last = _DrawnWindow(window, pixels, self._draw(frame, group, subposes))
            drawn[key] = last
        self._drawn = drawn

    def _subpose_counts(self, robots: Sequence[RobotView]) -> list[int]:
        """Each robot's own sub-pose count (see STILL_PX), at most the frame-wide rule's."""
        motion_px = [self._motion_px(r) for r in robots]
        most = _frame_subposes(motion_px)
        return [1 if px < STILL_PX else min(most, 1 + math.ceil(px / OWN_SUBPOSE_SPACING_PX)) for px in motion_px]

    def _motion_px(self, r: RobotView) -> float:
        """About how far the robot's fastest corner moves over the exposure, in pixels."""
        spec = self._robot(r.id)
        speed_m_s = math.hypot(r.vx_m_s, r.vy_m_s) + abs(r.omega_rad_s) * spec.body_size_m / math.sqrt(2)
        # A tilted camera's nearest plate points are about cos(tilt) nearer than its height.
        scale_px_m = max(self.spec.fx_px, self.spec.fy_px) / ((self.spec.z_m - spec.height_m) * -self.camera.R[2, 2])
        return speed_m_s * self.spec.exposure_s * scale_px_m

    def _place_all(self, robots: Sequence[RobotView], counts: Sequence[int]) -> list[_Placement]:
        """The placement (see _place) of every robot in view at its count of sub-poses, in one projection."""
        if not robots:
            return []
        marker_m = self.cell.markers.robot_marker_size_m
        specs = [self._robot(r.id) for r in robots]
        n = np.asarray(counts)
        rows = np.repeat(np.arange(len(robots)), n)  # a row per sub-pose
        k = np.arange(len(rows)) - np.repeat(np.cumsum(n) - n, n)
        dt_s = self.spec.exposure_s * ((k + 0.5) / n[rows] - 0.5)
        x, y, h, vx, vy, omega = (np.array(values, dtype=float)[rows] for values in zip(*(
            (r.x_m, r.y_m, r.heading_rad, r.vx_m_s, r.vy_m_s, r.omega_rad_s) for r in robots)))
        body_m = np.array([s.body_size_m for s in specs])[rows]
        height_m = np.array([s.height_m for s in specs])[rows]
        cx, cy, heading = x + vx * dt_s, y + vy * dt_s, h + omega * dt_s
        c, s = np.cos(heading), np.sin(heading)
        world = np.empty((len(rows), 12, 3))
        for j, (edge_m, z_m) in enumerate(((body_m, 0.0), (body_m, height_m), (marker_m, height_m))):
            fx, fy, rx, ry = c * edge_m / 2, s * edge_m / 2, s * edge_m / 2, -c * edge_m / 2
            for corner, (a, b) in enumerate(((1, -1), (1, 1), (-1, 1), (-1, -1))):  # f - r, f + r, r - f, -f - r
                world[:, 4 * j + corner, 0] = cx + (a * fx + b * rx)
                world[:, 4 * j + corner, 1] = cy + (a * fy + b * ry)
            world[:, 4 * j:4 * j + 4, 2] = np.broadcast_to(np.asarray(z_m, dtype=float).reshape(-1, 1), (len(rows), 4))
        world = world.reshape(-1, 3)
        visible = np.logical_and.reduceat(self.camera.in_view(world), np.cumsum(np.concatenate([[0], n[:-1]])) * 12)
        pixels = self.camera.project(world)
        if self.spec.readout_s > 0:
            world, pixels = self._rolling_shutter_all(world, pixels, *(np.repeat(v, 12) for v in (cx, cy, vx, vy, omega)))
        placements, start = [], 0
        for i, (r, spec, count) in enumerate(zip(robots, specs, counts)):
            points = slice(12 * start, 12 * (start + count))
            start += count
            if not visible[i]:
                continue
            lo = np.maximum(np.floor(pixels[points].min(axis=0)).astype(int) - 1, 0)
            hi = np.minimum(np.ceil(pixels[points].max(axis=0)).astype(int) + 2, (self.spec.width_px, self.spec.height_px))
            if (hi <= lo).any():
                continue
            middle = slice(points.start + 12 * (count // 2) + 8, points.start + 12 * (count // 2) + 12)
            placements.append(_Placement(spec, MarkerView(r.id, world[middle], pixels[middle]),
                                         pixels[points].reshape(count, 12, 2), tuple(lo), tuple(hi)))
        return placements

    def _rolling_shutter_all(self, world: np.ndarray, pixels: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                             vx: np.ndarray, vy: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """world (points at their sub-poses' times; cx, cy each point's sub-pose centre, vx, vy, omega its robot's
        velocity) moved on by the robot's motion to when each point's row is exposed, and their pixels; the
        row is the moved point's (two rounds)."""
        offsets_x, offsets_y = world[:, 0] - cx, world[:, 1] - cy
        moved = world.copy()
        for _ in range(2):
            row_s = row_offsets_s(pixels[:, 1], self.spec.height_px, self.spec.readout_s)
            c, s = np.cos(omega * row_s), np.sin(omega * row_s)
            moved[:, 0] = cx + vx * row_s + c * offsets_x - s * offsets_y
            moved[:, 1] = cy + vy * row_s + s * offsets_x + c * offsets_y
            pixels = self.camera.project(moved)
        return moved, pixels

    def _draw(self, frame: np.ndarray, group: list[_Placement], subposes: int) -> np.ndarray:
        """Robots that share a window, supersampled, over the scene; the sub-poses averaged (motion
        blur); bodies before plates, lower before higher, so equal-height neighbours' plates stay on top.
        Returns the window drawn (a view of frame)."""
        (x0, y0), (x1, y1) = window_of(group)
        n = ROBOT_SUPERSAMPLING
        scene = cv2.resize(self._scene[y0:y1, x0:x1], None, fx=n, fy=n, interpolation=cv2.INTER_NEAREST)
        total = np.zeros_like(scene)
        layers = sorted((p.spec.height_m, layer, i) for i, p in enumerate(group) for layer in (0, 1))
        canvas_points = [(p.pixels - (x0, y0) + 0.5) * n - 0.5 for p in group]
        for k in range(subposes):
            canvas = scene.copy() if k < subposes - 1 else scene  # the last sub-pose may paint the scene itself
            for _, layer, i in layers:
                points = canvas_points[i][k]
                if layer == 0:
                    fill_convex(canvas, cv2.convexHull(points[:8].astype(np.float32)), BODY_GREY)
                else:
                    sticker = self._stickers[group[i].spec.id]
                    warp_image(canvas, sticker.image, sticker.marker_corners, points[8:12])
            total += canvas
        exposed = cv2.resize(total, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        exposed *= self._vignette[y0:y1, x0:x1] / subposes
        frame[y0:y1, x0:x1] = np.rint(exposed).clip(0, 255).astype(np.uint8)
        return frame[y0:y1, x0:x1].copy()

    def _noise(self, frame_index: int) -> np.ndarray:
        """This frame's sensor noise: a window of a bank frame, both chosen by the seed and frame index."""
        rng = np.random.default_rng([*self._seed, frame_index & 0xFFFFFFFFFFFFFFFF])
        bank = int(rng.integers(NOISE_BANK_FRAMES))
        dy, dx = rng.integers(NOISE_BANK_MARGIN_PX + 1, size=2)
        return self._noise_bank[bank, dy:dy + self.spec.height_px, dx:dx + self.spec.width_px]


def _frame_subposes(motion_px: list[float]) -> int:
    """The frame-wide sub-pose count: the fastest robot's corners move at most SUBPOSE_SPACING_PX between two."""
    return min(MAX_SUBPOSES, 1 + math.ceil(max(motion_px, default=0.0) / SUBPOSE_SPACING_PX))
