"""`floorloop calibrate`: measure a cell's cameras and write the files the controller loads.

    floorloop calibrate capture --zenoh ENDPOINT --camera NAME --out DIR [--count 12] [--manipulator]
        saves views of a chessboard someone holds still in front of the camera, each different enough
        from the others (the emulated cell holds one when asked: a camera_board_sweep fault)
    floorloop calibrate intrinsics IMAGE_DIR --out FILE [--squares 8x6] [--square-m 0.035] [--name NAME]
        camera matrix and distortion from chessboard views (every image in IMAGE_DIR); writes an
        intrinsics file (host/vision/calibration.py: CameraIntrinsics)
    floorloop calibrate pose CELL --camera NAME --intrinsics FILE (--image FILE | --zenoh ENDPOINT) --out FILE
                             [--target markers|chessboard]
        the camera's pose in the world from one frame: the floor targets of the cell file at their
        known positions, or the cell's [calibration_target] chessboard; writes a calibration file
        (CameraCalibration)
    floorloop calibrate overlap CAL_FILE CAL_FILE ... [--cell CELL] [--images IMAGE ...]
        the floor region each pair of cameras shares (m^2, % of each footprint) at the floor and at
        the robots' plate height, within the arena; with one simultaneous image per calibration,
        how far apart the cameras place each marker they both see, and a cross-check of each pair's
        calibrations on SIFT features of the floor both see

    floorloop calibrate hand-eye ... | station NAME ... | wrist-intrinsics ...
        the mobile manipulator's wrist camera: tools/calibrate_arm.py (capture --manipulator takes a
        board held in front of it instead)

Each prints what it measured. Exit status: 0 done, 1 a calibration failed (the reason on stderr), 2 usage.
"""
from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import zenoh

from floorloop.cells import zenoh_keys
from floorloop.cells.description import DEFAULT_CELL, CellDescription, CellFileError, load_cell
from floorloop.host.vision.calibration import (
    DEFAULT_SQUARE_M,
    DEFAULT_SQUARES,
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    calibrate_intrinsics,
    capture_board_views,
    load_views,
    solve_pose_from_floor_chessboard,
    solve_pose_from_floor_markers,
)
from floorloop.host.vision.camera_sources import IMAGE_SUFFIXES, ZenohCameraSource
from floorloop.host.vision.localization import detect_markers, make_detector
from floorloop.host.vision.overlap import feature_cross_check, marker_agreement, pairwise_overlaps
from floorloop.tools.cell_session import zenoh_client

ZENOH_WAIT_S = 15.0


def squares(text: str) -> tuple[int, int]:
    try:
        along, across = (int(n) for n in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: squares are given as ALONGxACROSS, e.g. 8x6") from None
    if along < 3 or across < 3:
        raise argparse.ArgumentTypeError(f"{text!r}: a board needs at least 3 squares each way")
    return along, across


def positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number")
    return value


def read_cell(path: str) -> CellDescription:
    try:
        return load_cell(path)
    except CellFileError as error:
        raise CalibrationError(f"not a usable cell file ({error})") from error


def intrinsics_command(args) -> int:
    folder = Path(args.image_dir)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of images")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    result = calibrate_intrinsics(args.name or folder.name, load_views(paths), args.squares, args.square_m,
                                  fix_k3=not args.fit_k3)
    intrinsics, sigma = result.intrinsics, result.standard_deviations
    k, d = intrinsics.camera_matrix, intrinsics.distortion
    print(f"{intrinsics.name}: board of {args.squares[0]}x{args.squares[1]} squares of {args.square_m * 1000:g} mm "
          f"found in {len(intrinsics.per_view_errors_px)} of {len(paths)} images")
    for view, reason in sorted(result.rejected.items()):
        print(f"  rejected {view}: {reason}")
    print(f"  fx {k[0, 0]:.2f} ± {sigma['fx']:.2f} px, fy {k[1, 1]:.2f} ± {sigma['fy']:.2f} px, "
          f"cx {k[0, 2]:.2f} ± {sigma['cx']:.2f} px, cy {k[1, 2]:.2f} ± {sigma['cy']:.2f} px")
    print(f"  distortion k1 {d[0]:.4f} k2 {d[1]:.4f} p1 {d[2]:.5f} p2 {d[3]:.5f} k3 {d[4]:.4f}"
          + ("" if args.fit_k3 else " (k3 held at 0)"))
    worst = max(intrinsics.per_view_errors_px.items(), key=lambda item: item[1])
    print(f"  reprojection error RMS {intrinsics.reprojection_error_px:.3f} px (worst view {worst[0]}: "
          f"{worst[1]:.3f} px)")
    intrinsics.save(args.out)
    print(f"  written to {args.out}")
    return 0


