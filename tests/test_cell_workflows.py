"""The manipulator's workflows end to end against the emulated devices through their real interfaces
only (the UR5e over ur_rtde, the MiR over REST, the 2F-85 over Modbus RTU on its pty, the stations over
Modbus TCP, the wrist camera's frames over zenoh for the chessboard), measured on the emulator's truth:
- plug-in charging with base parking noise (uniform up to 30 mm and 2 deg, unseen by the host, which
  localises the station by its chessboard), and the refusals before anything moves;
- a jam at the socket (the host's drawing of the socket 6 mm off): the arm's protective stop, one
  retry after re-localising, then the safe abort with the plug back in its holder;
- name-tag sheets printed and cut (FLOORLOOP_CELL_SHEETS, 2 here: the second finds the printer's and the
  cutter's trays cleared by the first; FLOORLOOP_CELL_TAGS a sheet, 2 here), with the print and cut
  placement errors from the sheet's truth and the cycle times on the cell's clock.
Trials: FLOORLOOP_CHARGE_TRIALS (1 here; make scenarios runs 100 through `floorloop cell charge`)."""
import argparse
import dataclasses
import math
import os
import re

import numpy as np
import pytest

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.host.manipulation.cell_frames import working_pose
from floorloop.host.manipulation.charging import Charging, ChargingOptions
from floorloop.host.manipulation.detection import DepthCamera
from floorloop.host.manipulation.localise import WristCamera, locate_by_board
from floorloop.host.manipulation.workflow import WorkflowFailed, WorkflowRun
from floorloop.host.recording import Recorder, read_recording
from floorloop.tools import cell_charging, cell_name_tags, cell_workflows
from floorloop.tools.cell_workflows import connect_manipulator, emulated_manipulator, prepared, watch_people

TRIALS = int(os.environ.get("FLOORLOOP_CHARGE_TRIALS", "1"))
SHEETS = int(os.environ.get("FLOORLOOP_CELL_SHEETS", "2"))
TAGS = int(os.environ.get("FLOORLOOP_CELL_TAGS", "2"))


def near_the_charger(text: str) -> str:
    """The base starts 1.5 m from the charger rather than across the floor (test time)."""
    return text.replace("start = { x_m = 8.0, y_m = 1.5, heading_rad = 0.0 }", "start = { x_m = 2.0, y_m = 6.2, heading_rad = 0.0 }")


@pytest.fixture(scope="module")
def cell():
    with emulated_manipulator(DEFAULT_CELL, near_the_charger) as sim:
        m = connect_manipulator(sim.cell, sim.endpoints)
        camera, depth = WristCamera(sim.session, sim.cell.name), DepthCamera(sim.session, sim.cell.name)
        try:
            prepared(m)
            watch_people(m, sim.session)
            yield sim, m, camera, depth
        finally:
            camera.close()
            depth.close()
            m.close()


def test_plug_in_charging_with_parking_noise_and_the_refusals(cell, tmp_path, capsys):
    sim, m, camera, depth = cell
    args = argparse.Namespace(trials=TRIALS, noise_m=0.03, noise_rad=math.radians(2))
    with Recorder(tmp_path / "charge.jsonl") as recorder:
        cell_charging.write_meta(recorder, sim.cell, "charge", {"trials": TRIALS})
        ok = cell_charging.trials(args, sim, m, camera, depth, np.random.default_rng(5), recorder, tmp_path)
    printed = capsys.readouterr().out
    print(printed)
    assert ok, printed
    records = read_recording(tmp_path / "charge.jsonl")
    trials = [r["detail"] for r in records if r["kind"] == "event" and r["text"].startswith("charge trial")]
    assert len(trials) == TRIALS and all(t["inserted"] and t["charged"] and t["detected"] for t in trials)
    steps = [r for r in records if r["kind"] == "event" and r["text"].startswith("step charging/")]
    assert {"detect the charger", "insert the plug", "charge", "put the plug back"} <= {s["detail"]["step"] for s in steps}
    assert all(s["detail"]["duration_s"] >= 0 for s in steps)


