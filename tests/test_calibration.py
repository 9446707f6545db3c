"""Calibration against the emulated cell's ground truth: intrinsics from chessboard views held in
front of each camera (rendered through the camera's own model), each camera's pose from the floor
targets and from a chessboard on the floor with those intrinsics, the two cameras' overlap and their
agreement on markers both see, `floorloop calibrate` end to end, and bad input."""
import json
import math
import threading
from dataclasses import replace

import cv2
import numpy as np
import pytest
import zenoh

from floorloop.cells.description import DEFAULT_CELL, load_cell
from floorloop.cells.zenoh_config import zenoh_config
from floorloop.cells.zenoh_keys import camera_frame
from floorloop.host.vision.calibration import (
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    calibrate_intrinsics,
    load_calibrations,
    load_intrinsics,
    solve_pose_from_floor_chessboard,
    solve_pose_from_floor_markers,
)
from floorloop.host.vision.localization import detect_markers, make_detector
from floorloop.host.vision.overlap import feature_cross_check, marker_agreement, pairwise_overlaps
from floorloop.protocol.camera_frames import CameraFrame, encode_frame
from floorloop.sim_bridge.cameras.camera_model import CameraModel, RobotView
from floorloop.sim_bridge.cameras.chessboard_views import ChessboardViewRenderer, calibration_poses
from floorloop.sim_bridge.cameras.renderer import CameraRenderer
from floorloop.tools import calibrate

CELL = load_cell()
CAMERAS = {c.name: c for c in CELL.cameras}
KNOWN_TARGETS = {t.id: (t.x_m, t.y_m) for t in CELL.targets}
PLATE_HEIGHT_M = CELL.robots[0].height_m
CELL_FILE = DEFAULT_CELL
ARENA = (0.0, CELL.arena.length_m, 0.0, CELL.arena.width_m)
VIEWS = 12
# Robots parked where both cameras see them (the floor targets at x = 3 m are seen by both too).
ROBOTS_IN_OVERLAP = [RobotView(0, 2.5, 1.0, 0.3), RobotView(1, 3.5, 2.1, 2.0), RobotView(2, 3.0, 0.3, -1.0)]


@pytest.fixture(scope="module")
def held_boards():
    """Per camera: the renderer, VIEWS board poses spread over the image, and their views by file name."""
    rendered = {}
    for name, spec in CAMERAS.items():
        renderer = ChessboardViewRenderer(CELL, spec, seed=CELL.sim.seed)
        poses = calibration_poses(renderer, VIEWS, seed=3)
        assert len(poses) == VIEWS
        images = {f"{name}_{i:02d}.png": renderer.render(pose, i / spec.rate_hz) for i, pose in enumerate(poses)}
        rendered[name] = (renderer, poses, images)
    return rendered


@pytest.fixture(scope="module")
def views(held_boards):
    return {name: images for name, (_, _, images) in held_boards.items()}


def test_held_board_views_put_the_corners_where_the_camera_model_projects_them(held_boards, intrinsics):
    """The renderer against OpenCV's detector: every view's board found, its corners at their projections."""
    renderer, poses, images = held_boards["cam0"]
    corners = intrinsics["cam0"].corners_px
    assert sorted(corners) == sorted(images)
    errors = []
    for pose, view in zip(poses, images):
        assert renderer.fully_visible(pose)
        found, truth = corners[view], renderer.inner_corners_px(pose)
        # An 8 x 6 board is symmetric under a half turn: OpenCV may start from either end.
        errors.append(min(np.linalg.norm(found - truth, axis=1).max(), np.linalg.norm(found[::-1] - truth, axis=1).max()))
    tilts = [math.degrees(math.acos(abs(pose.rotation[:, 2] @ renderer.camera.R[2]))) for pose in poses]
    print(f"\ncam0 held board: {len(poses)} views, tilted {min(tilts):.0f}-{max(tilts):.0f} deg to the optical axis; "
          f"detected corners vs projection: worst per view median {np.median(errors):.3f} px, max {max(errors):.3f} px")
    assert max(errors) < 0.5


