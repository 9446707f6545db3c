"""The wrist camera's calibration chain end to end against `floorloop sim`, by the commands an engineer
runs: `floorloop calibrate wrist-intrinsics`, then `hand-eye --intrinsics`, then `station --intrinsics`.
They drive the emulated UR5e over the real ur_rtde client and read the wrist camera's JPEG frames
(and the ToF's depth frames) over zenoh, as on a real cell. The emulated cell is not the nominal one
the host's cell file describes: its wrist camera's lens differs from the file's (fx, fy, k1, k2), the
camera sits off its nominal mount (3.4 mm, 1.2 deg) and the base is parked off the laser cutter's
working pose (26 mm, 1.6 deg), so a calibration that echoed the cell file would fail. Results are
checked against the emulator's ground truth: the lens it renders with (its cell file), its manipulator
state on zenoh (the sensors' true mounts, the stations' frames, the base's true pose).

Views: FLOORLOOP_ARM_CLI_VIEWS hand-eye views, the issue's 15 by default (with 8 the rotation error ranged
0.012-0.053 deg over eight CI runs, against the 0.05 deg bar; 12 views' pattern has one that cuts the board)."""
import json
import math
import os

import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.cells.sensor_specs import floor_matrix, invert
from floorloop.host.manipulation.calibration_moves import arm_mount
from floorloop.host.vision.board_views import transform_error
from floorloop.host.vision.calibration import CameraIntrinsics
from floorloop.host.vision.hand_eye import HandEyeCalibration
from floorloop.host.vision.station_frames import StationFrame
from floorloop.tools.calibrate import main as calibrate
from floorloop.tools.cell_session import emulated_cell

VIEWS = int(os.environ.get("FLOORLOOP_ARM_CLI_VIEWS", "15"))
LENS_VIEWS = 10
TRUE_CELL = {  # the cell file's line -> the emulated cell's
    "mount = { x_m = 0.0, y_m = -0.085, z_m = 0.045, roll_rad = -0.1, pitch_rad = 0.0, yaw_rad = 1.5708 }":
        "mount = { x_m = 0.0021, y_m = -0.0874, z_m = 0.0462, roll_rad = -0.085, pitch_rad = 0.012, yaw_rad = 1.5608 }",
    "fx_px = 1450.0": "fx_px = 1461.0",
    "fy_px = 1450.0": "fy_px = 1458.5",
    "distortion = [-0.09, 0.06, 0.0, 0.0, 0.0]": "distortion = [-0.083, 0.052, 0.0, 0.0, 0.0]",
    "start = { x_m = 8.0, y_m = 1.5, heading_rad = 0.0 }": "start = { x_m = 12.221, y_m = 3.984, heading_rad = 0.0279 }",
}
WORKING_POSE = (12.2, 4.0, 0.0)  # the laser cutter's working position in the cell file
STATION = "laser_cutter"


def emulated_truth(sim) -> dict:
    for reply in sim.session.get(zenoh_keys.manipulator_control(sim.cell_name, "state"), timeout=5.0):
        return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError("no manipulator state from the emulator")


