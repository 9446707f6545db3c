"""Station hypotheses checked against the camera's rays: the final choice of class, axis and half turn,
and the pose refinement every identification method ends with.

A ToF pixel measures a range along a known ray; its noise is along that ray (sigma grows with range
squared), its direction is exact. So a hypothesis (a model at a floor pose) predicts for every ray near
the cluster the range of its first hit on the model's boxes or on the floor (z = 0), and the measured
range either agrees (within the noise: a cost e^2 / 2, e the normalised range residual), passes
through the model (the camera saw past where the model says there is surface: the fixed cost
MISS_COST), or is nearer: something else in front (no cost when the point is not the cluster's: an
occluder), or a cluster point the model does not explain (MISS_COST, as a cluster point whose ray misses
the model altogether). This tells what a distance-to-surface score cannot at range: the printer (0.8 m
deep) from the laser cutter (0.9 m, with a 6 cm lid) by where the grazing rays over the top end, and
which way a station faces by its features (the charger's plug holder, the cutter's lid).

Rays are the cloud's valid points at full resolution (the pixels themselves, their ranges and exact
directions), a deterministic subsample of those whose direction falls in the cluster's angular window.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from floorloop.host.vision.clouds.hypotheses import FloorPose
from floorloop.host.vision.clouds.models import StationModel

MISS_COST = 4.5  # = the cost of a 3-sigma residual: beyond it a ray is as bad as one that misses
OCCLUDED_COST = 0.0
GEOMETRY_SIGMA_M = 0.004  # the hypothesis' own uncertainty along a face's normal (seen through 1/cos incidence)
WINDOW_MARGIN_M = 0.35  # rays up to this far around the cluster's box (where a wrong model would reach)
MAX_RAYS = 1600
NOISE_PER_M2 = (0.002, 0.04)  # bounds of the estimated depth noise: sigma = k x range^2
DARK_MARGIN = 1.5  # a surface predicted this many times brighter than the camera's threshold returns light


@dataclass
class Rays:
    origin: np.ndarray  # (3,) the camera
    directions: np.ndarray  # (N, 3) unit
    ranges: np.ndarray  # (N,) measured, m
    in_cluster: np.ndarray  # (N,) the point belongs to the cluster under test
    noise_per_m2: float = 0.01  # depth sigma = this x range^2 (estimated per cluster: estimate_noise)
    min_amplitude: float = 0.03  # the camera's weakest return (cells/sensor_specs.py TofCameraSpec)

    def __len__(self) -> int:
        return len(self.ranges)

    def first(self, count: int) -> Rays:
        """A subsample (the rays are in random order): for screening many hypotheses."""
        return Rays(self.origin, self.directions[:count], self.ranges[:count], self.in_cluster[:count],
                    self.noise_per_m2, self.min_amplitude)


class RayCloud:
    """A cloud's valid points seen as rays from the camera, for cutting out each cluster's window; with the
    camera's organised image also its pixels without a return ("dark" rays, range NaN: their directions
    from the pixel grid, pixel_directions)."""

    def __init__(self, points: np.ndarray, viewpoint, dark: np.ndarray | None = None, min_amplitude: float = 0.03):
        self.origin = np.asarray(viewpoint, float)
        self.min_amplitude = min_amplitude
        offsets = points - self.origin
        ranges = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))
        keep = ranges > 1e-6
        self.valid = int(keep.sum())
        directions = offsets[keep] / ranges[keep, None]
        dark = np.zeros((0, 3)) if dark is None else dark
        self.points = np.vstack([points[keep], np.full(dark.shape, np.nan)])
        self.ranges = np.concatenate([ranges[keep], np.full(len(dark), np.nan)])
        self.directions = np.vstack([directions, dark])
        self.azimuth = np.arctan2(self.directions[:, 1], self.directions[:, 0])
        self.elevation = np.arcsin(np.clip(self.directions[:, 2], -1.0, 1.0))

    def around(self, cluster: np.ndarray, top_m: float, voxel_m: float) -> Rays:
        """The rays through the cluster's box grown by WINDOW_MARGIN_M (floor to top_m), at most MAX_RAYS."""
        lo, hi = cluster[:, :2].min(axis=0) - WINDOW_MARGIN_M, cluster[:, :2].max(axis=0) + WINDOW_MARGIN_M
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (0.0, top_m)])
        offsets = corners - self.origin
        centre = math.atan2(*(cluster[:, :2].mean(axis=0) - self.origin[:2])[::-1])
        az = _wrap(np.arctan2(offsets[:, 1], offsets[:, 0]) - centre)
        el = np.arctan2(offsets[:, 2], np.hypot(offsets[:, 0], offsets[:, 1]))
        rel = _wrap(self.azimuth - centre)
        inside = (rel >= az.min()) & (rel <= az.max()) & (self.elevation >= el.min()) & (self.elevation <= el.max())
        rng = np.random.default_rng(int(inside.sum()))
        lit, dark = np.flatnonzero(inside[:self.valid]), self.valid + np.flatnonzero(inside[self.valid:])
        # Each kind subsampled alike, then in random order, so that the first n are a fair subsample (Rays.first).
        index = np.concatenate([rng.permutation(lit)[:MAX_RAYS], rng.permutation(dark)[:MAX_RAYS * len(dark)
                                                                                        // max(len(lit), 1)]])
        index = index[rng.permutation(len(index))]
        in_cluster = np.zeros(len(index), bool)
        lit = index < self.valid
        distance, _ = cKDTree(cluster).query(self.points[index[lit]], distance_upper_bound=voxel_m)
        in_cluster[lit] = np.isfinite(distance)
        return Rays(self.origin, self.directions[index], self.ranges[index], in_cluster,
                    min_amplitude=self.min_amplitude)


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


# per model, for as long as it lives (an id() key could be a new model's after the old one is gone)
_scenes: weakref.WeakKeyDictionary[StationModel, o3d.t.geometry.RaycastingScene] = weakref.WeakKeyDictionary()


def _scene(model: StationModel) -> o3d.t.geometry.RaycastingScene:
    """The model's boxes as triangles in Open3D's ray-casting scene (Embree), built once per model."""
    if model not in _scenes:
        scene = o3d.t.geometry.RaycastingScene()
        for box in model.boxes:
            mesh = o3d.geometry.TriangleMesh.create_box(*box.size)
            mesh.translate(np.array(box.centre) - np.array(box.size) / 2)
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        _scenes[model] = scene
    return _scenes[model]


def cast(model: StationModel, poses: list[FloorPose], rays: Rays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each pose (T) and ray (N): (range of the first hit on the model, inf if none; cos of incidence
    there; range of the floor's hit, inf if none; the grey of the box hit), each (T, N)."""
    x = np.array([p.x_m for p in poses])[:, None]
    y = np.array([p.y_m for p in poses])[:, None]
    c, s = np.cos([p.yaw_rad for p in poses])[:, None], np.sin([p.yaw_rad for p in poses])[:, None]
    ox, oy = rays.origin[0] - x, rays.origin[1] - y
    dx, dy, dz = rays.directions[:, 0], rays.directions[:, 1], rays.directions[:, 2]
    shape = (len(poses), len(dz))
    local = np.empty(shape + (6,), np.float32)  # rays in each pose's model frame
    local[..., 0], local[..., 1], local[..., 2] = c * ox + s * oy, -s * ox + c * oy, rays.origin[2]
    local[..., 3], local[..., 4], local[..., 5] = c * dx + s * dy, -s * dx + c * dy, dz
    answer = _scene(model).cast_rays(o3d.core.Tensor(local.reshape(-1, 6)), nthreads=1)
    hit = answer["t_hit"].numpy().reshape(shape).astype(np.float64)
    normals = answer["primitive_normals"].numpy().reshape(shape + (3,))
    cosine = np.abs(np.einsum("tnk,tnk->tn", normals, local[..., 3:]))
    greys = np.append([b.grey for b in model.boxes], 0.0)  # a miss's geometry id is INVALID_ID: the last
    grey = greys[np.minimum(answer["geometry_ids"].numpy().reshape(shape), len(model.boxes))]
    floor = np.where(dz < -1e-6, -rays.origin[2] / np.minimum(dz, -1e-6), np.inf)
    return hit, cosine, np.broadcast_to(floor, shape), grey


def costs(model: StationModel, poses: list[FloorPose], rays: Rays, geometry_m: float = GEOMETRY_SIGMA_M) -> np.ndarray:
    """(T,) the summed ray cost of each pose (lower is better; every pose over the same rays); geometry_m:
    how far the poses may be off (the search's step: a coarse pose is not punished for the fine error)."""
    return _evaluate(model, poses, rays, geometry_m)[0]


def _evaluate(model, poses, rays, geometry_m=GEOMETRY_SIGMA_M):
    hit, cosine, floor, grey = cast(model, poses, rays)
    on_model = hit <= floor
    predicted = np.minimum(hit, floor)
    measured = rays.ranges[None, :]
    incidence = np.where(on_model, cosine, np.abs(rays.directions[:, 2])[None, :])
    sigma = np.hypot(rays.noise_per_m2 * measured ** 2, geometry_m / np.maximum(incidence, 0.05))
    with np.errstate(invalid="ignore"):
        e = (measured - predicted) / sigma
    agree = np.abs(e) <= 3.0
    cluster = rays.in_cluster[None, :]
    cost = np.where(agree, 0.5 * e * e, np.where(np.isfinite(predicted) & (e < 0) & ~cluster, OCCLUDED_COST,
                                                 np.where(np.isfinite(predicted) | cluster, MISS_COST, 0.0)))
    # A pixel with no return where the model puts a surface that would have returned DARK_MARGIN x the
    # weakest return the camera reports: the camera saw nothing there (a ramp from 1 x: a surface at the
    # threshold may or may not return).
    dark = np.isnan(measured)
    brightness = grey * cosine / np.maximum(hit, 1e-3) ** 2 / rays.min_amplitude  # 1: the weakest return
    bright = on_model & (brightness >= DARK_MARGIN)
    cost = np.where(dark, np.where(on_model, MISS_COST * np.clip((brightness - 1) / (DARK_MARGIN - 1), 0, 1), 0.0), cost)
    visible = (on_model & ~dark & ~(~agree & (e < 0) & ~cluster)) | (dark & bright)
    return cost.sum(axis=1), agree & on_model, agree & cluster, visible


def quality(model: StationModel, pose: FloorPose, rays: Rays) -> tuple[float, float, float]:
    """(cost, explained: the share of the cluster's rays the model hits where measured, support: the share
    of the rays the model hits (not hidden behind something else) measured there)."""
    cost, on_agree, cluster_agree, visible = _evaluate(model, [pose], rays)
    n_cluster = max(int(rays.in_cluster.sum()), 1)
    explained = float((cluster_agree[0] & on_agree[0]).sum() / n_cluster)
    support = float(on_agree[0].sum() / max(int(visible[0].sum()), 1))
    return float(cost[0]), explained, support


def estimate_noise(model: StationModel, pose: FloorPose, rays: Rays) -> float:
    """k of the depth noise (sigma = k x range^2) from the cluster's rays that hit the model face-on."""
    hit, cosine, floor, _ = cast(model, [pose], rays)
    use = rays.in_cluster & (hit[0] <= floor[0]) & (cosine[0] > 0.5)
    residual = np.abs(rays.ranges[use] - hit[0][use]) / rays.ranges[use] ** 2
    residual = residual[residual < 0.1]
    if len(residual) < 20:
        return float(np.mean(NOISE_PER_M2))
    return float(np.clip(1.4826 * np.median(residual), *NOISE_PER_M2))


# (step m, step rad) of the pattern search: from the coarse hypotheses' error down to below the bars.
REFINE_STEPS = ((0.03, math.radians(3.0)), (0.01, math.radians(1.0)), (0.003, math.radians(0.3)),
                (0.001, math.radians(0.1)))


PATTERN = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                    if (i, j, k) != (0, 0, 0) and abs(i) + abs(j) + abs(k) <= 2], float)


def refine(model: StationModel, pose: FloorPose, rays: Rays, steps=REFINE_STEPS, rounds: int = 4) -> tuple[FloorPose, float]:
    """A pattern search of the ray cost over (x, y, yaw): the 18 neighbours (moves along one or two of the
    three) at each step size, moving to the best until the pose is best (at most rounds moves a step);
    (pose, its cost at the last step's geometry sigma)."""
    grid = PATTERN
    for step_m, step_rad in steps:
        geometry = max(GEOMETRY_SIGMA_M, step_m)
        cost = costs(model, [pose], rays, geometry)[0]
        for _ in range(rounds):
            c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
            # Moves along the model's own axes (its faces' normals): the directions the rays constrain.
            candidates = [FloorPose(pose.x_m + step_m * (c * i - s * j), pose.y_m + step_m * (s * i + c * j),
                                    pose.yaw_rad + step_rad * k) for i, j, k in grid]
            values = costs(model, candidates, rays, geometry)
            best = int(np.argmin(values))
            if values[best] >= cost - 1e-9:
                break
            pose, cost = candidates[best], float(values[best])
    return pose, float(cost)


def turned(model: StationModel, pose: FloorPose, angle_rad: float) -> FloorPose:
    """The pose turned by angle_rad about the model's bounding-box centre (the footprint stays put for pi)."""
    lo, hi = model.bounds
    centre = pose.matrix() @ np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0, 1.0])
    yaw = pose.yaw_rad + angle_rad
    c, s = math.cos(yaw), math.sin(yaw)
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    return FloorPose(float(centre[0] - (c * cx - s * cy)), float(centre[1] - (s * cx + c * cy)), yaw)


def pixel_directions(organised: np.ndarray, viewpoint) -> np.ndarray | None:
    """(H, W, 3) unit ray directions of every pixel of an organised cloud, from its valid pixels: the
    camera's rays are a 3 x 3 map A of the homogeneous pixel (u, v, 1) (rotation and intrinsics; the
    direct linear transform, least squares over a subsample); None when the valid pixels do not fit one
    (a distorted lens, too few pixels) to a tenth of a pixel."""
    height, width = organised.shape[:2]
    x, y, z = (organised[..., k] for k in range(3))
    valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))
    rows, columns = np.nonzero(valid)
    if len(rows) < 50:
        return None
    pick = np.random.default_rng(0).choice(len(rows), min(len(rows), 600), replace=False)
    rows, columns = rows[pick], columns[pick]
    d = organised[rows, columns].astype(np.float64) - np.asarray(viewpoint, float)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = np.column_stack([2 * columns / width - 1, 2 * rows / height - 1, np.ones(len(rows))])
    zero = np.zeros_like(h)
    # d x (A h) = 0, three rows a pixel, linear in A's rows a1, a2, a3.
    system = np.vstack([np.hstack([zero, -d[:, 2:3] * h, d[:, 1:2] * h]),
                        np.hstack([d[:, 2:3] * h, zero, -d[:, 0:1] * h]),
                        np.hstack([-d[:, 1:2] * h, d[:, 0:1] * h, zero])])
    a = np.linalg.svd(system, full_matrices=False)[2][-1].reshape(3, 3)
    fitted = h @ a.T
    fitted /= np.linalg.norm(fitted, axis=1, keepdims=True)
    if np.mean(np.einsum("ij,ij->i", fitted, d)) < 0:
        a, fitted = -a, -fitted
    pixel_rad = 2.0 / max(width, height)  # about a pixel's angle for a wide lens (normalised coordinates)
    if np.median(np.arccos(np.clip(np.einsum("ij,ij->i", fitted, d), -1, 1))) > 0.1 * pixel_rad:
        return None
    grid_v, grid_u = np.mgrid[0:height, 0:width]
    h = np.dstack([2 * grid_u / width - 1, 2 * grid_v / height - 1, np.ones((height, width))])
    directions = h @ a.T
    return directions / np.linalg.norm(directions, axis=2, keepdims=True)
