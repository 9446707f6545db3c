"""Three ways to say which station a cluster is and where it stands, behind one interface
(`identify(points, models, viewpoint) -> Identification | None`), compared side by side by the evaluation:

1. PointCounts (a logistics team's RoboCup method): each candidate model is placed at the coarse poses
   (hypotheses.py) and scored by how many cluster points lie on its surfaces (a soft count within a band
   that widens with range, as the ToF's noise does) less the points inside its solid; the best pose is
   refined by coarse-to-fine grids of (x, y, yaw) around it.
2. Icp (the baseline that team compared against): point-to-plane ICP (Open3D) of the cluster onto each
   candidate's model cloud from every coarse pose, the result projected to a floor pose; the class with
   the highest fitness wins.
3. GlobalRegistration: FPFH features + RANSAC (Open3D) from no initial pose, refined by the same ICP.

The confidence of each is its own score in [0, 1] (the share of the cluster's points on the model's
surfaces: the soft count, or ICP's fitness) times the share of the model's camera-facing surface that
has cluster points (coverage: what tells a station from a bigger one that contains its points).

Given the camera's rays (the detector passes them), every method ends the same way (verify): its fits,
their half turns and the other models in their place are checked and refined against the rays
(rays.py: the ToF's range along each pixel's ray, returns and no-returns), the class, axis and half turn
the rays fit best win, and the confidence is the rays' (explained x supported).
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from floorloop.host.geometry import wrap_angle
from floorloop.host.vision.clouds import rays as ray_check
from floorloop.host.vision.clouds.hypotheses import FloorPose, coarse_poses, footprint, plausible
from floorloop.host.vision.clouds.models import StationModel
from floorloop.host.vision.clouds.preprocess import to_cloud

reg = o3d.pipelines.registration
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # RANSAC warns on every sparse cluster


@dataclass(frozen=True)
class Identification:
    label: str
    pose: FloorPose
    confidence: float
    method: str


COARSE_BAND_M = 0.06
COARSE_SHARE = 0.5  # coarse poses scoring below this share of the best one are not refined


def band_m(range_m: float) -> float:
    """How far from a model's surface a point still counts: about 3 sigma of the ToF's depth noise on a grey
    surface in bright ambient light (sigma grows with range squared; the host does not know the light)."""
    return float(np.clip(0.0075 * range_m ** 2, 0.015, 0.12))


def _range(points: np.ndarray, viewpoint) -> float:
    return float(np.linalg.norm(points.mean(axis=0) - np.asarray(viewpoint)))


def _subsample(points: np.ndarray, count: int) -> np.ndarray:
    if len(points) <= count:
        return points
    return points[np.random.default_rng(len(points)).choice(len(points), count, replace=False)]


def soft_count(model: StationModel, pose: FloorPose, points: np.ndarray, band: float) -> float:
    """(points on the surfaces, weighted 1 at 0 .. 0 at band) minus (points deeper than band inside), per point."""
    d = model.sdf(pose.to_model(points).astype(np.float32))
    on = np.clip(1.0 - (d / band) ** 2, 0.0, None).sum()
    return float((on - (d < -band).sum()) / len(points))


COVERAGE_SPACING_M = 0.03
# per model (for as long as it lives) and spacing
_surfaces: weakref.WeakKeyDictionary[StationModel, dict[float, tuple[np.ndarray, np.ndarray]]] = weakref.WeakKeyDictionary()


def coverage(model: StationModel, pose: FloorPose, tree: cKDTree, viewpoint, radius_m: float,
             spacing_m: float = COVERAGE_SPACING_M) -> float:
    """The share of the model's surface facing the camera (sampled every spacing_m) with a cluster point
    within radius_m: a pose that puts surface where the camera saw none (past the station's end, or a bigger
    station) scores low although every cluster point may lie on it."""
    surfaces = _surfaces.setdefault(model, {})
    if spacing_m not in surfaces:
        surfaces[spacing_m] = model.surface(spacing_m)
    local, normals = surfaces[spacing_m]
    matrix = pose.matrix()
    points = local @ matrix[:3, :3].T + matrix[:3, 3]
    to_view = np.asarray(viewpoint, float) - points
    facing = np.einsum("ij,ij->i", normals @ matrix[:3, :3].T, to_view) > 0.25 * np.linalg.norm(to_view, axis=1)
    if not facing.any():
        return 0.0
    distance, _ = tree.query(points[facing], distance_upper_bound=radius_m)
    return float(np.isfinite(distance).mean())


def coverage_radius_m(band: float, range_m: float) -> float:
    """Beyond the noise band, the cloud's own spacing: a ToF pixel spans about range / 150 (m)."""
    return max(2 * band, 0.025 + range_m / 150)


