"""Which machine stands at a place, from a mobile base's 2D laser scans (protocol/laser_scans.py): the
point-count method of the RoboCup logistics reference, ICP as its baseline and issue 15's global
registration (FPFH + RANSAC, refined by the ICP), behind one interface.

The question: the base stands near a place where a machine is expected (its pose from the cell file,
[[machine]]) and asks which of the candidate models ([[machine_model]]: a body and its conveyor on the
+y face) is there. Every method gets the scan points in the world (through the base's localisation
estimate carried by each scan) and answers an `Identification`: the best model and every candidate's
score, or no model and the reason (no valid returns, nothing near the place).

- PointCounts: the scan points in the place's frame are counted in boxes round each model's outline:
  points on the outline (within margin_m of the body's or the conveyor's sides) count for it; points
  inside the body (where a solid machine has none) and in a free ring round it (where a larger machine
  would have its sides) count against. No search, no iteration: a few vectorised comparisons a model.
- Icp: each model's outline, sampled every 1 cm, is registered to the scan points near the place by
  point-to-point ICP (scipy's cKDTree for the correspondences, the SVD for each step) from the expected
  pose; its score is the share of those scan points the aligned outline explains (within inlier_m) times
  the share of the outline's sides that face the scanner and have scan points on them (0 when the
  registration moved the model further from its expected pose than a machine can be misplaced).
- GlobalRegistration: the same ICP and score, started not from the expected pose but from where FPFH
  features and RANSAC (Open3D, on the 2D clouds embedded at z = 0 with their 2D normals) put the model
  among the scan points near the place, from no initial pose; each RANSAC result is tried at its four
  quarter turns (a box's sides look alike to the features), the best fit kept.
"""
from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from floorloop.cells.description import CellDescription
from floorloop.cells.laser_specs import MachineModel, machine_model
from floorloop.host.geometry import kabsch_2d
from floorloop.host.vision.clouds.preprocess import to_cloud
from floorloop.protocol.laser_scans import LaserScan

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # RANSAC warns on every sparse match

Pose2 = tuple[float, float, float]


@dataclass(frozen=True)
class Identification:
    model: str | None  # None: no answer, see reason
    scores: dict[str, float] = field(default_factory=dict)
    reason: str = ""
    points_used: int = 0
    seconds: float = 0.0  # CPU time of this identification (process time)


class MachineIdentifier(Protocol):
    name: str

    def identify(self, points_xy: np.ndarray, place: Pose2, candidates: Sequence[MachineModel],
                 scanner_xy: tuple[float, float] | None = None) -> Identification: ...