@pytest.fixture(scope="module")
def intrinsics(views):
    return {name: calibrate_intrinsics(name, camera_views) for name, camera_views in views.items()}


@pytest.fixture(scope="module")
def floor_frames(held_boards):
    """Each camera's frame of the floor with the robots in the overlap, at the same instant."""
    return {name: renderer.floor.render(ROBOTS_IN_OVERLAP, 0.0) for name, (renderer, _, _) in held_boards.items()}


@pytest.fixture(scope="module")
def calibrations(intrinsics, floor_frames):
    """Each camera's pose from the floor targets in its frame, with its recovered intrinsics."""
    solved = {}
    for name, frame in floor_frames.items():
        lens = intrinsics[name].intrinsics
        solved[name] = solve_pose_from_floor_markers(name, lens.width_px, lens.height_px, lens.camera_matrix,
                                                     lens.distortion, detect_markers(make_detector(), frame),
                                                     KNOWN_TARGETS, CELL.markers.floor_marker_size_m)
    return solved


def true_calibration(name: str, distortion: bool = True) -> CameraCalibration:
    model = CameraModel(CAMERAS[name])
    return CameraCalibration(name, model.width_px, model.height_px, model.K,
                             model.distortion if distortion else np.zeros(5), model.rvec, model.t)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_intrinsics_recovered_from_chessboard_views(intrinsics, name):
    result, spec = intrinsics[name], CAMERAS[name]
    lens, sigma = result.intrinsics, result.standard_deviations
    k, d = lens.camera_matrix, lens.distortion
    cx, cy = (spec.width_px - 1) / 2, (spec.height_px - 1) / 2
    print(f"\n{name}: {len(lens.per_view_errors_px)} of {VIEWS} views; fx {k[0, 0]:.2f} ± {sigma['fx']:.2f} "
          f"(cell {spec.fx_px}), fy {k[1, 1]:.2f} ± {sigma['fy']:.2f} (cell {spec.fy_px}), cx {k[0, 2]:.2f} "
          f"± {sigma['cx']:.2f} (cell {cx}), cy {k[1, 2]:.2f} ± {sigma['cy']:.2f} (cell {cy}) px; k1 {d[0]:.4f} "
          f"(cell {spec.distortion[0]}), k2 {d[1]:.4f} (cell {spec.distortion[1]}); reprojection RMS "
          f"{lens.reprojection_error_px:.3f} px, worst view {max(lens.per_view_errors_px.values()):.3f} px")
    assert not result.rejected
    # Within 2 px (0.3 %) on the focal lengths and the principal point; noise 2 grey levels, 12 views.
    assert abs(k[0, 0] - spec.fx_px) < 2.0 and abs(k[1, 1] - spec.fy_px) < 2.0
    assert abs(k[0, 2] - cx) < 2.0 and abs(k[1, 2] - cy) < 2.0
    assert abs(d[0] - spec.distortion[0]) < 0.003 and abs(d[1] - spec.distortion[1]) < 0.003
    assert abs(d[2]) < 0.001 and abs(d[3]) < 0.001
    assert lens.reprojection_error_px < 0.15 and max(lens.per_view_errors_px.values()) < 0.3


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_pose_from_floor_markers_with_the_recovered_intrinsics(calibrations, name):
    calibration = calibrations[name]
    error_mm = 1000 * np.linalg.norm(calibration.position_m - CameraModel(CAMERAS[name]).position_m)
    print(f"\n{name}: pose from the floor targets with the recovered intrinsics: camera position off by "
          f"{error_mm:.2f} mm (estimated sigma {calibration.position_sigma_m * 1000:.2f} mm), reprojection RMS "
          f"{calibration.reprojection_error_px:.3f} px")
    assert error_mm < 5.0 and calibration.reprojection_error_px < 0.3
    assert error_mm < 4 * calibration.position_sigma_m * 1000 and calibration.position_sigma_m < 0.005


