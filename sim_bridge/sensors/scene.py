"""The manipulator's side of the cell as its cameras see it, from the cell file
(cells/sensor_specs.py): the floor, each station as a box of its real size with its features and its
chessboard on the top, the MiR's body with the fixtures on its top, and people walking their paths.

Everything is made of planar quads (Face): four world corners p0 p1 p2 p3, u along p0 -> p1 and v
along p0 -> p3, the outward normal (p1 - p0) x (p3 - p0); a face is uniform (grey, the albedo, 0 black
.. 1 white, which is also its infrared reflectivity) or carries a texture over its whole area
(albedo, rows along v). A chessboard is a decal: a textured face in the plane of the top it lies on,
drawn after its body. Bodies are convex boxes, so a painter's order by distance (far first) with
back faces culled draws them correctly while they do not interpenetrate.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from floorloop.cells.description import CellDescription
from floorloop.cells.sensor_specs import ChessboardSpec, Human, floor_matrix
from floorloop.sim_bridge.geometry import along_legs
from floorloop.sim_bridge.sensors.lens import cross

BOARD_BLACK, BOARD_WHITE = 0.06, 0.92  # printed board albedo
BOARD_TEXTURE_PX_PER_SQUARE = 64
FLOOR_GREY = 0.4
MIR_BODY_M = (0.89, 0.58)  # MiR200 footprint (length, width); its top is at the arm mount's height
MIR_GREY = 0.25


@dataclass(frozen=True, eq=False)
class Face:
    corners: np.ndarray  # (4, 3) world: p0 p1 p2 p3
    grey: float = 0.5
    texture: np.ndarray | None = None  # (rows along v, columns along u) float32 albedo
    normal: np.ndarray = field(init=False)  # outward, unit

    def __post_init__(self):
        n = cross(self.corners[1] - self.corners[0], self.corners[3] - self.corners[0])
        object.__setattr__(self, "normal", n / np.linalg.norm(n))


@dataclass(eq=False)
class Body:
    name: str
    faces: list[Face]
    decals: list[Face] = field(default_factory=list)

    @property
    def centre(self) -> np.ndarray:
        return np.mean([f.corners.mean(axis=0) for f in self.faces], axis=0)


def box_faces(frame: np.ndarray, size_m: tuple[float, float, float], grey: float) -> list[Face]:
    """The six faces of a box standing on frame's xy plane, centred on its z axis, size (x, y, z)."""
    hx, hy, h = size_m[0] / 2, size_m[1] / 2, size_m[2]
    corner = {(i, j, k): frame[:3, :3] @ np.array([i * hx, j * hy, k * h]) + frame[:3, 3]
              for i in (-1, 1) for j in (-1, 1) for k in (0, 1)}
    quads = [((-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)),      # top
             ((-1, -1, 0), (-1, 1, 0), (1, 1, 0), (1, -1, 0)),      # bottom
             ((1, -1, 0), (1, 1, 0), (1, 1, 1), (1, -1, 1)),        # +x
             ((-1, -1, 0), (-1, -1, 1), (-1, 1, 1), (-1, 1, 0)),    # -x
             ((-1, 1, 0), (-1, 1, 1), (1, 1, 1), (1, 1, 0)),        # +y
             ((-1, -1, 0), (1, -1, 0), (1, -1, 1), (-1, -1, 1))]    # -y
    return [Face(np.array([corner[c] for c in quad]), grey) for quad in quads]


@functools.lru_cache(maxsize=32)
def board_texture(squares: tuple[int, int], px_per_square: int = BOARD_TEXTURE_PX_PER_SQUARE) -> np.ndarray:
    """Albedo of a board with a white margin of one square; its first square (0, 0) is black. One
    read-only array per board kind (the MiR's decals are rebuilt every frame: renderers cache by it)."""
    along, across = squares
    cells = np.indices((across, along)).sum(axis=0) % 2
    cells = np.pad(np.where(cells == 0, BOARD_BLACK, BOARD_WHITE), 1, constant_values=BOARD_WHITE)
    texture = np.kron(cells, np.ones((px_per_square, px_per_square))).astype(np.float32)
    texture.flags.writeable = False
    return texture


def board_decal(frame: np.ndarray, board: ChessboardSpec) -> Face:
    along, across = board.squares
    s = board.square_m
    local = np.array([[-2 * s, -2 * s], [along * s, -2 * s], [along * s, across * s], [-2 * s, across * s]])
    corners = np.column_stack([local, np.zeros(4), np.ones(4)]) @ frame.T
    return Face(corners[:, :3], BOARD_WHITE, board_texture((along, across)))


def human_body(name: str, human: Human, x_m: float, y_m: float, heading_rad: float) -> Body:
    """A person: a box of depth x width x height standing at (x_m, y_m), its front along heading_rad."""
    at = floor_matrix(x_m, y_m, heading_rad)
    return Body(name, box_faces(at, (human.depth_m, human.width_m, human.height_m), human.grey))