CLASS_MARGIN = 0.1


def decide(results: list[tuple[Identification, StationModel]], points: np.ndarray) -> Identification | None:
    """The best of each model's fits; between models within CLASS_MARGIN of the best confidence, the one
    with the smaller median distance of the points to its surface (a band wide enough for the noise at
    range cannot see the few centimetres between two stations; the median of many points can)."""
    if not results:
        return None
    top = max(r[0].confidence for r in results)
    close = [r for r in results if r[0].confidence >= top - CLASS_MARGIN]
    per_model = {}
    for identification, model in close:
        if model.name not in per_model or identification.confidence > per_model[model.name][0].confidence:
            per_model[model.name] = (identification, model)
    if len(per_model) == 1:
        return next(iter(per_model.values()))[0]
    return min(per_model.values(), key=lambda r: float(np.median(np.abs(
        r[1].sdf(r[0].pose.to_model(points).astype(np.float32))))))[0]


SCREEN_KEEP = (8, 4, 2)  # hypotheses refined on the rays at each step size (rays.REFINE_STEPS)
SCREEN_RAYS = (300, 600, 1600)  # ... on this many rays


def verify(candidates: list[tuple[StationModel, FloorPose]], rays: ray_check.Rays, method: str) -> Identification | None:
    """The class and pose the camera's rays fit best (rays.py): every candidate and its half turn (for a
    model that is not symmetric), screened by the ray cost, the best few refined coarsely, the best of
    those finely. Confidence: the share of the cluster's rays the model explains times the share of the
    rays it predicts to hit it that were measured there."""
    if not candidates or len(rays) == 0 or not rays.in_cluster.any():
        return None
    first_model, first_pose = candidates[0]
    rays.noise_per_m2 = ray_check.estimate_noise(first_model, first_pose, rays)
    everything = []
    for model, pose in candidates:
        everything.append((model, pose))
        if not model.symmetric:
            everything.append((model, ray_check.turned(model, pose, math.pi)))
    screened = []  # every hypothesis' cost with the coarsest step's sigma: a coarse pose is that far off
    coarse_rays = rays.first(SCREEN_RAYS[0])
    for model in {id(m): m for m, _ in everything}.values():
        poses = [p for m, p in everything if m is model]
        screened += [(float(c), model, p) for c, p in zip(ray_check.costs(
            model, poses, coarse_rays, ray_check.REFINE_STEPS[0][0]), poses)]
    # Coarse to fine, fewer hypotheses at each step size (every one at the coarsest, on a subsample). After
    # the coarsest, the best one's alternatives join: its half turn and every other model in its place
    # along each of its 4 directions (the cutter's 0.9 m for the printer's 0.8 m, a face seen alone).
    models = list({id(m): m for m, _ in everything}.values())
    for level, (keep, count, steps) in enumerate(zip(SCREEN_KEEP, SCREEN_RAYS, (
            ray_check.REFINE_STEPS[:1], ray_check.REFINE_STEPS[1:2], ray_check.REFINE_STEPS[2:]))):
        if level < len(SCREEN_KEEP) - 1:  # the last level's order is set below
            screened.sort(key=lambda t: t[0])
        subset = rays.first(count)
        screened = [(cost, model, pose) for model, pose, cost in
                    ((model, *ray_check.refine(model, pose, subset, steps)) for _, model, pose in screened[:keep])]
        if level < len(SCREEN_KEEP) - 1:  # after the last coarse level: the best one's half turn once more
            _, best_model, best_pose = min(screened, key=lambda t: t[0])
            if level == 0:  # the alternatives screened at this level's sigma, the best few refined
                options = list(_alternatives(best_model, best_pose, models))
                values = np.concatenate([ray_check.costs(m, [p for mm, p in options if mm is m], subset, steps[0][0])
                                         for m in models])
                ordered = [o for m in models for o in options if o[0] is m]
                chosen = [ordered[k] for k in np.argsort(values)[:ALTERNATIVES_KEPT]]
            else:
                chosen = [(best_model, ray_check.turned(best_model, best_pose, math.pi))] if not best_model.symmetric else []
            screened += [(cost, model, pose) for model, pose, cost in
                         ((model, *ray_check.refine(model, pose, subset, steps)) for model, pose in chosen)]
            if level == len(SCREEN_KEEP) - 2:  # the half turn goes on to the finest level whatever it costs here
                screened.sort(key=lambda t: t[0])
                flipped = [t for t in screened[1:] if t[1] is best_model and abs(
                    wrap_angle(t[2].yaw_rad - best_pose.yaw_rad - math.pi)) < 0.2]
                screened = [screened[0], *flipped[:1], *[t for t in screened[1:] if t not in flipped[:1]]]
    _, model, pose = min(screened, key=lambda t: t[0])
    _, explained, support = ray_check.quality(model, pose, rays)
    return Identification(model.name, pose, explained * support, method)