def test_pose_from_a_chessboard_on_the_floor(intrinsics):
    """A 0.28 m board seen from 3 m (squares of 8 px) pins the pose down to centimetres: fine for a first
    pose, floor targets spread over the view do better (above)."""
    spec, board = CAMERAS["cam0"], (2.0, 2.6, 0.3)
    image = CameraRenderer(CELL, spec, seed=CELL.sim.seed, chessboard=board).render([], 0.0)
    lens = intrinsics["cam0"].intrinsics
    calibration = solve_pose_from_floor_chessboard(lens, image, board, image_right_heading_rad=spec.yaw_rad)
    error_mm = 1000 * np.linalg.norm(calibration.position_m - CameraModel(spec).position_m)
    print(f"\ncam0: pose from the floor chessboard at {board}: camera position off by {error_mm:.1f} mm (estimated "
          f"sigma {calibration.position_sigma_m * 1000:.1f} mm), reprojection RMS {calibration.reprojection_error_px:.3f} px")
    assert error_mm < 40.0 and calibration.reprojection_error_px < 0.3
    assert error_mm < 4 * calibration.position_sigma_m * 1000  # the estimate says how little to trust it
    # The 8 x 6 board looks the same turned round: without the camera's rough yaw there are two poses.
    with pytest.raises(CalibrationError, match="fits 2 camera poses"):
        solve_pose_from_floor_chessboard(lens, image, board)
    with pytest.raises(CalibrationError, match="no 8x6 chessboard"):
        solve_pose_from_floor_chessboard(lens, np.full_like(image, 128), board)


def test_overlap_of_the_default_cameras(calibrations):
    names = sorted(CAMERAS)
    # The cell file's comment: "x from 1.8 m to 4.2 m seen by both", the pinhole figure (no distortion).
    pinhole = pairwise_overlaps([true_calibration(n, distortion=False) for n in names], 0.0, ARENA)[0]
    x_min, x_max, _, _ = pinhole.shared_bounds_m
    print(f"\npinhole cameras: x {x_min:.3f} to {x_max:.3f} m seen by both")
    assert abs(x_min - 1.8) < 0.05 and abs(x_max - 4.2) < 0.05
    for height_m in (0.0, PLATE_HEIGHT_M):
        truth = pairwise_overlaps([true_calibration(n) for n in names], height_m, ARENA)[0]
        measured = pairwise_overlaps([calibrations[n] for n in names], height_m, ARENA)[0]
        share = measured.shared_percent
        print(f"at z {height_m} m within the arena: shared {measured.shared_m2:.3f} m^2 (ground truth "
              f"{truth.shared_m2:.3f}), {share[0]:.1f}% of cam0's {measured.footprint_m2[0]:.2f} m^2 and {share[1]:.1f}% "
              f"of cam1's; x {measured.shared_bounds_m[0]:.3f} to {measured.shared_bounds_m[1]:.3f} m")
        assert measured.shared_m2 == pytest.approx(truth.shared_m2, rel=0.01)
        assert measured.shared_bounds_m == pytest.approx(truth.shared_bounds_m, abs=0.011)
    # The lens's barrel distortion widens the view: the shared band is wider than the pinhole's.
    floor = pairwise_overlaps([calibrations[n] for n in names], 0.0, ARENA)[0]
    assert floor.shared_bounds_m[0] < x_min - 0.2 and floor.shared_bounds_m[1] > x_max + 0.2
    plate = pairwise_overlaps([calibrations[n] for n in names], PLATE_HEIGHT_M, ARENA)[0]
    assert plate.shared_m2 < floor.shared_m2  # rays converge towards the cameras


