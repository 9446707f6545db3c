"""The example cell with two MiR bases (cells/two_bases.toml): it loads with both bases at their own
addresses (none shared with each other or with the default cell, so both cells can run at once), and each
base, parked at a machine's working position with the other base beside it as clutter in its scans,
identifies the machine by point counts and by ICP (host/vision/scan_identification.py; the global
registration's answer is printed beside them: from no initial pose it misses some views, see
tests/test_scan_identification.py for its rate)."""
import math
from pathlib import Path

import pytest

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.cells.mir_bases import mir_base, mir_bases
from floorloop.cells.sensor_specs import floor_matrix
from floorloop.host.vision.scan_identification import METHODS, candidates_from_cell, expected_place, scan_points_world
from floorloop.sim_bridge.sensors.laser_devices import LaserScanners

CELL = Path(__file__).resolve().parents[1] / "cells" / "two_bases.toml"


def addresses(cell):
    return {address for base in mir_bases(cell) for address in (base.rest, base.modbus)}


def test_the_two_bases_cell_loads_with_its_own_addresses():
    cell = load_cell(CELL)
    bases = mir_bases(cell)
    assert [b.name for b in bases] == ["mir", "mir_b"]
    assert len(addresses(cell)) == 4  # two REST and two Modbus servers, none shared
    assert not addresses(cell) & addresses(load_cell(DEFAULT_CELL))
    b = mir_base(cell, "mir_b")
    assert (b.start.x_m, b.start.y_m) == (9.0, 4.0) and cell.laser.fleet.local_planner == "dwa_passing"


@pytest.mark.parametrize("machine, position", [("printer", "Printer"), ("laser_cutter", "Laser cutter")])
def test_each_base_identifies_the_machine_with_the_other_base_beside_it(machine, position):
    cell = load_cell(CELL)
    scanners = LaserScanners(cell, lambda: None, 5)
    at = next(p for p in cell.mir.map.positions if p.name == position)
    # Backed off 0.3 m from the working position; the other base 1.2 m to the side of it.
    x, y = at.x_m - 0.3 * math.cos(at.heading_rad), at.y_m - 0.3 * math.sin(at.heading_rad)
    side = at.heading_rad + math.pi / 2
    scanners.scene.place_base("mir_b", x + 1.2 * math.cos(side), y + 1.2 * math.sin(side), at.heading_rad)
    scans = [scanners.scan(name, floor_matrix(x, y, at.heading_rad), 0.0, 1) for name in ("front", "rear")]
    points, eye = scan_points_world(scans)
    place, model = expected_place(cell, machine)
    answers = {name: method().identify(points, place, candidates_from_cell(cell), tuple(eye))
               for name, method in METHODS.items()}
    for name, answer in answers.items():
        print(f"{machine}: {answer.model or answer.reason} by {name} ({answer.scores})")
    assert answers["point counts"].model == answers["ICP"].model == model.name
