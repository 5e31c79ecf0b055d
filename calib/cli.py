"""``nutsedge calib``: calibrate the camera and inspect camera files.

    nutsedge calib intrinsics  --images DIR | --video FILE | --camera INDEX  BOARD  -o camera.yaml
    nutsedge calib ground      --camera-file camera.yaml  --image FILE | --camera INDEX  BOARD  -o camera.yaml
    nutsedge calib show        [camera.yaml] [--image-size WxH]
    nutsedge calib convert     IN OUT --to ros|opencv
    nutsedge calib sensitivity [camera.yaml] [--tilt-deg 1] [--height-error-m 0.01]

BOARD is ``--chessboard 9x6 --square-m 0.025`` (inner corners) or
``--charuco 7x5 --square-m 0.04 --marker-m 0.03 [--dictionary DICT_5X5_100]`` (squares).
"""

from __future__ import annotations

import argparse
import logging
import sys
import warnings
from pathlib import Path

from calib.boards import BoardSpec, CharucoSpec, ChessboardSpec, parse_wh
from calib.errors import CalibrationError
from calib.model import NOMINAL_IMAGE_SIZE_WH, CameraModel, UncalibratedCameraWarning

PROG = "nutsedge calib"


def _add_board_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("board")
    kind = group.add_mutually_exclusive_group(required=True)
    kind.add_argument("--chessboard", metavar="COLSxROWS", help="chessboard inner-corner count, e.g. 9x6")
    kind.add_argument("--charuco", metavar="COLSxROWS", help="ChArUco square count, e.g. 7x5")
    group.add_argument("--square-m", type=float, required=True, help="square side in metres")
    group.add_argument("--marker-m", type=float, help="ChArUco marker side in metres")
    group.add_argument(
        "--dictionary", default="DICT_5X5_100", help="ChArUco ArUco dictionary (default %(default)s)"
    )
    group.add_argument(
        "--legacy-pattern",
        action="store_true",
        help="ChArUco board printed by OpenCV < 4.6 or calib.io (even rows)",
    )


def _board(args: argparse.Namespace) -> BoardSpec:
    if args.chessboard:
        return ChessboardSpec(
            inner_corners_wh=parse_wh(args.chessboard, "chessboard"), square_m=args.square_m
        )
    if args.marker_m is None:
        raise CalibrationError("--charuco needs --marker-m (the marker side in metres)", key="marker_m")
    return CharucoSpec(
        squares_wh=parse_wh(args.charuco, "charuco"),
        square_m=args.square_m,
        marker_m=args.marker_m,
        dictionary=args.dictionary,
        legacy_pattern=args.legacy_pattern,
    )


def _camera_source(text: str) -> str | int:
    return int(text) if text.isdigit() else text


def _cmd_intrinsics(args: argparse.Namespace) -> int:
    from calib.camera_file import load_camera, save_camera
    from calib.capture import SteadyViewSelector, collect_steady_views, iter_capture, iter_folder
    from calib.intrinsics import calibrate_intrinsics, detect_views

    board = _board(args)
    if args.images:
        detections, not_found, size = detect_views(iter_folder(Path(args.images)), board)
    else:
        source = args.video if args.video else _camera_source(args.camera)
        selector = SteadyViewSelector(still_frames=args.still_frames, still_px=args.still_px)

        def progress(name: str, count: int) -> None:
            print(f"kept view {count}/{args.max_views} ({name})", file=sys.stderr)

        detections, size, frames = collect_steady_views(
            iter_capture(source), board, max_views=args.max_views, selector=selector, on_view=progress
        )
        not_found = []
        print(f"{frames} frame(s) read, {len(detections)} steady view(s) kept", file=sys.stderr)
    if size is None:
        raise CalibrationError("no images were read", key="images")
    result = calibrate_intrinsics(
        detections, size, not_found=not_found, min_views=args.min_views, rational_model=args.rational
    )
    print(result.report())
    pose_from = load_camera(args.pose_from).rescaled(size) if args.pose_from else None
    model = result.to_camera(pose_from=pose_from)
    written = save_camera(model, args.output)
    print(f"wrote {written}")
    if not model.pose_calibrated:
        print("the pose is still nominal: run `nutsedge calib ground` next", file=sys.stderr)
    return 0


