"""Labelled, seeded, reproducible point-cloud sets from the emulator's ToF renderer
(sim_bridge/sensors/tof_camera.py), for the host's 3D detector (host/vision/clouds/):

- station_set(cell, count, seed): clouds of the cell's stations (their sizes and features from the
  cell file) from their working positions and from 0.5-5 m of their footprint at random bearings, the
  camera 0.913 m above the floor; partial occlusion (a person, or another station, in front), a wall
  behind some, ambient infrared low / medium / high. Every sample lays the stations out afresh from
  its seed: a held-out set is the same call with another seed (other placements, other views).
- human_sequences(cell, frames, seed): short sequences (10 frames at the camera's 24 Hz) from a
  standing camera with 0-3 people walking straight at 0.5-1.5 m/s, stations about.

Each sample's cloud is in its floor frame F: the origin on the floor under the camera, x along the
camera's heading, z up (what the host gets from the arm's pose and the hand-eye calibration; their
errors are not modelled here). Depth is quantised to the wire's millimetres. Truth: every station and
person in the scene with its floor pose in F, and how many valid pixels of it the camera saw (and would
have seen without occluders), so an evaluation can say which objects had to be found.

`python -m floorloop.sim_bridge.sensors.cloud_dataset OUT --count N --seed S [--humans]` writes a set as
PCD files (every pixel, NaN where invalid, so the image's layout survives) and labels.jsonl; the host's
side (host/vision/clouds/scoring.py read_labelled_set) reads them, as it would a labelled real recording.
The tools run this module as a command (tools reach the emulator only through commands).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from floorloop.cells.description import DEFAULT_CELL, CellDescription, load_cell
from floorloop.cells.sensor_specs import Human, StationBody, floor_matrix, transform
from floorloop.sim_bridge.sensors.scene import Body, Face, Scene, box_faces, human_body
from floorloop.sim_bridge.sensors.tof_camera import TofRenderer

CAMERA_HEIGHT_M = 0.913  # the reference's camera height for stations
AMBIENT = {"low": 0.05, "medium": 0.4, "high": 0.9}
HUMAN = Human("walker", ((0.0, 0.0), (1.0, 0.0)))  # sensor_specs' person: 0.5 x 0.3 x 1.75 m
SEQUENCE_FRAMES = 10


@dataclass(frozen=True)
class TruthObject:
    label: str  # station name or "human"
    x_m: float  # in the sample's frame F
    y_m: float
    yaw_rad: float
    size: tuple[float, float, float]
    visible_px: int  # valid pixels of it in the cloud
    unoccluded_px: int  # pixels it would fill with nothing in front
    velocity: tuple[float, float] = (0.0, 0.0)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class CloudSample:
    index: int
    points: np.ndarray  # (height, width, 3) float32 in F, the camera's pixels, NaN where invalid
    viewpoint: tuple[float, float, float]
    truth: list[TruthObject]
    meta: dict = field(default_factory=dict)


def camera_in_floor(pitch_rad: float, height_m: float) -> np.ndarray:
    """The OpenCV camera frame (z forward, y down) looking along +x, pitched down, at height_m."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    z_axis = np.array([c, 0.0, -s])
    x_axis = np.array([0.0, -1.0, 0.0])
    return transform(np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis]), (0.0, 0.0, height_m))


def _floor(centre_xy, half_m: float = 15.0) -> Body:
    x, y = centre_xy
    corners = np.array([[x - half_m, y - half_m, 0], [x + half_m, y - half_m, 0], [x + half_m, y + half_m, 0],
                        [x - half_m, y + half_m, 0]], float)
    return Body("floor", [Face(corners, 0.4)])


def _rect(x, y, yaw, length, depth, margin=0.0):
    return ((float(x), float(y)), (length + 2 * margin, depth + 2 * margin), math.degrees(yaw))


def _overlap(a, b) -> bool:
    return cv2.rotatedRectangleIntersection(a, b)[0] != cv2.INTERSECT_NONE


def _inside(rect, xy) -> bool:
    box = cv2.boxPoints(rect)
    return cv2.pointPolygonTest(box.reshape(-1, 1, 2), (float(xy[0]), float(xy[1])), False) >= 0


