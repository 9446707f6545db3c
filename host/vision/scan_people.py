"""People on the floor from a mobile base's 2D laser scans (protocol/laser_scans.py): the returns the
cell file's floor does not explain (the MiR map's walls and obstacles, the stations' bodies, the
machines and their conveyors, the boxes on the floor), grouped into clusters; a cluster of a person's
size is a sighting, and sightings over scans are tracks (clouds/humans.HumanTracker: position and
velocity) for the base's human-aware navigation and the arm's stop.

    floor = FloorMap.from_cell(cell)
    points, _ = scan_points_world(scans)          # the returns of a base's scans on the floor
    sightings = people_in_points(points, floor)   # [Sighting(x_m, y_m, extent_m, points)]

A thing the cell file does not know and that is no larger than MAX_PERSON_M across counts as a person:
a box of a person's size left in the aisle is avoided as one would be, which errs on the safe side.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from floorloop.cells.description import CellDescription
from floorloop.cells.laser_specs import machine_model
from floorloop.host.vision.scan_identification import machine_rectangles

MAPPED_WITHIN_M = 0.1  # a return this close to the cell file's geometry is that geometry (localisation error)
LINK_M = 0.15  # returns closer than this belong to one thing (a leg's width, the beam spacing at 5 m)
MIN_POINTS = 3
MIN_PERSON_M, MAX_PERSON_M = 0.05, 0.9  # across: one leg seen edge on, to a person's shoulders seen at a slant
ONE_PERSON_M = 0.5  # sightings whose centres are closer are one person (two legs, two sides)


@dataclass(frozen=True)
class Sighting:
    x_m: float  # the cluster's centre on the floor (the world frame)
    y_m: float
    extent_m: float  # its largest width
    points: int


@dataclass(frozen=True)
class FloorMap:
    """The cell file's floor as a level scanner sees it: the map's size and rectangles on it, each as
    (centre x, centre y, yaw, x_min, x_max, y_min, y_max) in its own frame."""
    width_m: float
    height_m: float
    rectangles: np.ndarray  # (k, 7)

    @classmethod
    def from_cell(cls, cell: CellDescription) -> FloorMap:
        if cell.mir is None:
            raise ValueError(f"cell {cell.name} has no [mir] map to tell people from the floor")
        rows = []
        for o in cell.mir.map.obstacles:
            hx, hy = (o.x_max_m - o.x_min_m) / 2, (o.y_max_m - o.y_min_m) / 2
            rows.append(((o.x_min_m + o.x_max_m) / 2, (o.y_min_m + o.y_max_m) / 2, 0.0, -hx, hx, -hy, hy))
        for b in cell.station_bodies:
            rows.append((b.x_m, b.y_m, b.yaw_rad, -b.length_m / 2, b.length_m / 2, -b.depth_m / 2, b.depth_m / 2))
        for m in cell.laser.machines:
            rows += [(m.x_m, m.y_m, m.yaw_rad, *r) for r in machine_rectangles(machine_model(cell, m.model))]
        for box in cell.laser.floor_boxes:
            rows.append((box.x_m, box.y_m, box.yaw_rad, -box.length_m / 2, box.length_m / 2,
                         -box.depth_m / 2, box.depth_m / 2))
        return cls(cell.mir.map.width_m, cell.mir.map.height_m, np.array(rows, float).reshape(-1, 7))

    def explains(self, points_xy: np.ndarray, within_m: float = MAPPED_WITHIN_M) -> np.ndarray:
        """(k,) whether each floor point is on (or within within_m of) a wall or a rectangle of the map."""
        x, y = points_xy[:, 0], points_xy[:, 1]
        mapped = (x < within_m) | (x > self.width_m - within_m) | (y < within_m) | (y > self.height_m - within_m)
        for cx, cy, yaw, x0, x1, y0, y1 in self.rectangles:
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = x - cx, y - cy
            u, v = c * dx + s * dy, -s * dx + c * dy
            mapped |= (u >= x0 - within_m) & (u <= x1 + within_m) & (v >= y0 - within_m) & (v <= y1 + within_m)
        return mapped


def clusters(points_xy: np.ndarray, link_m: float = LINK_M, dims: int = 2) -> list[np.ndarray]:
    """The rows in groups whose members are chained by gaps under link_m (single linkage) in their first
    dims columns (the others ride along)."""
    if len(points_xy) == 0:
        return []
    pairs = cKDTree(points_xy[:, :dims]).query_pairs(link_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points_xy),) * 2)
    count, labels = connected_components(graph, directed=False)
    return [points_xy[labels == k] for k in range(count)]


def people_in_points(points_xy: np.ndarray, floor: FloorMap) -> list[Sighting]:
    """Sightings among floor points (the world frame): unexplained clusters of a person's size; those
    within ONE_PERSON_M of each other are one sighting (a person's sides seen apart, or two legs), so
    that one person is one track."""
    points_xy = np.asarray(points_xy, float).reshape(-1, 2)
    points_xy = points_xy[np.isfinite(points_xy).all(axis=1)]
    parts = [group for group in clusters(points_xy[~floor.explains(points_xy)])
             if len(group) >= MIN_POINTS and MIN_PERSON_M <= _extent(group) <= MAX_PERSON_M]
    if not parts:
        return []
    centres = np.array([part.mean(axis=0) for part in parts])
    found = []
    for members in clusters(np.column_stack([centres, np.arange(len(parts))]), ONE_PERSON_M, dims=2):
        group = np.vstack([parts[int(k)] for k in members[:, 2]])
        centre = group.mean(axis=0)
        found.append(Sighting(float(centre[0]), float(centre[1]), _extent(group), len(group)))
    return found


def _extent(points_xy: np.ndarray) -> float:
    return float(np.hypot(*(points_xy.max(axis=0) - points_xy.min(axis=0))))
