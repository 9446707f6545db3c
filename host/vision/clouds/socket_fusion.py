"""The charging socket's slot holes and the plug's pins at close range, from several ToF views taken
by moving the arm (issue 15's close-range part).

1. Each view's valid pixels go to the arm's base frame through the camera's pose there: the TCP pose
   the arm reports (UR pose vector x y z rx ry rz, metres and a rotation vector) times the hand-eye
   mount (the ToF camera in the flange frame, cells' [tof_camera] mount or a calibration's).
2. Accumulation: the points of all views inside a box around the connector's nominal pose (the
   station's pose and the cell file's socket/holder place), voxel-averaged with Open3D (1 mm).
3. The face plane by RANSAC (Open3D segment_plane) among points near the nominal face height, refined
   by least squares on ever tighter inliers.
4. Socket: slots are where the face has no points (a slot returns its bottom 20 mm below, or
   nothing). On a 0.5 mm raster of the face points in the plane, cells farther than EMPTY_RADIUS_M
   from every face point are empty (+1, face -1, outside the face's outline 0); the connector's slot
   template is matched over x, y (within SEARCH_M of the nominal) and yaw (OpenCV matchTemplate at each
   yaw), then each slot's centre is the centroid of its empty cells.
   Plug: pins are the points pin_length_m above the face; each pin's centre is the robust centroid of
   its tip's points, found the same way (the pin template on a raster of tip points).
5. The connector's pose: the layout (cells' ConnectorSpec offsets) fitted rigidly (2D Kabsch in the
   plane) to the centres found; the positions returned are the fitted layout's (a rigid connector),
   with the per-hole centres kept for inspection.

All in SI units; frames are 4x4 matrices in the arm's base frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
from scipy import ndimage

from floorloop.cells.workpiece_specs import ConnectorSpec
from floorloop.host.geometry import kabsch_2d, pose_matrix
from floorloop.protocol.depth_frames import DepthFrame, points

VOXEL_M = 0.001
RASTER_M = 0.0005
ROI_HALF_M = 0.05  # around the nominal centre: the station's pose error after its detection is ~1 cm
PLANE_BAND_M = 0.004  # the face's search band around its nominal height
RANSAC_ITERATIONS = 1000
PLANE_DISTANCE_M = 0.003  # RANSAC inlier distance (the ToF's noise at 0.5 m is ~1.5 mm)
FACE_BAND_M = 0.005  # face evidence: within this of the plane (~2.5 sigma of the noise at high ambient)
EMPTY_RADIUS_M = 0.0012  # a raster cell this far from every face point is a hole (the fused points' spacing)
TIP_BAND_M = 0.002
YAW_SEARCH_RAD = math.radians(4.0)
SEARCH_M = 0.015  # the connector's centre within this of the nominal (3 sigma of the station's detection)
YAW_STEP_RAD = math.radians(0.5)
MIN_POINTS = 50
MIN_AREA_SHARE = 0.25  # of a slot's (pin's) square: the evidence a slot (pin) needs


class FusionError(ValueError):
    """The views do not show the connector (too few points, no face plane, no slots/pins)."""


@dataclass(frozen=True)
class ConnectorFit:
    positions: np.ndarray  # (pins, 3) base frame: slot centres in the mouth plane, or pin tip centres
    pose: np.ndarray  # 4x4: the connector frame (x along the row, z out of the face) in the base frame
    centres: np.ndarray  # (pins, 3) the per-hole / per-pin centres before the rigid fit
    points: int  # fused points used


def tcp_matrix(pose: np.ndarray | list[float]) -> np.ndarray:
    """A UR pose vector (x, y, z, rx, ry, rz) as the 4x4 of the flange (TCP) in the base frame."""
    try:
        pose = np.asarray(pose, float)
    except (TypeError, ValueError):
        raise FusionError(f"a TCP pose is 6 numbers (x y z rx ry rz), not {pose!r}") from None
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise FusionError(f"a TCP pose is 6 finite numbers (x y z rx ry rz), not {pose!r}")
    return pose_matrix(pose)


def view_points(frame: DepthFrame, tcp_pose, camera_in_flange: np.ndarray) -> np.ndarray:
    """A ToF frame's valid points in the arm's base frame."""
    cloud, valid = points(frame)
    camera_to_base = tcp_matrix(tcp_pose) @ camera_in_flange
    p = cloud[valid].astype(np.float64)
    return p @ camera_to_base[:3, :3].T + camera_to_base[:3, 3]


def fuse(clouds: list[np.ndarray], nominal: np.ndarray, half_m: float = ROI_HALF_M, voxel_m: float = VOXEL_M) -> np.ndarray:
    """The views' points within half_m of the nominal frame's origin (in its x, y, and +-half_m in z),
    accumulated and voxel-averaged; returned in the nominal frame."""
    to_nominal = np.linalg.inv(nominal)
    kept = []
    for cloud in clouds:
        p = np.asarray(cloud, float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        local = p @ to_nominal[:3, :3].T + to_nominal[:3, 3]
        kept.append(local[np.all(np.abs(local) <= half_m, axis=1)])
    local = np.concatenate(kept) if kept else np.zeros((0, 3))
    if len(local) < MIN_POINTS:
        raise FusionError(f"only {len(local)} points within {half_m * 1000:.0f} mm of the connector's nominal pose")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(local))
    return np.asarray(cloud.voxel_down_sample(voxel_m).points)


def fit_socket(clouds: list[np.ndarray], connector: ConnectorSpec, nominal: np.ndarray) -> ConnectorFit:
    """Slot holes from the views' base-frame clouds; nominal: the socket's mouth frame expected (base)."""
    local = fuse(clouds, nominal)
    plane, inliers = _face(local, 0.0)
    heights = local @ plane[:3, 2] - plane[:3, 2] @ plane[:3, 3]
    face = local[np.abs(heights) < FACE_BAND_M]  # the slots' bottoms are 20 mm down, the station's top 10 mm
    half = connector.slot_width_m / 2
    return _fit(local, plane, face, connector, nominal, half, empty=True, height=0.0, outline_points=inliers)


def fit_plug(clouds: list[np.ndarray], connector: ConnectorSpec, nominal: np.ndarray) -> ConnectorFit:
    """Pin tips from the views' base-frame clouds; nominal: the plug's face frame expected (base)."""
    local = fuse(clouds, nominal)
    plane, _ = _face(local, 0.0)
    heights = local @ plane[:3, 2] - plane[:3, 2] @ plane[:3, 3]
    tips = local[np.abs(heights - connector.pin_length_m) < TIP_BAND_M]
    if len(tips) < 3 * connector.pins:
        raise FusionError(f"only {len(tips)} points at the pins' tips")
    height = float(np.median(heights[np.abs(heights - connector.pin_length_m) < TIP_BAND_M]))
    return _fit(local, plane, tips, connector, nominal, connector.pin_width_m / 2, empty=False, height=height)


def _face(local: np.ndarray, z_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The face plane near z_m of the nominal frame, as a frame (origin under the nominal's, z its normal
    towards +z) in the nominal frame, and its inlier points."""
    band = local[np.abs(local[:, 2] - z_m) < PLANE_BAND_M]
    if len(band) < MIN_POINTS:
        raise FusionError(f"no face plane: {len(band)} points near the face's height")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(band))
    o3d.utility.random.seed(0)  # the same fit for the same points
    (a, b, c, d), _ = cloud.segment_plane(PLANE_DISTANCE_M, 3, RANSAC_ITERATIONS)
    normal = np.array([a, b, c])
    normal, d = normal / np.linalg.norm(normal), d / np.linalg.norm(normal)
    for shrink in (1.0, 0.7, 0.5):  # least squares on the inliers (RANSAC's three points leave a tilt of a
        # degree), ever tighter: the housing's sides seen obliquely reach into the band and tilt it
        inliers = np.abs(band @ normal + d) < PLANE_DISTANCE_M * shrink
        if inliers.sum() < MIN_POINTS:
            raise FusionError(f"no face plane: {int(inliers.sum())} points on it")
        centroid = band[inliers].mean(axis=0)
        normal = np.linalg.svd(band[inliers] - centroid, full_matrices=False)[2][2]
        d = -float(normal @ centroid)
    if normal[2] < 0:
        normal, d = -normal, -d
    inliers = np.abs(band @ normal + d) < PLANE_DISTANCE_M
    x = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    x /= np.linalg.norm(x)
    frame = np.eye(4)
    frame[:3, :3] = np.column_stack([x, np.cross(normal, x), normal])
    frame[:3, 3] = -d * normal  # the plane's point nearest the nominal origin
    return frame, band[inliers]


