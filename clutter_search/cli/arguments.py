"""Argument types shared by the subcommands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


#: Objects of a single random scene (simulate, sim snapshot) at the default difficulty without --objects.
DEFAULT_OBJECTS = 6
#: --resolution of the simulated camera (simulate, evaluate)
RESOLUTION_HELP = ("simulated camera: full (1024x768, default) or half (512x384: half the episode's time; "
                   "recognition is weaker: 15 random scenes 93%% against full's 100%%, with four times the pushes)")


#: --camera-effects of the simulated camera (simulate, sim snapshot, evaluate)
CAMERA_EFFECTS_HELP = ("simulated camera: real-camera effects, none (default), all, or some of "
                       "lamp,defocus,vignetting,exposure,bayer joined by commas (lamp brightness per scene, "
                       "lens defocus, vignetting, per-frame exposure drift, RGGB Bayer mosaic demosaiced as the "
                       "Bumblebee2 driver does; clutter_search/sim/camera_effects.py)")


def camera_effects(text: str) -> str:
    """A ``--camera-effects`` value, checked (``CameraEffects.parse``) and lower-cased."""
    from clutter_search.sim.camera_effects import CameraEffects

    try:
        CameraEffects.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text.strip().lower()


def add_camera_effects_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera-effects", type=camera_effects, default="none", metavar="LIST",
                        help=CAMERA_EFFECTS_HELP)


def image_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> (width, height) in pixels, both positive."""
    try:
        w_text, h_text = text.lower().split("x")
        w, h = int(w_text), int(h_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 1024x768; got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive; got {text!r}")
    return w, h


def positive_int(text: str) -> int:
    """A whole number of at least 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {n}")
    return n


def add_arm_config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arm-config", type=Path, default=None,
                        help="ur:HOST and dry-run: JSON of URArmConfig fields (shelf2base, gripper_output, "
                             "drop_q, envelope, ...); see docs/hardware.md")


def arm_config(args: argparse.Namespace, arm_spec: str) -> Any:
    """The URArmConfig of ``--arm-config`` (None without it); ValueError for a simulated arm or a bad file."""
    if args.arm_config is None:
        return None
    if not (arm_spec.startswith("ur:") or arm_spec == "dry-run"):
        raise ValueError("--arm-config applies to ur:HOST and dry-run only")
    from clutter_search.calibration import check_rigid
    from hardware.ur_config import arm_config_from_json

    config = arm_config_from_json(str(args.arm_config))
    # URArmConfig checks orthonormality only: a mirrored (det -1) measurement would pass there
    check_rigid(config.shelf2base, f"{args.arm_config}: field 'shelf2base'")
    return config


def add_bumblebee2_options(parser: argparse.ArgumentParser, calib_help: str) -> None:
    from hardware.bumblebee2 import BAYER_PATTERNS

    parser.add_argument("--calib", type=Path, default=None, help=calib_help)
    parser.add_argument("--bayer", type=str.upper, default=None, metavar="PATTERN",
                        help=f"bumblebee2: top-left Bayer tile of the sensors, {', '.join(BAYER_PATTERNS)} "
                             f"(default: read from the camera's register 0x1040)")


def bumblebee2_config(args: argparse.Namespace, camera_spec: str) -> Any:
    """The BB2CaptureConfig of ``--calib`` / ``--bayer`` for ``bumblebee2`` (else None); ValueError if misplaced."""
    if camera_spec != "bumblebee2":
        if args.calib is not None or args.bayer is not None:
            raise ValueError("--calib and --bayer apply to --camera bumblebee2 only")
        return None
    from hardware.bumblebee2 import BB2CaptureConfig

    return BB2CaptureConfig(calibration_path=None if args.calib is None else str(args.calib),
                            bayer_pattern=args.bayer)


def fmt_numbers(values, digits: int = 4) -> str:
    """``[v0, v1, ...]`` with ``digits`` decimals, for printing poses and vectors."""
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def add_inject_option(parser: argparse.ArgumentParser) -> None:
    """--inject SPEC (repeatable): faults of the simulated devices (``fault_injection``)."""
    from clutter_search.fault_injection import valid_specs

    parser.add_argument("--inject", action="append", default=[], metavar="SPEC",
                        help=f"inject faults into the simulated devices (repeatable): {valid_specs()}; "
                             "e.g. arm:protective_stop@step3 or camera:timeout@frame4+")


def non_negative_int(text: str) -> int:
    """A whole number of at least 0."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected at least 0, got {n}")
    return n


