"""Search episodes on random simulated scenes: success, effort and arm contacts per planner.

All-objects mode: for each of N random scenes (seeded, 4-10 objects) and
each registered planner, one full episode (simulated UR5e unless
--teleport); prints per planner the success rate (every known object
recognised, episode ended by the planner), mean steps, removals and pushes,
failed actions, and the contact-free removal rate: removals that touched
no object standing in the shelf (contacts with already removed objects in
the drop zone not counted; "any body" counts every reported contact). Goals (issue 5): success >= 98%,
contact-free >= 95%.

Target mode (--targets): on the scenes of up to 7 objects, the SearchState
perceived at the first step is built once per target (every object type of
the scene not recognised at the first step: the ones worth searching for), and each planner's removal order (its
rollout) is scored by the planners' expected time, as a ratio to the
exhaustive optimum on the same state. Goal: optimal = 1.000.

    .venv/bin/python benchmarks/episodes.py [--scenes 30] [--seed 0] [--teleport]
        [--resolution full|half] [--frames 1] [--planners a,b] [--targets] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from clutter_search.objectdb import default_db_path, load_db
from clutter_search.perception_cycle import PerceptionCycle, build_recognizer
from clutter_search.search import SearchConfig
from clutter_search.tracking import merge_frames
from clutter_search.search_state import GridMapper
from clutter_search.sim import Bumblebee2Config, SimWorld, random_scene
from clutter_search.wiring import RESOLUTIONS, EpisodeSpec, run_spec
from planners import PLANNERS
from planners.expected_time import exhaustive_optimal, expected_time, rollout


def scene_sizes(n_scenes: int, seed: int) -> list[tuple[int, int]]:
    """(scene seed, object count) pairs: counts 4-10 drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return [(seed * 1000 + i, int(rng.integers(4, 11))) for i in range(n_scenes)]


def all_objects(args, db, recognizer, out: Path) -> None:
    planners = args.planners
    rows: dict[str, list] = defaultdict(list)
    errors: dict[str, int] = defaultdict(int)
    t0 = time.perf_counter()
    for scene_seed, n in scene_sizes(args.scenes, args.seed):
        scene = random_scene(scene_seed, n)
        for name in planners:
            spec = EpisodeSpec(scene=scene, planner=name, resolution=args.resolution,
                               arm="teleport" if args.teleport else "sim",
                               config=SearchConfig(frames=args.frames, max_steps=args.max_steps,
                                                   save_images=False))
            try:
                result, _ = run_spec(spec, out, run_id=f"{scene.name}-{name}", db=db,
                                             recognizer=recognizer)
            except Exception as exc:  # one broken episode must not end the benchmark; it counts as failed
                logging.getLogger(__name__).exception("%s with %s crashed", scene.name, name)
                print(f"  {scene.name:14s} {name:13s} ERROR {type(exc).__name__}: {exc}", flush=True)
                errors[name] += 1
                continue
            rows[name].append(result)
            print(f"  {scene.name:14s} {name:13s} {'ok  ' if result.success else 'FAIL'} {result.status:12s} "
                  f"steps {result.steps:2d} removals {result.removals:2d} pushes {result.pushes:2d} "
                  f"clears {result.clears} failed {result.failed_actions:2d} "
                  f"missed {','.join(result.truth_missed or []) or '-'}",
                  flush=True)
    wall = time.perf_counter() - t0
    print(f"\nall-objects mode: {args.scenes} random scenes (4-10 objects, seed {args.seed}), "
          f"{'teleport' if args.teleport else 'simulated UR5e'}, {args.resolution} resolution, "
          f"{args.frames} frame(s) per step; {wall:.0f} s")
    print(f"{'planner':13s} {'success':>8s} {'steps':>6s} {'removals':>8s} {'pushes':>6s} {'clears':>6s} "
          f"{'failed':>6s} {'contact-free':>12s} {'(any body)':>10s} {'missed objects':>14s}")
    for name in planners:
        rs = rows[name]
        n_runs = len(rs) + errors[name]
        removals = sum(r.removals for r in rs)
        contact_free = sum(r.shelf_contact_free_removals or 0 for r in rs)
        any_free = sum(r.contact_free_removals for r in rs)
        cf = "-" if args.teleport or not removals else f"{100.0 * contact_free / removals:.1f}%"
        af = "-" if args.teleport or not removals else f"{100.0 * any_free / removals:.1f}%"
        success = 100.0 * sum(r.success for r in rs) / max(1, n_runs)
        print(f"{name:13s} {success:7.1f}% {np.mean([r.steps for r in rs]):6.2f} "
              f"{np.mean([r.removals for r in rs]):8.2f} {np.mean([r.pushes for r in rs]):6.2f} "
              f"{np.mean([r.clears for r in rs]):6.2f} "
              f"{np.mean([r.failed_actions for r in rs]):6.2f} {cf:>12s} {af:>10s} "
              f"{sum(len(r.truth_missed or []) for r in rs):14d}"
              + (f"  ({errors[name]} crashed, counted as failures)" if errors[name] else ""))


