"""The one loader of a cell file (TOML, e.g. cells/default.toml), used by the host, the emulator and
the tools alike: the same file describes an emulated cell and a real one.

`load_cell(path)` returns a `CellDescription` of frozen dataclasses in SI units (the units are in the
field names, as in the file). Robot entries inherit [robot_defaults] and camera entries
[camera_defaults]; an entry may override any default. Sections a cell may lack ([calibration_target],
[mir], [ur], [gripper], [zenoh]) are None when absent. Every failure (no file, bad TOML, a missing or unknown
key, a wrong type, an impossible value: checks.py) raises `CellFileError`, naming the file, the key and
the reason. It is not split because it is the one loader of one file (its dataclasses and the code
that builds them); the sections of the sensors and the laser scanners have their own modules.
"""
from __future__ import annotations

import math
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, fields, is_dataclass
from pathlib import Path

from floorloop.cells.checks import Invalid, check_cell
from floorloop.cells.human_specs import HUMAN_SECTIONS, HumanSections, check_humans, human_sections
from floorloop.cells.laser_specs import LASER_SECTIONS, LaserSections, check_laser, laser_sections
from floorloop.cells.mir_bases import check_mir_bases
from floorloop.cells.sensor_specs import Human, MirFixture, StationBody, TofCameraSpec, WristCameraSpec, check_sensors
from floorloop.cells.workpiece_specs import WorkpieceSpec, check_workpieces

DEFAULT_CELL = Path(__file__).resolve().parent / "default.toml"


class CellFileError(ValueError):
    """A cell file that cannot be used: which file, which key, and why."""

    def __init__(self, path: str | Path, key: str, reason: str):
        super().__init__(f"{path}: {key}: {reason}" if key else f"{path}: {reason}")
        self.path, self.key, self.reason = str(path), key, reason


@dataclass(frozen=True)
class Arena:
    length_m: float  # along x
    width_m: float  # along y
    floor_texture_seed: int = 0


@dataclass(frozen=True)
class Markers:
    dictionary: str  # an OpenCV ArUco dictionary, e.g. DICT_5X5_100
    robot_ids: tuple[int, ...]
    target_ids: tuple[int, ...]
    floor_marker_size_m: float
    robot_marker_size_m: float


@dataclass(frozen=True)
class Target:
    id: int
    x_m: float
    y_m: float
    heading_rad: float | None = None  # the heading robots arrive at (None: any); the marker's top points along it


@dataclass(frozen=True)
class Obstacle:
    """An axis-aligned box on the floor."""
    name: str
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class CalibrationTarget:
    """A chessboard of 8 x 6 squares of 35 mm lying on the floor (cameras render it), for calibration."""
    x_m: float
    y_m: float
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class RobotSpec:
    id: int
    udp: str  # "host:port" the robot answers on
    x_m: float
    y_m: float
    heading_rad: float
    body_size_m: float
    height_m: float  # of the marker plate above the floor
    wheel_radius_m: float
    wheelbase_m: float
    encoder_counts_per_rev: int
    motor_no_load_speed_rad_s: float
    motor_time_constant_s: float
    motor_stiction_duty: float
    driver_drop_v: float
    battery_full_v: float
    battery_empty_v: float
    battery_capacity_ah: float
    idle_current_a: float
    stall_current_a: float
    wheel_slip_noise: float
    ota: str = ""  # "host:port" of its OTA endpoint, when not its UDP host's port 8266 (robots sharing a host)

    @property
    def udp_address(self) -> tuple[str, int]:
        return _host_port(self.udp)

    @property
    def ota_address(self) -> tuple[str, int]:  # where it serves OTA updates (espota)
        return _host_port(self.ota) if self.ota else (self.udp_address[0], 8266)