def test_a_jam_at_the_socket_stops_the_arm_and_the_abort_puts_the_plug_back(cell):
    sim, m, camera, _ = cell
    plug = sim.cell.workpieces.plug
    wrong = dataclasses.replace(sim.cell.workpieces, plug=dataclasses.replace(
        plug, socket=dataclasses.replace(plug.socket, x_m=plug.socket.x_m + 0.006)))
    host = dataclasses.replace(m, cell=dataclasses.replace(sim.cell, workpieces=wrong))
    workflow = Charging(host, ChargingOptions(charge_s=1.0), localise=lambda s: locate_by_board(host, s, camera))
    run = WorkflowRun("charging", workflow.steps(), m.sim_time_s, workflow.abort)
    jams_before = sim.truth()["workpieces"]["plug"]["jams"]
    with pytest.raises(WorkflowFailed) as failed:
        run.run()
    truth = sim.truth()
    done = "; ".join(f"{r.step}: {r.status} {r.error}" for r in run.steps_done)
    assert failed.value.step == "insert the plug", f"{failed.value}\n  steps: {done}\n  clock: {truth['clock']}"
    insert = next(r for r in run.steps_done if r.step == "insert the plug")
    jams = truth["workpieces"]["plug"]["jams"] - jams_before
    print(f"{failed.value}\n  attempts {insert.attempts}; jams {jams}; plug {truth['workpieces']['plug']['state']}; "
          f"arm {truth['ur']['safety_mode']}; abort {run.steps_done[-1].status}")
    assert insert.attempts == 2 and jams == 2
    assert truth["workpieces"]["plug"]["state"] == "holder" and run.steps_done[-1].status == "ok"
    assert truth["ur"]["safety_mode"] == "NORMAL"


@pytest.mark.skipif(SHEETS == 0, reason="FLOORLOOP_CELL_SHEETS=0")
def test_name_tag_sheets_printed_and_cut_within_the_bars(tmp_path, capsys):
    code = cell_workflows.main(["name-tags", "--sim", "--sheets", str(SHEETS), "--tags", str(TAGS),
                                *(["--faults"] if os.environ.get("FLOORLOOP_CELL_FAULTS") else []), "--out", str(tmp_path)])
    printed = capsys.readouterr().out
    print(printed)
    assert code == 0, printed
    assert f"| sheets printed and cut, fully automatic | 10 | 10 of 10 | {SHEETS} of {SHEETS} |" in printed
    assert (tmp_path / "name_tags_gantt.png").exists() and (tmp_path / "name_tags_errors.png").exists()
    np.testing.assert_array_less(0, (tmp_path / "name_tags_errors.png").stat().st_size)


def as_installed(text: str, endpoints: dict) -> str:
    """The cell file of a real cell whose devices answer at endpoints (what an installer writes)."""
    rest = endpoints["mir_rest"].removeprefix("http://").split("/")[0]
    text = text.replace('rest = "127.0.0.1:8080"', f'rest = "{rest}"')
    text = text.replace('modbus = "127.0.0.1:5020"', f'modbus = "{endpoints["mir_modbus"]}"')
    text = text.replace('[ur]\nhost = "127.0.0.1"', f'[ur]\nhost = "{endpoints["ur_host"]}"')
    text = text.replace("[gripper]", f'[gripper]\nserial_link = "{endpoints["gripper_serial"]}"', 1)
    for name, address in endpoints["stations"].items():
        text = re.sub(rf'(name = "{name}"\n(?:[^\[\n][^\n]*\n)*?modbus = )"[^"]*"', rf'\g<1>"{address}"', text)
    return text


def low_battery(text: str) -> str:
    """6 %: enough to reach the charger (5 % is kept for that), not for three sheets of name tags."""
    return near_the_charger(text).replace("battery_percent = 80.0", "battery_percent = 6.0", 1)


