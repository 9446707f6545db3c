"""From raw points to clusters: input checks, voxel down-sampling, RANSAC floor and wall removal
(Open3D), Euclidean clustering (connected cells of an occupancy grid, scipy). The cloud's frame is floor-aligned (z up, the floor near z = 0): the base
frame, or any frame the arm's pose and the hand-eye calibration put the camera's points in.

Bad input never crashes: check_points drops NaN/inf and invalid (0, 0, 0) pixels, returns an empty array
for a cloud with nothing valid, and raises CloudError naming the problem for a wrong shape or a cloud in
millimetres (found by its extent: a ToF camera sees at most a few metres).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy import ndimage


class CloudError(ValueError):
    """A cloud that cannot be used as given, and why."""


MAX_EXTENT_M = 60.0  # the camera ranges to 6 m: a cloud spanning more than this is not in metres


def check_points(points, viewpoint=None) -> np.ndarray:
    """(N, 3) float64 finite points (invalid ones dropped); CloudError for a wrong shape or wrong units.
    An organised (height, width, 3) cloud (a ToF image's pixels, invalid ones NaN or 0) also loses its
    flying pixels (flying_pixels), which an unorganised one can lose only to the outlier filter."""
    array = np.asarray(points)
    if array.size == 0:
        return np.zeros((0, 3))
    if array.dtype.kind not in "fiu":
        raise CloudError(f"a cloud is numbers, not {array.dtype}")
    if array.ndim == 3 and array.shape[-1] == 3:
        flying = flying_pixels(array, np.zeros(3) if viewpoint is None else np.asarray(viewpoint, float))
        return _units(array[_valid(array) & ~flying].astype(np.float64))
    array = array.astype(np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise CloudError(f"a cloud is (N, 3) xyz points, not an array of shape {array.shape}")
    return _units(array[_valid(array)])


def _units(array: np.ndarray) -> np.ndarray:
    extent = float(np.ptp(np.percentile(array[::max(1, len(array) // 2000)], [2, 98], axis=0), axis=0).max()) \
        if len(array) else 0.0
    if extent > MAX_EXTENT_M:
        raise CloudError(f"the cloud spans {extent:.0f} units: it looks like millimetres, not metres "
                         f"(a ToF cloud spans at most {MAX_EXTENT_M:.0f} m); divide it by 1000")
    return array


def valid_mask(points: np.ndarray) -> np.ndarray:
    """Mask of the points that are a return (finite, not the (0, 0, 0) of an invalid pixel)."""
    return _valid(points)


def _valid(points: np.ndarray) -> np.ndarray:
    """Finite and not the (0, 0, 0) of an invalid pixel (per component: reductions over an axis of 3 are slow)."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))


def flying_pixels(organised: np.ndarray, viewpoint: np.ndarray, min_neighbours: int = 2) -> np.ndarray:
    """Mask of pixels with fewer than min_neighbours of their 8 neighbours at about their own range: the
    ToF's mixtures of a near and a far surface across a depth edge (a real edge pixel has its surface's
    neighbours; a grazing floor still has its row neighbours)."""
    valid = _valid(organised)
    x, y, z = (organised[..., k].astype(np.float32) - np.float32(viewpoint[k]) for k in range(3))
    distance = np.sqrt(x * x + y * y + z * z)
    distance[~valid] = np.nan
    tolerance = np.maximum(0.02, 0.008 * distance ** 2)
    padded = np.pad(distance, 1, constant_values=np.nan)
    height, width = distance.shape
    close = np.zeros(distance.shape, np.int32)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            if dv or du:
                neighbour = padded[1 + dv:1 + dv + height, 1 + du:1 + du + width]
                with np.errstate(invalid="ignore"):
                    close += np.abs(neighbour - distance) < tolerance
    return valid & (close < min_neighbours)


@dataclass(frozen=True)
class PipelineSettings:
    voxel_m: float = 0.02
    floor_distance_m: float = 0.02  # points within this of the floor plane are floor
    floor_max_tilt_rad: float = 0.17  # a floor plane's normal is within this of +z
    floor_search_height_m: float = 0.25  # the floor is looked for among points below this
    wall_distance_m: float = 0.03
    wall_min_length_m: float = 1.8  # a vertical plane longer and taller than any station or person is a wall
    wall_min_height_m: float = 1.2
    max_walls: int = 2
    wall_min_run_m: float = 1.2  # a wall plane has a stretch this long without gaps (people side by side do not)
    min_amplitude: float = 0.03  # the camera's weakest return (cells/sensor_specs.py TofCameraSpec): pixels with
    # none where a hypothesis puts a bright surface speak against it (rays.py)
    cluster_eps_m: float = 0.08
    cluster_min_points: int = 12
    outlier_neighbours: int = 8  # statistical outlier removal (Open3D) after down-sampling
    outlier_std_ratio: float = 2.5


def to_cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def remove_floor(points: np.ndarray, settings: PipelineSettings, seed: int = 0) -> np.ndarray:
    """The points above the floor plane (RANSAC on the low points; the plane must be level)."""
    low = points[:, 2] < settings.floor_search_height_m
    if low.sum() < 50:
        return points[points[:, 2] > settings.floor_distance_m]
    o3d.utility.random.seed(seed)
    plane, _ = to_cloud(points[low]).segment_plane(settings.floor_distance_m, 3, 200)
    a, b, c, d = plane
    if c < 0:
        a, b, c, d = -a, -b, -c, -d
    if np.arccos(min(1.0, c / np.linalg.norm([a, b, c]))) > settings.floor_max_tilt_rad:
        return points[points[:, 2] > settings.floor_distance_m]  # no level plane: trust the frame's floor
    height = (points @ np.array([a, b, c]) + d) / np.linalg.norm([a, b, c])
    return points[height > settings.floor_distance_m]


def find_walls(points: np.ndarray, settings: PipelineSettings, seed: int = 0) -> tuple[np.ndarray, list[np.ndarray]]:
    """(the points off the walls, the walls' planes (a, b, c, d) with a unit normal): walls are the vertical
    planes longer and taller than anything the cell detects."""
    planes = []
    o3d.utility.random.seed(seed)
    for _ in range(settings.max_walls):
        if len(points) < 200:
            break
        plane, inliers = to_cloud(points).segment_plane(settings.wall_distance_m, 3, 100)
        normal = np.array(plane[:3]) / np.linalg.norm(plane[:3])
        on = points[inliers]
        if abs(normal[2]) > 0.1 or len(on) < 100:
            break
        along = np.cross(normal, [0.0, 0.0, 1.0])
        length = np.ptp(on @ along)
        if length < settings.wall_min_length_m or np.ptp(on[:, 2]) < settings.wall_min_height_m:
            break
        # A wall has a stretch without gaps wider than people: people side by side (boxes' faces in the
        # emulator) can be one plane as long as a wall, with gaps between them.
        if not _wide_runs(on @ along, settings.wall_min_run_m).any():
            break
        keep = np.ones(len(points), bool)
        keep[inliers] = False
        points = points[keep]
        planes.append(np.append(normal, plane[3] / np.linalg.norm(plane[:3])))
    return points, planes


def _wide_runs(along: np.ndarray, min_run_m: float, bin_m: float = 0.05, gap_bins: int = 3) -> np.ndarray:
    """Mask of the values in runs (no gap of gap_bins empty bins) at least min_run_m long."""
    bins = np.floor((along - along.min()) / bin_m).astype(np.int64)
    filled = np.zeros(bins.max() + 1, bool)
    filled[bins] = True
    # A run's label: how many gaps of gap_bins empty bins came before it.
    empty_run = np.convolve(~filled, np.ones(gap_bins, int), "same") >= gap_bins
    label = np.cumsum(np.diff(np.concatenate([[0], empty_run.astype(np.int8)])) == 1)
    lengths = np.zeros(label.max() + 1)
    for run in np.unique(label[filled]):
        members = np.flatnonzero(filled & (label == run))
        lengths[run] = (members[-1] - members[0] + 1) * bin_m
    return lengths[label[bins]] >= min_run_m


def clusters(points: np.ndarray, settings: PipelineSettings) -> list[np.ndarray]:
    """Euclidean clusters, biggest first: connected cells (26-neighbours) of an occupancy grid of
    cluster_eps_m / 2 cells (points up to about eps apart join; DBSCAN's result at a tenth of its cost)."""
    if len(points) < settings.cluster_min_points:
        return []
    cell = settings.cluster_eps_m / 2
    index = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    grid = np.zeros(index.max(axis=0) + 1, bool)
    grid[index[:, 0], index[:, 1], index[:, 2]] = True
    labels, count = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    point_labels = labels[index[:, 0], index[:, 1], index[:, 2]]
    order = np.argsort(point_labels, kind="stable")
    bounds = np.searchsorted(point_labels[order], np.arange(1, count + 2))
    groups = [points[order[bounds[k]:bounds[k + 1]]] for k in range(count)]
    return sorted((g for g in groups if len(g) >= settings.cluster_min_points), key=len, reverse=True)


def prepare(points, settings: PipelineSettings = PipelineSettings(), viewpoint=None) -> tuple[np.ndarray, list[np.ndarray]]:
    """(the down-sampled cloud without floor and walls, its clusters)."""
    return prepare_with_valid(points, settings, viewpoint)[1:3]


def prepare_with_valid(points, settings: PipelineSettings = PipelineSettings(), viewpoint=None):
    """(the valid points at full resolution, the down-sampled cloud without floor and walls, its clusters,
    the walls' planes)."""
    organised = np.ndim(points) == 3  # its flying pixels are gone already (check_points)
    points = check_points(points, viewpoint)
    if len(points) == 0:
        return points, points, [], []
    valid = points
    cloud = to_cloud(points).voxel_down_sample(settings.voxel_m)
    if not organised and len(cloud.points) > settings.outlier_neighbours:
        cloud, _ = cloud.remove_statistical_outlier(settings.outlier_neighbours, settings.outlier_std_ratio)
    down = np.asarray(cloud.points)
    objects, walls = find_walls(remove_floor(down, settings), settings)
    return valid, objects, clusters(objects, settings), walls
