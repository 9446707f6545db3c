"""The cell file's checks that its types cannot state: values that make no sense (a wheel of radius
0, a start outside the arena) and entries that must agree (robot ids among the robot markers, a
charger entry naming its charger). The loader (description.py) runs them on every cell it loads."""
from __future__ import annotations

import ipaddress
from typing import TYPE_CHECKING

import cv2

if TYPE_CHECKING:
    from floorloop.cells.description import CellDescription, Markers, MirSpec, Obstacle, SimSettings, ZenohSecurity

STATION_KINDS = ("printer", "laser_cutter", "charger")
MAP_POSITION_TYPES = ("robot_position", "charger", "charger_entry")  # MiR's position types the map may hold
SIM_CLOCKS = ("lockstep", "realtime")
MAX_CAMERA_TILT_RAD = 1.0  # pitch or roll from looking straight down: beyond it the image holds the horizon


class Invalid(Exception):
    """A bad key of a cell file; the loader adds the file's name and raises CellFileError."""

    def __init__(self, key: str, reason: str):
        super().__init__(key, reason)
        self.key, self.reason = key, reason


def check_cell(cell: CellDescription) -> None:
    """What the types cannot say: values that make no sense, and entries that must agree."""
    _positive(cell.arena, "[arena]", "length_m", "width_m")
    _check_markers(cell.markers)
    _unique([t.id for t in cell.targets], "[[target]]", "id")
    for t in cell.targets:
        if t.id not in cell.markers.target_ids:
            raise Invalid(f"[[target]] {t.id} id", f"not among [markers] target_ids {list(cell.markers.target_ids)}")
    for box in cell.obstacles:
        _check_box(box, "[[obstacle]]")
    _check_robots(cell)
    _unique([c.name for c in cell.cameras], "[[camera]]", "name")
    for c in cell.cameras:
        where = f"[[camera]] {c.name}"
        _positive(c, where, "z_m", "width_px", "height_px", "rate_hz", "fx_px", "fy_px")
        if len(c.distortion) != 5:
            raise Invalid(f"{where} distortion", f"is k1 k2 p1 p2 k3 (5 numbers), not {len(c.distortion)}")
        for name in ("pitch_rad", "roll_rad"):
            if not abs(getattr(c, name)) <= MAX_CAMERA_TILT_RAD:
                raise Invalid(f"{where} {name}", f"a ceiling camera tilts at most {MAX_CAMERA_TILT_RAD:.2f} rad, "
                                                 f"not {getattr(c, name)}")
        if not 0.0 <= c.readout_s < 1.0 / c.rate_hz:
            raise Invalid(f"{where} readout_s", f"is from 0 to below one frame period (1 / rate_hz), not {c.readout_s}")
        if c.frame_encoding not in ("jpeg", "raw"):
            raise Invalid(f"{where} frame_encoding", f"is \"jpeg\" or \"raw\", not {c.frame_encoding!r}")
    light = cell.lighting
    if not light.level >= 0.0 or not 0.0 <= light.flicker_depth <= 1.0:
        raise Invalid("[lighting]", f"level is at least 0 and flicker_depth from 0 to 1, not {light.level} and "
                                    f"{light.flicker_depth}")
    _positive(light, "[lighting]", "mains_hz")
    if cell.sim.clock not in SIM_CLOCKS:
        raise Invalid("[sim] clock", f"is one of {', '.join(SIM_CLOCKS)}, not {cell.sim.clock!r}")
    _positive(cell.sim, "[sim]", "physics_rate_hz")
    _check_zenoh(cell.sim, cell.zenoh)
    if cell.mir is not None:
        _check_mir(cell.mir)
    if cell.gripper is not None and not 1 <= cell.gripper.slave_id <= 247:
        raise Invalid("[gripper] slave_id", f"a Modbus RTU slave id is 1 to 247, not {cell.gripper.slave_id}")
    _check_stations(cell)


def _check_markers(markers: Markers) -> None:
    if not markers.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, markers.dictionary):
        raise Invalid("[markers] dictionary", f"{markers.dictionary!r} is not an OpenCV ArUco dictionary")
    _positive(markers, "[markers]", "floor_marker_size_m", "robot_marker_size_m")
    ids = markers.robot_ids + markers.target_ids
    if len(set(ids)) != len(ids):
        raise Invalid("[markers] robot_ids", "marker ids must be unique across robot_ids and target_ids")


