"""The mobile manipulator's eyes against the emulated cell's ground truth (views rendered in-process
by sim_bridge/sensors through the cell's scene, the arm's poses checked against the UR5e's inverse
kinematics): hand-eye calibration by OpenCV's five methods on the same 15 views, the ToF camera's
transform to the wrist camera, station localisation from each station's chessboard with the base
parked off its working pose (clean, with the lens measured rather than nominal, under a dim-light
fault), and the bad input every calibration must refuse with a clear error and no file.

Trials per station and condition: FLOORLOOP_STATION_TRIALS (3 in `make test`; `make scenarios` runs 30)."""
import math
import os

import numpy as np
import pytest
from wrist_views import WristRig

from floorloop.cells.description import load_cell
from floorloop.cells.sensor_specs import floor_matrix, invert
from floorloop.host.manipulation.calibration_moves import (
    board_centre,
    flange_target,
    hand_eye_board,
    hand_eye_camera_poses,
    hand_eye_from_views,
    intrinsics_camera_poses,
    look_at,
    nominal_station_board,
    station_camera_poses,
    station_from_views,
)
from floorloop.host.vision.board_views import BlurredView, BoardNotVisible, board_pose, transform_error
from floorloop.host.vision.calibration import CalibrationError, calibrate_intrinsics
from floorloop.host.vision.hand_eye import DEFAULT_METHOD, METHODS, HandEyeCalibration, solve_tof_to_camera

CELL = load_cell()
HOME = (8.0, 1.5, 0.0)
TRIALS = int(os.environ.get("FLOORLOOP_STATION_TRIALS", "3"))
VIEWS_PER_TRIAL = 3


@pytest.fixture(scope="module")
def rig():
    return WristRig(CELL)


@pytest.fixture(scope="module")
def hand_eye(rig, tmp_path_factory):
    board, squares, square_m = hand_eye_board(CELL)
    flanges = [flange_target(c, rig.camera_to_flange) for c in hand_eye_camera_poses(board, squares, square_m, 15)]
    views = rig.views(flanges, HOME)
    calibration = hand_eye_from_views("wrist", views, squares, square_m, rig.wrist.lens.K, rig.wrist.lens.distortion)
    path = tmp_path_factory.mktemp("calibration") / "wrist.hand_eye.json"
    calibration.save(path)
    return HandEyeCalibration.load(path), views


def test_hand_eye_by_five_methods_against_ground_truth(rig, hand_eye):
    calibration, views = hand_eye
    print(f"\nhand-eye, {calibration.views} views of the MiR's calibration plate, camera -> flange against the "
          f"cell file's mount:\n  {'method':12s} {'translation mm':>15s} {'rotation deg':>13s} {'board spread mm':>16s}")
    errors = {}
    for method in METHODS:
        solved = calibration.methods[method]
        if "error" in solved:
            print(f"  {method:12s} failed: {solved['error']}")
            continue
        errors[method] = transform_error(np.array(solved["camera_to_flange"]), rig.camera_to_flange)
        print(f"  {method:12s} {errors[method][0] * 1000:15.4f} {math.degrees(errors[method][1]):13.5f} "
              f"{solved['residual_translation_m'] * 1000:16.4f}" + ("  (default)" if method == DEFAULT_METHOD else ""))
    translation, rotation = errors[DEFAULT_METHOD]
    assert calibration.method == DEFAULT_METHOD and calibration.date and calibration.views == 15
    assert translation <= 0.0005 and math.degrees(rotation) <= 0.05
    assert calibration.reprojection_error_px < 0.5


def test_tof_to_wrist_camera_from_the_same_board(rig, hand_eye):
    _, views = hand_eye
    board, squares, square_m = hand_eye_board(CELL)
    pairs = []
    for view in views[::3]:
        tof = board_pose(rig.tof_amplitude(view.flange_to_base, HOME), squares, square_m, rig.tof.lens.K,
                         rig.tof.lens.distortion, "ToF view")
        wrist = board_pose(view.image, squares, square_m, rig.wrist.lens.K, rig.wrist.lens.distortion)
        pairs.append((wrist.board_to_camera, tof.board_to_camera))
    result = solve_tof_to_camera("tof", "wrist", [p[0] for p in pairs], [p[1] for p in pairs])
    truth = invert(rig.camera_to_flange) @ rig.tof_to_flange
    error_m, error_rad = transform_error(result.tof_to_camera, truth)
    print(f"\nToF -> wrist camera from {result.views} board views in both: {error_m * 1000:.2f} mm, "
          f"{math.degrees(error_rad):.3f} deg from the cell file's mounts (spread {result.residual_translation_m * 1000:.2f} mm)")
    assert error_m < 0.003 and math.degrees(error_rad) < 0.3


