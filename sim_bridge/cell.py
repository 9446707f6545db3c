"""The cell description (TOML, e.g. cells/default.toml): arena, markers, targets, obstacles, robots,
cameras and the sim's settings, in SI units. Robot entries inherit [robot_defaults] and camera
entries [camera_defaults]; an entry may override any default."""
from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import MISSING, dataclass, fields
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CELL = REPO / "cells" / "default.toml"


class CellError(ValueError):
    """The cell file is missing something or holds a value that makes no sense."""


@dataclass(frozen=True)
class Arena:
    length_m: float
    width_m: float
    floor_texture_seed: int = 0


@dataclass(frozen=True)
class Markers:
    dictionary: str
    robot_ids: tuple[int, ...]
    target_ids: tuple[int, ...]
    floor_marker_size_m: float
    robot_marker_size_m: float


@dataclass(frozen=True)
class Target:
    id: int
    x_m: float
    y_m: float


@dataclass(frozen=True)
class Obstacle:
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
    udp: str  # "host:port" the emulated robot answers on
    x_m: float
    y_m: float
    heading_rad: float
    body_size_m: float
    height_m: float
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

    @property
    def udp_address(self) -> tuple[str, int]:
        host, _, port = self.udp.rpartition(":")
        return host, int(port)


@dataclass(frozen=True)
class CameraSpec:
    name: str
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    width_px: int
    height_px: int
    rate_hz: float
    fx_px: float
    fy_px: float
    distortion: tuple[float, ...]
    exposure_s: float
    noise_sigma: float
    vignetting: float


@dataclass(frozen=True)
class SimSettings:
    seed: int
    physics_rate_hz: float
    clock: str  # "lockstep" or "realtime"
    sim_key_seed: str
    zenoh_listen: tuple[str, ...]
    zenoh_connect: tuple[str, ...]


@dataclass(frozen=True)
class Cell:
    arena: Arena
    markers: Markers
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...]
    robots: tuple[RobotSpec, ...]
    cameras: tuple[CameraSpec, ...]
    sim: SimSettings
    calibration_target: CalibrationTarget | None = None

    def sim_robot_key(self, robot_id: int) -> bytes:
        """The emulated robot's protocol key: derived, so tests and the sim agree without a secrets file."""
        return hashlib.sha256(f"{self.sim.sim_key_seed}/{robot_id}".encode()).digest()


def _build(cls, raw: dict, where: str):
    names = {f.name for f in fields(cls)}
    required = {f.name for f in fields(cls) if f.default is MISSING}
    unknown = set(raw) - names
    missing = required - set(raw)
    if unknown or missing:
        raise CellError(f"{where}: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
    return cls(**values)


def _check(cell: Cell) -> None:
    a = cell.arena
    ids = [r.id for r in cell.robots]
    if len(set(ids)) != len(ids) or not set(ids) <= set(cell.markers.robot_ids):
        raise CellError(f"robot ids {ids} must be unique and among the robot marker ids")
    for r in cell.robots:
        if not (0 < r.x_m < a.length_m and 0 < r.y_m < a.width_m):
            raise CellError(f"robot {r.id} starts outside the arena")
        if r.battery_empty_v >= r.battery_full_v or r.wheel_radius_m <= 0 or r.wheelbase_m <= 0:
            raise CellError(f"robot {r.id}: impossible physical parameters")
    for t in cell.targets:
        if t.id not in cell.markers.target_ids:
            raise CellError(f"target {t.id} is not among the target marker ids")
    for c in cell.cameras:
        if len(c.distortion) != 5 or c.rate_hz <= 0 or c.z_m <= 0:
            raise CellError(f"camera {c.name}: distortion is k1 k2 p1 p2 k3, rate and height positive")
    if cell.sim.clock not in ("lockstep", "realtime"):
        raise CellError(f"sim.clock is lockstep or realtime, not {cell.sim.clock!r}")
    if not math.isfinite(cell.sim.physics_rate_hz) or cell.sim.physics_rate_hz <= 0:
        raise CellError("sim.physics_rate_hz must be positive")


def load_cell(path: str | Path = DEFAULT_CELL) -> Cell:
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    robot_defaults = raw.get("robot_defaults", {})
    camera_defaults = raw.get("camera_defaults", {})
    cell = Cell(
        arena=_build(Arena, raw["arena"], "[arena]"),
        markers=_build(Markers, raw["markers"], "[markers]"),
        targets=tuple(_build(Target, t, "[[target]]") for t in raw.get("target", [])),
        obstacles=tuple(_build(Obstacle, o, "[[obstacle]]") for o in raw.get("obstacle", [])),
        robots=tuple(_build(RobotSpec, {**robot_defaults, **r}, f"[[robot]] {r.get('id')}") for r in raw["robot"]),
        cameras=tuple(_build(CameraSpec, {**camera_defaults, **c}, f"[[camera]] {c.get('name')}")
                      for c in raw.get("camera", [])),
        sim=_build(SimSettings, raw["sim"], "[sim]"),
        calibration_target=(_build(CalibrationTarget, raw["calibration_target"], "[calibration_target]")
                            if "calibration_target" in raw else None),
    )
    _check(cell)
    return cell