class Renderer:
    """The ToF renderer of a cell's camera spec, and the labelling of what it saw."""

    def __init__(self, cell: CellDescription, seed: int):
        self.cell = cell
        self.tof = TofRenderer(cell.tof_camera, seed)

    def cloud(self, bodies, camera_to_world, floor_to_world, index, ambient, targets):
        depth, _ = self.tof.render(bodies, camera_to_world, index, ambient)
        depth = np.rint(depth * 1000.0) / 1000.0  # the wire's millimetres
        valid = depth > 0
        camera = np.dstack([self.tof.rays_x * depth, self.tof.rays_y * depth, depth])
        to_floor = np.linalg.inv(floor_to_world) @ camera_to_world
        points = camera @ to_floor[:3, :3].T + to_floor[:3, 3]
        points = np.where(valid[..., None], points, np.nan).astype(np.float32)  # organised, NaN invalid
        full, _, _ = self.tof.truth(bodies, camera_to_world)
        counts = {}
        for name, group in targets.items():
            alone, _, _ = self.tof.truth(group, camera_to_world)
            seen = np.isfinite(alone) & (alone <= self.tof.spec.max_range_m)
            with np.errstate(invalid="ignore"):  # inf - inf where neither saw anything
                counts[name] = (int((seen & valid & (np.abs(full - alone) < 1e-6)).sum()), int(seen.sum()))
        return points, counts


def _station_bodies(bodies: list[StationBody]) -> dict[str, list[Body]]:
    cell_like = type("CellLike", (), {})()  # Scene reads only these fields of a cell
    cell_like.mir, cell_like.ur, cell_like.station_bodies, cell_like.mir_fixtures, cell_like.humans = (
        None, None, tuple(bodies), (), ())
    cell_like.workpieces = None  # no plug or socket geometry on the chargers (the close-range sets add it)
    scene = Scene(cell_like)
    groups: dict[str, list[Body]] = {}
    for body in scene.static:
        groups.setdefault(body.name.split("/")[0], []).append(body)
    return groups


def _layout(cell: CellDescription, target: StationBody, rng) -> list[StationBody]:
    """The target at the origin, turned at random; the other stations 1.5-6 m about, not overlapping."""
    placed = [dataclasses.replace(target, x_m=0.0, y_m=0.0, yaw_rad=float(rng.uniform(-math.pi, math.pi)))]
    for body in cell.station_bodies:
        if body.station == target.station:
            continue
        for _ in range(50):
            r, bearing = rng.uniform(1.5, 6.0), rng.uniform(-math.pi, math.pi)
            candidate = dataclasses.replace(body, x_m=float(r * math.cos(bearing)), y_m=float(r * math.sin(bearing)),
                                            yaw_rad=float(rng.uniform(-math.pi, math.pi)))
            if not any(_overlap(_body_rect(candidate, 0.3), _body_rect(p, 0.3)) for p in placed):
                placed.append(candidate)
                break
    return placed


def _body_rect(body: StationBody, margin=0.0):
    return _rect(body.x_m, body.y_m, body.yaw_rad, body.length_m, body.depth_m, margin)


def _working_view(cell: CellDescription, body: StationBody, placed: StationBody, rng):
    """The camera where the arm holds it with the base at the station's working position."""
    position = next(p for p in cell.mir.map.positions if p.name == body.working_position)
    relative = np.linalg.inv(floor_matrix(body.x_m, body.y_m, body.yaw_rad)) @ floor_matrix(
        position.x_m, position.y_m, position.heading_rad)
    base = floor_matrix(placed.x_m, placed.y_m, placed.yaw_rad) @ relative
    heading = math.atan2(base[1, 0], base[0, 0]) + rng.uniform(-0.08, 0.08)
    # The camera ahead of the base on the arm, at least 0.3 m short of the station's footprint.
    edge = math.hypot(base[0, 3] - placed.x_m, base[1, 3] - placed.y_m) - min(placed.length_m, placed.depth_m) / 2
    reach = min(rng.uniform(0.2, 0.45), max(0.0, edge - 0.3))
    return base[0, 3] + reach * math.cos(heading), base[1, 3] + reach * math.sin(heading), heading


def station_set(cell: CellDescription, count: int, seed: int, working_share: float = 0.2):
    """count CloudSamples (a generator); sample k depends only on (seed, k)."""
    renderer = Renderer(cell, seed)
    bodies = list(cell.station_bodies)
    for index in range(count):
        rng = np.random.default_rng([seed, index])
        target = bodies[index % len(bodies)]
        yield _station_sample(cell, renderer, target, rng, index, working_share)