def test_cameras_agree_on_markers_both_see(calibrations, floor_frames):
    detections = {name: detect_markers(make_detector(), frame) for name, frame in floor_frames.items()}
    agreements = marker_agreement(calibrations, detections,
                                  lambda i: PLATE_HEIGHT_M if i in CELL.markers.robot_ids else 0.0)
    spread_mm = {a.marker_id: a.disagreement_m * 1000 for a in agreements}
    print("\ncam0 vs cam1 on markers both see: " + ", ".join(f"{i}: {d:.2f} mm" for i, d in spread_mm.items())
          + f"; mean {np.mean(list(spread_mm.values())):.2f} mm, max {max(spread_mm.values()):.2f} mm")
    assert set(spread_mm) == {0, 1, 2, 12, 15, 17}
    assert max(spread_mm.values()) < 2.0


def test_feature_cross_check_confirms_the_calibrations_and_catches_a_shifted_one(calibrations, floor_frames):
    cam0, cam1 = calibrations["cam0"], calibrations["cam1"]
    check = feature_cross_check(cam0, floor_frames["cam0"], cam1, floor_frames["cam1"])
    print(f"\nSIFT cross-check cam0 -> cam1: {check.matches} matches, residual median {check.residual_median_px:.2f} px, "
          f"p95 {check.residual_p95_px:.2f} px; cam1's pose from them {check.position_offset_m * 1000:.1f} mm, "
          f"{math.degrees(check.rotation_offset_rad):.3f} deg from its calibration")
    assert check.matches >= 30 and check.residual_median_px < 0.3
    assert check.position_offset_m < 0.01 and math.degrees(check.rotation_offset_rad) < 0.2
    # cam1's calibration 20 mm off along x: the check sees pixels off and the pose moved.
    shifted = replace(cam1, tvec=cam1.tvec - cam1.rotation @ np.array([0.02, 0.0, 0.0]))
    off = feature_cross_check(cam0, floor_frames["cam0"], shifted, floor_frames["cam1"])
    print(f"with cam1 20 mm off: residual median {off.residual_median_px:.2f} px, pose {off.position_offset_m * 1000:.1f} mm off")
    assert off.residual_median_px > 3.0 and off.position_offset_m > 0.01
    with pytest.raises(CalibrationError, match="feature matches"):
        feature_cross_check(cam0, floor_frames["cam0"], cam1, np.full_like(floor_frames["cam1"], 128))


def publish_frames(endpoint: str, frame: CameraFrame, stop: threading.Event) -> None:
    """A camera's publisher on zenoh (as the emulator or a real camera's would be), listening on endpoint."""
    with zenoh.open(zenoh_config(listen=[endpoint])) as session:
        publisher = session.declare_publisher(camera_frame("default", frame.camera))
        payload = encode_frame(frame)
        while not stop.wait(0.1):
            publisher.put(payload)