def _cmd_ground(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from calib.camera_file import load_camera, save_camera
    from calib.capture import SteadyViewSelector, collect_steady_views, iter_capture
    from calib.ground import calibrate_ground

    board = _board(args)
    model = load_camera(args.camera_file)
    if not model.intrinsics_calibrated:
        print("warning: the camera file's intrinsics are nominal; calibrate them first", file=sys.stderr)
    if args.image:
        image = cv2.imread(args.image, cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CalibrationError(f"{args.image}: cannot be read as an image", key="image")
        gray = np.asarray(image, dtype=np.uint8)
        detection = board.detect(gray)
        if detection is None:
            raise CalibrationError(
                f"{args.image}: the board was not found; check the board arguments", key="image"
            )
        size = (int(gray.shape[1]), int(gray.shape[0]))
    else:
        kept, size_or_none, frames = collect_steady_views(
            iter_capture(_camera_source(args.camera), max_frames=args.max_frames),
            board,
            max_views=1,
            selector=SteadyViewSelector(still_frames=args.still_frames, still_px=args.still_px),
        )
        if not kept or size_or_none is None:
            raise CalibrationError(f"no steady view of the board in {frames} frame(s)", key="camera")
        detection = next(iter(kept.values()))
        size = size_or_none
    model = model.rescaled(size)
    updated, observation = calibrate_ground(
        detection,
        model,
        camera_xy_cart_m=(args.camera_x_m, args.camera_y_m),
        ground_z_cart_m=args.ground_z_m,
        yaw_deg=args.yaw_deg,
        yaw_from_board=args.yaw_from_board,
        board_thickness_m=args.board_thickness_m,
    )
    print(
        f"board pose: reprojection RMS {observation.reprojection_rms_px:.3f} px over {detection.count} points\n"
        f"camera height above the ground {observation.height_m * 1000:.1f} mm, tilt {observation.tilt_deg:.3f}°"
    )
    print(updated.describe())
    written = save_camera(updated, args.output)
    print(f"wrote {written}")
    return 0


def _load_or_default(path: str | None, image_size: str | None) -> CameraModel:
    from calib.camera_file import load_camera
    from calib.model import default_camera

    size = parse_wh(image_size, "image-size") if image_size else None
    if path is None:
        return default_camera(size or NOMINAL_IMAGE_SIZE_WH)
    model = load_camera(path)
    return model.rescaled(size) if size else model


def _cmd_show(args: argparse.Namespace) -> int:
    model = _load_or_default(args.camera_file, args.image_size)
    print(model.describe())
    return 0


def _cmd_convert(args: argparse.Namespace) -> int:
    from calib.camera_file import load_camera, save_camera
    from calib.ros_camera_info import export_ros_camera_info, import_ros_camera_info

    if args.to == "ros":
        model = load_camera(args.input)
        export_ros_camera_info(model, args.output, camera_name=args.camera_name)
        print(f"wrote {args.output} (intrinsics only: camera_info has no cart pose)")
    else:
        pose_from = load_camera(args.pose_from) if args.pose_from else None
        model = import_ros_camera_info(args.input, pose_from=pose_from)
        save_camera(model, args.output)
        print(f"wrote {args.output}")
    return 0


def _cmd_sensitivity(args: argparse.Namespace) -> int:
    from calib.sensitivity import uncalibrated_pose_errors

    model = _load_or_default(args.camera_file, args.image_size)
    print(
        f"ground-position error if the pose is wrong, for a camera {model.height_m * 1000:.0f} mm high, "
        f"{model.m_per_px_at_centre() * 1000:.3f} mm/px at the centre:"
    )
    for err in uncalibrated_pose_errors(model, tilt_deg=args.tilt_deg, height_error_m=args.height_error_m):
        print("  " + err.line())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Camera calibration and the pixel-to-ground model."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("intrinsics", help="calibrate K and distortion from views of a board")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="folder of images")
    src.add_argument("--video", help="video file (steady views are kept)")
    src.add_argument("--camera", help="live camera index or URL (steady views are kept; Ctrl-C to stop)")
    _add_board_args(p)
    p.add_argument("-o", "--output", required=True, help="camera file to write (OpenCV YAML)")
    p.add_argument(
        "--min-views", type=int, default=5, help="fewest views with the board (default %(default)s)"
    )
    p.add_argument("--max-views", type=int, default=20, help="views to keep from a video or camera")
    p.add_argument("--still-frames", type=int, default=8, help="frames the board must hold still")
    p.add_argument("--still-px", type=float, default=1.0, help="mean corner motion counted as still, px")
    p.add_argument("--rational", action="store_true", help="8-coefficient rational distortion model")
    p.add_argument("--pose-from", help="camera file whose pose to keep (else the nominal pose)")
    p.set_defaults(run=_cmd_intrinsics)

    p = sub.add_parser("ground", help="measure height and tilt from a board lying on the ground")
    p.add_argument("--camera-file", required=True, help="camera file with the intrinsics")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--image", help="image of the board on the ground")
    src.add_argument("--camera", help="live camera index or URL: waits for a steady view")
    _add_board_args(p)
    p.add_argument("-o", "--output", required=True, help="camera file to write")
    p.add_argument(
        "--camera-x-m", type=float, default=0.0, help="camera centre x in the cart frame (forward), m"
    )
    p.add_argument(
        "--camera-y-m", type=float, default=0.0, help="camera centre y in the cart frame (right), m"
    )
    p.add_argument("--ground-z-m", type=float, default=0.0, help="the ground's z in the cart frame (down), m")
    p.add_argument(
        "--yaw-deg", type=float, default=0.0, help="image up from cart forward towards right, degrees"
    )
    p.add_argument(
        "--yaw-from-board", action="store_true", help="the board's +x axis lies along cart forward"
    )
    p.add_argument("--board-thickness-m", type=float, default=0.0, help="board thickness, m")
    p.add_argument("--max-frames", type=int, default=600, help="frames to wait for a steady board (live)")
    p.add_argument("--still-frames", type=int, default=8, help="frames the board must hold still")
    p.add_argument("--still-px", type=float, default=0.5, help="mean corner motion counted as still, px")
    p.set_defaults(run=_cmd_ground)

    p = sub.add_parser("show", help="print a camera file (or the nominal camera)")
    p.add_argument("camera_file", nargs="?", help="camera file; omitted: the nominal uncalibrated camera")
    p.add_argument("--image-size", metavar="WxH", help="rescale to this image size first")
    p.set_defaults(run=_cmd_show)

    p = sub.add_parser("convert", help="export to / import from ROS camera_info YAML")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--to", choices=("ros", "opencv"), required=True, help="format to write")
    p.add_argument("--camera-name", default="nutsedge_camera", help="camera_name for ROS")
    p.add_argument("--pose-from", help="importing: camera file whose pose to keep")
    p.set_defaults(run=_cmd_convert)

    p = sub.add_parser("sensitivity", help="ground error a tilt or height error would cause")
    p.add_argument("camera_file", nargs="?", help="camera file; omitted: the nominal camera")
    p.add_argument("--image-size", metavar="WxH")
    p.add_argument("--tilt-deg", type=float, default=1.0)
    p.add_argument("--height-error-m", type=float, default=0.01)
    p.set_defaults(run=_cmd_sensitivity)
    return parser


def main(argv: list[str]) -> int:
    """Entry point of ``nutsedge calib`` (group ``nutsedge.commands``)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # The uncalibrated-camera warning reaches the operator through the log; not twice.
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UncalibratedCameraWarning)
            return int(args.run(args))
    except CalibrationError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