@dataclass(frozen=True)
class CameraSpec:
    name: str
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float  # of the image's x axis from world +x, for the camera looking straight down (-z)
    width_px: int
    height_px: int
    rate_hz: float
    fx_px: float
    fy_px: float
    distortion: tuple[float, ...]  # k1 k2 p1 p2 k3 (OpenCV)
    exposure_s: float
    noise_sigma: float  # grey levels
    vignetting: float  # relative darkening at the corners
    # Tilts from looking straight down (the pose is yaw, then pitch, then roll; sim_bridge/cameras/camera_model.py):
    pitch_rad: float = 0.0  # about the image's x axis: positive turns the optical axis towards the image's top edge
    roll_rad: float = 0.0  # about the image's y axis: positive turns the optical axis towards the image's right edge
    readout_s: float = 0.0  # rolling shutter: first row to last (0: a global shutter)
    frame_encoding: str = "jpeg"  # how its frames travel (protocol/camera_frames.py): "jpeg" or "raw" 8-bit grey


@dataclass(frozen=True)
class Lighting:
    """[lighting]: the cell's light. Lamps on mains ripple at twice its frequency, by flicker_depth
    (relative amplitude); a camera's exposure averages part of it away (sim_bridge/cameras/lighting.py)."""
    level: float = 1.0  # relative to the light the camera gains were set for
    mains_hz: float = 50.0
    flicker_depth: float = 0.0


@dataclass(frozen=True)
class SimSettings:
    seed: int
    physics_rate_hz: float
    clock: str  # one of checks.SIM_CLOCKS
    sim_key_seed: str  # the emulator derives its test keys from it (sim_bridge/emulated_secrets.py)
    zenoh_listen: tuple[str, ...]
    zenoh_connect: tuple[str, ...]


@dataclass(frozen=True)
class ZenohSecurity:
    """[zenoh]: how a real cell's zenoh is secured (camera frames steer robots; the emulator's
    control keys inject faults). Subjects are usernames or certificate common names; the secret
    material (certificates, keys, passwords) is in the secrets file's [zenoh] (cells/secrets_file.py).
    The session that listens (the emulator, or the cell's hub) enforces the access control."""
    tls: bool = True  # every endpoint is tls/...: certificates signed by the cell's CA
    mtls: bool = True  # connecting sessions show a certificate too (their common name is a subject)
    usrpwd: bool = True  # user/password authentication (transport/auth/usrpwd)
    access_control: bool = True  # deny by default; allow what follows and the cell's ordinary traffic
    camera_publishers: tuple[str, ...] = ()  # may publish floorloop/<cell>/camera/<name>/frame
    operators: tuple[str, ...] = ()  # may query .../sim/control/* and .../sim/manipulator/control/*


@dataclass(frozen=True)
class FloorPose:
    x_m: float
    y_m: float
    heading_rad: float


@dataclass(frozen=True)
class MapPosition:
    """A named position on the MiR's map; a charger entry names its charger as parent."""
    name: str
    x_m: float
    y_m: float
    heading_rad: float
    type: str = "robot_position"  # one of checks.MAP_POSITION_TYPES
    parent: str | None = None


@dataclass(frozen=True)
class MirMapSpec:
    """The MiR's floor (x from 0 to width, y from 0 to height), its box obstacles and named positions."""
    name: str
    width_m: float
    height_m: float
    resolution_m: float = 0.1
    obstacles: tuple[Obstacle, ...] = ()  # [[mir.map.obstacle]]
    positions: tuple[MapPosition, ...] = ()  # [[mir.map.position]]


class _MirAddresses:
    """A MiR's REST and Modbus addresses ("host:port" strings) as (host, port)."""
    rest: str
    modbus: str

    @property
    def rest_address(self) -> tuple[str, int]:
        return _host_port(self.rest)

    @property
    def modbus_address(self) -> tuple[str, int]:
        return _host_port(self.modbus)

    @property
    def rest_url(self) -> str:
        """The REST API's root, as the host's MirClient takes it."""
        return "http://%s:%d/api/v2.0.0/" % self.rest_address


