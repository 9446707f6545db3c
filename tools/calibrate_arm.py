"""`floorloop calibrate hand-eye` and `floorloop calibrate station`: the mobile manipulator's wrist
camera, calibrated by moving the arm (host/manipulation/calibration_moves.py) over chessboards.

    floorloop calibrate hand-eye CELL --zenoh ENDPOINT --ur HOST --out DIR [--views 15] [--intrinsics FILE]
        drives the arm through well-conditioned poses above the MiR's calibration plate, a view at each;
        solves camera -> flange by Tsai, Park, Horaud, Andreff and Daniilidis on the same views and
        prints their table; writes DIR/<wrist>.hand_eye.json (the default method's) and, from the ToF
        camera's amplitude images of the same board, DIR/<tof>.to_<wrist>.json
    floorloop calibrate wrist-intrinsics CELL --zenoh ENDPOINT --ur HOST --out FILE [--views 12] [--images DIR]
        the wrist camera's lens: the arm moves the camera over the calibration plate's board so that the
        board covers the image out to its corners, a view at each pose (the camera's JPEG frames on
        zenoh), then camera matrix and distortion as `floorloop calibrate intrinsics` solves them; writes
        the intrinsics file (and the views as PNG into DIR); pass it as --intrinsics to the two below
    floorloop calibrate station NAME CELL --zenoh ENDPOINT --ur HOST --calibration DIR [--views 5]
        with the base parked at the station's working position: views of the station's chessboard,
        the station frame in the arm's base frame (averaged, outliers rejected); writes
        DIR/station_NAME.json

The arm's TCP must be the flange (zero TCP offset). Nothing is written when a calibration fails.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np

from floorloop.cells import zenoh_keys
from floorloop.host.drivers.errors import DeviceError
from floorloop.host.drivers.ur import UrDriver
from floorloop.host.manipulation.calibration_moves import (
    collect_views,
    flange_target,
    hand_eye_board,
    hand_eye_camera_poses,
    hand_eye_from_views,
    intrinsics_camera_poses,
    nominal_station_board,
    station_camera_poses,
    station_from_views,
)
from floorloop.host.vision.board_views import board_pose
from floorloop.host.vision.calibration import CalibrationError, CameraIntrinsics, calibrate_intrinsics
from floorloop.host.vision.camera_sources import ZenohCameraSource
from floorloop.host.vision.depth_sources import ZenohDepthSource
from floorloop.host.vision.hand_eye import HandEyeCalibration, solve_tof_to_camera
from floorloop.tools.calibrate import read_cell, zenoh_session

FRAME_WAIT_S = 10.0
STILL_SCALE = 8  # two frames are compared at 1/8 of their size (the sensor noise averages out)
STILL_GREY = 3.0  # and differ by at most this mean grey level when nothing moved between them


def next_frame(source, camera: str, timeout_s: float = FRAME_WAIT_S, after: int | None = None):
    """A frame whose exposure began after this call: two frame ids on from the newest now (or any
    frame after frame id `after`)."""
    if after is None:
        current = source.latest().get(camera)
        after = (current.frame_id if current else 0) + 1
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frame = source.latest().get(camera)
        if frame is not None and frame.frame_id > after:
            return frame
        time.sleep(0.01)
    raise CalibrationError(f"no frame from camera {camera} within {timeout_s:g} s")


def still_frame(source, camera: str, timeout_s: float = FRAME_WAIT_S, picture=lambda frame: frame.image):
    """The first frame after this call that agrees with the frame before it. The frame ids alone do not
    make a frame recent: a camera (or an emulator) that is behind delivers frames captured while the arm
    still moved after newer ids were counted; such a frame differs from its successor."""
    deadline = time.monotonic() + timeout_s
    previous = next_frame(source, camera, timeout_s)
    while True:
        frame = next_frame(source, camera, max(deadline - time.monotonic(), 0.1), after=previous.frame_id)
        small = [cv2.resize(picture(f), None, fx=1 / STILL_SCALE, fy=1 / STILL_SCALE, interpolation=cv2.INTER_AREA)
                 for f in (previous, frame)]
        if float(cv2.absdiff(*small).mean()) <= STILL_GREY:
            return frame
        if time.monotonic() > deadline:
            raise CalibrationError(f"camera {camera}: no two frames in a row agree within {timeout_s:g} s "
                                   "(the arm or the scene keeps moving)")
        previous = frame


def lens(cell, intrinsics_path: str | None) -> tuple[np.ndarray, np.ndarray]:
    if intrinsics_path:
        intrinsics = CameraIntrinsics.load(intrinsics_path)
        return intrinsics.camera_matrix, intrinsics.distortion
    spec = cell.wrist_camera
    return (np.array([[spec.fx_px, 0, (spec.width_px - 1) / 2], [0, spec.fy_px, (spec.height_px - 1) / 2], [0, 0, 1]]),
            np.array(spec.distortion, float))


def _arm_session(args):
    cell = read_cell(args.cell)
    if cell.wrist_camera is None or cell.ur is None:
        raise CalibrationError(f"{args.cell}: no [wrist_camera] or [ur] section")
    session = zenoh_session(args.zenoh, cell, args.secrets)
    ur = UrDriver(args.ur)
    try:
        ur.connect()
        ur.power_on()
    except DeviceError as error:
        session.close()
        raise CalibrationError(f"the arm at {args.ur}: {error}") from error
    return cell, session, ur


def hand_eye_command(args) -> int:
    cell, session, ur = _arm_session(args)
    wrist, tof = cell.wrist_camera.name, cell.tof_camera.name if cell.tof_camera else None
    images = ZenohCameraSource(session, zenoh_keys.arm_camera_frame("*", wrist))
    depths = ZenohDepthSource(session, zenoh_keys.depth_frame("*", tof)) if tof else None
    tof_frames = []
    try:
        board, squares, square_m = hand_eye_board(cell)
        mount = cell.wrist_camera.mount.matrix()
        targets = [flange_target(c, mount) for c in hand_eye_camera_poses(board, squares, square_m, args.views)]

        def frame_after(_controller_time_s: float):
            frame = still_frame(images, wrist).image
            if depths is not None:
                tof_frames.append(still_frame(depths, tof, picture=lambda f: f.amplitude_image()))
            return frame
        views = collect_views(ur, frame_after, targets)
    finally:
        images.close()
        if depths is not None:
            depths.close()
        ur.close()
        session.close()
    matrix, distortion = lens(cell, args.intrinsics)
    calibration = hand_eye_from_views(wrist, views, squares, square_m, matrix, distortion)
    print(f"{wrist}: hand-eye from {calibration.views} views, board reprojection RMS "
          f"{calibration.reprojection_error_px:.3f} px\n  {'method':12s} {'board spread mm':>16s} {'deg':>8s}")
    for method, solved in calibration.methods.items():
        if "error" in solved:
            print(f"  {method:12s} failed: {solved['error']}")
            continue
        print(f"  {method:12s} {solved['residual_translation_m'] * 1000:16.4f} "
              f"{math.degrees(solved['residual_rotation_rad']):8.4f}" + ("  (used)" if method == calibration.method else ""))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    calibration.save(out / f"{wrist}.hand_eye.json")
    print(f"  written to {out / f'{wrist}.hand_eye.json'}")
    if tof_frames:
        pairs = []
        for view, frame in zip(views, tof_frames):
            try:
                seen = board_pose(frame.amplitude_image(), squares, square_m, frame.camera_matrix, frame.distortion)
            except CalibrationError:
                continue  # the ToF camera's wide view may miss or blur the board: the pair is left out
            pairs.append((board_pose(view.image, squares, square_m, matrix, distortion).board_to_camera,
                          seen.board_to_camera))
        result = solve_tof_to_camera(tof, wrist, [p[0] for p in pairs], [p[1] for p in pairs])
        result.save(out / f"{tof}.to_{wrist}.json")
        print(f"{tof} -> {wrist} from {result.views} views: spread {result.residual_translation_m * 1000:.2f} mm, "
              f"written to {out / f'{tof}.to_{wrist}.json'}")
    return 0


def wrist_intrinsics_command(args) -> int:
    cell, session, ur = _arm_session(args)
    wrist = cell.wrist_camera.name
    images = ZenohCameraSource(session, zenoh_keys.arm_camera_frame("*", wrist))
    try:
        board, squares, square_m = hand_eye_board(cell)
        mount = cell.wrist_camera.mount.matrix()  # nominal: the poses need not be exact
        targets = [flange_target(c, mount) for c in intrinsics_camera_poses(board, squares, square_m, args.views)]
        views = collect_views(ur, lambda _t: still_frame(images, wrist).image, targets)
    finally:
        images.close()
        ur.close()
        session.close()
    named = {f"{wrist}-{k:02d}": view.image for k, view in enumerate(views)}
    if args.images:
        folder = Path(args.images)
        folder.mkdir(parents=True, exist_ok=True)
        for name, image in named.items():
            if not cv2.imwrite(str(folder / f"{name}.png"), image):
                raise CalibrationError(f"{folder / name}.png: cannot be written")
    result = calibrate_intrinsics(wrist, named, squares, square_m)
    intrinsics, k, d = result.intrinsics, result.intrinsics.camera_matrix, result.intrinsics.distortion
    print(f"{wrist}: the {squares[0]}x{squares[1]} board of {square_m * 1000:g} mm squares in "
          f"{len(intrinsics.per_view_errors_px)} of {len(named)} views" + "".join(
              f"\n  rejected {view}: {reason}" for view, reason in sorted(result.rejected.items())))
    print(f"  fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} px, distortion k1 {d[0]:.4f} "
          f"k2 {d[1]:.4f} p1 {d[2]:.5f} p2 {d[3]:.5f} (k3 held at 0); reprojection error RMS "
          f"{intrinsics.reprojection_error_px:.3f} px")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    intrinsics.save(args.out)
    print(f"  written to {args.out}")
    return 0


def station_command(args) -> int:
    folder = Path(args.calibration)
    cell = read_cell(args.cell)
    if args.name not in {b.station for b in cell.station_bodies}:
        raise CalibrationError(f"{args.cell}: no [[station_body]] {args.name!r}")
    wrist = cell.wrist_camera.name
    hand_eye = HandEyeCalibration.load(folder / f"{wrist}.hand_eye.json")
    cell, session, ur = _arm_session(args)
    images = ZenohCameraSource(session, zenoh_keys.arm_camera_frame("*", wrist))
    try:
        board, board_to_station, squares, square_m = nominal_station_board(cell, args.name)
        towards_base = -board[:3, 3] / np.linalg.norm(board[:3, 3])
        targets = [flange_target(c, hand_eye.camera_to_flange)
                   for c in station_camera_poses(board, squares, square_m, towards_base, args.views)]
        views = collect_views(ur, lambda _t: still_frame(images, wrist).image, targets)
    finally:
        images.close()
        ur.close()
        session.close()
    matrix, distortion = lens(cell, args.intrinsics)
    frame = station_from_views(args.name, views, squares, square_m, matrix, distortion, hand_eye.camera_to_flange,
                               board_to_station)
    x, y, z = frame.station_to_base[:3, 3]
    print(f"station {args.name}: frame at x {x:.4f} y {y:.4f} z {z:.4f} m in the arm's base frame, yaw "
          f"{math.degrees(math.atan2(frame.station_to_base[1, 0], frame.station_to_base[0, 0])):.3f} deg; "
          f"{frame.views} views used, {frame.rejected} rejected, spread {frame.residual_translation_m * 1000:.3f} mm")
    frame.save(folder / f"station_{args.name}.json")
    print(f"  written to {folder / f'station_{args.name}.json'}")
    return 0


def add_commands(commands) -> None:
    hand_eye = commands.add_parser("hand-eye", help="the wrist camera's pose on the flange (and the ToF's to it)")
    station = commands.add_parser("station", help="a station's frame in the arm's base frame from its chessboard")
    station.add_argument("name")
    lens = commands.add_parser("wrist-intrinsics", help="the wrist camera's lens, the arm moving it over a board")
    for command in (hand_eye, station, lens):
        command.add_argument("cell")
        command.add_argument("--zenoh", required=True, metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
        command.add_argument("--ur", required=True, metavar="HOST", help="the UR controller's address")
        command.add_argument("--secrets", help="the secrets file with this host's zenoh identity (a secured cell)")
        if command is not lens:
            command.add_argument("--intrinsics", help="the wrist camera's intrinsics file (default: the cell file's lens)")
    hand_eye.add_argument("--out", required=True, help="the calibration folder")
    hand_eye.add_argument("--views", type=int, default=15)
    hand_eye.set_defaults(run=hand_eye_command)
    station.add_argument("--calibration", required=True, help="the calibration folder (with the hand-eye file)")
    station.add_argument("--views", type=int, default=5)
    station.set_defaults(run=station_command)
    lens.add_argument("--out", required=True, help="the intrinsics file to write")
    lens.add_argument("--views", type=int, default=12)
    lens.add_argument("--images", help="a folder to keep the views in (PNG)")
    lens.set_defaults(run=wrist_intrinsics_command)