def test_a_real_cell_at_its_cell_files_addresses_refuses_on_a_low_battery_and_charges(tmp_path, capsys):
    """`floorloop cell` without --sim: the drivers at the cell file's addresses, the MiR's password from the
    secrets file, the cameras from the zenoh network. Three sheets on a battery that cannot finish them are
    refused before anything moves; a charging trial plugs in, and the emulator's truth confirms the plug
    went in and the station delivered charge."""
    with emulated_manipulator(DEFAULT_CELL, low_battery) as sim:
        cell_file, secrets = tmp_path / DEFAULT_CELL.name, tmp_path / "secrets.toml"  # the stem names the cell
        cell_file.write_text(as_installed(low_battery(DEFAULT_CELL.read_text()), sim.endpoints))
        secrets.write_text(f'[mir]\nuser = "{sim.endpoints["mir_user"]}"\npassword = "{sim.endpoints["mir_password"]}"\n')
        secrets.chmod(0o600)
        assert load_cell(cell_file).mir.rest_url == sim.endpoints["mir_rest"]
        on_the_cell = ["--secrets", str(secrets), "--zenoh", sim.endpoint, "--out", str(tmp_path / "out")]
        before = sim.truth()
        refused = cell_workflows.main(["name-tags", str(cell_file), "--sheets", "3", *on_the_cell])
        after_refusal = sim.truth()
        charged = cell_workflows.main(["charge", str(cell_file), "--trials", "1", *on_the_cell])
        after = sim.truth()
    captured = capsys.readouterr()
    printed = captured.out
    print(printed)
    assert refused == 1 and "cannot finish a job of about" in printed, printed + captured.err
    assert math.dist(before["ur"]["tcp_pose_world"][:3], after_refusal["ur"]["tcp_pose_world"][:3]) < 1e-4
    assert math.dist((before["mir"]["x_m"], before["mir"]["y_m"]), (after_refusal["mir"]["x_m"], after_refusal["mir"]["y_m"])) < 1e-3
    assert charged == 0, printed + captured.err
    assert "plug-in charging as the devices report it (the station's contacts, the MiR's battery): 1 of 1" in printed
    assert after["workpieces"]["plug"]["insertions"] > before["workpieces"]["plug"]["insertions"]
    assert after["stations"]["charger"]["delivered_charge_c"] > before["stations"]["charger"]["delivered_charge_c"]


def test_a_real_cell_without_the_mirs_password_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("FLOORLOOP_MIR_PASSWORD", raising=False)
    monkeypatch.delenv("FLOORLOOP_MIR_USER", raising=False)
    empty = tmp_path / "secrets.toml"
    empty.write_text("")
    empty.chmod(0o600)
    assert cell_workflows.main(["charge", str(DEFAULT_CELL), "--secrets", str(empty), "--out", str(tmp_path)]) == 2
    assert "no MiR user and password" in capsys.readouterr().err
    assert cell_workflows.main(["name-tags", str(DEFAULT_CELL), "--faults", "--out", str(tmp_path)]) == 2
    assert "needs --sim" in capsys.readouterr().err


def test_the_second_workshop_moves_each_station_with_its_working_position_and_map_box():
    """cells/workshop_b.toml (make scenarios runs both workflows on it): the printer and the charger stand
    elsewhere than in the default cell, and each one's working pose, map obstacle and expected place for
    the scanners moved with its body, so the workflows meet the same geometry at another place."""
    default, other = load_cell(DEFAULT_CELL), load_cell(DEFAULT_CELL.parent / "workshop_b.toml")
    for station in ("printer", "charger"):
        body = {c.name: next(b for b in c.station_bodies if b.station == station) for c in (default, other)}
        shift = (body[other.name].x_m - body[default.name].x_m, body[other.name].y_m - body[default.name].y_m)
        assert math.hypot(*shift) >= 2.9
        before, after = working_pose(default, station), working_pose(other, station)
        assert after == pytest.approx((before[0] + shift[0], before[1] + shift[1], before[2]), abs=1e-9)
        for cell, (dx, dy) in ((default, (0.0, 0.0)), (other, shift)):
            machine = next((m for m in cell.laser.machines if m.name == station), None)
            if machine is not None:
                assert (machine.x_m, machine.y_m) == pytest.approx((body[default.name].x_m + dx, body[default.name].y_m + dy))
    boxes = {c.name: {o.name: o for o in c.mir.map.obstacles} for c in (default, other)}
    assert boxes[other.name]["printer"].x_min_m == pytest.approx(boxes[default.name]["printer"].x_min_m - 3.0)
    assert other.mir.start != default.mir.start


def test_a_patterns_rotation_is_its_smallest_angle_whichever_way_its_top_edge_points():
    """The cut holes are measured from the sheet's top-right corner: their top edge points along -x, where
    atan2 jumps from pi to -pi (a 0.008 deg turn printed as 359.992 deg before)."""
    nominal = [(0.5225, 0.018), (0.0325, 0.018), (0.5225, 0.346), (0.0325, 0.346)]
    turned = [(x, y - 0.0001 * (0.5225 - x) / 0.49) for x, y in nominal]  # the far end 0.1 mm down: 0.0117 deg
    _, _, rotation = cell_name_tags.marks_error(turned, nominal)
    assert math.degrees(rotation) == pytest.approx(math.degrees(math.atan2(0.0001, 0.49)), abs=1e-6)