def test_cli_end_to_end(views, floor_frames, tmp_path, capsys, free_tcp_port):
    """The commands write a cell's calibration folder (host/vision/calibration.py), which the loaders read."""
    image_dir, folder = tmp_path / "cam0_views", tmp_path / "calibration"
    image_dir.mkdir()
    folder.mkdir()
    for file_name, image in list(views["cam0"].items())[:8]:
        cv2.imwrite(str(image_dir / file_name), image)
    for name, frame in floor_frames.items():
        cv2.imwrite(str(tmp_path / f"{name}_floor.png"), frame)
    assert calibrate.main(["intrinsics", str(image_dir), "--out", str(folder / "cam0.intrinsics.json")]) == 0
    out = capsys.readouterr().out
    print(out)
    assert "found in 8 of 8 images" in out and "reprojection error RMS" in out
    lens = CameraIntrinsics.load(folder / "cam0.intrinsics.json")
    assert abs(lens.camera_matrix[0, 0] - 700.0) < 3.0 and len(lens.per_view_errors_px) == 8
    # cam1 shares cam0's lens model here; its pose comes from its own frame, taken over zenoh.
    for name in CAMERAS:
        frame_args = ["--image", str(tmp_path / f"{name}_floor.png")]
        if name == "cam1":
            stop = threading.Event()
            endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
            publisher = threading.Thread(target=publish_frames, args=(
                endpoint, CameraFrame("cam1", 1, 0.0, floor_frames["cam1"]), stop))
            publisher.start()
            frame_args = ["--zenoh", endpoint, "--timeout", "30"]
        try:
            assert calibrate.main(["pose", str(CELL_FILE), "--camera", name, "--intrinsics",
                                   str(folder / "cam0.intrinsics.json"), *frame_args,
                                   "--out", str(folder / f"{name}.json")]) == 0
        finally:
            if name == "cam1":
                stop.set()
                publisher.join()
        calibration = CameraCalibration.load(folder / f"{name}.json")
        assert np.linalg.norm(calibration.position_m - CameraModel(CAMERAS[name]).position_m) < 0.005
    assert calibrate.main(["overlap", str(folder / "cam0.json"), str(folder / "cam1.json"), "--images",
                           str(tmp_path / "cam0_floor.png"), str(tmp_path / "cam1_floor.png")]) == 0
    out = capsys.readouterr().out
    print(out)
    assert "reprojection error RMS" in out
    assert "cam0 & cam1 at the floor" in out and "cam0 & cam1 at the robot plate" in out
    assert "consistency over 6 markers" in out and "feature cross-check cam0 -> cam1" in out
    assert sorted(load_calibrations(folder, CAMERAS)) == sorted(CAMERAS)
    lenses = load_intrinsics(folder, CAMERAS)  # cam0's from its intrinsics file, cam1's from its calibration
    assert lenses["cam0"].per_view_errors_px and not lenses["cam1"].per_view_errors_px
    with pytest.raises(CalibrationError, match=r"no calibration for \['cam2'\]"):
        load_calibrations(folder, ["cam0", "cam2"])
    with pytest.raises(CalibrationError, match="no intrinsics for camera cam2"):
        load_intrinsics(folder, ["cam2"])