def first_step_locations(world, perceive, frames: int):
    """The first step's locations (merged over its frames) and its observations."""
    per_frame, observations = [], []
    for _ in range(frames):
        obs = perceive(world.camera.capture())
        observations.append(obs)
        per_frame.append(obs.locations)
    return merge_frames(per_frame, SearchConfig.track_radius_m), observations


def target_mode(args, db, recognizer) -> None:
    planners = args.planners
    ratios: dict[str, list[float]] = defaultdict(list)
    n_states = 0
    camera_config = Bumblebee2Config().at_resolution(*RESOLUTIONS[args.resolution])
    sizes = {e.name: e.size_m for e in db}
    for scene_seed, n in scene_sizes(args.scenes, args.seed):
        if n > 7:
            continue
        scene = random_scene(scene_seed, n)
        with SimWorld(scene, camera_config=camera_config, noise=True) as world, \
                PerceptionCycle.for_camera(world.camera.calibration, world.cam2shelf, recognizer) as perceive:
            locations, observations = first_step_locations(world, perceive, args.frames)
            seen = {loc.detection.object_name for loc in locations}
            hidden = sorted({t.name for t in world.ground_truth()} - seen)
            # Per-frame instance numbers can collide after merging; key them uniquely.
            counters: dict[str, int] = {}
            keyed = []
            for loc in locations:
                i = counters.get(loc.detection.object_name, 0)
                counters[loc.detection.object_name] = i + 1
                keyed.append(dataclasses.replace(loc, detection=dataclasses.replace(loc.detection, instance=i)))
            mapper = GridMapper(world.shelf, sizes)
            mapper.reset()
            for obs in observations:
                mapper.add(obs)
            for target in hidden:
                state = mapper.state(keyed, target)
                _, best = exhaustive_optimal(state)
                if best <= 0.0:
                    continue
                n_states += 1
                line = f"  {scene.name:14s} target {target:15s} exhaustive {best:6.1f} s"
                for name in planners:
                    e = expected_time(state, rollout(PLANNERS[name], state))
                    ratios[name].append(e / best)
                    line += f"  {name} {e / best:.3f}"
                print(line, flush=True)
    print(f"\ntarget mode: {n_states} perceived states (scenes of up to 7 objects, each type not seen at the first "
          "step as target); "
          "ratio = E(planner) / E(exhaustive)")
    print(f"{'planner':13s} {'mean':>6s} {'worst':>6s} {'optimal':>8s}")
    for name in planners:
        r = np.array(ratios[name]) if ratios[name] else np.array([np.nan])
        print(f"{name:13s} {np.mean(r):6.3f} {np.max(r):6.3f} {100.0 * np.mean(np.isclose(r, 1.0)):7.1f}%")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--teleport", action="store_true", help="teleport instead of the simulated UR5e")
    parser.add_argument("--resolution", default="full", choices=sorted(RESOLUTIONS))
    parser.add_argument("--frames", type=int, default=1, help="observation frames per step")
    parser.add_argument("--max-steps", type=int, default=25)
    parser.add_argument("--planners", default=",".join(sorted(PLANNERS)))
    parser.add_argument("--targets", action="store_true", help="target mode on perceived states instead")
    parser.add_argument("--out", type=Path, default=None, help="keep the run logs here (default: temporary)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    args.planners = [p for p in args.planners.split(",") if p]
    unknown = [p for p in args.planners if p not in PLANNERS]
    if unknown:
        parser.error(f"unknown planner(s) {', '.join(unknown)}; valid: {', '.join(sorted(PLANNERS))}")
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", datefmt="%H:%M:%S")
    db = load_db(default_db_path())
    recognizer = build_recognizer(db)
    if args.targets:
        target_mode(args, db, recognizer)
        return 0
    with tempfile.TemporaryDirectory(prefix="episodes-") as tmp:
        all_objects(args, db, recognizer, args.out or Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
