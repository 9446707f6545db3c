"""A second MiR base in the cell ([[mir_base]], cells/mir_bases.py; sim_bridge/cell_bases.py): the cell
file's entry and its checks, both bases served by the same REST and Modbus code at their own addresses
(real HTTP through httpx and the host's MirClient, real Modbus through pymodbus), a mission on one
moving only that one (ground truth: the emulators' poses), and each base in the other's laser scans at
its true pose."""
import math
import socket
from pathlib import Path

import httpx
import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient
from scipy.optimize import least_squares

from floorloop.cells.description import DEFAULT_CELL, CellFileError, load_cell
from floorloop.cells.mir_bases import mir_base, mir_bases
from floorloop.host.drivers.mir import MirClient, auth_header
from floorloop.host.drivers.mir_modbus import MirModbus
from floorloop.host.vision.scan_identification import scan_points_world
from floorloop.protocol.laser_scans import decode_scan, encode_scan
from floorloop.sim_bridge.cell_bases import CellBases
from floorloop.sim_bridge.clock import SimClock
from floorloop.sim_bridge.emulated_secrets import sim_mir_password
from floorloop.sim_bridge.sensors.scene import MIR_BODY_M
from floorloop.tools import mir_cli

SPEED = 10.0
B_START = (10.5, 1.5, math.pi)  # facing the [mir] base at (8.0, 1.5), 2.5 m ahead of it
B_GOAL = (10.5, 4.2, math.pi / 2)