def _station_sample(cell, renderer, target, rng, index, working_share) -> CloudSample:
    for _attempt in range(100):
        placed = _layout(cell, target, rng)
        here = placed[0]
        working = rng.random() < working_share and cell.mir is not None
        if working:
            cx, cy, heading = _working_view(cell, target, here, rng)
            distance = None
        else:
            distance = float(rng.uniform(0.5, 5.0))
            bearing = rng.uniform(-math.pi, math.pi)
            along = bearing - here.yaw_rad
            half = min(here.length_m / 2 / max(abs(math.cos(along)), 1e-6),
                       here.depth_m / 2 / max(abs(math.sin(along)), 1e-6))
            cx, cy = (half + distance) * math.cos(bearing), (half + distance) * math.sin(bearing)
            heading = bearing + math.pi + rng.uniform(-0.2, 0.2)
        if any(_inside(_body_rect(p, 0.25), (cx, cy)) for p in placed):
            continue
        humans = []
        occluder = "none"
        roll = rng.random()
        if roll < 0.25:  # a person in front of the target
            f = rng.uniform(0.3, 0.7)
            side = rng.uniform(-0.4, 0.4)
            dx, dy = -cx, -cy
            norm = math.hypot(dx, dy)
            hx, hy = cx + f * dx - side * dy / norm, cy + f * dy + side * dx / norm
            if math.hypot(hx - cx, hy - cy) > 0.5 and not any(_inside(_body_rect(p, 0.35), (hx, hy)) for p in placed):
                humans.append((hx, hy, float(rng.uniform(-math.pi, math.pi)), (0.0, 0.0)))
                occluder = "human"
        elif roll < 0.45 and len(placed) > 1:  # another station in front
            f = rng.uniform(0.35, 0.6)
            other = placed[1]
            moved = dataclasses.replace(other, x_m=float(cx * (1 - f)), y_m=float(cy * (1 - f)),
                                        yaw_rad=float(rng.uniform(-math.pi, math.pi)))
            rest = [p for p in placed if p is not other]
            if (not any(_overlap(_body_rect(moved, 0.2), _body_rect(p, 0.2)) for p in rest)
                    and not _inside(_body_rect(moved, 0.3), (cx, cy))):
                placed = [*rest, moved]
                occluder = "station"
        walls = []
        if rng.random() < 0.25:
            beyond = math.hypot(cx, cy) + rng.uniform(0.9, 1.6)
            direction = math.atan2(-cy, -cx)
            wx, wy = cx + beyond * math.cos(direction), cy + beyond * math.sin(direction)
            wall = _rect(wx, wy, direction + math.pi / 2, 8.0, 0.15)
            if not any(_overlap(wall, _body_rect(p, 0.1)) for p in placed):
                walls.append(Body("wall", box_faces(floor_matrix(wx, wy, direction + math.pi / 2), (8.0, 0.15, 2.5), 0.6)))
        break
    else:
        raise RuntimeError(f"sample {index}: no camera pose outside the stations in 100 layouts")
    aim = math.hypot(cx - here.x_m, cy - here.y_m)
    pitch = float(np.clip(math.atan2(CAMERA_HEIGHT_M - 0.6 * here.height_m, aim) + rng.uniform(-0.08, 0.08),
                          math.radians(3), math.radians(70)))
    ambient_level = str(rng.choice(list(AMBIENT)))
    return _render(cell, renderer, placed, humans, walls, (cx, cy, heading), pitch, CAMERA_HEIGHT_M, index,
                   AMBIENT[ambient_level], {"kind": "working" if working else "random", "target": target.station,
                                            "distance_m": distance, "occluder": occluder, "ambient": ambient_level,
                                            "wall": bool(walls)})


def _render(cell, renderer, placed, humans, walls, view, pitch, height, index, ambient, meta) -> CloudSample:
    cx, cy, heading = view
    floor_to_world = floor_matrix(cx, cy, heading)
    camera_to_world = floor_to_world @ camera_in_floor(pitch, height)
    groups = _station_bodies(placed)
    people = {f"human/{k}": [human_body(f"human/{k}", HUMAN, hx, hy, hh)] for k, (hx, hy, hh, _) in enumerate(humans)}
    bodies = [_floor((cx, cy)), *[b for g in groups.values() for b in g], *[g[0] for g in people.values()], *walls]
    points, counts = renderer.cloud(bodies, camera_to_world, floor_to_world, index, ambient, {**groups, **people})
    to_f = np.linalg.inv(floor_to_world)
    truth = []
    for body in placed:
        pose = to_f @ floor_matrix(body.x_m, body.y_m, body.yaw_rad)
        truth.append(TruthObject(body.station, float(pose[0, 3]), float(pose[1, 3]), math.atan2(pose[1, 0], pose[0, 0]),
                                 (body.length_m, body.depth_m, body.height_m), *counts[body.station]))
    for k, (hx, hy, hh, velocity) in enumerate(humans):
        pose = to_f @ floor_matrix(hx, hy, hh)
        v = to_f[:2, :2] @ np.asarray(velocity)
        truth.append(TruthObject("human", float(pose[0, 3]), float(pose[1, 3]), math.atan2(pose[1, 0], pose[0, 0]),
                                 (HUMAN.depth_m, HUMAN.width_m, HUMAN.height_m), *counts[f"human/{k}"],
                                 (float(v[0]), float(v[1]))))
    return CloudSample(index, points, (0.0, 0.0, height), truth, meta)


