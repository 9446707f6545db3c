"""Station models for the point-cloud detectors, built from the cell file's geometry (the
[[station_body]] entries of cells/sensor_specs.py): no hand-made point lists, so a new station type is a
cell-file entry, not code.

A model's frame: origin at the centre of the body's footprint on the floor, x along its length, y along
its depth, z up (the station frame of sensor_specs.py lowered to the floor). The model is the union of
axis-aligned boxes in that frame: the body and each feature (a feature's z_m is in the station frame, on
the top surface). What a detector uses of it:
- sdf(points): the signed distance of model-frame points to the union's surface (negative inside);
- surface(spacing_m): points and outward normals sampled on the faces a camera can see (bottoms and
  faces buried in another box left out);
- box: the oriented bounding box (size, height) the 3D IoU is scored on.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from floorloop.cells.description import CellDescription


class UnknownClass(KeyError):
    """A class name the cell does not describe."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class Box:
    centre: tuple[float, float, float]  # model frame
    size: tuple[float, float, float]  # x, y, z extents
    grey: float = 0.5  # albedo (the cell file's grey): how bright a ToF return it gives (rays.py)


@dataclass(frozen=True, eq=False)
class StationModel:
    name: str  # the cell's [[station]] name
    boxes: tuple[Box, ...]  # boxes[0] is the body
    symmetric: bool  # the geometry looks the same turned by pi about z (features too small or symmetric)

    @property
    def size(self) -> tuple[float, float, float]:
        """The bounding box of all boxes: length, depth, height."""
        lo, hi = self.bounds
        return tuple(float(v) for v in hi - lo)

    @cached_property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        centres, sizes = np.array([b.centre for b in self.boxes]), np.array([b.size for b in self.boxes])
        return (centres - sizes / 2).min(axis=0), (centres + sizes / 2).max(axis=0)

    @property
    def height_m(self) -> float:
        return float(self.bounds[1][2])

    @cached_property
    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.array([b.centre for b in self.boxes], np.float32),
                np.array([b.size for b in self.boxes], np.float32) / 2)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of (..., 3) model-frame points to the union of boxes (min over boxes)."""
        return self.sdf_xyz(points[..., 0], points[..., 1], points[..., 2])

    def sdf_xyz(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """sdf with the coordinates apart (no (..., 3) reductions: the detectors' inner loop)."""
        centres, halves = self._arrays
        best = None
        for (cx, cy, cz), (hx, hy, hz) in zip(centres, halves):
            qx, qy, qz = np.abs(x - cx) - hx, np.abs(y - cy) - hy, np.abs(z - cz) - hz
            ox, oy, oz = np.maximum(qx, 0), np.maximum(qy, 0), np.maximum(qz, 0)
            d = np.sqrt(ox * ox + oy * oy + oz * oz) + np.minimum(np.maximum(np.maximum(qx, qy), qz), 0)
            best = d if best is None else np.minimum(best, d)
        return best

    def surface(self, spacing_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """(points, normals), (N, 3) each: a grid on every visible face of every box."""
        points, normals = [], []
        for box in self.boxes:
            c, h = np.array(box.centre), np.array(box.size) / 2
            for axis in range(3):
                for sign in (-1.0, 1.0):
                    if axis == 2 and sign < 0:
                        continue  # bottoms stand on the floor or on the body
                    u, v = [a for a in range(3) if a != axis]
                    nu, nv = (max(2, int(np.ceil(2 * h[a] / spacing_m)) + 1) for a in (u, v))
                    gu, gv = np.meshgrid(np.linspace(-h[u], h[u], nu), np.linspace(-h[v], h[v], nv))
                    face = np.zeros((gu.size, 3))
                    face[:, u], face[:, v], face[:, axis] = gu.ravel(), gv.ravel(), sign * h[axis]
                    normal = np.zeros(3)
                    normal[axis] = sign
                    points.append(face + c)
                    normals.append(np.tile(normal, (len(face), 1)))
        points, normals = np.vstack(points), np.vstack(normals)
        # Faces (or parts) inside another box, or under it, are never seen.
        keep = self.sdf((points + normals * 1e-3).astype(np.float32)) > 0
        return points[keep], normals[keep]


def station_models(cell: CellDescription, names=None) -> dict[str, StationModel]:
    """The models of the cell's stations (all with a [[station_body]], or the named ones); a name the cell
    does not have raises UnknownClass naming it and the cell's stations."""
    bodies = {body.station: body for body in cell.station_bodies}
    if names is None:
        names = list(bodies)
    unknown = [n for n in names if n not in bodies]
    if unknown:
        raise UnknownClass(f"cell {cell.name!r} has no station body {unknown[0]!r} "
                           f"(its stations: {', '.join(bodies) or 'none'})")
    return {name: model_from_body(bodies[name]) for name in names}


def model_from_body(body) -> StationModel:
    """A StationModel from a sensor_specs.StationBody."""
    boxes = [Box((0.0, 0.0, body.height_m / 2), (body.length_m, body.depth_m, body.height_m), body.grey)]
    for f in body.features:
        # Sunk FEATURE_ROOT_M into the body below it, so the union's distance is negative (inside) where a
        # feature stands on the top, not 0 as for two boxes that only touch.
        bottom = body.height_m + f.z_m - f.height_m / 2
        root = FEATURE_ROOT_M if abs(bottom - body.height_m) < 1e-3 else 0.0
        boxes.append(Box((f.x_m, f.y_m, body.height_m + f.z_m - root / 2), (f.length_m, f.depth_m, f.height_m + root),
                         f.grey))
    return StationModel(body.station, tuple(boxes), _symmetric(boxes))


FEATURE_ROOT_M = 0.03
SYMMETRY_TOLERANCE_M = 0.04  # features smaller than a ToF pixel at working range do not break the symmetry


def _symmetric(boxes: list[Box]) -> bool:
    """Whether the union turned by pi about z covers itself up to features the ToF cannot resolve."""
    for box in boxes[1:]:
        if min(box.size[0], box.size[1]) <= SYMMETRY_TOLERANCE_M or box.size[2] - FEATURE_ROOT_M < 0.01:
            continue
        turned = (-box.centre[0], -box.centre[1], box.centre[2])
        if not any(np.allclose(turned, other.centre, atol=SYMMETRY_TOLERANCE_M)
                   and np.allclose(box.size, other.size, atol=SYMMETRY_TOLERANCE_M) for other in boxes[1:]):
            return False
    return True