@dataclass(frozen=True)
class MirSpec(_MirAddresses):
    map: MirMapSpec
    rest: str = "127.0.0.1:8080"  # host:port of http://HOST:PORT/api/v2.0.0/
    modbus: str = "127.0.0.1:5020"
    user: str = "Distributor"
    start: FloorPose = FloorPose(8.0, 1.5, 0.0)
    battery_percent: float = 80.0


@dataclass(frozen=True)
class MirBaseSpec(_MirAddresses):
    """[[mir_base]]: another MiR on the [mir] base's map, with the same user, its own name and addresses
    (the [mir] base is named "mir"; cells/mir_bases.py lists and checks them all)."""
    name: str
    rest: str  # host:port of http://HOST:PORT/api/v2.0.0/
    modbus: str
    start: FloorPose
    battery_percent: float = 80.0


@dataclass(frozen=True)
class ArmMount:
    """Where the arm's base sits on the MiR's top, in the MiR's frame."""
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float


@dataclass(frozen=True)
class UrSpec:
    host: str = "127.0.0.1"  # the controller's ports are fixed (ur_rtde hard-codes them)
    mount: ArmMount = ArmMount(0.0, 0.0, 0.35, 0.0)


@dataclass(frozen=True)
class GripperSpec:
    slave_id: int = 9
    serial_link: str | None = None  # a stable path for the serial port (a symlink), as /dev/ttyUSB0 would be


@dataclass(frozen=True)
class StationSpec:
    name: str
    kind: str  # one of checks.STATION_KINDS
    modbus: str  # host:port
    charger_position: str | None = None  # for a charger: the MiR map position of its contacts

    @property
    def modbus_address(self) -> tuple[str, int]:
        return _host_port(self.modbus)


@dataclass(frozen=True)
class CellDescription:
    name: str  # the file's stem; names the cell in zenoh keys
    arena: Arena
    markers: Markers
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...]
    robots: tuple[RobotSpec, ...]
    cameras: tuple[CameraSpec, ...]
    sim: SimSettings
    calibration_target: CalibrationTarget | None = None
    mir: MirSpec | None = None
    mir_bases: tuple[MirBaseSpec, ...] = ()  # [[mir_base]]: more MiR bases on the same map (cells/mir_bases.py)
    ur: UrSpec | None = None
    gripper: GripperSpec | None = None
    stations: tuple[StationSpec, ...] = ()
    zenoh: ZenohSecurity | None = None  # None: plain TCP, loopback endpoints only (checks.py)
    wrist_camera: WristCameraSpec | None = None  # these five: what the manipulator sees (cells/sensor_specs.py)
    tof_camera: TofCameraSpec | None = None
    station_bodies: tuple[StationBody, ...] = ()
    mir_fixtures: tuple[MirFixture, ...] = ()
    humans: tuple[Human, ...] = ()
    lighting: Lighting = Lighting()
    laser: LaserSections = LaserSections()  # laser scanners, machines, the local planner (cells/laser_specs.py)
    workpieces: WorkpieceSpec | None = None  # sheets, vacuum module, plug, arm limits (cells/workpiece_specs.py)
    people: HumanSections = HumanSections()  # [[human_walk]], [mir_safety] (cells/human_specs.py)

    @property
    def target_positions_m(self) -> dict[int, tuple[float, float]]:
        """Floor target id -> (x_m, y_m)."""
        return {t.id: (t.x_m, t.y_m) for t in self.targets}

    @property
    def target_marker_poses(self) -> dict[int, tuple[float, float, float]]:
        """Floor target id -> (x_m, y_m, heading_rad) of its marker (heading 0, along +x, when it has none)."""
        return {t.id: (t.x_m, t.y_m, t.heading_rad or 0.0) for t in self.targets}

    def target(self, target_id: int) -> Target:
        for target in self.targets:
            if target.id == target_id:
                return target
        raise KeyError(f"cell {self.name} has no target {target_id} (targets: {[t.id for t in self.targets]})")

    @property
    def robot_ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.robots)

    @property
    def plate_height_m(self) -> float:
        """The robots' marker plate height (one for all robots: the loader checks it)."""
        return self.robots[0].height_m

    def robot(self, robot_id: int) -> RobotSpec:
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise KeyError(f"cell {self.name} has no robot {robot_id} (robots: {list(self.robot_ids)})")

    def camera(self, name: str) -> CameraSpec:
        for camera in self.cameras:
            if camera.name == name:
                return camera
        raise KeyError(f"cell {self.name} has no camera {name!r} (cameras: {[c.name for c in self.cameras]})")