def measured_intrinsics(rig):
    """The wrist camera's lens from 12 views of the plate's board spread over the image."""
    board, squares, square_m = hand_eye_board(CELL)
    poses = intrinsics_camera_poses(board, squares, square_m, 12)
    views = rig.views([flange_target(p, rig.camera_to_flange) for p in poses], HOME)
    result = calibrate_intrinsics("wrist", {f"{k:02d}": v.image for k, v in enumerate(views)}, squares, square_m)
    return result.intrinsics


def station_trials(rig, hand_eye, station: str, rng, matrix, distortion, lighting: str) -> list[tuple[float, float]]:
    board_nominal, board_to_station, squares, square_m = nominal_station_board(CELL, station)
    park = next(p for p in CELL.mir.map.positions if p.name == next(
        b.working_position for b in CELL.station_bodies if b.station == station))
    towards_base = -board_nominal[:3, 3] / np.linalg.norm(board_nominal[:3, 3])
    cameras = station_camera_poses(board_nominal, squares, square_m, towards_base, VIEWS_PER_TRIAL)
    errors = []
    for _ in range(TRIALS):
        radius, angle = 0.03 * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
        base = (park.x_m + radius * math.cos(angle), park.y_m + radius * math.sin(angle),
                park.heading_rad + math.radians(rng.uniform(-2, 2)))
        views = rig.views([flange_target(c, hand_eye.camera_to_flange) for c in cameras], base, lighting)
        frame = station_from_views(station, views, squares, square_m, matrix, distortion, hand_eye.camera_to_flange,
                                   board_to_station)
        truth = invert(rig.base_to_world(*base)) @ next(b for b in CELL.station_bodies
                                                       if b.station == station).station_to_world()
        errors.append(transform_error(frame.station_to_base, truth))
    return errors


def test_station_localisation_with_the_base_parked_off_its_pose(rig, hand_eye):
    calibration, views = hand_eye
    lens = measured_intrinsics(rig)
    # The measured lens is used through the whole chain, as `floorloop calibrate hand-eye --intrinsics` and
    # `station --intrinsics` use it: the hand-eye solved again from the same views with that lens.
    board, squares, square_m = hand_eye_board(CELL)
    measured_hand_eye = hand_eye_from_views("wrist", views, squares, square_m, lens.camera_matrix, lens.distortion)
    conditions = {"clean": (rig.wrist.lens.K, rig.wrist.lens.distortion, "nominal", calibration),
                  "measured lens": (lens.camera_matrix, lens.distortion, "nominal", measured_hand_eye),
                  "dim light": (rig.wrist.lens.K, rig.wrist.lens.distortion, "dim", calibration)}
    measured_m, measured_rad = transform_error(measured_hand_eye.camera_to_flange, rig.camera_to_flange)
    print(f"\nstation frame in the arm's base frame, {TRIALS} trials per station, base parked up to 30 mm and 2 deg "
          f"off, {VIEWS_PER_TRIAL} views each, hand-eye as calibrated; lens measured: RMS "
          f"{lens.reprojection_error_px:.3f} px, k1 {lens.distortion[0]:.4f} (true {rig.wrist.lens.distortion[0]}), "
          f"cx {lens.camera_matrix[0, 2]:.2f} cy {lens.camera_matrix[1, 2]:.2f} px (true {rig.wrist.lens.K[0, 2]:.2f} "
          f"{rig.wrist.lens.K[1, 2]:.2f}), hand-eye with it {measured_m * 1000:.3f} mm {math.degrees(measured_rad):.4f} deg")
    print(f"  {'station':13s} {'condition':14s} {'mean mm':>8s} {'p95 mm':>7s} {'max mm':>7s} {'mean deg':>9s} "
          f"{'p95 deg':>8s} {'max deg':>8s}")
    worst = {}
    for station in ("printer", "laser_cutter", "charger"):
        for condition, (matrix, distortion, lighting, chain) in conditions.items():
            errors = np.array(station_trials(rig, chain, station, np.random.default_rng(7), matrix, distortion,
                                             lighting))
            mm, deg = errors[:, 0] * 1000, np.degrees(errors[:, 1])
            print(f"  {station:13s} {condition:14s} {mm.mean():8.3f} {np.percentile(mm, 95):7.3f} {mm.max():7.3f} "
                  f"{deg.mean():9.4f} {np.percentile(deg, 95):8.4f} {deg.max():8.4f}")
            worst[condition] = max(worst.get(condition, (0, 0)), (mm.max(), deg.max()))
    for condition in conditions:
        assert worst[condition][0] <= 0.3 and worst[condition][1] <= 0.1, condition