def human_sequences(cell: CellDescription, frames: int, seed: int, frame_period_s: float | None = None):
    """Sequences of SEQUENCE_FRAMES clouds (about frames in all) from a standing camera: lists of CloudSamples
    with meta sequence, time_s; people 0-3 a sequence (sequence k has k % 4)."""
    renderer = Renderer(cell, seed)
    period = frame_period_s or 1.0 / cell.tof_camera.rate_hz
    for sequence in range(max(1, frames // SEQUENCE_FRAMES)):
        rng = np.random.default_rng([seed, 1000 + sequence])
        placed = _layout(cell, cell.station_bodies[sequence % len(cell.station_bodies)], rng)
        # The camera 1.5-3 m from the origin's station, looking at it; people walk in front of it.
        bearing = rng.uniform(-math.pi, math.pi)
        cx, cy = 3.5 * math.cos(bearing), 3.5 * math.sin(bearing)
        heading = bearing + math.pi
        walkers = []
        for _ in range(sequence % 4):
            for _try in range(50):
                r, angle = rng.uniform(0.8, 4.5), heading + rng.uniform(-0.7, 0.7)
                x0, y0 = cx + r * math.cos(angle), cy + r * math.sin(angle)
                speed, direction = rng.uniform(0.5, 1.5), rng.uniform(-math.pi, math.pi)
                v = (speed * math.cos(direction), speed * math.sin(direction))
                end = (x0 + v[0] * period * SEQUENCE_FRAMES, y0 + v[1] * period * SEQUENCE_FRAMES)
                clear = not any(_inside(_body_rect(p, 0.45), xy) for p in placed for xy in ((x0, y0), end))
                apart = all(math.hypot(x0 - w[0], y0 - w[1]) > 0.9 for w in walkers)
                if clear and apart and math.hypot(end[0] - cx, end[1] - cy) > 0.6:
                    walkers.append((x0, y0, direction, v))
                    break
        samples = []
        for k in range(SEQUENCE_FRAMES):
            t = k * period
            humans = [(x + v[0] * t, y + v[1] * t, d, v) for x, y, d, v in walkers]
            index = sequence * SEQUENCE_FRAMES + k
            ambient_level = ("low", "medium", "high")[sequence % 3]
            sample = _render(cell, renderer, placed, humans, [], (cx, cy, heading), math.radians(15), CAMERA_HEIGHT_M,
                             index, AMBIENT[ambient_level], {"kind": "humans", "sequence": sequence, "time_s": t,
                                                             "ambient": ambient_level})
            samples.append(sample)
        yield samples


def write_set(samples, out: Path) -> int:
    """PCD files and labels.jsonl (one line a cloud: file, viewpoint, meta, truth)."""
    out.mkdir(parents=True, exist_ok=True)
    written = 0
    with open(out / "labels.jsonl", "w") as labels:
        for sample in samples:
            name = f"{sample.index:05d}.pcd"
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample.points.reshape(-1, 3).astype(np.float64)))
            o3d.io.write_point_cloud(str(out / name), cloud, write_ascii=False)
            labels.write(json.dumps({"file": name, "shape": list(sample.points.shape), "viewpoint": sample.viewpoint,
                                     "meta": sample.meta, "truth": [t.to_json() for t in sample.truth]}) + "\n")
            written += 1
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m floorloop.sim_bridge.sensors.cloud_dataset", description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--cell", default=str(DEFAULT_CELL))
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--humans", action="store_true", help="human sequences instead of station clouds")
    args = parser.parse_args(argv)
    cell = load_cell(args.cell)
    if args.humans:
        samples = (s for seq in human_sequences(cell, args.count, args.seed) for s in seq)
    else:
        samples = station_set(cell, args.count, args.seed)
    print(f"{write_set(samples, args.out)} clouds in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
