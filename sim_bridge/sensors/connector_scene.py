"""The charging connector as the cameras see it, from the cell file's [workpieces.plug] (its
ConnectorSpec): the socket's slot holes cut into the charger's top (and into the socket's housing, a
feature under the socket's mouth) as recesses with walls and a bottom, and the plug resting face up on
its holder with its square pins standing out of its face.

The station's quads stay quads: a top face with slots in it becomes the strips of it between the
slots (a slot's axis runs along the socket frame's x or y, so every piece is a rectangle), so the ToF
renderer needs no new primitive and every other body renders exactly as before.

Truth for evaluations (world frame): slot_centres (the slots' centres in the socket's mouth plane) and
pin_tips (the centres of the pins' tip faces).
"""
from __future__ import annotations

import numpy as np

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import StationBody, floor_matrix
from floorloop.cells.workpiece_specs import PlugSpec
from floorloop.sim_bridge.sensors.scene import Body, Face, box_faces

SLOT_GREY = 0.08  # the socket's dark plastic inside the slots
PLUG_GREY = 0.15
PIN_GREY = 0.55  # brass
FLAT_COS = 0.999999
SEAM_M = 1e-6


def charger_bodies(cell: CellDescription) -> list[StationBody]:
    """The station bodies that carry the plug and its socket (chargers, when the cell has [workpieces])."""
    if cell.workpieces is None:
        return []
    chargers = {s.name for s in cell.stations if s.kind == "charger"}
    return [b for b in cell.station_bodies if b.station in chargers]


def socket_frame(plug: PlugSpec, top: np.ndarray) -> np.ndarray:
    """The socket's mouth: x along the row of slots, z up out of the mouth (world, from the station top)."""
    s = plug.socket
    return top @ floor_matrix(s.x_m, s.y_m, s.yaw_rad, s.z_m)


def plug_face_frame(plug: PlugSpec, body: StationBody, top: np.ndarray) -> np.ndarray:
    """The plug's face (world): the plug rests face up on whatever is under its holder place."""
    h = plug.holder
    under = max([f.z_m + f.height_m / 2 for f in body.features if _covers(f, h.x_m, h.y_m)], default=0.0)
    return top @ floor_matrix(h.x_m, h.y_m, h.yaw_rad, under + plug.connector.body_m[2])


def slot_centres(plug: PlugSpec, top: np.ndarray) -> np.ndarray:
    """(pins, 3) world centres of the slots in the mouth plane."""
    frame = socket_frame(plug, top)
    return np.array([(frame @ [x, 0.0, 0.0, 1.0])[:3] for x in plug.connector.offsets_m()])


def pin_tips(plug: PlugSpec, body: StationBody, top: np.ndarray) -> np.ndarray:
    """(pins, 3) world centres of the pins' tip faces."""
    frame = plug_face_frame(plug, body, top)
    c = plug.connector
    return np.array([(frame @ [x, 0.0, c.pin_length_m, 1.0])[:3] for x in c.offsets_m()])


def with_connector(bodies: list[Body], plug: PlugSpec, body: StationBody, top: np.ndarray) -> list[Body]:
    """The station's bodies (the station and its features) with the slots cut in and the plug added."""
    frame = socket_frame(plug, top)
    c = plug.connector
    half = c.slot_width_m / 2
    slots = [(x - half, x + half, -half, half) for x in c.offsets_m()]
    bottom_z = -c.slot_depth_m
    out = [Body(b.name, [piece for face in b.faces for piece in _cut(face, frame, slots, bottom_z)], b.decals)
           for b in bodies]
    for k, (a0, a1, b0, b1) in enumerate(slots):
        out.append(Body(f"{body.station}/socket slot {k + 1}", _recess(frame, (a0, a1, b0, b1), bottom_z)))
    face = plug_face_frame(plug, body, top)
    length, depth, height = c.body_m
    out.append(Body(f"{body.station}/plug", box_faces(face @ floor_matrix(0.0, 0.0, 0.0, -height),
                                                      (length, depth, height), PLUG_GREY)))
    for k, x in enumerate(c.offsets_m()):
        out.append(Body(f"{body.station}/plug pin {k + 1}", box_faces(
            face @ floor_matrix(x, 0.0, 0.0), (c.pin_width_m, c.pin_width_m, c.pin_length_m), PIN_GREY)))
    return out


def _covers(feature, x_m: float, y_m: float) -> bool:
    return abs(x_m - feature.x_m) <= feature.length_m / 2 and abs(y_m - feature.y_m) <= feature.depth_m / 2


