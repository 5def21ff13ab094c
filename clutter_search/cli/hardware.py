"""``clutter-search arm check`` and ``record``: the real devices' entry points (``calibrate``: cli/calibrate.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from clutter_search.cli import arm_recovery
from clutter_search.cli.arguments import (
    add_arm_config_option,
    add_bumblebee2_options,
    arm_config,
    bumblebee2_config,
    positive_int,
)
from clutter_search.cli.arguments import fmt_numbers as _fmt
from hardware import ARM_SPECS

#: ``arm check`` also takes the simulated UR5e (built by ``wiring.make_arm``: hardware builds only real devices)
SIM_ARM_SPEC = "sim"


def register(subparsers: argparse._SubParsersAction) -> None:
    arm = subparsers.add_parser("arm", help="check a robot arm before an episode")
    arm.set_defaults(func=lambda args: _usage(arm))
    actions = arm.add_subparsers(title="actions", metavar="ACTION")
    check = actions.add_parser(
        "check",
        help="print the config, connect, report state, ask, move to the home pose; non-zero exit on any fault",
        description="Print the arm config (transforms, poses, speeds, safety envelope) and what an episode "
        "would refuse in it, connect to the arm, report controller version, robot and safety state, the TCP "
        "pose and the joints, then, after asking (--yes: without), move to the configured home pose inside "
        "the safety envelope. --no-move: report only.",
    )
    check.add_argument("spec", help=f"{ARM_SPECS} | {SIM_ARM_SPEC}")
    add_arm_config_option(check)
    check.add_argument("--no-move", action="store_true", help="report only, do not move home")
    check.add_argument("--yes", action="store_true", help="move home without asking (scripts)")
    check.set_defaults(func=_arm_check)
    arm_recovery.register(actions)

    rec = subparsers.add_parser(
        "record", help="record stereo frames (and calib.yml) for replay or calibration",
        description="Record --frames stereo pairs to --out (left_NNNNNN.png, right_NNNNNN.png, frames.json). "
                    "With a calibration (sim, or bumblebee2 --calib) calib.yml is stored too and the directory "
                    "replays with --camera replay:DIR; bumblebee2 without --calib records raw pairs for "
                    "`clutter-search calibrate` (use --prompt to move the board between frames).",
    )
    rec.add_argument("--camera", choices=["sim", "bumblebee2"], required=True)
    rec.add_argument("--frames", type=positive_int, default=1, help="number of frames")
    rec.add_argument("--out", type=Path, required=True, help="output directory (new or empty)")
    rec.add_argument("--scene", default="fridge-default", help="sim scene name (clutter-search sim scenes)")
    add_bumblebee2_options(rec, "bumblebee2: calib.yml to store with the frames (for replay); without it the "
                                "frames are raw pairs for calibrate")
    rec.add_argument("--prompt", action="store_true", help="wait for Enter before each frame (board poses)")
    rec.set_defaults(func=_record)


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2




def _arm_check(args: argparse.Namespace) -> int:
    from clutter_search.interfaces import ArmFault
    from clutter_search.wiring import make_arm

    try:
        config = arm_config(args, args.spec)
        if args.spec != SIM_ARM_SPEC:
            _print_arm_config(config, args.arm_config)
        arm = make_arm(args.spec, config=config)
    except ValueError as exc:
        print(f"arm check: {exc}", file=sys.stderr)
        return 2
    except ArmFault as exc:
        print(f"arm check FAILED ({exc.code}): {exc.reason}", file=sys.stderr)
        return 1
    try:
        real = args.spec.startswith("ur:")
        if real:
            status = arm.status()
            print(f"controller   PolyScope {status['polyscope']} at {arm.host}")
            print(f"robot        {arm.info['robot_mode']} (RTDE robot_mode {status.get('robot_mode')})")
            print(f"safety       {arm.info['safety_status']} (RTDE safety_mode {status.get('safety_mode')})")
            print(f"remote       {status.get('remote')}")
            print(f"TCP pose     {_fmt(arm.tcp_pose())} (base, m / rad)")
            print(f"joints       {_fmt(status['q'], 4)} rad (e.g. for drop_q)")
        elif args.spec == "dry-run":
            print("dry run: no robot; commands are checked against the envelope and logged")
        else:
            print("simulated UR5e (pybullet DIRECT)")
        if not args.no_move:
            if real and not (args.yes or _confirm(arm.config)):
                print("arm check: not moved (answer was not yes)", file=sys.stderr)
                return 1
            arm.home()
            q = arm.joint_positions() if hasattr(arm, "joint_positions") else arm.config.home_q
            print(f"home         reached, joints {_fmt(q, 3)} rad")
            if real:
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


def _confirm(config) -> bool:
    """Ask on the terminal before the first motion; a script without a terminal must pass --yes."""
    if not sys.stdin.isatty():
        print("arm check: stdin is not a terminal; pass --yes to move without asking", file=sys.stderr)
        return False
    answer = input(f"move the arm to home_q {_fmt(config.home_q, 3)} rad with moveJ at {config.joint_speed_rps} "
                   "rad/s? Clear the path; hand on the emergency stop. [y/N] ")
    return answer.strip().lower() in ("y", "yes")


def _print_arm_config(config, path: Path | None) -> None:
    """Every URArmConfig and SafetyEnvelope field, and what an episode would refuse (hardware.readiness)."""
    import dataclasses

    import numpy as np

    from hardware.readiness import ur_arm_gaps
    from hardware.ur_config import URArmConfig

    shown = config or URArmConfig()
    print(f"arm config   {path if path is not None else 'none given: the defaults (placeholders)'}")
    for owner, prefix in ((shown, ""), (shown.envelope, "envelope.")):
        for f in dataclasses.fields(owner):
            value = getattr(owner, f.name)
            if f.name == "envelope":
                continue
            if isinstance(value, np.ndarray) and value.ndim == 2:
                rows = [_fmt(row) for row in value]
                print(f"  {prefix + f.name:<32} {rows[0]}")
                for row in rows[1:]:
                    print(f"  {'':<32} {row}")
            elif isinstance(value, tuple):
                print(f"  {prefix + f.name:<32} {_fmt(value)}")
            else:
                print(f"  {prefix + f.name:<32} {value}")
    for gap in ur_arm_gaps(config):
        print(f"warning      a ur:HOST episode would refuse this: {gap}")


def _record(args: argparse.Namespace) -> int:
    from hardware.bumblebee2 import Bumblebee2, Bumblebee2Error
    from hardware.replay import record

    before = _prompt_frame if args.prompt else None
    try:
        config = bumblebee2_config(args, args.camera)
        if args.camera == "sim":
            from clutter_search.sim.scenes import scene_by_name
            from clutter_search.sim.world import SimWorld

            with SimWorld(scene_by_name(args.scene)) as world:
                out = record(world.camera, args.frames, args.out, before_frame=before)
        else:
            try:
                cam = Bumblebee2(config)
            except Bumblebee2Error as exc:
                print(f"record: {exc}", file=sys.stderr)
                return 1
            with cam:
                out = record(cam, args.frames, args.out, with_calibration=config.calibration_path is not None,
                             before_frame=before)
    except (ValueError, KeyError) as exc:  # ReplayError and CalibrationError are ValueErrors
        print(f"record: {exc}", file=sys.stderr)
        return 2
    kind = "" if args.camera == "sim" or config.calibration_path else " raw (no calib.yml: for calibrate)"
    print(f"recorded {args.frames}{kind} frame(s) to {out}")
    return 0


def _prompt_frame(index: int) -> None:
    input(f"frame {index}: place the board, then press Enter ")