ALTERNATIVE_SHIFT_M = 0.15  # a model turned by 90 degrees fits a face seen alone with its centre this far off
ALTERNATIVES_KEPT = 4


def _alternatives(best: StationModel, pose: FloorPose, models: list[StationModel]):
    """Every model (the best one too) with its bounding box where the best one's is, along each of the 4
    directions (the half turn of the best included), and slid by ALTERNATIVE_SHIFT_M along either axis."""
    lo, hi = best.bounds
    c0, s0 = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    centre = pose.matrix() @ np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0, 1.0])
    shifts = [(0.0, 0.0)] + [(a * ALTERNATIVE_SHIFT_M, b * ALTERNATIVE_SHIFT_M)
                             for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))]
    for model in models:
        m_lo, m_hi = model.bounds
        cx, cy = (m_lo[0] + m_hi[0]) / 2, (m_lo[1] + m_hi[1]) / 2
        for k in range(4):
            if model is best and k == 0:
                continue
            yaw = pose.yaw_rad + k * math.pi / 2
            c, s = math.cos(yaw), math.sin(yaw)
            for a, b in (shifts if k % 2 else shifts[:1]):
                x, y = centre[0] + c0 * a - s0 * b, centre[1] + s0 * a + c0 * b
                yield model, FloorPose(float(x - (c * cx - s * cy)), float(y - (s * cx + c * cy)), yaw)


