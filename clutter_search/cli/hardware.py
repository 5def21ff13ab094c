"""``clutter-search arm check``, ``record`` and ``calibrate``: the real devices' entry points."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clutter_search.cli import arm_recovery
from hardware import ARM_SPECS

#: ``arm check`` also takes the simulated UR5e (built by ``wiring.make_arm``: hardware builds only real devices)
SIM_ARM_SPEC = "sim"


def register(subparsers: argparse._SubParsersAction) -> None:
    arm = subparsers.add_parser("arm", help="check a robot arm before an episode")
    arm.set_defaults(func=lambda args: _usage(arm))
    actions = arm.add_subparsers(title="actions", metavar="ACTION")
    check = actions.add_parser(
        "check",
        help="connect, report state, move to the home pose; non-zero exit on any fault",
        description="Connect to the arm, report controller version, robot and safety state and the TCP pose, "
        "then move to the configured home pose inside the safety envelope.",
    )
    check.add_argument("spec", help=f"{ARM_SPECS} | {SIM_ARM_SPEC}")
    check.add_argument("--arm-config", type=Path,
                       help="JSON of URArmConfig fields (shelf2base, envelope, home_q, ...)")
    check.add_argument("--no-move", action="store_true", help="report only, do not move home")
    check.set_defaults(func=_arm_check)
    arm_recovery.register(actions)

    rec = subparsers.add_parser("record", help="record stereo frames (and calib.yml) for replay or calibration")
    rec.add_argument("--camera", choices=["sim", "bumblebee2"], required=True)
    rec.add_argument("--frames", type=int, default=1, help="number of frames")
    rec.add_argument("--out", type=Path, required=True, help="output directory (new or empty)")
    rec.add_argument("--scene", default="fridge-default", help="sim scene name (clutter-search sim scenes)")
    rec.add_argument("--calib", type=Path, help="bumblebee2: calib.yml to store with the frames")
    rec.add_argument("--bayer", help="bumblebee2: Bayer tile (RGGB, GBRG, ...); default: read from the camera")
    rec.set_defaults(func=_record)

    cal = subparsers.add_parser(
        "calibrate",
        help="checkerboard stereo calibration of left_*/right_* image pairs",
        description="cv2.findChessboardCorners + cv2.stereoCalibrate; writes calib.yml and reports the RMS error.",
    )
    cal.add_argument("--images", type=Path, required=True, help="directory with left_*.png / right_*.png pairs")
    cal.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    cal.add_argument("--square-mm", type=float, default=25.0, help="square size in millimetres")
    cal.add_argument("-o", "--output", type=Path, default=Path("calib.yml"))
    cal.set_defaults(func=_calibrate)


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


def _fmt(values, digits: int = 4) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _arm_check(args: argparse.Namespace) -> int:
    from clutter_search.interfaces import ArmFault
    from clutter_search.wiring import make_arm
    from hardware.ur_config import arm_config_from_json

    config = None
    try:
        if args.arm_config is not None:
            if args.spec == SIM_ARM_SPEC:
                print("--arm-config applies to ur:HOST and dry-run only", file=sys.stderr)
                return 2
            config = arm_config_from_json(str(args.arm_config))
        arm = make_arm(args.spec, config=config)
    except ValueError as exc:
        print(f"arm check: {exc}", file=sys.stderr)
        return 2
    except ArmFault as exc:
        print(f"arm check FAILED ({exc.code}): {exc.reason}", file=sys.stderr)
        return 1
    try:
        if args.spec.startswith("ur:"):
            status = arm.status()
            print(f"controller   PolyScope {status['polyscope']} at {arm.host}")
            print(f"robot        {arm.info['robot_mode']} (RTDE robot_mode {status.get('robot_mode')})")
            print(f"safety       {arm.info['safety_status']} (RTDE safety_mode {status.get('safety_mode')})")
            print(f"remote       {status.get('remote')}")
            print(f"TCP pose     {_fmt(arm.tcp_pose())} (base, m / rad)")
        elif args.spec == "dry-run":
            print("dry run: no robot; commands are checked against the envelope and logged")
        else:
            print("simulated UR5e (pybullet DIRECT)")
        if not args.no_move:
            arm.home()
            q = arm.joint_positions() if hasattr(arm, "joint_positions") else arm.config.home_q
            print(f"home         reached, joints {_fmt(q, 3)} rad")
            if args.spec.startswith("ur:"):
                print(f"TCP pose     {_fmt(arm.tcp_pose())}")
        print("arm check OK")
        return 0
    except ArmFault as exc:
        print(f"arm check FAILED ({exc.code}): {exc.reason}", file=sys.stderr)
        return 1
    finally:
        close = getattr(arm, "close", None)
        if close is not None:
            close()


def _record(args: argparse.Namespace) -> int:
    from clutter_search.interfaces import CalibrationError
    from hardware.replay import ReplayError, record

    try:
        if args.camera == "sim":
            from clutter_search.sim.scenes import scene_by_name
            from clutter_search.sim.world import SimWorld

            with SimWorld(scene_by_name(args.scene)) as world:
                out = record(world.camera, args.frames, args.out)
        else:
            from hardware.bumblebee2 import BB2CaptureConfig, Bumblebee2, Bumblebee2Error

            if args.calib is None:
                print("record --camera bumblebee2 needs --calib calib.yml (clutter-search calibrate)", file=sys.stderr)
                return 2
            try:
                cam = Bumblebee2(BB2CaptureConfig(calibration_path=str(args.calib), bayer_pattern=args.bayer))
            except Bumblebee2Error as exc:
                print(f"record: {exc}", file=sys.stderr)
                return 1
            try:
                out = record(cam, args.frames, args.out)
            finally:
                cam.close()
    except (ReplayError, CalibrationError, ValueError, KeyError) as exc:
        print(f"record: {exc}", file=sys.stderr)
        return 2
    print(f"recorded {args.frames} frame(s) to {out}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from clutter_search.calibration import calibration_to_yaml
    from clutter_search.interfaces import CalibrationError
    from hardware.calibrate import calibrate_stereo, image_pairs, parse_board

    try:
        board = parse_board(args.board)
        result = calibrate_stereo(image_pairs(args.images), board, args.square_mm / 1000.0)
    except (CalibrationError, ValueError) as exc:
        print(f"calibrate: {exc}", file=sys.stderr)
        return 1
    calibration_to_yaml(result.calibration, args.output)
    c = result.calibration
    skipped = f" (board not found: {', '.join(result.skipped)})" if result.skipped else ""
    print(f"pairs used   {len(result.used)} of {len(result.used) + len(result.skipped)}{skipped}")
    print(f"RMS error    {result.rms_px:.3f} px")
    print(f"left  fx fy  {c.K1[0, 0]:.1f} {c.K1[1, 1]:.1f}  cx cy {c.K1[0, 2]:.1f} {c.K1[1, 2]:.1f}")
    print(f"right fx fy  {c.K2[0, 0]:.1f} {c.K2[1, 1]:.1f}  cx cy {c.K2[0, 2]:.1f} {c.K2[1, 2]:.1f}")
    print(f"baseline     {c.baseline_m * 1000:.1f} mm   T {_fmt(c.T)} m")
    print(f"wrote        {args.output}")
    return 0
