"""``clutter-search sim``: the simulated fridge shelf (snapshot, scene list, README picture)."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import cv2
import numpy as np

from clutter_search.cli.arguments import add_camera_effects_option, add_scene_options, image_size, scene_from_args

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sim", help="simulated fridge shelf (pybullet)")
    sub = parser.add_subparsers(title="sim commands", metavar="SIMCOMMAND")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])

    snap = sub.add_parser("snapshot", help="render a stereo snapshot of a scene with ground truth")
    add_scene_options(snap)
    snap.add_argument("--no-noise", action="store_true",
                      help="no sensor noise on the images (default: noise on, as in simulate)")
    snap.add_argument("--size", type=image_size, default=None, metavar="WxH",
                      help="image size (default 1024x768; focal length scales)")
    add_camera_effects_option(snap)
    snap.add_argument("--out", required=True, type=Path, help="output directory (created)")
    snap.set_defaults(func=_snapshot)

    scenes = sub.add_parser("scenes", help="list the named scenes and object types")
    scenes.set_defaults(func=_list)

    pic = sub.add_parser("picture", help="write the README picture: left image with a top view")
    add_scene_options(pic)
    pic.add_argument("--out", type=Path, default=Path("scene-picture.png"),
                     help="default: scene-picture.png here (the README's docs/fridge-default.png only when named)")
    pic.set_defaults(func=_picture)


def _snapshot(args) -> int:
    from clutter_search.sim.camera import Bumblebee2Config
    from clutter_search.sim.world import SimWorld

    try:
        scene = scene_from_args(args)
    except ValueError as exc:
        logger.error("%s", exc)
        return 2
    from clutter_search.sim.camera_effects import CameraEffects

    config = Bumblebee2Config(effects=CameraEffects.parse(args.camera_effects))
    if args.size:
        config = config.at_resolution(*args.size)
    out: Path = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        what = "is a file" if not out.is_dir() else "is not empty"
        logger.error("--out %s: %s; choose a new or empty directory for the snapshot", out, what)
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        logger.error("--out %s: cannot create the directory (%s)", out, exc.strerror)
        return 2
    t0 = time.perf_counter()
    with SimWorld(scene, camera_config=config, noise=not args.no_noise) as world:
        t_build = time.perf_counter() - t0
        t1 = time.perf_counter()
        frame = world.camera.capture()
        t_capture = time.perf_counter() - t1
        truth = world.ground_truth()
        write_snapshot(out, world, frame, truth)
    print(f"scene {scene.name}: {len(truth)} objects, {config.image_size[0]}x{config.image_size[1]} -> {out}")
    print(f"  build+settle {t_build:.2f} s, stereo capture {t_capture:.2f} s")
    for t in truth:
        state = "hidden" if t.visible_fraction == 0 else f"{100 * t.visible_fraction:5.1f}% visible"
        x, y, z = t.pose_shelf[:3, 3]
        print(f"  {t.key:<18} at ({x:.3f}, {y:.3f}, {z:.3f}) m  {state}")
    return 0


def write_snapshot(out: Path, world, frame, truth) -> None:
    """Write left.png, right.png, depth.npy, seg.png, calib.yml, scene.json into ``out``."""
    from clutter_search.sim.camera import calibration_to_yaml
    from clutter_search.sim.scene_file import scene_record

    cv2.imwrite(str(out / "left.png"), frame.left)
    cv2.imwrite(str(out / "right.png"), frame.right)
    np.save(out / "depth.npy", world.depth_truth().astype(np.float32))
    seg_ids = world.segmentation()
    labels = np.zeros(seg_ids.shape, np.uint16)
    objects = []
    for label, t in enumerate(truth, start=1):
        labels[seg_ids == world.body_id(t.key)] = label
        objects.append(
            {
                "key": t.key,
                "name": t.name,
                "instance": t.instance,
                "seg_label": label,
                "pose_shelf": np.round(t.pose_shelf, 6).tolist(),
                "bbox_px": list(t.bbox_px) if t.bbox_px else None,
                "visible_fraction": t.visible_fraction,
            }
        )
    cv2.imwrite(str(out / "seg.png"), labels)
    calibration_to_yaml(world.camera.calibration, out / "calib.yml", cam2shelf=world.cam2shelf)
    doc = {
        "scene": world.scene.name,
        "seed": world.scene.seed,
        "image_size": list(world.camera.config.image_size),
        "depth": "depth.npy: float32 metric z (m) in the left camera",
        "seg": "seg.png: uint16, 0 = no object, else objects[i].seg_label",
        "cam2shelf": np.round(world.cam2shelf, 9).tolist(),
        "shelf2world": np.round(world.shelf2world, 9).tolist(),
        "shelf": {"width_m": world.shelf.width_m, "depth_m": world.shelf.depth_m, "height_m": world.shelf.height_m},
        "objects": objects,
        # the arrangement, as `--scene-file` reads it (clutter_search/sim/scene_file.py)
        "placements": scene_record(world.scene)["placements"],
    }
    (out / "scene.json").write_text(json.dumps(doc, indent=2) + "\n")


def _list(args) -> int:
    from clutter_search.sim.objects import DISTRACTOR_TYPES, OBJECT_TYPES, TEXTURELESS_TYPES
    from clutter_search.sim.scenes import SCENES

    print("scenes:", ", ".join([*SCENES, "random (--seed N --objects N [--unknown K --textureless T | "
                                         "--difficulty hard])"]))
    for title, types in (("object types (printed; random scenes draw from these)", OBJECT_TYPES),
                         ("texture-less types (in the database; --textureless T)", TEXTURELESS_TYPES),
                         ("distractor types (not in the database; --unknown K)", DISTRACTOR_TYPES)):
        print(f"{title}:")
        for t in types.values():
            w, d, h = t.size_m
            notes = ("  glossy" if t.glossy else "") + (f"  shares {t.shares.source}'s artwork" if t.shares else "")
            print(f"  {t.name:<16} {t.shape:<8} {w * 100:.1f} x {d * 100:.1f} x {h * 100:.1f} cm{notes}")
    return 0


def _picture(args) -> int:
    from clutter_search.sim.picture import scene_picture
    from clutter_search.sim.world import SimWorld

    scene = scene_from_args(args)
    with SimWorld(scene) as world:
        img = scene_picture(world)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img)
    print(f"wrote {args.out} ({img.shape[1]}x{img.shape[0]})")
    return 0