def test_wrist_camera_calibration_chain_against_the_emulated_cell(tmp_path, capsys):
    text = DEFAULT_CELL.read_text()
    for nominal, true in TRUE_CELL.items():
        assert text.count(nominal) == 1, nominal
        text = text.replace(nominal, true)
    sim_cell = tmp_path / "as_built.toml"  # the cell as it really is; the host keeps the nominal file
    sim_cell.write_text(text)
    out, lens_file = tmp_path / "calibration", tmp_path / "calibration" / "wrist.intrinsics.json"
    with emulated_cell(sim_cell) as (sim, _):
        arm = [str(DEFAULT_CELL), "--zenoh", sim.endpoint, "--ur", sim.endpoints["manipulator"]["ur_host"]]
        assert calibrate(["wrist-intrinsics", *arm, "--out", str(lens_file), "--views", str(LENS_VIEWS)]) == 0
        assert calibrate(["hand-eye", *arm, "--out", str(out), "--views", str(VIEWS),
                          "--intrinsics", str(lens_file)]) == 0
        assert calibrate(["station", STATION, *arm, "--calibration", str(out), "--intrinsics", str(lens_file)]) == 0
        truth = emulated_truth(sim)
    print(capsys.readouterr().out)
    true_lens, nominal = load_cell(sim_cell).wrist_camera, load_cell().wrist_camera

    lens = CameraIntrinsics.load(lens_file)
    k, d = lens.camera_matrix, lens.distortion
    lens_errors = {"fx px": k[0, 0] - true_lens.fx_px, "fy px": k[1, 1] - true_lens.fy_px,
                   "cx px": k[0, 2] - (true_lens.width_px - 1) / 2, "cy px": k[1, 2] - (true_lens.height_px - 1) / 2,
                   "k1": d[0] - true_lens.distortion[0], "k2": d[1] - true_lens.distortion[1]}
    print(f"wrist lens from {len(lens.per_view_errors_px)} arm-driven views against the emulated lens (the cell "
          f"file's is fx {nominal.fx_px - true_lens.fx_px:+.1f} px, k1 {nominal.distortion[0] - true_lens.distortion[0]:+.3f} "
          "off it): " + ", ".join(f"{name} {error:+.4f}" for name, error in lens_errors.items()))

    sensors = truth["vision"]["sensors"]
    wrist_truth = np.array(sensors["wrist"]["camera_to_flange"])
    off_m, off_rad = transform_error(nominal.mount.matrix(), wrist_truth)
    hand_eye = HandEyeCalibration.load(out / "wrist.hand_eye.json")
    print(f"the true wrist mount is {off_m * 1000:.2f} mm and {math.degrees(off_rad):.2f} deg off the cell file's;\n"
          f"hand-eye through floorloop sim, {hand_eye.views} views, measured lens, camera -> flange against ground truth:")
    for method, solved in hand_eye.methods.items():
        if "error" not in solved:
            error_m, error_rad = transform_error(np.array(solved["camera_to_flange"]), wrist_truth)
            print(f"  {method:12s} {error_m * 1000:8.4f} mm {math.degrees(error_rad):8.4f} deg"
                  + ("  (default)" if method == hand_eye.method else ""))
    translation_m, rotation_rad = transform_error(hand_eye.camera_to_flange, wrist_truth)
    tof = json.loads((out / "tof.to_wrist.json").read_text())
    tof_m, tof_rad = transform_error(np.array(tof["tof_to_camera"]),
                                     invert(wrist_truth) @ np.array(sensors["tof"]["camera_to_flange"]))
    print(f"  ToF -> wrist camera from {tof['views']} views: {tof_m * 1000:.2f} mm {math.degrees(tof_rad):.3f} deg")

    station = StationFrame.load(out / f"station_{STATION}.json")
    mir = truth["mir"]
    base_to_world = floor_matrix(mir["x_m"], mir["y_m"], mir["heading_rad"]) @ arm_mount(load_cell())
    station_truth = invert(base_to_world) @ np.array(truth["vision"]["stations_to_world"][STATION])
    station_m, station_rad = transform_error(station.station_to_base, station_truth)
    parked_m = math.hypot(mir["x_m"] - WORKING_POSE[0], mir["y_m"] - WORKING_POSE[1])
    print(f"station {STATION}, base parked {parked_m * 1000:.0f} mm and "
          f"{math.degrees(mir['heading_rad'] - WORKING_POSE[2]):.1f} deg off its working pose, {station.views} views: "
          f"{station_m * 1000:.4f} mm {math.degrees(station_rad):.4f} deg from ground truth")

    assert abs(lens_errors["fx px"]) < 3 and abs(lens_errors["fy px"]) < 3 and abs(lens_errors["k1"]) < 0.005
    assert off_m > 0.002 and math.degrees(off_rad) > 0.5  # the emulated mount really is off the file's
    assert parked_m > 0.02
    assert hand_eye.views == VIEWS and hand_eye.date
    assert translation_m <= 0.0005 and math.degrees(rotation_rad) <= 0.05
    assert tof["views"] >= 3 and tof_m <= 0.003 and math.degrees(tof_rad) <= 0.3
    assert station.views >= 3 and station_m <= 0.0003 and math.degrees(station_rad) <= 0.1