def scan_points_world(scans: Iterable[LaserScan], base_pose: Pose2 | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(k, 2) valid returns of all scans in the world, and the (2,) mean scanner position, through base_pose
    or each scan's own base pose (its localisation estimate); ValueError when a scan has neither."""
    points, origins = [], []
    for scan in scans:
        pose = base_pose if base_pose is not None else scan.base_pose
        if pose is None:
            raise ValueError(f"scan {scan.scan_id} of {scan.scanner} carries no base pose and none was given")
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rotation = np.array([[c, -s], [s, c]])
        points.append(scan.points()[:, :2] @ rotation.T + pose[:2])
        origins.append(rotation @ np.array(scan.mount[:2]) + pose[:2])
    if not points:
        raise ValueError("no scans")
    return np.vstack(points), np.mean(origins, axis=0)


def candidates_from_cell(cell: CellDescription, names: Iterable[str] | None = None) -> list[MachineModel]:
    """The cell's machine models by name (all when names is None); KeyError naming a model the cell lacks."""
    if names is None:
        return list(cell.laser.machine_models)
    return [machine_model(cell, name) for name in names]


def expected_place(cell: CellDescription, machine: str) -> tuple[Pose2, MachineModel]:
    for m in cell.laser.machines:
        if m.name == machine:
            return (m.x_m, m.y_m, m.yaw_rad), machine_model(cell, m.model)
    raise KeyError(f"cell {cell.name} has no [[machine]] {machine!r} (machines: {[m.name for m in cell.laser.machines]})")


def to_place(points_xy: np.ndarray, place: Pose2) -> np.ndarray:
    c, s = math.cos(place[2]), math.sin(place[2])
    d = points_xy - np.array(place[:2])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def machine_rectangles(model: MachineModel) -> np.ndarray:
    """Body and conveyor as [x_min, x_max, y_min, y_max] rows in the machine frame."""
    hl, hd = model.length_m / 2, model.depth_m / 2
    cw = model.conveyor_width_m / 2
    return np.array([[-hl, hl, -hd, hd],
                     [model.conveyor_offset_m - cw, model.conveyor_offset_m + cw, hd, hd + model.conveyor_length_m]])


def _inside(points: np.ndarray, rectangles: np.ndarray, grow: float) -> np.ndarray:
    x, y = points[:, :1], points[:, 1:2]
    r = rectangles
    return ((x >= r[:, 0] - grow) & (x <= r[:, 1] + grow) & (y >= r[:, 2] - grow) & (y <= r[:, 3] + grow)).any(axis=1)


def _points_near(points_xy, place: Pose2, candidates: Sequence[MachineModel], reach_m: float,
                 started: float) -> np.ndarray | Identification:
    """The scan points in the place's frame within reach_m of the largest candidate, or the
    Identification of nothing found (no returns, or none near the place)."""
    if not candidates:
        raise ValueError("no candidate machine models")
    if len(points_xy) == 0:
        return Identification(None, reason="no valid returns in the scans", seconds=time.process_time() - started)
    local = to_place(np.asarray(points_xy, float), place)
    reach = max(math.hypot(m.length_m / 2, m.depth_m / 2 + m.conveyor_length_m) for m in candidates) + reach_m
    local = local[np.hypot(local[:, 0], local[:, 1]) <= reach]
    if len(local) == 0:
        return Identification(None, reason="no scan points near the place", seconds=time.process_time() - started)
    return local


@dataclass
class PointCounts:
    margin_m: float = 0.08  # a point this close to a side counts as on it (localisation and placement errors)
    ring_m: float = 0.3  # the free ring round the machine, beyond the margin
    reach_m: float = 0.5  # points further than this from every candidate are not looked at
    name: str = "point counts"

    def identify(self, points_xy, place, candidates, scanner_xy=None) -> Identification:
        started = time.process_time()
        local = _points_near(points_xy, place, candidates, self.reach_m, started)
        if isinstance(local, Identification):
            return local
        scores = {}
        for model in candidates:
            rectangles = machine_rectangles(model)
            outer = _inside(local, rectangles, self.margin_m)
            inner = _inside(local, rectangles, -self.margin_m)
            ring = _inside(local, rectangles, self.margin_m + self.ring_m) & ~outer
            scores[model.name] = float(np.count_nonzero(outer & ~inner) - np.count_nonzero(inner) - np.count_nonzero(ring))
        best = max(scores, key=scores.get)
        return Identification(best, scores, points_used=len(local), seconds=time.process_time() - started)


def outline_points(model: MachineModel, spacing_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """The outline of body and conveyor (the sides a level scanner sees), sampled: points and outward normals."""
    hl, hd = model.length_m / 2, model.depth_m / 2
    c0, c1 = model.conveyor_offset_m - model.conveyor_width_m / 2, model.conveyor_offset_m + model.conveyor_width_m / 2
    front = hd + model.conveyor_length_m
    segments = [((-hl, -hd), (hl, -hd), (0, -1)), ((hl, -hd), (hl, hd), (1, 0)), ((-hl, hd), (-hl, -hd), (-1, 0)),
                ((hl, hd), (c1, hd), (0, 1)), ((c0, hd), (-hl, hd), (0, 1)),
                ((c1, hd), (c1, front), (1, 0)), ((c0, front), (c0, hd), (-1, 0)), ((c1, front), (c0, front), (0, 1))]
    points, normals = [], []
    for a, b, normal in segments:
        length = math.dist(a, b)
        if length <= 1e-9:
            continue
        steps = np.linspace(0, 1, max(2, int(length / spacing_m) + 1))[:, None]
        points.append(np.array(a) + steps * (np.array(b) - np.array(a)))
        normals.append(np.tile(normal, (len(steps), 1)))
    return np.vstack(points), np.vstack(normals).astype(float)


@dataclass
class Icp:
    inlier_m: float = 0.06
    reject_m: float = 0.25  # correspondences further than this are left out of a step
    iterations: int = 30
    reach_m: float = 0.5
    max_shift_m: float = 0.15  # a registration that moves the model further from its expected pose than this,
    max_turn_rad: float = 0.09  # or turns it more (5 deg), fitted something else: the model scores 0
    name: str = "ICP"
    _outlines: dict = field(default_factory=dict, repr=False)

    def _outline(self, model: MachineModel):
        if model not in self._outlines:
            points, normals = outline_points(model)
            self._outlines[model] = (points, normals, cKDTree(points))
        return self._outlines[model]

    def identify(self, points_xy, place, candidates, scanner_xy=None) -> Identification:
        started = time.process_time()
        local = _points_near(points_xy, place, candidates, self.reach_m, started)
        if isinstance(local, Identification):
            return local
        scanner = to_place(np.array([scanner_xy], float), place)[0] if scanner_xy is not None else None
        scores = {}
        for model in candidates:
            outline, normals, tree = self._outline(model)
            fits = [self._fit(local, scanner, outline, normals, tree, start) for start in self._starts(model, local, scanner)]
            # The best plausible fit (one that moved the model too far fitted something else); between fits
            # that explain the scan equally well (a view that cannot tell a box from its half turn), the one
            # nearer the expected pose.
            plausible = [f for f in fits if f[1] <= self.max_shift_m and f[2] <= self.max_turn_rad]
            scores[model.name] = max(plausible, key=lambda f: (round(f[0], 2), -f[1]), default=(0.0,))[0]
        best = max(scores, key=scores.get)
        if scores[best] <= 0.0:
            return Identification(None, scores, "no candidate model fits the scan points near the place", len(local),
                                  time.process_time() - started)
        return Identification(best, scores, points_used=len(local), seconds=time.process_time() - started)

    def _fit(self, local, scanner, outline, normals, tree, start) -> tuple[float, float, float]:
        """ICP from start: (score, shift m and turn rad of the fitted model from the expected pose)."""
        rotation, translation = self._register(local, tree, outline, start)
        # The scan in the model's frame: x_model = R^T (x - t).
        aligned = (local - translation) @ rotation
        distance, _ = tree.query(aligned, distance_upper_bound=self.inlier_m)
        explained = float(np.mean(np.isfinite(distance)))
        facing = np.ones(len(outline), bool)
        if scanner is not None:
            eye = (scanner - translation) @ rotation
            facing = np.einsum("ij,ij->i", normals, eye - outline) > 0
        supported, _ = cKDTree(aligned).query(outline[facing], distance_upper_bound=self.inlier_m)
        covered = float(np.mean(np.isfinite(supported))) if facing.any() else 0.0
        return explained * covered, math.hypot(*translation), abs(math.atan2(rotation[1, 0], rotation[0, 0]))

    def _starts(self, model: MachineModel, scan: np.ndarray, scanner) -> list[tuple[np.ndarray, np.ndarray]]:
        """Where the registration starts: the expected pose (the place's frame)."""
        return [(np.eye(2), np.zeros(2))]

    def _register(self, scan: np.ndarray, tree: cKDTree, outline: np.ndarray,
                  start: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """R, t with outline point p at R p + t, fitted to the scan points (point-to-point ICP) from start."""
        rotation, translation = start
        for _ in range(self.iterations):
            moved = (scan - translation) @ rotation
            distance, index = tree.query(moved, distance_upper_bound=self.reject_m)
            keep = np.isfinite(distance)
            if keep.sum() < 3:
                break
            step, new_translation = kabsch_2d(outline[index[keep]], scan[keep])
            done = np.abs(new_translation - translation).max() < 1e-4 and np.abs(step - rotation).max() < 1e-5
            rotation, translation = step, new_translation
            if done:
                break
        return rotation, translation


def _embedded(points_xy: np.ndarray, normals_xy: np.ndarray, voxel_m: float, feature_radius_m: float):
    """A 2D cloud in 3D at z = 0 with its 2D normals, down-sampled, and its FPFH features (Open3D)."""
    cloud = to_cloud(np.column_stack([points_xy, np.zeros(len(points_xy))]))
    cloud.normals = o3d.utility.Vector3dVector(np.column_stack([normals_xy, np.zeros(len(normals_xy))]))
    down = cloud.voxel_down_sample(voxel_m)
    normals = np.asarray(down.normals)
    # Averaged normals shrink in a voxel: unit length again (FPFH's angles assume it).
    down.normals = o3d.utility.Vector3dVector(normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-9))
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=feature_radius_m, max_nn=100)
    return down, o3d.pipelines.registration.compute_fpfh_feature(down, search)


def scan_normals(points_xy: np.ndarray, eye_xy: np.ndarray | None, neighbours: int = 8) -> np.ndarray:
    """Each scan point's 2D normal: the direction of least spread of its nearest neighbours (PCA),
    turned towards the scanner (a surface is seen from its outside)."""
    k = min(neighbours, len(points_xy))
    _, index = cKDTree(points_xy).query(points_xy, k)
    near = points_xy[index.reshape(len(points_xy), k)]
    centred = near - near.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    normals = vectors[:, :, 0]  # eigh sorts ascending: the first is the least spread
    if eye_xy is not None:
        normals *= np.where(np.einsum("ij,ij->i", normals, eye_xy - points_xy) < 0, -1.0, 1.0)[:, None]
    return normals


@dataclass
class GlobalRegistration(Icp):
    """Issue 15's global registration on the scans: each model's outline and the scan points near the place
    as 2D clouds embedded in 3D (z = 0, their 2D normals), matched by FPFH features and RANSAC (Open3D) from
    no initial pose, the result refined by the ICP above and scored as it is (so the two differ only in
    where the registration starts: nowhere in particular, or the expected pose)."""
    reach_m: float = 0.15  # a registration from nowhere fits whatever is there: the place's neighbourhood only
    voxel_m: float = 0.03
    feature_radius_m: float = 0.3
    feature_matches: int = 8
    restarts: int = 4  # RANSAC runs (seeds seed, seed + 1, ...), each fit refined and the best kept
    ransac_iterations: int = 20000
    ransac_confidence: float = 0.999
    seed: int = 0
    name: str = "FPFH+RANSAC+ICP"
    _features: dict = field(default_factory=dict, repr=False)

    def _starts(self, model, scan, scanner):
        registration = o3d.pipelines.registration
        if model not in self._features:
            points, normals = outline_points(model)
            self._features[model] = _embedded(points, normals, self.voxel_m, self.feature_radius_m)
        model_down, model_features = self._features[model]
        if len(scan) < 3:
            return []
        scene_down, scene_features = _embedded(scan, scan_normals(scan, scanner), self.voxel_m, self.feature_radius_m)
        # Each scan point's feature_matches nearest model points in feature space: a side's points all
        # look alike, so the one nearest is seldom the right one; RANSAC (Open3D) finds the consistent set.
        _, nearest = cKDTree(np.asarray(model_features.data).T).query(np.asarray(scene_features.data).T,
                                                                        self.feature_matches)
        nearest = nearest.reshape(len(scene_down.points), self.feature_matches)
        pairs = np.column_stack([np.repeat(np.arange(len(nearest)), self.feature_matches), nearest.ravel()])
        distance = 2 * self.voxel_m
        starts = []
        quarter = np.array([[0.0, -1.0], [1.0, 0.0]])
        for restart in range(self.restarts):
            o3d.utility.random.seed(self.seed + restart)
            result = registration.registration_ransac_based_on_correspondence(
                scene_down, model_down, o3d.utility.Vector2iVector(pairs.astype(np.int32)), distance,
                registration.TransformationEstimationPointToPoint(False), 3,
                [registration.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                 registration.CorrespondenceCheckerBasedOnDistance(distance)],
                registration.RANSACConvergenceCriteria(self.ransac_iterations, self.ransac_confidence))
            inliers = np.asarray(result.correspondence_set)
            if len(inliers) < 3:  # no consensus
                continue
            # A 3D rigid fit of points in a plane may turn the plane over (a mirror in 2D): the proper 2D
            # fit of RANSAC's inliers instead.
            rotation, translation = kabsch_2d(np.asarray(model_down.points)[inliers[:, 1], :2],
                                               np.asarray(scene_down.points)[inliers[:, 0], :2])
            # A box's sides look alike: its features cannot tell its quarter turns apart, so each is tried.
            starts += [(rotation @ np.linalg.matrix_power(quarter, k), translation) for k in range(4)]
        return starts

METHODS = {"point counts": PointCounts, "ICP": Icp, "global registration": GlobalRegistration}
DEFAULT_METHOD = "point counts"