def _fit(local, plane, evidence, connector: ConnectorSpec, nominal, half_m, empty: bool, height: float,
         outline_points: np.ndarray | None = None) -> ConnectorFit:
    to_plane = np.linalg.inv(plane)
    xy = (evidence @ to_plane[:3, :3].T + to_plane[:3, 3])[:, :2]
    offsets = np.array(connector.offsets_m())
    reach = ROI_HALF_M
    size = int(round(2 * reach / RASTER_M))
    cells = np.floor((xy + reach) / RASTER_M).astype(int)
    cells = cells[np.all((cells >= 0) & (cells < size), axis=1)]
    occupied = np.zeros((size, size), bool)
    occupied[cells[:, 1], cells[:, 0]] = True  # rows along y
    distance = ndimage.distance_transform_edt(~occupied) * RASTER_M
    near = distance <= EMPTY_RADIUS_M  # face (or tip) material, its sample gaps closed
    signal = (~near if empty else near).astype(np.float32)
    looks = half_m
    if empty:  # within the face's outline: empty +1, face -1 (a slot shifted onto the face loses); outside 0
        outline = _outline(outline_points @ to_plane[:3, :3].T + to_plane[:3, 3], reach, size)
        signal = np.where(near, -1.0, 1.0).astype(np.float32) * outline
        looks = half_m - EMPTY_RADIUS_M  # a slot looks smaller by the face points' reach
    best = None
    for yaw in np.arange(-YAW_SEARCH_RAD, YAW_SEARCH_RAD + 1e-9, YAW_STEP_RAD):
        template = _template(offsets, looks, yaw)
        score = cv2.matchTemplate(signal, template, cv2.TM_CCORR)
        centres = (np.arange(score.shape[0]) + template.shape[0] / 2) * RASTER_M - reach
        outside = np.abs(centres) > SEARCH_M  # the prior: the nominal pose's error
        score[outside, :] = -np.inf
        score[:, outside] = -np.inf
        _, value, _, at = cv2.minMaxLoc(score)
        if best is None or value > best[0]:
            best = (value, yaw, at, template.shape)
    if best is None or best[0] <= 0:
        raise FusionError("no slots" if empty else "no pins")
    _, yaw, (col, row), (th, tw) = best
    centre = (np.array([col + tw / 2, row + th / 2])) * RASTER_M - reach
    c, s = math.cos(yaw), math.sin(yaw)
    coarse = centre + np.outer(offsets, [c, s])
    found = []
    for guess in coarse:  # each hole's / pin's centroid of its signal cells near the coarse guess
        lo = np.floor((guess - half_m - 0.002 + reach) / RASTER_M).astype(int)
        hi = np.ceil((guess + half_m + 0.002 + reach) / RASTER_M).astype(int)
        lo, hi = np.clip(lo, 0, size), np.clip(hi, 0, size)
        window = signal[lo[1]:hi[1], lo[0]:hi[0]] > 0
        labels, _ = ndimage.label(window)
        mid = labels[tuple(np.clip(((guess + reach) / RASTER_M).astype(int) - lo, 0, np.array(window.shape)[::-1] - 1)[::-1])]
        region = labels == mid if mid else window
        rows, cols = np.nonzero(region)
        if len(rows) * RASTER_M ** 2 < MIN_AREA_SHARE * (2 * half_m) ** 2:  # a gap between samples is no slot
            raise FusionError(f"no slots: too little empty face at slot {len(found) + 1}" if empty else
                              f"no pins: too few tip points at pin {len(found) + 1}")
        found.append([(cols.mean() + lo[0] + 0.5) * RASTER_M - reach, (rows.mean() + lo[1] + 0.5) * RASTER_M - reach])
    found = np.array(found)
    rotation, shift = kabsch_2d(np.column_stack([offsets, np.zeros_like(offsets)]), found)
    fitted = np.column_stack([offsets, np.zeros_like(offsets)]) @ rotation.T + shift
    in_plane = np.eye(4)
    in_plane[:2, :2] = rotation
    in_plane[:2, 3] = shift
    in_plane[2, 3] = height
    to_base = nominal @ plane

    def lift(p2):
        return np.column_stack([p2, np.full(len(p2), height), np.ones(len(p2))]) @ to_base.T

    return ConnectorFit(lift(fitted)[:, :3], to_base @ in_plane, lift(found)[:, :3], len(local))