def _check_robots(cell: CellDescription) -> None:
    if not cell.robots:
        raise Invalid("[[robot]]", "a cell has at least one robot")
    _unique([r.id for r in cell.robots], "[[robot]]", "id")
    for r in cell.robots:
        where = f"[[robot]] {r.id}"
        if r.id not in cell.markers.robot_ids:
            raise Invalid(f"{where} id", f"not among [markers] robot_ids {list(cell.markers.robot_ids)}")
        _check_address(r.udp, f"{where} udp")
        if not (0 < r.x_m < cell.arena.length_m and 0 < r.y_m < cell.arena.width_m):
            raise Invalid(f"{where} x_m", f"starts at ({r.x_m}, {r.y_m}), outside the arena")
        _positive(r, where, "body_size_m", "height_m", "wheel_radius_m", "wheelbase_m", "encoder_counts_per_rev",
                  "motor_no_load_speed_rad_s", "motor_time_constant_s", "battery_capacity_ah")
        if r.battery_empty_v >= r.battery_full_v:
            raise Invalid(f"{where} battery_empty_v", f"must be below battery_full_v ({r.battery_full_v} V)")
        if r.height_m != cell.plate_height_m:
            raise Invalid(f"{where} height_m", "every robot's marker plate is at one height (the host "
                                                f"localises all robots at {cell.plate_height_m} m)")


def _check_mir(mir: MirSpec) -> None:
    floor = mir.map
    _check_address(mir.rest, "[mir] rest")
    _check_address(mir.modbus, "[mir] modbus")
    _positive(floor, "[mir.map]", "width_m", "height_m", "resolution_m")
    if not (0 <= mir.start.x_m <= floor.width_m and 0 <= mir.start.y_m <= floor.height_m):
        raise Invalid("[mir] start", f"({mir.start.x_m}, {mir.start.y_m}) is off the map's floor")
    if not 0 <= mir.battery_percent <= 100:
        raise Invalid("[mir] battery_percent", f"is 0 to 100, not {mir.battery_percent}")
    for box in floor.obstacles:
        _check_box(box, "[[mir.map.obstacle]]")
    names = [p.name for p in floor.positions]
    _unique(names, "[[mir.map.position]]", "name")
    for p in floor.positions:
        where = f"[[mir.map.position]] {p.name}"
        if p.type not in MAP_POSITION_TYPES:
            raise Invalid(f"{where} type", f"is one of {', '.join(MAP_POSITION_TYPES)}, not {p.type!r}")
        if not (0 < p.x_m < floor.width_m and 0 < p.y_m < floor.height_m):
            raise Invalid(f"{where} x_m", f"({p.x_m}, {p.y_m}) is off the map's floor")
        if (p.type == "charger_entry") != (p.parent is not None) or (p.parent is not None and p.parent not in names):
            raise Invalid(f"{where} parent", "a charger entry names its charger as parent, nothing else has one")


def _check_stations(cell: CellDescription) -> None:
    _unique([s.name for s in cell.stations], "[[station]]", "name")
    positions = {p.name for p in cell.mir.map.positions} if cell.mir is not None else set()
    for s in cell.stations:
        where = f"[[station]] {s.name}"
        if s.kind not in STATION_KINDS:
            raise Invalid(f"{where} kind", f"is one of {', '.join(STATION_KINDS)}, not {s.kind!r}")
        _check_address(s.modbus, f"{where} modbus")
        if s.charger_position is not None and s.charger_position not in positions:
            raise Invalid(f"{where} charger_position", f"{s.charger_position!r} is not a position on the MiR map")


def is_loopback_endpoint(endpoint: str) -> bool:
    """A zenoh endpoint such as tcp/127.0.0.1:7447 or tls/[::1]:7447#iface=lo on a loopback address."""
    address = endpoint.partition("/")[2].split("#")[0].split("?")[0]
    host = address.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_zenoh(sim: SimSettings, security: ZenohSecurity | None) -> None:
    """Without [zenoh] security a session listens on loopback only; with TLS every endpoint is tls/."""
    endpoints = [("zenoh_listen", e) for e in sim.zenoh_listen] + [("zenoh_connect", e) for e in sim.zenoh_connect]
    for name, endpoint in endpoints:
        if security is not None and security.tls and not endpoint.startswith("tls/"):
            raise Invalid(f"[sim] {name}", f"[zenoh] tls is on: {endpoint!r} is not a tls/ endpoint")
        if (security is None or not security.tls) and name == "zenoh_listen" and not is_loopback_endpoint(endpoint):
            raise Invalid(f"[sim] {name}", f"{endpoint!r} is not on loopback: a cell's zenoh carries frames that steer "
                                           "robots, so listening beyond this machine needs [zenoh] tls = true")
    if security is not None and security.mtls and not security.tls:
        raise Invalid("[zenoh] mtls", "mutual TLS needs tls = true")


def _check_box(box: Obstacle, section: str) -> None:
    if not (box.x_min_m < box.x_max_m and box.y_min_m < box.y_max_m):
        raise Invalid(f"{section} {box.name}", "has min >= max")


def _check_address(text: str, where: str) -> None:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise Invalid(where, f"an address is HOST:PORT, not {text!r}")


def _positive(spec, where: str, *names: str) -> None:
    for name in names:
        if not getattr(spec, name) > 0:
            raise Invalid(f"{where} {name}", f"must be positive, not {getattr(spec, name)}")


def _unique(values: list, section: str, key: str) -> None:
    repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
    if repeated:
        raise Invalid(f"{section} {repeated[0]} {key}", "appears more than once")