class Scene:
    """The static part built once from the cell file; bodies(t_s, base) adds the MiR and the people.

    People: the cell file's [[human]] entries walk their paths; anyone else (a workflow's or a laser
    scanner's test walking a person) is placed and moved by name, in world metres, and stays where it
    was last put until removed (a box of a person's real size, sensor_specs.Human's, standing on the
    floor, facing heading_rad):

        scene.place_human("visitor", 9.0, 5.2, heading_rad=0.0)   # add, or move to here
        scene.place_human("visitor", 9.1, 5.2)                    # each frame of a walk
        scene.remove_human("visitor")
        scene.placed_humans -> {"visitor": (x_m, y_m, heading_rad)}

    Every sensor rendering this scene (ToF, wrist camera, laser scanners) sees them from the next frame.
    """

    def __init__(self, cell: CellDescription):
        self.cell = cell
        width, height = (cell.mir.map.width_m, cell.mir.map.height_m) if cell.mir else (20.0, 20.0)
        margin = 5.0
        floor = np.array([[-margin, -margin, 0], [width + margin, -margin, 0], [width + margin, height + margin, 0],
                          [-margin, height + margin, 0]], float)
        self.floor = Body("floor", [Face(floor, FLOOR_GREY)])
        self.mount_z_m = cell.ur.mount.z_m if cell.ur else 0.35
        self.station_frames: dict[str, np.ndarray] = {}  # station frame -> world
        self.board_frames: dict[str, np.ndarray] = {}  # station name, or "mir/<fixture>" (in the MiR frame)
        self.static: list[Body] = []
        for body in cell.station_bodies:
            frame = floor_matrix(body.x_m, body.y_m, body.yaw_rad)
            top = body.station_to_world()
            self.station_frames[body.station] = top
            self.board_frames[body.station] = top @ body.board.in_top()
            self.static.append(Body(body.station, box_faces(frame, (body.length_m, body.depth_m, body.height_m),
                                                             body.grey), [board_decal(self.board_frames[body.station],
                                                                                      body.board)]))
            for feature in body.features:
                at = top @ floor_matrix(feature.x_m, feature.y_m, 0.0, feature.z_m - feature.height_m / 2)
                self.static.append(Body(f"{body.station}/{feature.name}", box_faces(
                    at, (feature.length_m, feature.depth_m, feature.height_m), feature.grey)))
        from floorloop.sim_bridge.sensors import connector_scene  # it builds on this module's Body and Face
        self.static = connector_scene.with_connectors(self.static, cell, self.station_frames)  # slots, plug
        self.mir_top = floor_matrix(0.0, 0.0, 0.0, self.mount_z_m)  # the MiR's top in the MiR frame
        for fixture in cell.mir_fixtures:
            if fixture.board is not None:
                self.board_frames[f"mir/{fixture.name}"] = fixture.top_in_base(self.mount_z_m) @ fixture.board.in_top()
        self._human_paths = [(h, np.array(h.path, float)) for h in cell.humans]
        self._placed: dict[str, tuple[Human, tuple[float, float, float]]] = {}

    def place_human(self, name: str, x_m: float, y_m: float, heading_rad: float = 0.0,
                    human: Human | None = None) -> None:
        """Put person `name` at (x_m, y_m) facing heading_rad (add or move); human: its size and grey."""
        spec = human or (self._placed[name][0] if name in self._placed else Human(name, ((0.0, 0.0), (1.0, 0.0))))
        self._placed = {**self._placed, name: (spec, (float(x_m), float(y_m), float(heading_rad)))}

    def remove_human(self, name: str) -> None:
        self._placed = {k: v for k, v in self._placed.items() if k != name}

    @property
    def placed_humans(self) -> dict[str, tuple[float, float, float]]:
        return {name: pose for name, (_, pose) in self._placed.items()}

    def human_bodies(self) -> list[Body]:
        """The placed people as bodies (the walkers of the cell file come with bodies(t_s, base))."""
        return [human_body(f"human/{name}", spec, *pose) for name, (spec, pose) in self._placed.items()]

    def bodies(self, t_s: float, base_to_world: np.ndarray) -> list[Body]:
        return [*self.static, *self._mir_bodies(base_to_world), *self._humans(t_s), *self.human_bodies()]

    def _mir_bodies(self, base: np.ndarray) -> list[Body]:
        bodies = [Body("mir", box_faces(base, (*MIR_BODY_M, self.mount_z_m), MIR_GREY))]
        for fixture in self.cell.mir_fixtures:
            at = base @ self.mir_top @ floor_matrix(fixture.x_m, fixture.y_m, fixture.yaw_rad)
            decals = [] if fixture.board is None else [
                board_decal(base @ self.board_frames[f"mir/{fixture.name}"], fixture.board)]
            bodies.append(Body(f"mir/{fixture.name}", box_faces(at, (fixture.length_m, fixture.depth_m,
                                                                      fixture.height_m), fixture.grey), decals))
        return bodies

    def _humans(self, t_s: float) -> list[Body]:
        bodies = []
        for human, path in self._human_paths:
            legs = np.diff(np.vstack([path, path[:1]]), axis=0)
            lengths = np.hypot(legs[:, 0], legs[:, 1])
            x, y, heading = along_legs(path, legs, lengths, (human.speed_m_s * t_s) % lengths.sum())
            bodies.append(human_body(f"human/{human.name}", human, x, y, heading))
        return bodies

    def board_to_world(self, name: str, base_to_world: np.ndarray) -> np.ndarray:
        """A chessboard's frame in the world: a station's, or a MiR fixture's ("mir/<fixture>")."""
        frame = self.board_frames[name]
        return base_to_world @ frame if name.startswith("mir/") else frame