# ------------------------------------------------------------------------------------------ loading

_SECTIONS = {"arena", "markers", "target", "obstacle", "calibration_target", "robot_defaults", "robot",
             "camera_defaults", "camera", "sim", "mir", "ur", "gripper", "station", "zenoh", "wrist_camera",
             "tof_camera", "station_body", "mir_fixture", "human", "lighting", "workpieces", "mir_base"} | LASER_SECTIONS | HUMAN_SECTIONS


def load_cell(path: str | Path = DEFAULT_CELL) -> CellDescription:
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except OSError as error:
        raise CellFileError(path, "", error.strerror or str(error)) from error
    except tomllib.TOMLDecodeError as error:
        raise CellFileError(path, "", f"not valid TOML ({error})") from error
    try:
        cell = _cell(path.stem, raw)
        check_cell(cell)
        check_sensors(cell)
        check_laser(cell)
        check_mir_bases(cell)
        check_humans(cell)
        check_workpieces(cell.workpieces, {s.name for s in cell.stations})
    except Invalid as error:
        raise CellFileError(path, error.key, error.reason) from None
    return cell


def _cell(name: str, raw: dict) -> CellDescription:
    unknown = set(raw) - _SECTIONS
    if unknown:
        raise Invalid(f"[{sorted(unknown)[0]}]", f"unknown section (known: {', '.join(sorted(_SECTIONS))})")
    for section in ("arena", "markers", "sim", "robot"):
        if section not in raw:
            raise Invalid(f"[{section}]", "missing section")
    robot_defaults = _defaults(raw, "robot_defaults", RobotSpec)
    camera_defaults = _defaults(raw, "camera_defaults", CameraSpec)
    return CellDescription(
        name=name,
        arena=_build(Arena, raw["arena"], "[arena]"),
        markers=_build(Markers, raw["markers"], "[markers]"),
        targets=tuple(_build(Target, t, _entry("target", t, "id", k)) for k, t in enumerate(_list(raw, "target"))),
        obstacles=_entries(raw, "obstacle", Obstacle, "name"),
        robots=tuple(_build(RobotSpec, {**robot_defaults, **r}, _entry("robot", r, "id", k))
                     for k, r in enumerate(_list(raw, "robot"))),
        cameras=tuple(_build(CameraSpec, {**camera_defaults, **c}, _entry("camera", c, "name", k))
                      for k, c in enumerate(_list(raw, "camera"))),
        sim=_build(SimSettings, raw["sim"], "[sim]"),
        calibration_target=_optional(raw, "calibration_target", CalibrationTarget),
        mir=_mir(raw["mir"]) if "mir" in raw else None, mir_bases=_entries(raw, "mir_base", MirBaseSpec, "name"),
        ur=_optional(raw, "ur", UrSpec),
        gripper=_optional(raw, "gripper", GripperSpec),
        stations=_entries(raw, "station", StationSpec, "name"),
        zenoh=_optional(raw, "zenoh", ZenohSecurity),
        wrist_camera=_optional(raw, "wrist_camera", WristCameraSpec), tof_camera=_optional(raw, "tof_camera", TofCameraSpec),
        station_bodies=_entries(raw, "station_body", StationBody, "station"),
        mir_fixtures=_entries(raw, "mir_fixture", MirFixture, "name"), humans=_entries(raw, "human", Human, "name"),
        lighting=_optional(raw, "lighting", Lighting) or Lighting(), laser=laser_sections(raw, _entries, _optional),
        workpieces=_optional(raw, "workpieces", WorkpieceSpec), people=human_sections(raw, _entries, _optional))



