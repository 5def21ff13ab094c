"""``clutter-search evaluate``: a resumable sweep of simulated episodes on Ray, and its report."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from clutter_search.cli.arguments import (
    RESOLUTION_HELP,
    add_camera_effects_option,
    add_difficulty_options,
    add_inject_option,
    difficulty_from_args,
    positive_int,
)
from clutter_search.search import SearchConfig

logger = logging.getLogger(__name__)

_PROG = "clutter-search evaluate"


def object_range(text: str) -> tuple[int, int]:
    """``"4-10"`` -> (4, 10); ``"6"`` -> (6, 6)."""
    try:
        lo_text, _, hi_text = text.partition("-")
        lo = int(lo_text)
        hi = int(hi_text) if hi_text else lo
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN-MAX objects, e.g. 4-10, or one count; got {text!r}") from None
    if not 1 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"need 1 <= MIN <= MAX objects, got {text!r}")
    return lo, hi


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate", help="run a sweep of simulated episodes on Ray (resumable), or report one",
        description="Run one simulated episode per (random scene, planner) on Ray and keep one row per episode "
                    "in DIR/results.sqlite (each episode's log under DIR/runs/); rerunning the same command "
                    "skips finished rows. At the end, or with --report DIR alone, writes DIR/summary.md and "
                    "PNG plots. See docs/evaluation.md.",
    )
    p.add_argument("--scenes", type=positive_int, default=None, metavar="N", help="random scenes to run")
    p.add_argument("--first-seed", type=int, default=0, metavar="S", help="seed of the first scene (default: 0)")
    p.add_argument("--objects", type=object_range, default=None, metavar="MIN-MAX",
                   help="objects per scene, drawn per scene (default: the --difficulty preset's, 4-10)")
    add_difficulty_options(p)
    p.add_argument("--planners", default=None, metavar="A,B", help="planners to compare (default: all)")
    target = p.add_mutually_exclusive_group()
    target.add_argument("--target", default=None, metavar="NAME", help="target mode: find this object type")
    target.add_argument("--target-mode", default=None, metavar="random|hidden",
                        help="target mode with a target drawn per scene (seeded): random, any object type of "
                             "the scene; hidden, one that no instance of shows at the start (ground truth)")
    p.add_argument("--teleport", action="store_true", help="remove/push by teleporting objects (fast, no arm)")
    p.add_argument("--frames", type=positive_int, default=SearchConfig.frames, metavar="K",
                   help=f"observation frames per step (default: {SearchConfig.frames})")
    p.add_argument("--max-steps", type=positive_int, default=SearchConfig.max_steps,
                   help=f"actions before an episode gives up (default: {SearchConfig.max_steps})")
    p.add_argument("--resolution", default="full", help=RESOLUTION_HELP)
    add_camera_effects_option(p)
    p.add_argument("--db", type=Path, default=None, help="object database (default: the shipped one)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="results folder (created; resumed)")
    p.add_argument("--address", default=None, metavar="HOST:PORT",
                   help="join this Ray cluster (default: RAY_ADDRESS, else a private local Ray)")
    p.add_argument("--workers", type=positive_int, default=None, metavar="W",
                   help="worker processes (default: one per core, or per CPU of the cluster)")
    add_inject_option(p)
    p.add_argument("--report", type=Path, default=None, metavar="DIR",
                   help="only write DIR/summary.md and the plots from DIR/results.sqlite")
    p.set_defaults(func=cmd_evaluate)


def _fail(message: str) -> int:
    print(f"{_PROG}: {message}", file=sys.stderr)
    return 2


def _plan(args: argparse.Namespace):
    from clutter_search.evaluation.plan import EvaluationConfig, plan_sweep
    from clutter_search.fault_injection import parse_injects
    from clutter_search.objectdb import db_digest, default_db_path, load_db
    from clutter_search.wiring import RESOLUTIONS, check_choice
    from planners import PLANNERS

    planners = tuple(dict.fromkeys(n.strip() for n in (args.planners or ",".join(sorted(PLANNERS))).split(",")
                                   if n.strip()))
    if not planners:
        raise ValueError(f"no planner given; valid: {', '.join(sorted(PLANNERS))}")
    for name in planners:
        check_choice("planner", name, sorted(PLANNERS))
    check_choice("resolution", args.resolution, list(RESOLUTIONS))
    db_path = args.db.resolve() if args.db is not None else None
    db = load_db(db_path if db_path is not None else default_db_path())
    check_choice("target", args.target, list(db.names))
    inject = tuple(str(spec) for spec in parse_injects(args.inject))
    difficulty = difficulty_from_args(args)
    objects = args.objects if args.objects is not None else difficulty.objects
    config = EvaluationConfig(objects_min=objects[0], objects_max=objects[1], target=args.target,
                              target_draw=args.target_mode, teleport=args.teleport,
                              frames=args.frames, max_steps=args.max_steps, resolution=args.resolution,
                              db_digest=db_digest(db), inject=inject, unknown=difficulty.unknown,
                              textureless=difficulty.textureless, camera_effects=args.camera_effects)
    return plan_sweep(config, scenes=args.scenes, first_seed=args.first_seed, planners=planners, db_path=db_path)


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _report(out_dir: Path) -> int:
    from clutter_search.evaluation.report import write_report

    try:
        paths = write_report(out_dir)
    except ValueError as exc:
        return _fail(str(exc))
    print(paths[0].read_text(encoding="utf-8"))
    for path in paths:
        print(f"wrote {path}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from clutter_search.evaluation.engine import EngineError
    from clutter_search.evaluation.sweep import run_sweep

    if args.report is not None:
        if args.scenes is not None or args.out is not None:
            return _fail("--report DIR takes no sweep options (give --report DIR alone)")
        return _report(args.report)
    if args.scenes is None or args.out is None:
        return _fail("a sweep needs --scenes N and --out DIR (or give --report DIR alone)")
    try:
        sweep = _plan(args)
        result = run_sweep(sweep, args.out, address=args.address, workers=args.workers, on_progress=_progress)
    except (ValueError, EngineError) as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted; every finished episode is kept in {args.out}; "
              "run the same command again to go on", file=sys.stderr)
        return 130
    print(f"{result.ran} episode(s) run, {result.skipped} already in {result.results}", file=sys.stderr)
    return _report(args.out)