def free_ports(count: int) -> list[int]:
    sockets = [socket.socket() for _ in range(count)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def base_entry(name="mir_b", rest="127.0.0.1:8090", modbus="127.0.0.1:5030", start=B_START, battery=55.0) -> str:
    return (f'\n[[mir_base]]\nname = "{name}"\nrest = "{rest}"\nmodbus = "{modbus}"\n'
            f"start = {{ x_m = {start[0]}, y_m = {start[1]}, heading_rad = {start[2]} }}\nbattery_percent = {battery}\n")


def write_cell(tmp_path: Path, text: str, name: str = "two_bases") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.fixture
def two_bases(tmp_path) -> Path:
    """The default cell with its [mir] base and a second one, all four servers on free ports."""
    a_rest, a_modbus, b_rest, b_modbus = free_ports(4)
    text = DEFAULT_CELL.read_text().replace('"127.0.0.1:8080"', f'"127.0.0.1:{a_rest}"', 1)
    text = text.replace('"127.0.0.1:5020"', f'"127.0.0.1:{a_modbus}"', 1)
    return write_cell(tmp_path, text + base_entry(rest=f"127.0.0.1:{b_rest}", modbus=f"127.0.0.1:{b_modbus}"))


def test_the_cell_file_lists_its_bases(two_bases):
    assert [b.name for b in mir_bases(load_cell())] == ["mir"]  # the default cell: its one base, unchanged
    cell = load_cell(two_bases)
    b = mir_base(cell, "mir_b")
    assert [x.name for x in mir_bases(cell)] == ["mir", "mir_b"]
    assert (b.start.x_m, b.start.y_m, b.battery_percent) == (10.5, 1.5, 55.0)
    assert b.rest_url == "http://%s:%d/api/v2.0.0/" % b.rest_address
    with pytest.raises(KeyError, match="no MiR base 'mir_c'"):
        mir_base(cell, "mir_c")


@pytest.mark.parametrize("entries, key, reason", [
    (base_entry() + base_entry(rest="127.0.0.1:8091", modbus="127.0.0.1:5031", start=(12.0, 6.0, 0.0)),
     "[[mir_base]] mir_b name", "more than once"),
    (base_entry(name="mir"), "[[mir_base]] mir name", "the [mir] base's name"),
    (base_entry(name="base/b"), "[[mir_base]] base/b name", "letters, digits"),
    (base_entry(rest="127.0.0.1:8080"), "[[mir_base]] mir_b rest", "[mir] rest's address too"),
    (base_entry(modbus="0.0.0.0:5021"), "[[mir_base]] mir_b modbus", "[[station]] printer modbus's address too"),
    (base_entry(rest="127.0.0.1:30004"), "[[mir_base]] mir_b rest", "[ur] host (its fixed port 30004)'s address"),
    (base_entry(rest="127.0.0.1:5030"), "[[mir_base]] mir_b modbus", "[[mir_base]] mir_b rest's address too"),
    (base_entry() + base_entry(name="mir_c", modbus="127.0.0.1:5031", start=(12.0, 6.0, 0.0)),
     "[[mir_base]] mir_c rest", "[[mir_base]] mir_b rest's address too"),
    (base_entry(rest="localhost"), "[[mir_base]] mir_b rest", "HOST:PORT"),
    (base_entry(start=(20.0, 1.5, 0.0)), "[[mir_base]] mir_b start", "off the map"),
    (base_entry(start=(8.5, 1.8, 0.0)), "[[mir_base]] mir_b start", "overlap"),
    (base_entry(battery=120.0), "[[mir_base]] mir_b battery_percent", "0 to 100"),
    (base_entry().replace("battery_percent", "battery"), "[[mir_base]] mir_b battery", "unknown key"),
    ('\n[[mir_base]]\nname = "mir_b"\nrest = "127.0.0.1:8090"\n', "[[mir_base]] mir_b modbus", "missing key"),
])
def test_bad_entries_are_refused_naming_the_key(tmp_path, entries, key, reason):
    with pytest.raises(CellFileError) as error:
        load_cell(write_cell(tmp_path, DEFAULT_CELL.read_text() + entries))
    assert error.value.key == key and reason in error.value.reason, str(error.value)


def test_a_base_needs_the_mir_section(tmp_path):
    text = (DEFAULT_CELL.parent / "tilted_three.toml").read_text()  # a cell without [mir]
    with pytest.raises(CellFileError) as error:
        load_cell(write_cell(tmp_path, text + base_entry()))
    assert error.value.key == "[[mir_base]] mir_b" and "[mir] section" in error.value.reason, str(error.value)


def outline_distance(points: np.ndarray, pose) -> np.ndarray:
    """Signed distance (m) of world points (k, 2) from a base's footprint at pose (x, y, heading)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    local = (points - pose[:2]) @ np.array([[c, -s], [s, c]])
    q = np.abs(local) - np.array(MIR_BODY_M) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def seen_base(bases: CellBases, viewer: str, seen: str, truth) -> dict:
    """The viewer's scans (every scanner, through the wire format): the returns on the seen base's outline and
    the pose that fits them best (started 0.1 m and 3 deg off the truth)."""
    scanners = bases.scanners[viewer]
    at = bases.base_in_world(viewer)
    scans = [decode_scan(encode_scan(scanners.scan(spec.name, at, 0.0, 1))) for spec in bases.cell.laser.scanners]
    points, _ = scan_points_world(scans)  # the level safety scanners (the tilted one sees the floor)
    on = points[np.abs(outline_distance(points, np.array(truth))) < 0.15]
    fit = least_squares(lambda p: outline_distance(on, p), np.array(truth) + [0.1, -0.1, math.radians(3)],
                        loss="soft_l1", f_scale=0.03) if len(on) >= 3 else None
    return {"points": len(on), "fit": None if fit is None else fit.x,
            "median_m": float(np.median(np.abs(outline_distance(on, np.array(truth))))) if len(on) else math.nan}


def test_two_bases_at_their_own_addresses_move_and_see_each_other(two_bases, capsys):
    cell = load_cell(two_bases)
    password = sim_mir_password(cell)
    clock = SimClock(SPEED, max_lag_s=SPEED, name="two-bases-clock")
    bases = CellBases(cell, clock, password)
    bases.add_scanners(cell.sim.seed)
    bases.start(clock)
    clock.start()
    try:
        a, b = bases.emulators["mir"], bases.emulators["mir_b"]
        for name, emulator in bases.emulators.items():  # the addresses the cell file gives them
            spec = mir_base(cell, name)
            assert emulator.endpoints() == {"rest": spec.rest_url, "modbus": spec.modbus_address}
        a_start = a.pose()
        statuses = {}
        for name in ("mir", "mir_b"):  # plain HTTP and plain Modbus at each base's own address
            spec = mir_base(cell, name)
            reply = httpx.get(spec.rest_url + "status", timeout=10,
                              headers={"Authorization": auth_header(cell.mir.user, password)})  # Basic, sha256
            assert reply.status_code == 200, reply.text
            statuses[name] = reply.json()
            modbus = ModbusTcpClient(spec.modbus_address[0], port=spec.modbus_address[1], timeout=5)
            assert modbus.connect()
            battery = modbus.read_holding_registers(40007, count=1).registers[0]  # 40008 battery %, wire offset 1
            modbus.close()
            assert battery == round(spec.battery_percent), (name, battery)
            assert statuses[name]["battery_percentage"] == pytest.approx(spec.battery_percent, abs=0.5)
            assert (statuses[name]["position"]["x"], statuses[name]["position"]["y"]) == pytest.approx(
                (spec.start.x_m, spec.start.y_m), abs=1e-3)
        assert statuses["mir_b"]["robot_name"] == "mir_b" and statuses["mir"]["robot_name"] != "mir_b"

        # A mission on B, through the host's drivers by B's address: B drives, A stays where it was.
        with MirClient(mir_base(cell, "mir_b").rest_url, cell.mir.user, password) as client:
            entry = client.move_to_coordinate(*B_GOAL, timeout_s=60.0)
            assert entry.finished_ok, entry
        b_end, a_end = b.pose(), a.pose()
        b_error = math.hypot(b_end.x_m - B_GOAL[0], b_end.y_m - B_GOAL[1])
        a_moved = math.hypot(a_end.x_m - a_start.x_m, a_end.y_m - a_start.y_m)
        with MirModbus(*mir_base(cell, "mir_b").modbus_address) as b_modbus, \
                MirModbus(*mir_base(cell, "mir").modbus_address) as a_modbus:
            b_plc, a_plc = b_modbus.status(), a_modbus.status()
        assert (b_plc.x_m, b_plc.y_m) == pytest.approx((b_end.x_m, b_end.y_m), abs=0.05)  # B's map: B's position
        assert (a_plc.x_m, a_plc.y_m) == pytest.approx((a_start.x_m, a_start.y_m), abs=1e-3)
        assert a_plc.missions_pending == 0 and a.state_dict()["mission_queue_id"] is None
        print(f"\nmission on mir_b: mir_b ends {b_error:.3f} m from its goal, mir moved {a_moved:.6f} m")
        assert b_error < 0.15 and a_moved < 1e-6
        # Each base in the other's laser scans (the coupling runs on the clock), at its true pose now.
        clock.stop()  # the coupling stops with it: the bases stay placed where they are now
        for viewer, seen in (("mir", "mir_b"), ("mir_b", "mir")):
            truth = bases.emulators[seen].pose()
            found = seen_base(bases, viewer, seen, (truth.x_m, truth.y_m, truth.heading_rad))
            fit = found["fit"]
            off_m = math.hypot(fit[0] - truth.x_m, fit[1] - truth.y_m)
            off_deg = math.degrees(math.remainder(fit[2] - truth.heading_rad, math.tau))
            print(f"{viewer} sees {seen}: {found['points']} returns on its outline, median {found['median_m'] * 1000:.1f}"
                  f" mm off it; fitted pose {off_m * 1000:.1f} mm, {off_deg:.2f} deg from the truth")
            noise_m = bases.cell.laser.scanners[0].range_noise_m  # along the beam, 1 sigma
            assert found["points"] >= 20 and found["median_m"] < noise_m  # |N(0, sigma)|'s median: 0.67 sigma
            assert off_m < 0.03 and abs(off_deg) < 2.0
            bases.scanners[viewer].scene.remove_base(seen)  # without it there: nothing on that outline
            assert seen_base(bases, viewer, seen, (truth.x_m, truth.y_m, truth.heading_rad))["points"] == 0
    finally:
        clock.stop()
        bases.stop()
    out = capsys.readouterr().out
    with capsys.disabled():
        print(out, end="")


def test_floorloop_mir_picks_a_base_by_name(two_bases, capsys, monkeypatch):
    cell = load_cell(two_bases)
    password = sim_mir_password(cell)
    clock = SimClock(SPEED, max_lag_s=SPEED, name="two-bases-cli-clock")
    bases = CellBases(cell, clock, password)
    bases.start(clock)
    clock.start()
    monkeypatch.setenv("FLOORLOOP_MIR_USER", cell.mir.user)
    monkeypatch.setenv("FLOORLOOP_MIR_PASSWORD", password)
    try:
        assert mir_cli.main(["--cell", str(two_bases), "mir_b", "status"]) == 0
        assert "x 10.500 m  y 1.500 m" in capsys.readouterr().out
        assert mir_cli.main(["--cell", str(two_bases), "mir", "status"]) == 0
        assert "x 8.000 m  y 1.500 m" in capsys.readouterr().out
        assert mir_cli.main(["--cell", str(two_bases), "mir_c", "status"]) == 2
        assert "no MiR base 'mir_c'" in capsys.readouterr().err
        assert mir_cli.main(["--cell", str(two_bases.parent / "missing.toml"), "mir_b", "status"]) == 2
        assert "missing.toml" in capsys.readouterr().err
    finally:
        clock.stop()
        bases.stop()


def test_the_manipulator_process_serves_both_bases(two_bases):
    """manipulator.py (what `floorloop sim` starts): the second base's endpoints and state, and a fault on it alone."""
    from floorloop.sim_bridge.manipulator import ManipulatorCell

    cell = ManipulatorCell(load_cell(two_bases), ports="any")
    cell.start()
    try:
        endpoints = cell.endpoints()
        b_rest = endpoints["mir_bases"]["mir_b"]["rest"]
        assert b_rest != endpoints["mir_rest"] and endpoints["mir_bases"]["mir_b"]["modbus"] != endpoints["mir_modbus"]
        with MirClient(b_rest, endpoints["mir_user"], endpoints["mir_password"]) as client:
            assert (client.status().x_m, client.status().y_m) == pytest.approx(B_START[:2], abs=1e-3)
        cell.inject_fault({"kind": "mir_estop", "active": True, "base": "mir_b"})
        state = cell.state_dict()
        assert state["mir_bases"]["mir_b"]["state_id"] == 10 and state["mir"]["state_id"] != 10  # 10: EmergencyStop
        assert "laser" in state["mir_bases"]["mir_b"]
        with pytest.raises(ValueError, match="no MiR base 'mir_c'"):
            cell.inject_fault({"kind": "mir_estop", "active": True, "base": "mir_c"})
        seen = {b.name for b in cell.scanners.scene.bodies(0.0, cell.bases.base_in_world("mir"))}
        assert "base/mir_b" in seen and "base/mir" not in seen
    finally:
        cell.stop()


def test_the_docs_example_loads(tmp_path):
    """docs/devices.md's [[mir_base]] example is a valid entry of the default cell."""
    docs = (DEFAULT_CELL.parents[1] / "docs" / "devices.md").read_text()
    section = docs[docs.index("### More MiR bases"):]
    example = section[section.index("```toml\n") + 8:section.index("```\n", section.index("```toml\n") + 8)]
    cell = load_cell(write_cell(tmp_path, DEFAULT_CELL.read_text() + "\n" + example))
    assert [b.name for b in mir_bases(cell)] == ["mir", "mir_b"]
