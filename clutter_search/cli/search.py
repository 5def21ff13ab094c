"""``clutter-search simulate | run | replay | report``: search episodes and their logs."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from clutter_search.cli.arguments import (
    RESOLUTION_HELP,
    add_arm_config_option,
    add_bumblebee2_options,
    add_camera_effects_option,
    add_inject_option,
    add_scene_options,
    arm_config,
    bumblebee2_config,
    scene_from_args,
)
from clutter_search.episode_log import EpisodeLogError, check_out_dir, read_episode
from clutter_search.episode_records import TARGET_ABSENT
from clutter_search.interfaces import ArmFault
from clutter_search.search import SearchConfig
from hardware.bumblebee2 import Bumblebee2Error


def _search_options(parser: argparse.ArgumentParser) -> None:
    from clutter_search.features import FEATURES
    from planners import PLANNERS

    parser.add_argument("--planner", default="closest-first",
                        help=f"removal planner: {', '.join(PLANNERS)} (default: closest-first)")
    parser.add_argument("--target", default=None,
                        help="find only this object type (target mode); `clutter-search db list` names them")
    parser.add_argument("--out", type=Path, default=Path("runs"), help="where run directories go (default: runs)")
    parser.add_argument("--max-steps", type=int, default=SearchConfig.max_steps,
                        help=f"actions before giving up (default: {SearchConfig.max_steps})")
    parser.add_argument("--frames", type=int, default=SearchConfig.frames,
                        help=f"observation frames per step (default: {SearchConfig.frames})")
    parser.add_argument("--pushes-per-segment", type=int, default=SearchConfig.pushes_per_segment,
                        help=f"pushes of an unknown segment before it counts as pushed without result "
                        f"(default: {SearchConfig.pushes_per_segment}; the thesis pushed once)")
    parser.add_argument("--no-images", action="store_true", help="do not write per-step images")
    parser.add_argument("--no-report", action="store_true", help="do not write report.html at the end")
    parser.add_argument("--db", type=Path, default=None, help="object database (default: the shipped one)")
    parser.add_argument("--learn-unknown", action="store_true",
                        help="add each unknown thing the arm clears to the --db database as a provisional "
                             "unknown_<n> (its views from the frames before the removal, its size from stereo); "
                             "refused for the shipped database, which stays as shipped")
    parser.add_argument("--feature", default=None,
                        help=f"recogniser feature: {', '.join(FEATURES)} (default: surf, the native SURF)")
    add_inject_option(parser)
    parser.add_argument("--resume", type=Path, default=None, metavar="RUN",
                        help="go on with the interrupted episode RUN (a run directory) in its own log; its scene, "
                             "planner and settings come from its start record (an option given must repeat them)")
    parser.add_argument("--viewer", default=None, metavar="rerun[:FILE.rrd]",
                        help="live view in the Rerun viewer (left image, depth, top view, objects, TCP per step), "
                             "or a .rrd recording of it; needs pip install 'clutter-search[viewer]'")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate", help="run one search episode in the simulated fridge (the main job)",
        description="Simulate one search episode: the simulated Bumblebee2 looks into the shelf, "
                    "known objects are recognised, hidden regions mapped, and the simulated UR5e "
                    "removes or pushes until nothing known stays hidden (or the target is found). "
                    "Writes RUN/episode.jsonl, per-step images and RUN/report.html.",
        epilog=EXIT_STATUS,
    )
    add_scene_options(p)
    _search_options(p)
    p.add_argument("--teleport", action="store_true", help="remove/push by teleporting objects (fast, no arm)")
    p.add_argument("--resolution", default="full", help=RESOLUTION_HELP)
    p.add_argument("--no-noise", action="store_true", help="noise-free renders")
    add_camera_effects_option(p)
    p.set_defaults(func=cmd_simulate, default_of=p.get_default)

    p = subparsers.add_parser(
        "run", help="run one search episode with real or simulated devices",
        description="Run one search episode. --camera bumblebee2 | replay:DIR | sim, "
                    "--arm ur:HOST | sim | dry-run (sim devices need a simulated scene). "
                    "A real arm (ur:HOST) needs --arm-config and --cam2shelf (unless the camera is sim), "
                    "the Bumblebee2 --calib and --cam2shelf; placeholder settings are refused before "
                    "anything moves (docs/hardware.md, first-run checklist).",
        epilog=EXIT_STATUS,
    )
    p.add_argument("--camera", required=True, help="bumblebee2 | replay:DIR | sim")
    p.add_argument("--arm", required=True, help="ur:HOST | sim | dry-run")
    p.add_argument("--cam2shelf", type=Path, default=None,
                   help="4x4 rectified-left-camera-to-shelf transform (clutter-search calibrate extrinsics: .yml; "
                        "or .npy, or 16 numbers in a text file); required for bumblebee2 and ur:HOST; "
                        "default for replay:DIR with a simulated or dry-run arm: the simulated rig's mounting")
    add_arm_config_option(p)
    add_bumblebee2_options(p, "bumblebee2: stereo calibration calib.yml (clutter-search calibrate); required")
    p.add_argument("--step", action="store_true",
                   help="first real runs: print each next motion (stderr) and wait for Enter; q + Enter ends "
                        "the episode")
    add_scene_options(p)
    _search_options(p)
    p.set_defaults(func=cmd_run, default_of=p.get_default)

    p = subparsers.add_parser("replay", help="print an episode's removal sequence as a table",
                              description="Print the removal sequence of RUN (a run directory or its "
                                          "episode.jsonl); accepts logs of interrupted episodes.")
    p.add_argument("run", type=Path)
    p.add_argument("--plans", action="store_true",
                   help="after the table, each step's planner reasoning: the order it would follow, its expected "
                        "time, and what each reachable object is worth")
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser("report", help="write RUN/report.html with the step images",
                              description="Write RUN/report.html: summary, removal table, per-step images.")
    p.add_argument("run", type=Path)
    p.set_defaults(func=cmd_report)


def _config(args: argparse.Namespace) -> SearchConfig:
    """The loop's settings from the options."""
    return SearchConfig(frames=args.frames, max_steps=args.max_steps, target=args.target,
                        pushes_per_segment=args.pushes_per_segment, save_images=not args.no_images)