def test_bad_input_is_refused_by_name_and_nothing_is_written(rig, tmp_path):
    board, squares, square_m = hand_eye_board(CELL)
    lens = rig.wrist.lens
    out = tmp_path / "wrist.hand_eye.json"
    cameras = hand_eye_camera_poses(board, squares, square_m, 15)
    flanges = [flange_target(c, rig.camera_to_flange) for c in cameras]

    def refused(views, match: str, kind=CalibrationError) -> str:
        with pytest.raises(kind, match=match) as error:
            hand_eye_from_views("wrist", views, squares, square_m, lens.K, lens.distortion).save(out)
        assert not out.exists()
        return str(error.value)

    messages = [refused(rig.views(flanges[:4], HOME), "4 views: .* at least 6")]
    centre = board_centre(board, squares, square_m)
    about_one_axis = [look_at(centre, board, 0.32, math.radians(20), 0.0, math.radians(r)) for r in range(-40, 41, 10)]
    messages.append(refused(rig.views([flange_target(c, rig.camera_to_flange) for c in about_one_axis], HOME),
                            "degenerate motions: every rotation .* about one axis"))
    away = flanges[:5] + [flanges[5] @ floor_matrix(0.0, 0.0, 0.0, 0.0) @ np.diag([1.0, -1.0, -1.0, 1.0])]
    messages.append(refused(rig.views(away, HOME), "view 6: no whole 9x6 chessboard", BoardNotVisible))
    blurred = rig.views(flanges[:5], HOME) + rig.views(flanges[5:6], HOME, twist=np.array([0.5, 0, 0, 0, 0.5, 0]))
    messages.append(refused(blurred, "view 6: the board is blurred", BlurredView))
    print("\nrefused:\n  " + "\n  ".join(messages))


def test_the_sensors_publish_on_zenoh_with_sim_clock_times():
    """Both sensors through their zenoh keys and frame formats, as the host's sources take them."""
    import time

    import zenoh

    from floorloop.cells import zenoh_keys
    from floorloop.cells.zenoh_config import zenoh_config
    from floorloop.host.vision.camera_sources import ZenohCameraSource
    from floorloop.host.vision.depth_sources import ZenohDepthSource
    from floorloop.protocol.depth_frames import points
    from floorloop.sim_bridge.clock import SimClock
    from floorloop.sim_bridge.sensors.devices import ManipulatorSensors

    rig = WristRig(CELL)
    board, squares, square_m = hand_eye_board(CELL)
    flange = flange_target(hand_eye_camera_poses(board, squares, square_m, 15)[0], rig.camera_to_flange)
    base = floor_matrix(*HOME)
    pose = (base, rig.base_to_world(*HOME) @ flange, np.zeros(6))
    clock = SimClock(name="sensor-test-clock")
    sensors = ManipulatorSensors(CELL, lambda: pose, seed=1)
    session = zenoh.open(zenoh_config())
    images = ZenohCameraSource(session, zenoh_keys.arm_camera_frame("default", "*"))
    depths = ZenohDepthSource(session, zenoh_keys.depth_frame("default", "*"))
    try:
        sensors.start(clock, session, "default")
        for sensor in ("wrist", "tof"):
            sensors.inject_fault({"kind": "sensor_rate", "sensor": sensor, "rate_hz": 4.0})
        clock.start()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not ("wrist" in images.latest() and "tof" in depths.latest()):
            time.sleep(0.05)
        image, depth = images.latest()["wrist"], depths.latest()["tof"]
        truth = sensors.truth()
    finally:
        clock.stop()
        sensors.stop()
        images.close()
        depths.close()
        session.close()
    seen = board_pose(image.image, squares, square_m, rig.wrist.lens.K, rig.wrist.lens.distortion)
    camera_to_world = np.array(truth["sensors"]["wrist"]["camera_to_world"])
    board_truth = invert(camera_to_world) @ np.array(truth["boards_to_world"]["mir/calibration plate"])
    cloud, valid = points(depth)
    print(f"\nover zenoh: wrist frame {image.frame_id} at sim {image.timestamp_s:.3f} s ({image.width_px} x "
          f"{image.height_px}), board {transform_error(seen.board_to_camera, board_truth)[0] * 1000:.2f} mm from "
          f"truth; ToF frame {depth.frame_id} at {depth.timestamp_s:.3f} s, {valid.mean() * 100:.0f} % valid, "
          f"median depth {np.median(cloud[valid][:, 2]):.3f} m")
    assert (image.width_px, image.height_px) == (1920, 1080) and depth.depth_mm.shape == (288, 352)
    assert transform_error(seen.board_to_camera, board_truth)[0] < 0.001
    assert image.timestamp_s <= clock.time_s and valid.mean() > 0.5
