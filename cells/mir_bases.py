"""The cell's MiR bases: the [mir] base (named "mir") and any [[mir_base]] entries, more MiRs on the
same map with the same user, each with its own name, start pose, battery and REST and Modbus addresses:

    [[mir_base]]
    name = "mir_b"
    rest = "127.0.0.1:8090"      # http://HOST:PORT/api/v2.0.0/
    modbus = "127.0.0.1:5030"
    start = { x_m = 11.0, y_m = 1.5, heading_rad = 3.1416 }
    battery_percent = 60.0

`mir_bases(cell)` lists them all ([mir] first), `mir_base(cell, name)` finds one, `base.rest_url` is
its REST API's URL; `check_mir_bases` is the loader's check (a CellFileError names the entry and key).
"""
from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

from floorloop.cells.checks import Invalid, _check_address

if TYPE_CHECKING:
    from floorloop.cells.description import CellDescription, MirBaseSpec

PRIMARY_BASE = "mir"  # the [mir] base's name (zenoh keys: floorloop/<cell>/base/mir/...)
# Two bases whose start positions are closer than their footprint circles (0.89 m x 0.58 m: 0.53 m
# radius each) would start inside each other.
START_CLEARANCE_M = 2 * math.hypot(0.89, 0.58) / 2
_NAME = re.compile(r"[A-Za-z0-9_-]+")  # a zenoh key chunk and a command-line word
_ANY_HOST = {"0.0.0.0", "::", ""}
UR_FIXED_PORTS = (29999, 30001, 30002, 30003, 30004, 63352)  # dashboard, scripts, RTDE, the URCap gripper's


def mir_bases(cell: CellDescription) -> tuple[MirBaseSpec, ...]:
    """Every MiR base of the cell, the [mir] base first (as a MirBaseSpec named "mir"); () without [mir]."""
    from floorloop.cells.description import MirBaseSpec  # description.py imports this module

    if cell.mir is None:
        return ()
    mir = cell.mir
    return (MirBaseSpec(PRIMARY_BASE, mir.rest, mir.modbus, mir.start, mir.battery_percent), *cell.mir_bases)


def mir_base(cell: CellDescription, name: str) -> MirBaseSpec:
    for base in mir_bases(cell):
        if base.name == name:
            return base
    raise KeyError(f"cell {cell.name} has no MiR base {name!r} (bases: {[b.name for b in mir_bases(cell)]})")


def check_mir_bases(cell: CellDescription) -> None:
    """Names unique and usable in keys, addresses well formed and not shared with another base's or a
    station's, starts on the map's floor and apart, batteries 0-100 %."""
    if not cell.mir_bases:
        return
    if cell.mir is None:
        raise Invalid(f"[[mir_base]] {cell.mir_bases[0].name}", "needs a [mir] section (the map and user it shares)")
    floor = cell.mir.map
    seen: dict[str, str] = {}
    for base in cell.mir_bases:
        where = f"[[mir_base]] {base.name}"
        if not _NAME.fullmatch(base.name):
            raise Invalid(f"{where} name", "is letters, digits, _ and - (it names the base in zenoh keys and commands)")
        if base.name in seen or base.name == PRIMARY_BASE:
            raise Invalid(f"{where} name", "appears more than once" if base.name in seen
                          else f"{PRIMARY_BASE!r} is the [mir] base's name")
        seen[base.name] = where
        _check_address(base.rest, f"{where} rest")
        _check_address(base.modbus, f"{where} modbus")
        if not (0 <= base.start.x_m <= floor.width_m and 0 <= base.start.y_m <= floor.height_m):
            raise Invalid(f"{where} start", f"({base.start.x_m}, {base.start.y_m}) is off the map's floor")
        if not 0 <= base.battery_percent <= 100:
            raise Invalid(f"{where} battery_percent", f"is 0 to 100, not {base.battery_percent}")
    bases = mir_bases(cell)
    _check_starts(bases)
    _check_addresses(cell, bases)


def _where(base: MirBaseSpec) -> str:
    return "[mir]" if base.name == PRIMARY_BASE else f"[[mir_base]] {base.name}"


def _check_starts(bases) -> None:
    for k, base in enumerate(bases):
        for other in bases[:k]:
            apart = math.hypot(base.start.x_m - other.start.x_m, base.start.y_m - other.start.y_m)
            if apart < START_CLEARANCE_M:
                raise Invalid(f"{_where(base)} start", f"{apart:.2f} m from {_where(other)}'s start: the bodies "
                                                       f"overlap (at least {START_CLEARANCE_M:.2f} m)")


def _check_addresses(cell: CellDescription, bases) -> None:
    """Two servers cannot listen on one host and port (port 0: any free one, never a clash)."""
    taken: list[tuple[str, int, str]] = [(*s.modbus_address, f"[[station]] {s.name} modbus") for s in cell.stations]
    if cell.ur is not None:
        taken += [(cell.ur.host, port, f"[ur] host (its fixed port {port})") for port in UR_FIXED_PORTS]
    for base in bases:
        for key in ("rest", "modbus"):
            host, port = getattr(base, f"{key}_address")
            for other_host, other_port, other in taken:
                if port != 0 and port == other_port and (host == other_host or {host, other_host} & _ANY_HOST):
                    raise Invalid(f"{_where(base)} {key}", f"{host}:{port} is {other}'s address too")
            taken.append((host, port, f"{_where(base)} {key}"))
