"""The overhead renderer's raster work (renderer.py): convex polygons and warped images on a
supersampled canvas, and the grouping of robots' windows (anything with .lo and .hi pixel corners)
so that each group is drawn at once over the static scene."""
from __future__ import annotations

import math

import cv2
import numpy as np


def fill_convex(canvas: np.ndarray, polygon: np.ndarray, grey: float, shift: int = 8) -> None:
    """A convex polygon, vertices to 1/2^shift pixel. OpenCV fills every pixel whose centre is within
    half a pixel of the outline, so the outline goes in by half a pixel first."""
    vertices = np.rint(_inset(polygon.reshape(-1, 2), 0.5) * (1 << shift)).astype(np.int32)
    cv2.fillConvexPoly(canvas, vertices, grey, lineType=cv2.LINE_8, shift=shift)


def _inset(polygon: np.ndarray, distance: float) -> np.ndarray:
    """A convex polygon with every edge moved inwards by distance (in plain floats: a hull has at
    most a few vertices, where numpy's per-call cost is most of the time)."""
    points = polygon.tolist()
    count = len(points)
    normals, area2 = [], 0.0
    for (x0, y0), (x1, y1) in zip(points, points[1:] + points[:1]):
        ex, ey = x1 - x0, y1 - y0
        length = math.sqrt(ex * ex + ey * ey)
        normals.append((-ey / length, ex / length) if length > 0 else (0.0, 0.0))
        area2 += x0 * y1 - x1 * y0
    sign = (area2 > 0) - (area2 < 0)  # now pointing inwards
    inset = []
    for k in range(count):
        (nx, ny), (px, py) = normals[k], normals[k - 1]
        nx, ny, px, py = nx * sign, ny * sign, px * sign, py * sign
        scale = distance / (1 + (nx * px + ny * py))
        inset.append((points[k][0] + (nx + px) * scale, points[k][1] + (ny + py) * scale))
    return np.array(inset)


def warp_image(canvas: np.ndarray, image: np.ndarray, image_corners: np.ndarray, canvas_corners: np.ndarray) -> None:
    """Paint image onto canvas by the homography taking image_corners to canvas_corners. With
    BORDER_TRANSPARENT, OpenCV fades the image's edge into the canvas over one source pixel, which
    puts it, on average, where it belongs (half a pixel outside the outermost pixel centres). Only the
    bounding box of the image's outline is visited (cheaper)."""
    H = cv2.getPerspectiveTransform(image_corners, canvas_corners.astype(np.float32))
    rows, cols = image.shape
    outline = H @ np.array([[-1, cols, cols, -1], [-1, -1, rows, rows], [1, 1, 1, 1]], dtype=float)
    xs, ys = (outline[:2] / outline[2]).tolist()
    x0, y0 = max(math.floor(min(xs)), 0), max(math.floor(min(ys)), 0)
    x1, y1 = min(math.ceil(max(xs)) + 1, canvas.shape[1]), min(math.ceil(max(ys)) + 1, canvas.shape[0])
    if x1 <= x0 or y1 <= y0:
        return
    shifted = H - np.outer([x0, y0, 0.0], H[2])  # the canvas window's origin at (x0, y0)
    cv2.warpPerspective(image, shifted, (x1 - x0, y1 - y0), dst=canvas[y0:y1, x0:x1], flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_TRANSPARENT)


def overlap(a: np.ndarray, b: np.ndarray) -> bool:
    area, _ = cv2.intersectConvexConvex(a.reshape(-1, 1, 2).astype(np.float32), b.reshape(-1, 1, 2).astype(np.float32))
    return area > 0


def overlapping_groups(placements: list) -> list[list]:
    """Placements whose windows overlap, directly or through the union window of others: each group is
    drawn at once over the static scene, so no group may reach into another's window."""
    groups = [([p], (p.lo, p.hi)) for p in placements]  # each with its window
    merged = True
    while merged:
        merged = False
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                if _windows_overlap(groups[a][1], groups[b][1]):
                    members, window = groups.pop(b)
                    groups[a] = (groups[a][0] + members, _union(groups[a][1], window))
                    merged = True
                    break
            if merged:
                break
    return [members for members, _ in groups]


def window_of(group: list) -> tuple[tuple[int, int], tuple[int, int]]:
    return ((min(p.lo[0] for p in group), min(p.lo[1] for p in group)),
            (max(p.hi[0] for p in group), max(p.hi[1] for p in group)))


def _union(a: tuple[tuple[int, int], tuple[int, int]], b: tuple[tuple[int, int], tuple[int, int]]):
    return (min(a[0][0], b[0][0]), min(a[0][1], b[0][1])), (max(a[1][0], b[1][0]), max(a[1][1], b[1][1]))


def _windows_overlap(a: tuple[tuple[int, int], tuple[int, int]], b: tuple[tuple[int, int], tuple[int, int]]) -> bool:
    return a[0][0] < b[1][0] and b[0][0] < a[1][0] and a[0][1] < b[1][1] and b[0][1] < a[1][1]
