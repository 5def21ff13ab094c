"""``clutter-search simulate | run | replay | report``: search episodes and their logs."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path
from typing import Any

from clutter_search.episode_log import EpisodeLogError, read_episode
from clutter_search.search import SearchConfig

logger = logging.getLogger(__name__)


def _search_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", default="closest-first", help="removal planner (default: closest-first)")
    parser.add_argument("--target", default=None, help="find only this object (target mode)")
    parser.add_argument("--out", type=Path, default=Path("runs"), help="where run directories go (default: runs)")
    parser.add_argument("--max-steps", type=int, default=SearchConfig.max_steps, help="actions before giving up")
    parser.add_argument("--frames", type=int, default=SearchConfig.frames, help="observation frames per step")
    parser.add_argument("--pushes-per-segment", type=int, default=SearchConfig.pushes_per_segment,
                        help=f"pushes of an unknown segment before it counts as pushed without result "
                        f"(default: {SearchConfig.pushes_per_segment}; the thesis pushed once)")
    parser.add_argument("--no-images", action="store_true", help="do not write per-step images")
    parser.add_argument("--no-report", action="store_true", help="do not write report.html at the end")
    parser.add_argument("--db", type=Path, default=None, help="object database (default: the shipped one)")
    parser.add_argument("--feature", default=None, help="recogniser feature: sift, orb, surf, ... (default: recogniser's)")


def _scene_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group(required=False)
    group.add_argument("--scene", default=None, help="named scene (default: fridge-default)")
    group.add_argument("--seed", type=int, default=None, help="random scene from this seed")
    parser.add_argument("--objects", type=int, default=6, help="objects in a random scene (default: 6)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate", help="run one search episode in the simulated fridge (the main job)",
        description="Simulate one search episode: the simulated Bumblebee2 looks into the shelf, "
                    "known objects are recognised, hidden regions mapped, and the simulated UR5e "
                    "removes or pushes until nothing known stays hidden (or the target is found). "
                    "Writes RUN/episode.jsonl, per-step images and RUN/report.html.",
    )
    _scene_options(p)
    _search_options(p)
    p.add_argument("--teleport", action="store_true", help="remove/push by teleporting objects (fast, no arm)")
    p.add_argument("--resolution", default="full", help="camera resolution: full (1024x768) or half (512x384)")
    p.add_argument("--no-noise", action="store_true", help="noise-free renders")
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser(
        "run", help="run one search episode with real or simulated devices",
        description="Run one search episode. --camera bumblebee2 | replay:DIR | sim, "
                    "--arm ur:HOST | sim | dry-run (sim devices need a simulated scene).",
    )
    p.add_argument("--camera", required=True, help="bumblebee2 | replay:DIR | sim")
    p.add_argument("--arm", required=True, help="ur:HOST | sim | dry-run")
    p.add_argument("--cam2shelf", type=Path, default=None,
                   help="4x4 camera-to-shelf transform (.npy, or 16 numbers in a text file); "
                        "default: the simulated rig's mounting")
    _scene_options(p)
    _search_options(p)
    p.set_defaults(func=cmd_run)

    p = subparsers.add_parser("replay", help="print an episode's removal sequence as a table",
                              description="Print the removal sequence of RUN (a run directory or its "
                                          "episode.jsonl); accepts logs of interrupted episodes.")
    p.add_argument("run", type=Path)
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser("report", help="write RUN/report.html with the step images",
                              description="Write RUN/report.html: summary, removal table, per-step images.")
    p.add_argument("run", type=Path)
    p.set_defaults(func=cmd_report)


def _config(args: argparse.Namespace) -> SearchConfig:
    return SearchConfig(frames=args.frames, max_steps=args.max_steps, target=args.target,
                        pushes_per_segment=args.pushes_per_segment, save_images=not args.no_images)


def _scene(args: argparse.Namespace) -> Any:
    from clutter_search.sim.scenes import random_scene, scene_by_name

    if args.seed is not None:
        return random_scene(args.seed, args.objects)
    return scene_by_name(args.scene or "fridge-default")


def _finish(result: Any, run_dir: Path, write_html: bool) -> int:
    from clutter_search.report import removal_table, write_report

    episode = read_episode(run_dir)
    print(removal_table(episode))
    print(f"log:    {run_dir / 'episode.jsonl'}")
    if write_html:
        print(f"report: {write_report(run_dir)}")
    return 0 if result.success else 1


def cmd_simulate(args: argparse.Namespace) -> int:
    from clutter_search.simulation import SimulationSpec, simulate_episode

    try:
        config = _config(args)
        scene = _scene(args)
        spec = SimulationSpec(scene=scene, planner=args.planner, config=config, resolution=args.resolution,
                              teleport=args.teleport, noise=not args.no_noise, db_path=args.db,
                              feature=args.feature)
        result, run_dir = simulate_episode(spec, args.out)
    except ValueError as exc:
        print(f"clutter-search simulate: {exc}", file=sys.stderr)
        return 2
    return _finish(result, run_dir, not args.no_report)


def _load_cam2shelf(path: Path | None) -> Any:
    from clutter_search.calibration import transform_from_file

    if path is None:
        from clutter_search.sim.camera import Bumblebee2Config

        logger.warning("no --cam2shelf given: assuming the simulated rig's camera mounting")
        return Bumblebee2Config().left2shelf()
    return transform_from_file(path, "cam2shelf")


def cmd_run(args: argparse.Namespace) -> int:
    from contextlib import ExitStack

    import hardware
    from clutter_search.episode_log import EpisodeLog, make_run_dir, new_run_id
    from clutter_search.objectdb import db_digest, default_db_path, load_db
    from clutter_search.perception_cycle import PerceptionCycle, build_recognizer
    from clutter_search.search import run_episode
    from clutter_search.search_state import GridMapper
    from clutter_search.simulation import check_choice
    from planners import PLANNERS

    try:
        check_choice("planner", args.planner, sorted(PLANNERS))
        db = load_db(args.db if args.db is not None else default_db_path())
        check_choice("target", args.target, list(db.names))
        config = dataclasses.replace(_config(args), known_names=tuple(db.names))
        sim = args.camera == "sim" or args.arm == "sim"
        with ExitStack() as stack:
            world = None
            scene = None
            if sim:
                from clutter_search.sim import SimWorld

                scene = _scene(args)
                world = stack.enter_context(SimWorld(scene))
            cam2shelf = world.cam2shelf if args.camera == "sim" else _load_cam2shelf(args.cam2shelf)
            shelf = world.shelf if world is not None else _default_shelf()
            config = dataclasses.replace(config, shelf=shelf)
            camera = hardware.make_camera(args.camera, world=world)
            arm = hardware.make_arm(args.arm, world=world)
            if hasattr(arm, "close"):
                stack.callback(arm.close)
            run_dir = make_run_dir(args.out, new_run_id(args.camera.split(":")[0], args.arm.split(":")[0], args.planner))
            log = stack.enter_context(EpisodeLog(run_dir))
            log.start(config=config, scene=scene.name if scene else None, seed=scene.seed if scene else None,
                      db_digest=db_digest(db), planner=args.planner, camera=args.camera, arm=args.arm,
                      cam2shelf=cam2shelf, object_db=str(db.path))
            perceive = stack.enter_context(PerceptionCycle(camera.calibration, cam2shelf, build_recognizer(db, args.feature)))
            truth = None
            if world is not None and args.camera == "sim":
                truth = lambda: [t for t in world.ground_truth() if world.in_shelf(t.key)]  # noqa: E731
            result = run_episode(camera, arm, perceive, PLANNERS[args.planner], config, log,
                                 mapper=GridMapper(shelf, {e.name: e.size_m for e in db}), truth=truth)
    except ValueError as exc:
        print(f"clutter-search run: {exc}", file=sys.stderr)
        return 2
    return _finish(result, run_dir, not args.no_report)


def _default_shelf() -> Any:
    from clutter_search.interfaces import ShelfGeometry

    return ShelfGeometry()


def cmd_replay(args: argparse.Namespace) -> int:
    from clutter_search.report import removal_table

    try:
        episode = read_episode(args.run)
    except EpisodeLogError as exc:
        print(f"clutter-search replay: {exc}", file=sys.stderr)
        return 2
    print(removal_table(episode))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from clutter_search.report import write_report

    try:
        out = write_report(args.run)
    except EpisodeLogError as exc:
        print(f"clutter-search report: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0
