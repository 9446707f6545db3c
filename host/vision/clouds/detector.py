"""The host's 3D detector on ToF point clouds: the one entry point the workflows call.

    models = station_models(cell)                       # from the cell file (models.py)
    detections = detect(points, models, viewpoint=(x, y, z))

points: (N, 3) or (H, W, 3) metres in a floor-aligned frame (z up, floor at z ~ 0: the MiR base frame,
with the camera's pose from the arm and the hand-eye calibration); viewpoint: the camera's position in it.
Returns one Detection per cluster it recognises: a station (label = the cell's station name, its floor
pose x, y, yaw of the footprint's centre, as [[station_body]] gives it), or a "human" (an upright
cluster of a person's size that no station explains). Nothing found is an empty list; a cloud that
cannot be used (wrong shape, millimetres) raises preprocess.CloudError naming why.

Detector(method=...) picks the identification method (methods.py; the default is point counts: make
bench measures it against the camera's 24 clouds/s on one core). Every method's fits are checked on the
camera's rays (rays.py; an organised (H, W, 3) cloud also gives its pixels without a return). Humans
are tracked over frames by humans.HumanTracker.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from floorloop.host.vision.clouds.hypotheses import FloorPose, footprint
from floorloop.host.vision.clouds.methods import METHODS
from floorloop.host.vision.clouds.models import StationModel
from floorloop.host.vision.clouds.preprocess import PipelineSettings, prepare_with_valid, valid_mask
from floorloop.host.vision.clouds.rays import RayCloud, pixel_directions

HUMAN_HEIGHT_M = (1.2, 2.1)  # the top of an upright person's cluster
HUMAN_MAX_WIDTH_M = 0.9
MIN_CLUSTER_POINTS = 40  # after down-sampling: a charger's front at 5 m has about 150
ABSORB_M = 0.1  # cluster points this near a found station belong to it
MIN_STATION_CONFIDENCE = 0.5  # chosen on the training set (tools/cloud_eval.py), never the held-out one


@dataclass(frozen=True)
class Detection:
    label: str  # a station's name, or "human"
    pose: FloorPose  # stations: the footprint's centre and yaw; humans: the cluster's centre, yaw 0
    size: tuple[float, float, float]  # the box: length, depth, height (m)
    confidence: float
    points: int  # cluster points (after down-sampling)
    method: str
    symmetric: bool = False  # the station looks the same turned by pi: yaw is known modulo pi

    @property
    def kind(self) -> str:
        return "human" if self.label == "human" else "station"


class Detector:
    def __init__(self, models: dict[str, StationModel], method: str = "counts",
                 settings: PipelineSettings = PipelineSettings(), min_confidence: float = MIN_STATION_CONFIDENCE):
        if method not in METHODS:
            raise ValueError(f"method is one of {', '.join(METHODS)}, not {method!r}")
        self.models, self.settings, self.min_confidence = models, settings, min_confidence
        self.method = METHODS[method]()

    def detect(self, points, viewpoint=(0.0, 0.0, 0.0)) -> list[Detection]:
        valid, _, groups, walls = prepare_with_valid(points, self.settings, viewpoint)
        rays = RayCloud(valid, viewpoint, _dark(points, viewpoint), self.settings.min_amplitude) if groups else None
        found = []
        for cluster in groups:  # biggest first
            # Fragments of a station found already (a sparse top, the far side past a gap) are that station.
            for station in (d for d in found if d.kind == "station"):
                model = self.models[station.label]
                cluster = cluster[model.sdf(station.pose.to_model(cluster)) > ABSORB_M]
            if len(cluster) < MIN_CLUSTER_POINTS:
                continue
            detection = self._station(cluster, viewpoint, rays) or (
                None if _on_wall(cluster, walls, 2 * self.settings.wall_distance_m) else _human(cluster, viewpoint, rays))
            if detection is not None:
                found.append(detection)
        return found

    def _station(self, cluster: np.ndarray, viewpoint, rays: RayCloud) -> Detection | None:
        if not self.models:
            return None
        top = max(m.height_m for m in self.models.values()) + 0.15
        result = self.method.identify(cluster, self.models, viewpoint,
                                      rays=rays.around(cluster, top, self.settings.voxel_m))
        if result is None or result.confidence < self.min_confidence:
            return None
        model = self.models[result.label]
        return Detection(result.label, result.pose, model.size, result.confidence, len(cluster), result.method,
                         model.symmetric)


def _dark(points, viewpoint) -> np.ndarray | None:
    """The directions of an organised cloud's pixels without a return (None for an unorganised cloud)."""
    if np.ndim(points) != 3:
        return None
    points = np.asarray(points, np.float64)
    directions = pixel_directions(points, viewpoint)
    return None if directions is None else directions[~valid_mask(points)]