def _entries(raw: dict, section: str, cls, label: str) -> tuple:
    return tuple(_build(cls, e, _entry(section, e, label, k)) for k, e in enumerate(_list(raw, section)))

def _mir(raw: dict) -> MirSpec:
    if not isinstance(raw, dict):
        raise Invalid("[mir]", "must be a table")
    if "map" not in raw:
        raise Invalid("[mir.map]", "missing section")
    floor = raw["map"]
    if not isinstance(floor, dict):
        raise Invalid("[mir.map]", "must be a table")
    floor = {key: value for key, value in floor.items() if key not in ("obstacle", "position")}
    floor_spec = _build(MirMapSpec, {
        **floor,
        "obstacles": [_build(Obstacle, o, _entry("mir.map.obstacle", o, "name", k))
                      for k, o in enumerate(_list(raw["map"], "obstacle", "[[mir.map.obstacle]]"))],
        "positions": [_build(MapPosition, p, _entry("mir.map.position", p, "name", k))
                      for k, p in enumerate(_list(raw["map"], "position", "[[mir.map.position]]"))]}, "[mir.map]")
    return _build(MirSpec, {**raw, "map": floor_spec}, "[mir]")


def _entry(section: str, raw, label: str, index: int) -> str:
    """How an error names an array entry: by its id or name, else by its place."""
    value = raw.get(label) if isinstance(raw, dict) else None
    return f"[[{section}]] {value if value is not None else f'#{index + 1}'}"


def _list(raw: dict, key: str, where: str | None = None) -> list:
    entries = raw.get(key, [])
    if not isinstance(entries, list):
        raise Invalid(where or f"[[{key}]]", "must be an array of tables")
    return entries


def _optional(raw: dict, key: str, cls):
    return _build(cls, raw[key], f"[{key}]") if key in raw else None


def _defaults(raw: dict, key: str, cls) -> dict:
    defaults = raw.get(key, {})
    if not isinstance(defaults, dict):
        raise Invalid(f"[{key}]", "must be a table")
    names = {f.name for f in fields(cls)}
    for name in defaults:
        if name not in names:
            raise Invalid(f"[{key}] {name}", "unknown key")
    return defaults


def _build(cls, raw, where: str):
    """cls from a TOML table: every key known, every required one there, each of its field's type."""
    if not isinstance(raw, dict):
        raise Invalid(where, "must be a table")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls) if f.init]
    for key in raw:
        if key not in names:
            raise Invalid(f"{where} {key}", f"unknown key (known: {', '.join(names)})")
    for f in fields(cls):
        if f.default is MISSING and f.default_factory is MISSING and f.name not in raw:
            raise Invalid(f"{where} {f.name}", "missing key")
    return cls(**{key: _value(value, hints[key], f"{where} {key}") for key, value in raw.items()})


def _value(value, kind, where: str):
    if is_dataclass(kind) and isinstance(value, kind):
        return value  # built already (the MiR map's parts)
    if isinstance(kind, types.UnionType):  # X | None: TOML has no null, so the value is an X
        kind = next(k for k in typing.get_args(kind) if k is not type(None))
    if typing.get_origin(kind) is tuple:
        if not isinstance(value, list | tuple):
            raise Invalid(where, f"must be an array, not {value!r}")
        item = typing.get_args(kind)[0]
        return tuple(_value(v, item, f"{where}[{k}]") for k, v in enumerate(value))
    if is_dataclass(kind):
        return _build(kind, value, where)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise Invalid(where, f"must be a finite number, not {value!r}")
        return float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise Invalid(where, f"must be {'an integer' if kind is int else f'a {kind.__name__}'}, not {value!r}")
    return value


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)