#: exit status of a target episode whose target is not on the shelf (every hidden region emptied)
EXIT_TARGET_ABSENT = 3
EXIT_STATUS = ("exit status: 0 success, 1 failure (or an arm or camera fault), 2 bad input, "
               f"{EXIT_TARGET_ABSENT} the --target is not on the shelf, 130 interrupted (Ctrl-C)")


class _ProgressLine:
    """One live line on stderr, rewritten after each step; log lines print above it (a terminal only)."""

    def __init__(self) -> None:
        self.line = ""
        self._wrapped = [h for h in logging.getLogger().handlers
                         if isinstance(h, logging.StreamHandler) and h.stream is sys.stderr]
        for handler in self._wrapped:
            handler.emit = self._around(handler.emit)

    def _around(self, emit):
        def emit_above(record: logging.LogRecord) -> None:
            sys.stderr.write("\r\033[K")
            emit(record)
            sys.stderr.write(self.line)
            sys.stderr.flush()

        return emit_above

    def __call__(self, line: str) -> None:
        self.line = line
        sys.stderr.write("\r\033[K" + line)
        sys.stderr.flush()

    def close(self) -> None:
        """End the line and give the log handlers their own emit back."""
        if self.line:
            sys.stderr.write("\n")
            self.line = ""
        for handler in self._wrapped:
            del handler.emit  # the instance attribute set above; the class's emit shows through again
        self._wrapped = []


def resumed_run_dir(resume: Path | None) -> Path | None:
    """The run directory ``--resume`` names: the folder itself, or the folder of the ``episode.jsonl`` given."""
    if resume is None:
        return None
    return resume.parent if resume.is_file() else resume


def _report_interrupted(out: Path, before: set[Path], write_html: bool, resumed: Path | None) -> None:
    """After Ctrl-C: the episode's log is complete up to the interrupt; say where, and write its report."""
    from clutter_search.report import write_report

    if resumed is not None:
        started = [resumed] if (resumed / "episode.jsonl").is_file() else []
    else:
        started = sorted((p for p in out.iterdir() if p not in before and (p / "episode.jsonl").is_file()),
                         key=lambda p: p.stat().st_mtime) if out.is_dir() else []
    if not started:
        return
    run_dir = started[-1]
    print(f"interrupted; log: {run_dir / 'episode.jsonl'}", file=sys.stderr)
    if write_html:
        print(f"report: {write_report(run_dir)}", file=sys.stderr)
    else:
        print(f"write its report with: clutter-search report {run_dir}", file=sys.stderr)


def _finish(result: Any, run_dir: Path, write_html: bool) -> int:
    from clutter_search.report import removal_table, write_report

    episode = read_episode(run_dir)
    print(removal_table(episode))
    for learned in (s["learned"] for s in episode.steps if "learned" in s):
        if learned["learned"]:
            print(f"learned {learned['name']} ({learned['views']} views, provisional) into {learned['db']}: "
                  f"`clutter-search db --db {learned['db']} show {learned['name']}`")
        else:
            print(f"not learned: {learned['reason']}")
    print(f"log:    {run_dir / 'episode.jsonl'}")
    if write_html:
        print(f"report: {write_report(run_dir)}")
    if result.status == TARGET_ABSENT:
        return EXIT_TARGET_ABSENT
    return 0 if result.success else 1


def cmd_simulate(args: argparse.Namespace) -> int:
    return _run(args, "simulate", camera="sim", arm="teleport" if args.teleport else "sim",
                resolution=args.resolution, noise=not args.no_noise, camera_effects=args.camera_effects)