def _cut(face: Face, frame: np.ndarray, slots, bottom_z: float) -> list[Face]:
    """face, or the rectangles of it outside the slots when it is an upward face above the slots' bottom."""
    local = (np.linalg.inv(frame) @ np.column_stack([face.corners, np.ones(4)]).T).T[:, :3]
    z = float(local[0, 2])
    normal_local = frame[:3, :3].T @ face.normal
    if normal_local[2] < FLAT_COS or z <= bottom_z:
        return [face]
    u0, v0 = local[:, :2].min(axis=0)
    u1, v1 = local[:, :2].max(axis=0)
    inside = [(max(a0, u0), min(a1, u1), max(b0, v0), min(b1, v1)) for a0, a1, b0, b1 in slots]
    inside = [s for s in inside if s[0] < s[1] and s[2] < s[3]]
    if not inside:
        return [face]
    if not np.allclose(np.sort(local[:, 0])[[0, 1, 2, 3]], [u0, u0, u1, u1], atol=1e-9):
        raise ValueError("the socket's slots must run along the station's axes (a socket yaw of k x 90 deg)")
    a0, a1 = min(s[0] for s in inside), max(s[1] for s in inside)
    b0, b1 = min(s[2] for s in inside), max(s[3] for s in inside)
    boxes = [(u0, a0, v0, v1), (a1, u1, v0, v1), (a0, a1, v0, b0), (a0, a1, b1, v1)]  # the face around the slots
    cuts = sorted({a0, a1, *[s[0] for s in inside], *[s[1] for s in inside]})
    for ua, ub in zip(cuts[:-1], cuts[1:]):  # strips between the slots
        covering = sorted((s[2], s[3]) for s in inside if s[0] <= ua and s[1] >= ub)
        start = b0
        for c0, c1 in [*covering, (b1, b1)]:
            boxes.append((ua, ub, start, c0))
            start = max(start, c1)
    # Neighbouring pieces overlap by SEAM_M, so that no ray slips between two of them by rounding.
    return [_rect(frame, max(p0 - SEAM_M, u0), min(p1 + SEAM_M, u1), max(q0 - SEAM_M, v0), min(q1 + SEAM_M, v1),
                  z, face.grey) for p0, p1, q0, q1 in boxes if p1 > p0 and q1 > q0]


def _rect(frame, u0, u1, v0, v1, z, grey) -> Face:
    local = np.array([[u0, v0, z, 1], [u1, v0, z, 1], [u1, v1, z, 1], [u0, v1, z, 1]], float)
    return Face((frame @ local.T).T[:, :3], grey)


def _recess(frame: np.ndarray, slot, bottom_z: float) -> list[Face]:
    """A slot's four walls (facing into it) and its bottom, from the mouth (z = 0) down to bottom_z."""
    a0, a1, b0, b1 = slot
    centre = np.array([(a0 + a1) / 2, (b0 + b1) / 2])
    ring = [(a0, b0), (a1, b0), (a1, b1), (a0, b1)]
    faces = [_rect(frame, a0, a1, b0, b1, bottom_z, SLOT_GREY)]
    for (xa, ya), (xb, yb) in zip(ring, ring[1:] + ring[:1]):
        local = np.array([[xa, ya, bottom_z, 1], [xb, yb, bottom_z, 1], [xb, yb, 0.0, 1], [xa, ya, 0.0, 1]], float)
        wall = Face((frame @ local.T).T[:, :3], SLOT_GREY)
        inward = frame[:3, :3] @ [*(centre - [(xa + xb) / 2, (ya + yb) / 2]), 0.0]
        if wall.normal @ inward < 0:
            wall = Face(wall.corners[::-1].copy(), SLOT_GREY)
        faces.append(wall)
    return faces


def with_connectors(static: list[Body], cell: CellDescription, station_frames: dict[str, np.ndarray]) -> list[Body]:
    """Scene's static bodies with every charger's connector (scene.py calls this once)."""
    for body in charger_bodies(cell):
        mine = [b for b in static if b.name == body.station or b.name.startswith(f"{body.station}/")]
        if not mine:
            continue
        at = static.index(mine[0])  # the same drawing order as without the connector
        rest = [b for b in static if b not in mine]
        static = rest[:at] + with_connector(mine, cell.workpieces.plug, body, station_frames[body.station]) + rest[at:]
    return static