HUMAN_HALF_DEPTH_M = 0.12  # a person's centre is this far behind the surface the camera sees


def _human(cluster: np.ndarray, viewpoint, rays: RayCloud | None = None) -> Detection | None:
    print_ = footprint(cluster)
    if not HUMAN_HEIGHT_M[0] <= print_.top_m <= HUMAN_HEIGHT_M[1] or max(print_.axes) > HUMAN_MAX_WIDTH_M:
        return None
    bottom = float(np.percentile(cluster[:, 2], 5))
    if bottom > 0.5 and not (rays is not None and _hidden_below(cluster, bottom, rays)):
        return None  # floating, with nothing in front of its legs: not a person standing on the floor
    x, y = np.median(cluster[:, 0]), np.median(cluster[:, 1])
    away = np.array([x - viewpoint[0], y - viewpoint[1]])
    x, y = np.array([x, y]) + HUMAN_HALF_DEPTH_M * away / max(np.linalg.norm(away), 1e-6)
    return Detection("human", FloorPose(float(x), float(y), 0.0), (0.5, 0.5, print_.top_m), 1.0, len(cluster),
                     "height and width")


OCCLUDED_SHARE = 0.6


def _on_wall(cluster: np.ndarray, walls: list[np.ndarray], distance_m: float) -> bool:
    """Whether most of the cluster lies in a wall's plane: a piece of it the wall's RANSAC left (between the
    shadows of things in front), not a person (one pressed flat against the wall is missed)."""
    return any(np.mean(np.abs(cluster @ plane[:3] + plane[3]) < distance_m) > 0.5 for plane in walls)
HUMAN_DEPTH_M = 0.3


def _hidden_below(cluster: np.ndarray, bottom_m: float, rays: RayCloud) -> bool:
    """Whether the camera's valid rays between the cluster's bottom and the floor under it mostly end before
    or at the cluster (a station or a person in front hides the legs, or the legs return only a few sparse
    pixels: dark clothes at range) rather than past it, on the floor behind (a thing floating)."""
    centre = np.median(cluster, axis=0)
    offset = centre - rays.origin
    horizontal = float(np.hypot(offset[0], offset[1]))
    azimuth = math.atan2(offset[1], offset[0])
    spread = np.ptp(cluster[:, :2] @ np.array([-math.sin(azimuth), math.cos(azimuth)])) / 2 / max(horizontal, 0.1)
    low, high = (math.atan2(z - rays.origin[2], horizontal) for z in (0.0, bottom_m - 0.05))
    lit = slice(0, rays.valid)  # the rays with a return
    rel = (rays.azimuth[lit] - azimuth + math.pi) % (2 * math.pi) - math.pi
    below = (np.abs(rel) <= spread) & (rays.elevation[lit] >= low) & (rays.elevation[lit] <= high)
    if below.sum() < 5:
        return False
    points = rays.points[lit][below]
    reach = np.hypot(points[:, 0] - rays.origin[0], points[:, 1] - rays.origin[1])
    return float(np.mean(reach < horizontal + HUMAN_DEPTH_M)) >= OCCLUDED_SHARE


def detect(points, models: dict[str, StationModel], viewpoint=(0.0, 0.0, 0.0), method: str = "counts") -> list[Detection]:
    """One cloud through a new Detector (keep a Detector to reuse its model clouds across frames)."""
    return Detector(models, method).detect(points, viewpoint)