def add_difficulty_options(parser: argparse.ArgumentParser) -> None:
    """--difficulty NAME, --unknown K, --textureless T: how hard the random scenes are."""
    from clutter_search.evaluation.plan import DIFFICULTIES

    presets = "; ".join(f"{name}: {d.objects[0]}-{d.objects[1]} objects, {d.unknown} unknown, "
                        f"{d.textureless} texture-less" for name, d in DIFFICULTIES.items())
    parser.add_argument("--difficulty", choices=list(DIFFICULTIES), default="default",
                        help=f"preset of the random scenes ({presets}); --objects, --unknown and --textureless "
                             "given as well override the preset's values")
    parser.add_argument("--unknown", type=non_negative_int, default=None, metavar="K",
                        help="objects of each random scene that the database does not know (distractor types, "
                             "each at most once; default: the preset's)")
    parser.add_argument("--textureless", type=non_negative_int, default=None, metavar="T",
                        help="texture-less objects of each random scene (each type at most once; "
                             "default: the preset's)")


def difficulty_from_args(args: argparse.Namespace) -> Any:
    """The ``evaluation.plan.Difficulty`` the options ask for: the preset, with --unknown / --textureless
    given in its place (--objects is the caller's, as its form differs between commands)."""
    from dataclasses import replace

    from clutter_search.evaluation.plan import DIFFICULTIES

    preset = DIFFICULTIES[args.difficulty]
    given = {name: getattr(args, name) for name in ("unknown", "textureless") if getattr(args, name) is not None}
    return replace(preset, **given)


def add_scene_options(parser: argparse.ArgumentParser) -> None:
    """--scene NAME | --scene-file FILE, --seed N (a random scene), --objects N, and the difficulty options."""
    group = parser.add_mutually_exclusive_group(required=False)
    group.add_argument("--scene", default=None,
                       help="named scene (`clutter-search sim scenes` lists them), or random; default fridge-default")
    group.add_argument("--scene-file", type=Path, default=None, metavar="FILE",
                       help="your own arrangement: JSON with 'placements' (the scene.json `sim snapshot` writes; "
                            "format in clutter_search/sim/scene_file.py)")
    parser.add_argument("--seed", type=int, default=None, help="random scene from this seed")
    parser.add_argument("--objects", type=positive_int, default=None,
                        help=f"objects in a random scene (default: {DEFAULT_OBJECTS}; with a --difficulty other "
                             "than default drawn from the seed in the preset's range, as evaluate draws it)")
    add_difficulty_options(parser)


def scene_from_args(args: argparse.Namespace) -> Any:
    """The SceneSpec the scene options name; ValueError (SceneFileError) for a bad name or file."""
    from clutter_search.sim.scene_file import scene_from_file
    from clutter_search.sim.scenes import random_scene, scene_by_name

    difficulty = difficulty_from_args(args)
    hard = args.difficulty != "default" or difficulty.unknown or difficulty.textureless
    if args.seed is None and hard:
        raise ValueError("--difficulty, --unknown and --textureless make a random scene: give --seed N")
    if args.scene_file is not None:
        if args.seed is not None:
            raise ValueError("--seed makes a random scene; leave it out with --scene-file")
        return scene_from_file(args.scene_file)
    if args.seed is not None:
        if args.scene not in (None, "random"):
            raise ValueError(f"--seed makes a random scene; leave out --scene {args.scene}")
        n_objects = args.objects
        if n_objects is None and args.difficulty == "default":
            n_objects = DEFAULT_OBJECTS
        elif n_objects is None:
            from clutter_search.evaluation.plan import object_count

            n_objects = object_count(args.seed, *difficulty.objects)
        return random_scene(args.seed, n_objects, unknown=difficulty.unknown, textureless=difficulty.textureless)
    return scene_by_name(args.scene or "fridge-default")
