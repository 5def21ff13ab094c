"""``clutter-search calibrate``: stereo intrinsics, camera-to-shelf extrinsics, and the transforms' cross-check.

``calibrate --images DIR`` calibrates the stereo pair from board pairs,
``calibrate extrinsics`` gives ``cam2shelf`` from one image of a board lying
on the shelf floor, ``calibrate check`` compares camera -> shelf -> base with
an independent camera -> base estimate; ``handeye`` and ``verify`` (with the
arm) are in ``calibrate_rig``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from clutter_search.cli.arguments import add_arm_config_option, arm_config, fmt_numbers
from hardware.calibrate import MAX_EXTRINSICS_RMS_PX


def _board_options(parser: argparse.ArgumentParser, *, required_square: bool) -> None:
    parser.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    parser.add_argument("--square-mm", type=float, required=required_square, default=None,
                        help="side of one printed square, millimetres, measured on the print (required)")


def register(subparsers: argparse._SubParsersAction) -> None:
    cal = subparsers.add_parser(
        "calibrate",
        help="calibration: stereo pair (--images), cam2shelf (extrinsics), shelf2base, handeye, verify, check",
        description="Without an action: cv2.findChessboardCorners + cv2.stereoCalibrate on left_*/right_* pairs "
                    "(a raw `clutter-search record` directory); writes calib.yml and reports the RMS error. "
                    "Actions: extrinsics (cam2shelf from a board on the shelf floor), shelf2base (three touched "
                    "points), handeye (camera -> base from a board on the tool), verify (the tool above a "
                    "marker on the floor), check (camera -> shelf -> base against a camera -> base estimate).",
    )
    cal.add_argument("--images", type=Path, help="directory with left_*.png / right_*.png pairs")
    _board_options(cal, required_square=False)
    cal.add_argument("-o", "--output", type=Path, default=Path("calib.yml"), help="default: calib.yml")
    cal.set_defaults(func=_stereo)
    actions = cal.add_subparsers(title="actions", metavar="ACTION")

    ext = actions.add_parser(
        "extrinsics", help="cam2shelf from one left image of a checkerboard lying on the shelf floor",
        description="Lay the board flat on the compartment floor, its rows along the front edge, and record one "
                    "frame. The board's corners are found on the rectified left image and its pose solved "
                    "(cv2.solvePnP); refused when they reproject worse than --max-rms-px. Writes the 4x4 "
                    "rectified-left-camera-to-shelf transform as OpenCV YAML (node cam2shelf), atomically.",
    )
    ext.add_argument("--image", type=Path, required=True, help="left image (left_NNNNNN.png of a recording)")
    ext.add_argument("--calib", type=Path, required=True, help="stereo calibration calib.yml")
    _board_options(ext, required_square=True)
    ext.add_argument("--origin-corner", default=None, metavar="X_MM,Y_MM",
                     help="shelf x, y (mm) of the board's front-left inner corner; default: one square from the "
                          "compartment's left wall and front edge (the board's edge against both, squares "
                          "printed to the edge)")
    ext.add_argument("--board-thickness-mm", type=float, default=0.0, help="height of the printed face (default 0)")
    ext.add_argument("--rectified", action="store_true", help="the image is already rectified (simulated camera)")
    ext.add_argument("--max-rms-px", type=float, default=MAX_EXTRINSICS_RMS_PX,
                     help=f"largest RMS reprojection error accepted (default {MAX_EXTRINSICS_RMS_PX} px)")
    ext.add_argument("-o", "--output", type=Path, default=Path("cam2shelf.yml"), help="default: cam2shelf.yml")
    ext.set_defaults(func=_extrinsics)

    s2b = actions.add_parser(
        "shelf2base", help="shelf2base from three TCP positions touched on the compartment floor",
        description="Jog the tool tip (pendant in Local mode, the installation's TCP set to the tool tip) to three "
                    "points on the compartment floor and read their positions in the base frame from the Move "
                    "tab (mm): the front-left corner, a point along the front edge to the right, a point along the "
                    "left edge into the shelf (each at least 5 cm from the corner). Prints the shelf2base entry "
                    "for the arm config and writes it as OpenCV YAML.",
    )
    for name, what in (("origin", "the front-left floor corner"), ("x-point", "a point along the front edge"),
                       ("y-point", "a point along the left edge, into the shelf")):
        s2b.add_argument(f"--{name}", required=True, metavar="X,Y,Z", help=f"{what}: base frame, mm")
    s2b.add_argument("-o", "--output", type=Path, default=Path("shelf2base.yml"), help="default: shelf2base.yml")
    s2b.set_defaults(func=_shelf2base)

    chk = actions.add_parser(
        "check", help="compare camera -> shelf -> base with an independent camera -> base estimate",
        description="Prints how far shelf2base @ cam2shelf (the chain an episode uses) and --cam2base (e.g. from "
                    "hand-eye calibration, or a marker the arm touched) disagree; exit 1 above the limits.",
    )
    chk.add_argument("--cam2shelf", type=Path, required=True)
    add_arm_config_option(chk)
    chk.add_argument("--cam2base", type=Path, required=True, help="4x4 camera -> base estimate (.yml/.npy/text)")
    chk.add_argument("--max-distance-mm", type=float, default=10.0, help="default 10 mm")
    chk.add_argument("--max-angle-deg", type=float, default=1.0, help="default 1 degree")
    chk.set_defaults(func=_check)

    from clutter_search.cli.calibrate_rig import register_actions

    register_actions(actions)


def _fail(exc: Exception, code: int = 1) -> int:
    print(f"calibrate: {exc}", file=sys.stderr)
    return code


def _stereo(args: argparse.Namespace) -> int:
    from clutter_search.calibration import calibration_to_yaml
    from hardware.calibrate import calibrate_stereo, image_pairs, parse_board

    if args.images is None or args.square_mm is None:
        print("calibrate: stereo calibration needs --images DIR and --square-mm (the printed square's side, "
              "measured); or an action: extrinsics, check", file=sys.stderr)
        return 2
    try:
        board = parse_board(args.board)
        result = calibrate_stereo(image_pairs(args.images), board, args.square_mm / 1000.0)
    except ValueError as exc:
        return _fail(exc)
    calibration_to_yaml(result.calibration, args.output)
    c = result.calibration
    skipped = f" (board not found: {', '.join(result.skipped)})" if result.skipped else ""
    print(f"pairs used   {len(result.used)} of {len(result.used) + len(result.skipped)}{skipped}")
    print(f"RMS error    {result.rms_px:.3f} px")
    print(f"left  fx fy  {c.K1[0, 0]:.1f} {c.K1[1, 1]:.1f}  cx cy {c.K1[0, 2]:.1f} {c.K1[1, 2]:.1f}")
    print(f"right fx fy  {c.K2[0, 0]:.1f} {c.K2[1, 1]:.1f}  cx cy {c.K2[0, 2]:.1f} {c.K2[1, 2]:.1f}")
    print(f"baseline     {c.baseline_m * 1000:.1f} mm   T {fmt_numbers(c.T)} m")
    print(f"wrote        {args.output}")
    return 0


def _origin_m(args: argparse.Namespace) -> tuple[float, float, float]:
    if args.origin_corner is None:
        x_mm = y_mm = args.square_mm
    else:
        try:
            x_mm, y_mm = (float(v) for v in args.origin_corner.split(","))
        except ValueError:
            raise ValueError(f"--origin-corner {args.origin_corner!r}: expected X_MM,Y_MM, e.g. 25,25") from None
    return x_mm / 1000.0, y_mm / 1000.0, args.board_thickness_mm / 1000.0


def _extrinsics(args: argparse.Namespace) -> int:
    import cv2

    from clutter_search.calibration import calibration_from_yaml, transform_to_yaml
    from hardware.calibrate import cam2shelf_from_board, parse_board

    image = cv2.imread(str(args.image), cv2.IMREAD_UNCHANGED)
    if image is None:
        return _fail(f"{args.image}: not a readable image")
    try:
        result = cam2shelf_from_board(
            image, calibration_from_yaml(args.calib), parse_board(args.board), args.square_mm / 1000.0,
            _origin_m(args), rectified=args.rectified, max_rms_px=args.max_rms_px)
    except ValueError as exc:
        return _fail(f"{args.image}: {exc}")
    transform_to_yaml(args.output, "cam2shelf", result.cam2shelf, reprojection_rms_px=result.rms_px)
    print(f"corners      {result.corners}")
    print(f"RMS error    {result.rms_px:.3f} px")
    print(f"camera at    {fmt_numbers(result.cam2shelf[:3, 3])} m in the shelf frame")
    print(f"view axis    {fmt_numbers(result.cam2shelf[:3, 2], 3)} (shelf frame)")
    print(f"wrote        {args.output}")
    return 0


def _point_m(text: str, option: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ValueError(f"--{option} {text!r}: expected X,Y,Z in millimetres, e.g. -400,-300,100")
    return np.asarray(values) / 1000.0


def _shelf2base(args: argparse.Namespace) -> int:
    import json

    from clutter_search.calibration import transform_to_yaml
    from hardware.ur_config import shelf2base_from_points

    try:
        points = [_point_m(getattr(args, name.replace("-", "_")), name) for name in ("origin", "x-point", "y-point")]
        shelf2base = shelf2base_from_points(*points)
    except ValueError as exc:
        return _fail(exc, 2)
    transform_to_yaml(args.output, "shelf2base", shelf2base)
    rows = [[round(float(v), 6) for v in row] for row in shelf2base]
    print(f"arm config entry   \"shelf2base\": {json.dumps(rows)}")
    print(f"wrote              {args.output}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from clutter_search.calibration import transform_from_file
    from hardware.calibrate import transform_disagreement
    from hardware.ur_config import URArmConfig

    try:
        cam2shelf = transform_from_file(args.cam2shelf, "cam2shelf")
        cam2base = transform_from_file(args.cam2base, "cam2base")
        config = arm_config(args, "dry-run") or URArmConfig()
    except ValueError as exc:
        return _fail(exc, 2)
    chain = np.asarray(config.shelf2base) @ cam2shelf
    distance_m, angle_deg = transform_disagreement(chain, cam2base)
    print(f"camera in base via the shelf  {fmt_numbers(chain[:3, 3])} m")
    print(f"camera in base, estimate      {fmt_numbers(cam2base[:3, 3])} m")
    print(f"disagreement  {distance_m * 1000:.1f} mm, {angle_deg:.2f} deg")
    if distance_m * 1000 > args.max_distance_mm or angle_deg > args.max_angle_deg:
        print(f"calibrate check FAILED: above {args.max_distance_mm} mm / {args.max_angle_deg} deg; "
              "measure shelf2base and cam2shelf again", file=sys.stderr)
        return 1
    print("calibrate check OK")
    return 0