def cmd_run(args: argparse.Namespace) -> int:
    from clutter_search.calibration import transform_from_file

    try:
        cam2shelf = None if args.cam2shelf is None else transform_from_file(args.cam2shelf, "cam2shelf")
        devices = dict(camera=args.camera, arm=args.arm, cam2shelf=cam2shelf,
                       arm_config=arm_config(args, args.arm), camera_config=bumblebee2_config(args, args.camera),
                       confirm=_confirm_on_terminal if args.step else None)
    except ValueError as exc:
        print(f"clutter-search run: {exc}", file=sys.stderr)
        return 2
    return _run(args, "run", **devices)


def _confirm_on_terminal(description: str) -> bool:
    """--step: the next motion on stderr, Enter to go on, anything else to end the episode."""
    print(description, file=sys.stderr)
    return input("Enter: move; q + Enter: end the episode ").strip() == ""


def _run(args: argparse.Namespace, command: str, **devices: Any) -> int:
    """Build the episode from the options (``wiring.run_spec``), run it, print the removal table.

    The scene options count only where a device is simulated.
    """
    from dataclasses import replace

    from clutter_search.fault_injection import parse_injects
    from clutter_search.wiring import EpisodeSpec, run_spec

    try:
        out = check_out_dir(args.out)
        before = set(out.iterdir()) if out.is_dir() else set()
        progress = _ProgressLine() if sys.stderr.isatty() else None
        spec = EpisodeSpec(planner=args.planner, config=_config(args), db_path=args.db, feature=args.feature,
                           inject=parse_injects(args.inject), viewer=args.viewer, progress=progress,
                           learn_unknown=args.learn_unknown, **devices)
        if args.resume is not None:
            spec = _resumed_spec(spec, args, command)
        elif spec.needs_world:
            spec = replace(spec, scene=scene_from_args(args))
        try:
            result, run_dir = run_spec(spec, args.out, resume=args.resume)
        finally:
            if progress is not None:
                progress.close()
    except KeyboardInterrupt:
        _report_interrupted(out, before, not args.no_report, resumed_run_dir(args.resume))
        raise
    except ValueError as exc:
        print(f"clutter-search {command}: {exc}", file=sys.stderr)
        return 2
    except ArmFault as exc:  # the arm could not start (a fault during the episode ends it with a log)
        print(f"clutter-search {command}: arm fault ({exc.code}): {exc.reason}", file=sys.stderr)
        return 1
    except Bumblebee2Error as exc:
        print(f"clutter-search {command}: camera: {exc}", file=sys.stderr)
        return 1
    return _finish(result, run_dir, not args.no_report)


def _resumed_spec(spec: Any, args: argparse.Namespace, command: str) -> Any:
    """--resume: the spec with the episode's scene, planner and settings from the log's start record, where
    no option gave them (an option given and different is refused when the run starts, naming the field)."""
    from dataclasses import fields, replace

    from clutter_search.episode_resume import ResumeError, read_for_resume
    from clutter_search.sim.scene_file import scene_from_record

    start = read_for_resume(args.resume).start

    def given(dest: str) -> bool:
        return getattr(args, dest) != args.default_of(dest)

    logged = start.get("config") or {}
    try:
        config = SearchConfig(**{f.name: logged[f.name] for f in fields(SearchConfig) if f.name in logged})
    except (TypeError, ValueError) as exc:
        raise ResumeError(f"{args.resume}: the start record's config cannot be used: {exc}") from None
    options = ("frames", "max_steps", "target", "pushes_per_segment")  # SearchConfig fields and option dests
    config = replace(config, **{name: getattr(args, name) for name in options if given(name)})
    if given("no_images"):
        config = replace(config, save_images=False)
    spec = replace(spec, config=config, planner=args.planner if given("planner") else start.get("planner"))
    if command == "simulate":
        spec = replace(spec, arm="teleport" if args.teleport or start.get("arm") == "teleport" else "sim",
                       resolution=args.resolution if given("resolution") else start.get("resolution"),
                       noise=False if args.no_noise else start.get("noise"),
                       camera_effects=args.camera_effects if given("camera_effects")
                       else start.get("camera_effects", "none"))
    if any(given(dest) for dest in ("scene", "scene_file", "seed", "objects", "difficulty", "unknown",
                                    "textureless")):
        return replace(spec, scene=scene_from_args(args))
    if spec.needs_world and start.get("scene") is not None:
        return replace(spec, scene=scene_from_record(start["scene"], f"{args.resume}: the start record's scene"))
    return spec


def cmd_replay(args: argparse.Namespace) -> int:
    from clutter_search.report import removal_table

    try:
        episode = read_episode(args.run)
    except EpisodeLogError as exc:
        print(f"clutter-search replay: {exc}", file=sys.stderr)
        return 2
    print(removal_table(episode))
    if args.plans:
        from clutter_search.report import plan_lines

        print("\n".join(plan_lines(episode)))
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