def _outline(points_in_plane: np.ndarray, reach: float, size: int) -> np.ndarray:
    """The face's outline on the raster: the largest connected patch of the plane's inliers, its holes
    (the slots) filled, its hull taken (a slot at the face's edge may leave a gap in its rim)."""
    cells = np.floor((points_in_plane[:, :2] + reach) / RASTER_M).astype(int)
    cells = cells[np.all((cells >= 0) & (cells < size), axis=1)]
    occupied = np.zeros((size, size), bool)
    occupied[cells[:, 1], cells[:, 0]] = True
    near = ndimage.distance_transform_edt(~occupied) * RASTER_M <= 2 * EMPTY_RADIUS_M
    labels, count = ndimage.label(near)
    if not count:
        return near.astype(np.float32)
    largest = labels == 1 + int(np.argmax(ndimage.sum(near, labels, range(1, count + 1))))
    rows, cols = np.nonzero(largest)
    hull = cv2.convexHull(np.column_stack([cols, rows]).astype(np.int32).reshape(-1, 1, 2))
    outline = np.zeros((size, size), np.uint8)
    cv2.fillPoly(outline, [hull], 1)
    return cv2.erode(outline, np.ones((3, 3), np.uint8)).astype(np.float32)


def _template(offsets: np.ndarray, half_m: float, yaw: float) -> np.ndarray:
    """The slots' (pins') squares as a raster, the row along yaw."""
    extent = float(np.abs(offsets).max()) + 2 * half_m
    n = int(math.ceil(2 * extent / RASTER_M)) | 1
    grid = (np.arange(n) - n // 2) * RASTER_M
    gx, gy = np.meshgrid(grid, grid)
    c, s = math.cos(yaw), math.sin(yaw)
    along, across = gx * c + gy * s, -gx * s + gy * c
    inside = np.zeros_like(gx, bool)
    for x in offsets:
        inside |= (np.abs(along - x) <= half_m) & (np.abs(across) <= half_m)
    return (inside - inside.mean()).astype(np.float32)  # zero mean: rewards the squares, punishes around them