def zenoh_session(endpoint: str, cell: CellDescription | None = None, secrets_path: str | None = None) -> zenoh.Session:
    """A client of the cell's zenoh, secured as its [zenoh] says (a cell's TLS and user/password need this
    host's identity from the secrets file)."""
    try:
        return zenoh_client(endpoint, cell, secrets_path)
    except zenoh.ZError as error:
        raise CalibrationError(f"zenoh endpoint {endpoint!r}: {str(error).split(' at /')[0]}") from error


def capture_command(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    session = zenoh_session(args.zenoh, read_cell(args.cell) if args.cell else None, args.secrets)
    try:
        key = (zenoh_keys.arm_camera_frame if args.manipulator else zenoh_keys.camera_frame)("*", args.camera)
        source = ZenohCameraSource(session, key)
        try:
            print(f"{args.camera}: hold the {args.squares[0]}x{args.squares[1]} board still in {args.count} "
                  f"places (corners, edges, centre; tilted)", flush=True)
            views = capture_board_views(source, args.camera, args.count, args.squares, args.min_motion_px,
                                        args.timeout)
        finally:
            source.close()
    finally:
        session.close()
    for k, image in enumerate(views):
        path = out / f"{args.camera}-{k:02d}.png"
        if not cv2.imwrite(str(path), image):
            raise CalibrationError(f"{path}: cannot be written")
    print(f"  {len(views)} views written to {out}")
    return 0


def frame_from_zenoh(endpoint: str, camera: str, timeout_s: float, cell: CellDescription | None = None,
                     secrets_path: str | None = None):
    """The first frame of the camera published on the zenoh network reached through endpoint."""
    session = zenoh_session(endpoint, cell, secrets_path)
    try:
        source = ZenohCameraSource(session, zenoh_keys.camera_frame("*", camera))
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                frame = source.latest().get(camera)
                if frame is not None:
                    return frame.image
                time.sleep(0.05)
        finally:
            source.close()
    finally:
        session.close()
    raise CalibrationError(f"no frame from camera {camera} on {endpoint} within {timeout_s:g} s")


def pose_command(args) -> int:
    cell = read_cell(args.cell)
    cameras = sorted(c.name for c in cell.cameras)
    if args.camera not in cameras:
        raise CalibrationError(f"{args.cell}: no camera named {args.camera!r} (cameras: "
                               f"{', '.join(cameras) or 'none'})")
    intrinsics = CameraIntrinsics.load(args.intrinsics)
    if args.image is not None:
        image = cv2.imread(args.image, cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CalibrationError(f"{args.image}: not a readable image")
    else:
        image = frame_from_zenoh(args.zenoh, args.camera, args.timeout, cell, args.secrets)
    if image.shape != (intrinsics.height_px, intrinsics.width_px):
        raise CalibrationError(f"the image is {image.shape[1]}x{image.shape[0]} px, the intrinsics are for "
                               f"{intrinsics.width_px}x{intrinsics.height_px}")
    if args.target == "markers":
        detected = detect_markers(make_detector(cell.markers.dictionary), image)
        used = sorted(set(detected) & set(cell.target_positions_m))
        calibration = solve_pose_from_floor_markers(args.camera, intrinsics.width_px, intrinsics.height_px,
                                                    intrinsics.camera_matrix, intrinsics.distortion, detected,
                                                    cell.target_marker_poses, cell.markers.floor_marker_size_m)
        what = f"floor targets {used}"
    else:
        board = cell.calibration_target
        if board is None:
            raise CalibrationError(f"{args.cell}: no [calibration_target] chessboard")
        calibration = solve_pose_from_floor_chessboard(replace(intrinsics, name=args.camera), image,
                                                       (board.x_m, board.y_m, board.yaw_rad),
                                                       image_right_heading_rad=cell.camera(args.camera).yaw_rad)
        what = f"the chessboard at x {board.x_m:g} y {board.y_m:g} m, yaw {board.yaw_rad:g} rad"
    x, y, z = calibration.position_m
    print(f"{args.camera}: pose from {what}: camera at x {x:.4f} y {y:.4f} z {z:.4f} m "
          f"(± {calibration.position_sigma_m * 1000:.1f} mm, 1 sigma), reprojection error RMS "
          f"{calibration.reprojection_error_px:.3f} px")
    calibration.save(args.out)
    print(f"  written to {args.out}")
    return 0


def overlap_command(args) -> int:
    calibrations = [CameraCalibration.load(path) for path in args.calibrations]
    names = [c.name for c in calibrations]
    if len(set(names)) < len(names):
        raise CalibrationError(f"the calibrations name cameras {names}: each camera once")
    cell = read_cell(args.cell)
    for height_m, label in ((0.0, "floor"), (cell.plate_height_m, "robot plate")):
        for pair in pairwise_overlaps(calibrations, height_m, (0.0, cell.arena.length_m, 0.0, cell.arena.width_m)):
            (a, b), (area_a, area_b), (share_a, share_b) = pair.cameras, pair.footprint_m2, pair.shared_percent
            bounds = ("none" if pair.shared_bounds_m is None else
                      "x {:.2f}-{:.2f} m, y {:.2f}-{:.2f} m".format(*pair.shared_bounds_m))
            print(f"{a} & {b} at the {label} (z {height_m:g} m, within the arena): shared {pair.shared_m2:.2f} m^2 "
                  f"= {share_a:.1f}% of {a}'s {area_a:.2f} m^2, {share_b:.1f}% of {b}'s {area_b:.2f} m^2; {bounds}")
    if args.images:
        if len(args.images) != len(calibrations):
            raise CalibrationError(f"{len(args.images)} images for {len(calibrations)} calibrations: give one each")
        images = {}
        for calibration, path in zip(calibrations, args.images):
            images[calibration.name] = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
            if images[calibration.name] is None:
                raise CalibrationError(f"{path}: not a readable image")
        print_marker_agreement(calibrations, images, cell)
        for a, b in itertools.combinations(calibrations, 2):
            try:
                check = feature_cross_check(a, images[a.name], b, images[b.name])
            except CalibrationError as error:
                print(f"feature cross-check: {error}")
                continue
            print(f"feature cross-check {a.name} -> {b.name}: {check.matches} SIFT matches on the floor, reprojected "
                  f"through both calibrations {check.residual_median_px:.2f} px median, {check.residual_p95_px:.2f} "
                  f"px p95; {b.name}'s pose solved from them is {check.position_offset_m * 1000:.1f} mm and "
                  f"{math.degrees(check.rotation_offset_rad):.3f} deg from its calibration")
    return 0


def print_marker_agreement(calibrations: list[CameraCalibration], images: dict, cell: CellDescription) -> None:
    detector = make_detector(cell.markers.dictionary)
    detections = {name: detect_markers(detector, image) for name, image in images.items()}
    agreements = marker_agreement({c.name: c for c in calibrations}, detections,
                                  lambda i: cell.plate_height_m if i in cell.markers.robot_ids else 0.0)
    if not agreements:
        print("no marker seen by two cameras in these images")
        return
    for agreement in agreements:
        print(f"  marker {agreement.marker_id}: cameras {sorted(agreement.positions_m)} "
              f"{agreement.disagreement_m * 1000:.2f} mm apart")
    spread_mm = [a.disagreement_m * 1000 for a in agreements]
    print(f"consistency over {len(agreements)} markers seen by two or more cameras: mean "
          f"{sum(spread_mm) / len(spread_mm):.2f} mm, max {max(spread_mm):.2f} mm")


def parser() -> argparse.ArgumentParser:
    root = argparse.ArgumentParser(prog="floorloop calibrate", description=__doc__.split("\n\n")[0])
    commands = root.add_subparsers(dest="command", required=True)
    capture = commands.add_parser("capture", help="save views of a chessboard held in front of a camera (zenoh)")
    capture.add_argument("--zenoh", required=True, metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
    capture.add_argument("--camera", required=True)
    capture.add_argument("--manipulator", action="store_true",
                         help="the camera is the mobile manipulator's (its wrist camera's frames)")
    capture.add_argument("--out", required=True, help="folder for the views (PNG)")
    capture.add_argument("--count", type=int, default=12)
    capture.add_argument("--squares", type=squares, default=DEFAULT_SQUARES, help="ALONGxACROSS (default 8x6)")
    capture.add_argument("--min-motion-px", type=positive, default=40.0, help="how different views must be")
    capture.add_argument("--timeout", type=positive, default=120.0)
    capture.add_argument("--cell", help="the cell file, for its [zenoh] security (a secured real cell)")
    capture.add_argument("--secrets", help="the secrets file with this host's zenoh identity (a secured cell)")
    capture.set_defaults(run=capture_command)
    intrinsics = commands.add_parser("intrinsics", help="camera matrix and distortion from chessboard views")
    intrinsics.add_argument("image_dir")
    intrinsics.add_argument("--out", required=True)
    intrinsics.add_argument("--squares", type=squares, default=DEFAULT_SQUARES, help="ALONGxACROSS (default 8x6)")
    intrinsics.add_argument("--square-m", type=positive, default=DEFAULT_SQUARE_M, help="square edge, m")
    intrinsics.add_argument("--name", help="camera name (default: the folder's name)")
    intrinsics.add_argument("--fit-k3", action="store_true", help="fit k3 too (wide-angle lenses)")
    intrinsics.set_defaults(run=intrinsics_command)
    pose = commands.add_parser("pose", help="a camera's pose in the world from floor targets or a floor chessboard")
    pose.add_argument("cell")
    pose.add_argument("--camera", required=True)
    pose.add_argument("--intrinsics", required=True)
    frame = pose.add_mutually_exclusive_group(required=True)
    frame.add_argument("--image")
    frame.add_argument("--zenoh", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447: take a frame from the cell")
    pose.add_argument("--out", required=True)
    pose.add_argument("--target", choices=["markers", "chessboard"], default="markers")
    pose.add_argument("--timeout", type=positive, default=ZENOH_WAIT_S, help="s to wait for a zenoh frame")
    pose.add_argument("--secrets", help="the secrets file with this host's zenoh identity (a secured cell)")
    pose.set_defaults(run=pose_command)
    overlap = commands.add_parser("overlap", help="shared floor region and consistency of calibrated cameras")
    overlap.add_argument("calibrations", nargs="+", metavar="CAL_FILE")
    overlap.add_argument("--cell", default=str(DEFAULT_CELL))
    overlap.add_argument("--images", nargs="+", metavar="IMAGE", help="one simultaneous image per CAL_FILE")
    overlap.set_defaults(run=overlap_command)
    from floorloop.tools.calibrate_arm import add_commands  # here: it uses this module's helpers
    add_commands(commands)
    return root


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return args.run(args)
    except (CalibrationError, OSError) as error:  # OSError: an output file that cannot be written
        print(f"floorloop calibrate {args.command}: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