class PointCounts:
    name = "point counts"

    def __init__(self, subsample: int = 300, grid: int = 5, keep: int = 2):
        self.subsample, self.grid, self.keep = subsample, grid, keep  # keep: coarse poses refined

    def identify(self, points: np.ndarray, models: dict[str, StationModel], viewpoint=(0, 0, 0),
                 rays: ray_check.Rays | None = None) -> Identification | None:
        distance = _range(points, viewpoint)
        band = band_m(distance)
        sample = _subsample(points, self.subsample)
        tree = cKDTree(points)
        print_ = footprint(points)
        coarse_band = max(2 * band, COARSE_BAND_M)  # as wide as the coarse poses are wrong
        scored = [(soft_count(model, pose, sample, coarse_band) * coverage(model, pose, tree, viewpoint, coarse_band,
                                                                           2 * COVERAGE_SPACING_M),
                   model, pose) for model in models.values()
                  if plausible(model, print_) for pose in coarse_poses(model, points, print_)]
        results = []
        ranked = sorted(scored, key=lambda t: -t[0])
        # The best few of each model: a wrong model's coarse fit may outscore the right one's.
        chosen = [t for name in models for t in [r for r in ranked if r[1].name == name][:self.keep]
                  if t[0] >= COARSE_SHARE * ranked[0][0]]
        for _, model, pose in chosen:
            pose = self._refine(model, pose, sample, band)
            score = soft_count(model, pose, points, band) * coverage(model, pose, tree, viewpoint,
                                                                      coverage_radius_m(band, distance))
            results.append((Identification(model.name, pose, score, self.name), model))
        if rays is None:
            return decide(results, points)
        # The refined fits, best first, and each model's best coarse pose along each axis direction (the
        # 90-degree choice a single seen face leaves open).
        candidates = [(m, r.pose) for r, m in sorted(results, key=lambda t: -t[0].confidence)]
        best_axis = {}  # each model's best coarse pose along each of the footprint's 4 directions
        for _, model, pose in ranked:
            best_axis.setdefault((model.name, round((pose.yaw_rad - print_.angle_rad) / (math.pi / 2)) % 4),
                                 (model, pose))
        return verify(candidates + list(best_axis.values()), rays, self.name)

    def _refine(self, model: StationModel, pose: FloorPose, points: np.ndarray, band: float) -> FloorPose:
        px0, py0, pz = (points[:, k].astype(np.float32) for k in range(3))
        for step_m, step_rad, b, grid in ((0.04, math.radians(4), max(2 * band, COARSE_BAND_M), self.grid),
                                          (0.012, math.radians(1.2), 2 * band, self.grid),
                                          (0.004, math.radians(0.4), band, 3), (0.0015, math.radians(0.15), band, 3)):
            offsets = np.arange(-(grid // 2), grid // 2 + 1)
            best = (-np.inf, pose)
            for dyaw in offsets * step_rad:
                yaw = pose.yaw_rad + dyaw
                c, s = math.cos(yaw), math.sin(yaw)
                # All translations of this yaw at once: (T, N, 3) model-frame points.
                dx, dy = np.meshgrid(offsets * step_m, offsets * step_m)
                tx, ty = pose.x_m + dx.ravel(), pose.y_m + dy.ravel()
                # Rotating first makes a translation a shift of the rotated points.
                ru, rv = c * px0 + s * py0, -s * px0 + c * py0
                tu, tv = c * tx + s * ty, -s * tx + c * ty
                d = model.sdf_xyz(ru[None, :] - tu[:, None].astype(np.float32),
                                  rv[None, :] - tv[:, None].astype(np.float32), pz[None, :])
                scores = np.clip(1.0 - (d / b) ** 2, 0.0, None).sum(axis=1) - (d < -b).sum(axis=1)
                k = int(np.argmax(scores))
                if scores[k] > best[0]:
                    best = (scores[k], FloorPose(float(tx[k]), float(ty[k]), yaw))
            pose = best[1]
        return pose


@dataclass
class _ModelCloud:
    cloud: o3d.geometry.PointCloud  # the model's surface with normals, model frame
    down: o3d.geometry.PointCloud | None = None
    features: object = None
    extra: dict = field(default_factory=dict)


class _Registration:
    """What ICP and global registration share: model clouds and the ICP refinement to a floor pose."""
    spacing_m = 0.015

    def __init__(self):
        self._clouds: dict[int, _ModelCloud] = {}

    def model_cloud(self, model: StationModel) -> _ModelCloud:
        key = id(model)
        if key not in self._clouds:
            points, normals = model.surface(self.spacing_m)
            cloud = to_cloud(points)
            cloud.normals = o3d.utility.Vector3dVector(normals)
            self._clouds[key] = _ModelCloud(cloud, extra={"model": model})
        return self._clouds[key]

    def refine(self, model: StationModel, source: o3d.geometry.PointCloud, pose: FloorPose, band: float) -> tuple[FloorPose, float]:
        """Point-to-plane ICP of the cluster (source) onto the model at pose, tightening; (floor pose, fitness)."""
        target = self.model_cloud(model).cloud
        model_to_cloud = pose.matrix()
        for distance in (4 * band, 2 * band, band):
            # source -> model frame: inverse(model_to_cloud); ICP finds the correction.
            result = reg.registration_icp(source, target, distance, np.linalg.inv(model_to_cloud),
                                          reg.TransformationEstimationPointToPlane(),
                                          reg.ICPConvergenceCriteria(max_iteration=15))
            model_to_cloud = FloorPose.from_matrix(np.linalg.inv(result.transformation)).matrix()
        pose = FloorPose.from_matrix(model_to_cloud)
        fitness = reg.evaluate_registration(source, target, band, np.linalg.inv(model_to_cloud)).fitness
        return pose, fitness


class Icp(_Registration):
    name = "ICP"

    def identify(self, points: np.ndarray, models: dict[str, StationModel], viewpoint=(0, 0, 0),
                 rays: ray_check.Rays | None = None) -> Identification | None:
        distance = _range(points, viewpoint)
        band = band_m(distance)
        source, tree = to_cloud(points), cKDTree(points)
        print_ = footprint(points)
        results = []
        for model in models.values():
            if not plausible(model, print_):
                continue
            for start in coarse_poses(model, points, print_):
                pose, fitness = self.refine(model, source, start, band)
                score = fitness * coverage(model, pose, tree, viewpoint, coverage_radius_m(band, distance))
                results.append((Identification(model.name, pose, score, self.name), model))
        return _finish(results, points, rays, self.name)


class GlobalRegistration(_Registration):
    name = "FPFH+RANSAC+ICP"
    voxel_m = 0.03

    def __init__(self, seed: int = 0):
        super().__init__()
        self.seed = seed

    def _features(self, cloud: o3d.geometry.PointCloud):
        return reg.compute_fpfh_feature(cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * self.voxel_m, max_nn=100))

    def identify(self, points: np.ndarray, models: dict[str, StationModel], viewpoint=(0, 0, 0),
                 rays: ray_check.Rays | None = None) -> Identification | None:
        distance = _range(points, viewpoint)
        band = band_m(distance)
        source, tree = to_cloud(points), cKDTree(points)
        down = source.voxel_down_sample(self.voxel_m)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * self.voxel_m, max_nn=30))
        down.orient_normals_towards_camera_location(np.asarray(viewpoint, float))
        features = self._features(down)
        print_ = footprint(points)
        results = []
        for model in models.values():
            if not plausible(model, print_):
                continue
            entry = self.model_cloud(model)
            if entry.down is None:
                entry.down = entry.cloud.voxel_down_sample(self.voxel_m)
                entry.features = self._features(entry.down)
            o3d.utility.random.seed(self.seed)
            result = reg.registration_ransac_based_on_feature_matching(
                entry.down, down, entry.features, features, True, 2 * self.voxel_m,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(2 * self.voxel_m)],
                reg.RANSACConvergenceCriteria(20000, 0.999))
            pose, fitness = self.refine(model, source, FloorPose.from_matrix(result.transformation), band)
            score = fitness * coverage(model, pose, tree, viewpoint, coverage_radius_m(band, distance))
            results.append((Identification(model.name, pose, score, self.name), model))
        return _finish(results, points, rays, self.name)


def _finish(results, points, rays, method: str) -> Identification | None:
    """Without rays, the method's own choice (decide); with them, its fits, best first, checked on the rays."""
    if rays is None:
        return decide(results, points)
    return verify([(m, r.pose) for r, m in sorted(results, key=lambda t: -t[0].confidence)], rays, method)


METHODS = {"counts": PointCounts, "icp": Icp, "fpfh": GlobalRegistration}
