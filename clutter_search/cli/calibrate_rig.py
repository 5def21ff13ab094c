"""``clutter-search calibrate handeye`` and ``calibrate verify``: calibration with the arm in the loop.

``handeye`` moves the arm with a ChArUco board on its tool through poses in
front of the camera and solves camera -> base (``hardware.hand_eye``), or
solves a recording again (``--from``); with ``--cam2shelf`` it compares the
result with the chain shelf2base @ cam2shelf an episode uses. ``verify``
takes the tool to a point above a marker the camera localised on the shelf
floor (``hardware.marker_check``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from clutter_search.cli.arguments import (
    add_arm_config_option,
    add_bumblebee2_options,
    arm_config,
    bumblebee2_config,
    fmt_numbers,
)


def _squares(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected squares as COLSxROWS, e.g. 5x7; got {text!r}") from None
    return cols, rows


def _rig_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arm", default=None, metavar="ur:HOST", help="the controller (a robot or the emulator)")
    add_arm_config_option(parser)
    parser.add_argument("--camera", default="bumblebee2", help="camera spec (default bumblebee2)")
    add_bumblebee2_options(parser, "stereo calibration calib.yml (required)")
    parser.add_argument("--yes", action="store_true", help="move without asking (scripts; an operator still watches)")


def register_actions(actions: argparse._SubParsersAction) -> None:
    """Add ``handeye`` and ``verify`` to the ``calibrate`` actions."""
    from hardware.hand_eye import MAX_RESIDUAL_PX

    he = actions.add_parser(
        "handeye", help="camera -> base from a ChArUco board on the tool, seen at poses the arm visits",
        description="Fix a printed ChArUco board (--print-board) flat on the tool, facing the camera; jog the "
                    "arm (Local mode) so the camera sees the whole board, switch to Remote. The arm visits "
                    "--poses poses tilted by --tilt-deg and shifted by --shift-mm around that one at "
                    "--speed-mps, a left frame at each (saved to --record DIR), and camera -> base is solved "
                    "(cv2.calibrateRobotWorldHandEye, refined by the corners' reprojection). --from DIR solves "
                    "a recording again without the arm. Writes cam2base.yml (node cam2base) atomically.")
    _rig_options(he)
    he.add_argument("--board", type=_squares, default=(5, 7), help="ChArUco squares COLSxROWS (default 5x7)")
    he.add_argument("--square-mm", type=float, default=None, help="printed square side, measured (required)")
    he.add_argument("--marker-mm", type=float, default=None, help="printed marker side, measured (required)")
    he.add_argument("--dictionary", default="DICT_5X5_100", help="cv2.aruco dictionary (default DICT_5X5_100)")
    he.add_argument("--poses", type=int, default=12, help="poses to visit (default 12, at least 6)")
    he.add_argument("--tilt-deg", type=float, default=15.0, help="tool tilt between poses (default 15)")
    he.add_argument("--shift-mm", type=float, default=40.0, help="TCP shift between poses (default 40)")
    he.add_argument("--speed-mps", type=float, default=0.05, help="TCP speed between poses (default 0.05)")
    he.add_argument("--record", type=Path, default=None, help="directory the session's frames and poses go to")
    he.add_argument("--from", dest="from_dir", type=Path, default=None, help="solve this recording again")
    he.add_argument("--cam2shelf", type=Path, default=None, help="compare with shelf2base @ cam2shelf")
    he.add_argument("--max-residual-px", type=float, default=MAX_RESIDUAL_PX,
                    help=f"largest RMS reprojection through the solution accepted (default {MAX_RESIDUAL_PX})")
    he.add_argument("--print-board", type=Path, default=None, metavar="PNG",
                    help="write the board to print (100 px per square) and exit")
    he.add_argument("-o", "--output", type=Path, default=Path("cam2base.yml"), help="default: cam2base.yml")
    he.set_defaults(func=_hand_eye)

    ver = actions.add_parser(
        "verify", help="the tool to 2 cm above an ArUco marker the camera localised on the shelf floor",
        description="Lay an ArUco marker flat on the compartment floor. The camera localises it, cam2shelf and "
                    "shelf2base take it to the base frame, and the arm goes (asking first) in front of the "
                    "shelf and then slowly to --height-mm above the marker's centre, the tool held as for a "
                    "remove. Measure the gap: the difference from --height-mm is the whole chain's error.")
    _rig_options(ver)
    ver.add_argument("--cam2shelf", type=Path, required=True)
    ver.add_argument("--marker-mm", type=float, default=None,
                     help="printed marker side, measured: the stereo's measurement is compared with it")
    ver.add_argument("--marker-id", type=int, default=0, help="default 0")
    ver.add_argument("--dictionary", default="DICT_5X5_100", help="cv2.aruco dictionary (default DICT_5X5_100)")
    ver.add_argument("--height-mm", type=float, default=20.0, help="default 20")
    ver.set_defaults(func=_verify)


def _fail(message: object, code: int = 1) -> int:
    print(f"calibrate: {message}", file=sys.stderr)
    return code


def _ask(question: str) -> bool:
    if not sys.stdin.isatty():
        print("calibrate: stdin is not a terminal; pass --yes to move without asking", file=sys.stderr)
        return False
    return input(f"{question} Clear the path; hand on the emergency stop. [y/N] ").strip().lower() in ("y", "yes")


def _open_rig(args: argparse.Namespace, what: str):
    """(arm, camera, calibration) for a live session; ValueError naming what is missing."""
    from clutter_search.calibration import calibration_from_yaml
    from clutter_search.wiring import make_arm, make_camera

    if args.arm is None or not args.arm.startswith("ur:"):
        raise ValueError(f"{what} moves the arm: --arm ur:HOST is required")
    if args.calib is None:
        raise ValueError(f"{what}: --calib calib.yml is required (clutter-search calibrate --images ...)")
    calib = calibration_from_yaml(args.calib)
    config = arm_config(args, args.arm)
    camera = make_camera(args.camera, config=bumblebee2_config(args, args.camera))
    arm = make_arm(args.arm, config=config)
    return arm, camera, calib


def _close(*devices) -> None:
    for device in devices:
        close = getattr(device, "close", None)
        if close is not None:
            close()


def _hand_eye(args: argparse.Namespace) -> int:
    from clutter_search.calibration import calibration_from_yaml, transform_from_file, transform_to_yaml
    from clutter_search.interfaces import ArmFault
    from hardware.calibrate import transform_disagreement
    from hardware.calibration_rig import record_hand_eye, solve_recording
    from hardware.hand_eye import CharucoSpec, hand_eye_poses

    try:
        if args.print_board is not None:
            import cv2

            # only the marker's share of the square shows in the print
            square, marker = args.square_mm or 30.0, args.marker_mm or 22.0
            cv2.imwrite(str(args.print_board),
                        CharucoSpec(args.board, square / 1000.0, marker / 1000.0, args.dictionary).image())
            print(f"wrote {args.print_board}: print it flat, measure a square and a marker (--square-mm, "
                  "--marker-mm)")
            return 0
        if args.from_dir is None:
            if args.record is None or args.square_mm is None or args.marker_mm is None:
                return _fail("a session needs --record DIR, --square-mm and --marker-mm (measured on the print); "
                             "or --from DIR to solve a recording", 2)
            spec = CharucoSpec(args.board, args.square_mm / 1000.0, args.marker_mm / 1000.0, args.dictionary)
            arm, camera, calib = _open_rig(args, "calibrate handeye")
            try:
                poses = hand_eye_poses(arm.tcp_pose(), args.poses, tilt_deg=args.tilt_deg,
                                       shift_m=args.shift_mm / 1000.0)
                if not (args.yes or _ask(f"visit {len(poses)} poses within {args.shift_mm:.0f} mm and "
                                         f"{args.tilt_deg:.0f} deg of the TCP at {args.speed_mps} m/s?")):
                    return _fail("not moved (answer was not yes)")
                record_hand_eye(arm, camera, calib, spec, poses, args.record, speed_mps=args.speed_mps,
                                progress=print)
            finally:
                _close(arm, camera)
            directory = args.record
        else:
            if args.calib is None:
                return _fail("--from DIR needs --calib calib.yml", 2)
            calib, directory = calibration_from_yaml(args.calib), args.from_dir
        result, total = solve_recording(directory, calib, max_residual_px=args.max_residual_px)
    except ArmFault as exc:
        return _fail(f"the arm stopped ({exc.code}): {exc.reason}; the poses so far are in {args.record}")
    except ValueError as exc:  # CalibrationError is a ValueError
        return _fail(exc, 2 if "required" in str(exc) else 1)
    transform_to_yaml(args.output, "cam2base", result.cam2base, reprojection_rms_px=result.rms_px)
    print(f"poses used    {result.used} of {total}")
    print(f"residual      {result.rms_px:.2f} px RMS, board within {result.residual_mm.max():.1f} mm")
    print(f"camera at     {fmt_numbers(result.cam2base[:3, 3])} m (base)")
    print(f"board on tool {fmt_numbers(result.board2tcp[:3, 3])} m (TCP frame)")
    if args.cam2shelf is not None:
        from hardware.ur_config import URArmConfig

        config = arm_config(args, args.arm or "dry-run") or URArmConfig()
        chain = np.asarray(config.shelf2base) @ transform_from_file(args.cam2shelf, "cam2shelf")
        distance_m, angle_deg = transform_disagreement(chain, result.cam2base)
        print(f"vs the chain  {distance_m * 1000:.1f} mm, {angle_deg:.2f} deg (shelf2base @ cam2shelf)")
    print(f"wrote         {args.output}")
    return 0


def _verify(args: argparse.Namespace) -> int:
    from clutter_search.calibration import transform_from_file
    from clutter_search.interfaces import ArmFault
    from hardware.calibration_rig import visit_marker

    try:
        cam2shelf = transform_from_file(args.cam2shelf, "cam2shelf")
        arm, camera, calib = _open_rig(args, "calibrate verify")
    except ValueError as exc:
        return _fail(exc, 2)
    try:
        report = visit_marker(arm, camera, calib, cam2shelf, marker_id=args.marker_id, dictionary=args.dictionary,
                              height_m=args.height_mm / 1000.0,
                              confirm=(lambda q: True) if args.yes else _ask,
                              wait=(lambda m: print(m)) if args.yes else (lambda m: input(m + " ")))
    except ArmFault as exc:
        return _fail(f"the arm stopped ({exc.code}): {exc.reason}")
    except ValueError as exc:
        return _fail(exc)
    finally:
        _close(arm, camera)
    if report is None:
        return _fail("not moved (answer was not yes)")
    seen = report.sighting
    print(f"marker        {fmt_numbers(seen.centre_shelf)} m (shelf), face normal {fmt_numbers(seen.normal_shelf, 3)}")
    sides = f"{seen.width_m * 1000:.1f} x {seen.height_m * 1000:.1f} mm"
    print(f"marker sides  {sides} measured" + (f", {args.marker_mm:.1f} printed" if args.marker_mm else ""))
    print(f"tool stood at {fmt_numbers(report.reached_pose[:3])} m (base), commanded "
          f"{fmt_numbers(report.visit.above_pose[:3])}")
    print("calibrate verify done: the measured gap against --height-mm is the chain's error there")
    return 0