def test_bad_input_gives_clear_errors(views, floor_frames, tmp_path, capsys):
    image_dir = tmp_path / "views"
    image_dir.mkdir()
    for file_name, image in list(views["cam0"].items())[:6]:
        cv2.imwrite(str(image_dir / file_name), image)
    (image_dir / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nthis is not the rest of a PNG")
    assert calibrate.main(["intrinsics", str(image_dir), "--out", str(tmp_path / "x.json")]) == 1
    assert "broken.png: not a readable image" in capsys.readouterr().err
    # Images with no board in them: rejected, and too few views left.
    no_board = {f"floor_{i}.png": frame for i, frame in enumerate(floor_frames.values())}
    with pytest.raises(CalibrationError, match="0 usable views of 2"):
        calibrate_intrinsics("cam0", no_board)
    mixed = {**dict(list(views["cam0"].items())[:6]), "small.png": cv2.resize(floor_frames["cam0"], (640, 360))}
    with pytest.raises(CalibrationError, match="not all the same size.*small.png 640x360"):
        calibrate_intrinsics("cam0", mixed)
    with pytest.raises(CalibrationError, match="at least 6"):
        calibrate_intrinsics("cam0", dict(list(views["cam0"].items())[:4]))
    # Corrupt or wrong JSON files.
    (tmp_path / "corrupt.json").write_text('{"name": "cam0", "camera_matrix": [[700, 0')
    (tmp_path / "list.json").write_text("[1, 2, 3]")
    (tmp_path / "short.json").write_text(json.dumps({"name": "cam0", "width_px": 1280, "height_px": 720,
                                                     "camera_matrix": [1, 2], "distortion": [0, 0, 0, 0, 0]}))
    for path in ("corrupt.json", "list.json", "short.json", "missing.json"):
        with pytest.raises(CalibrationError, match="not a camera intrinsics file"):
            CameraIntrinsics.load(tmp_path / path)
        with pytest.raises(CalibrationError, match="not a camera calibration"):
            CameraCalibration.load(tmp_path / path)
    cv2.imwrite(str(tmp_path / "floor.png"), floor_frames["cam0"])
    pose = ["pose", str(CELL_FILE), "--camera", "cam0", "--image", str(tmp_path / "floor.png"), "--out",
            str(tmp_path / "cam0.json")]
    assert calibrate.main([*pose, "--intrinsics", str(tmp_path / "corrupt.json")]) == 1
    assert "not a camera intrinsics file" in capsys.readouterr().err
    true_calibration("cam0").save(tmp_path / "lens.json")  # a full calibration file serves as intrinsics
    assert calibrate.main(["pose", str(CELL_FILE), "--camera", "cam9", "--intrinsics", str(tmp_path / "lens.json"),
                           "--image", str(tmp_path / "floor.png"), "--out", str(tmp_path / "cam9.json")]) == 1
    assert "no camera named 'cam9'" in capsys.readouterr().err
    assert calibrate.main([*pose, "--intrinsics", str(tmp_path / "lens.json"), "--target", "chessboard"]) == 1
    assert "no [calibration_target]" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((720, 1280), 128, np.uint8))
    assert calibrate.main(["pose", str(CELL_FILE), "--camera", "cam0", "--intrinsics", str(tmp_path / "lens.json"),
                           "--image", str(tmp_path / "blank.png"), "--out", str(tmp_path / "cam0.json")]) == 1
    assert "cam0: saw floor targets none; the pose needs at least 3" in capsys.readouterr().err
    assert not (tmp_path / "cam0.json").exists()  # nothing written on failure
    zenoh_pose = ["pose", str(CELL_FILE), "--camera", "cam0", "--intrinsics", str(tmp_path / "lens.json"),
                  "--out", str(tmp_path / "cam0.json"), "--timeout", "1", "--zenoh"]
    assert calibrate.main([*zenoh_pose, "tcp/127.0.0.1:1"]) == 1  # nobody there
    assert "zenoh endpoint 'tcp/127.0.0.1:1'" in capsys.readouterr().err  # a client finds no router there
    assert calibrate.main([*zenoh_pose, "nonsense"]) == 1
    assert "zenoh endpoint 'nonsense': " in capsys.readouterr().err
    assert calibrate.main([*pose[:-1], str(tmp_path / "no" / "such" / "folder.json"), "--intrinsics",
                           str(tmp_path / "lens.json")]) == 1
    assert "No such file or directory" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text("[arena\nlength_m = ")
    true_calibration("cam1").save(tmp_path / "cam1.json")
    assert calibrate.main(["overlap", str(tmp_path / "lens.json"), str(tmp_path / "cam1.json"), "--cell",
                           str(tmp_path / "bad.toml")]) == 1
    assert "not a usable cell file" in capsys.readouterr().err
    (tmp_path / "odd.toml").write_text(CELL_FILE.read_text().replace('"DICT_5X5_100"', '"DICT_NONE"'))
    assert calibrate.main(["overlap", str(tmp_path / "lens.json"), str(tmp_path / "cam1.json"), "--cell",
                           str(tmp_path / "odd.toml")]) == 1
    assert "'DICT_NONE' is not an OpenCV ArUco dictionary" in capsys.readouterr().err
    assert calibrate.main(["overlap", str(tmp_path / "lens.json")]) == 1
    assert "at least two" in capsys.readouterr().err
    assert calibrate.main(["overlap", str(tmp_path / "lens.json"), str(tmp_path / "lens.json")]) == 1
    assert "each camera once" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        calibrate.main(["intrinsics", str(image_dir), "--out", "x.json", "--squares", "eight"])
    assert usage.value.code == 2
