"""Cost of one full-fidelity simulated episode, in OpenCV SIFT calls, and where it goes.

One episode as ``clutter-search simulate`` runs it (``wiring.run_spec``: simulated UR5e, full
resolution 1024x768, noise on, 3 frames per step unless --frames), with the
object database and the recogniser built beforehand, as an evaluation
worker does once per process (their time is printed apart, not counted).
The baseline is one ``cv2.SIFT_create().detectAndCompute`` on the scene's
1024x768 left image (grey), best of --sift-repeat calls before and after the
episode, timed in the same run. Goal (issue 11): at most 35 SIFT calls per
fridge-default episode, moonshot 20.

Parts: render (every TinyRenderer view with its glossy washout, from the
camera's debug records), noise (sensor noise of every captured image),
perception (stereo, features, recognition, localisation: the loop's
perceive_s), map and plan (grid map, SearchState, planner), arm (the loop's
act_s: planning and simulating the arm's motion), other (world build and
settle, arm set-up, ground truth, the episode log).

    .venv/bin/python benchmarks/episode_cost.py [--scene fridge-default] [--planner optimal]
        [--frames 3] [--sift-repeat 5]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import cv2

from clutter_search.objectdb import default_db_path, load_db
from clutter_search.perception_cycle import PerceptionCycle, build_recognizer
from clutter_search.search import SearchConfig
from clutter_search.search_state import GridMapper
from clutter_search.sim import SimWorld, scene_by_name
from clutter_search.wiring import EpisodeSpec, run_spec
from _timing import best_of  # noqa: E402  (benchmarks/ is on sys.path when run as a script)


class _CameraTimes(logging.Handler):
    """Sums the render and noise seconds of the simulated camera's debug records."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.render_s = self.noise_s = 0.0
        self.renders = self.captures = 0

    def emit(self, record: logging.LogRecord) -> None:
        if hasattr(record, "render_s"):
            self.render_s += record.render_s
            self.renders += 1
        if hasattr(record, "noise_s"):
            self.noise_s += record.noise_s
            self.captures += 1


def _step_timings(episode_log: Path) -> dict[str, float]:
    """Sums of the step records' timings_s over the episode."""
    sums: dict[str, float] = {}
    with open(episode_log) as f:
        for line in f:
            rec = json.loads(line)
            for k, v in rec.get("timings_s", {}).items():
                sums[k] = sums.get(k, 0.0) + v
    return sums


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="fridge-default")
    parser.add_argument("--planner", default="optimal")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--sift-repeat", type=int, default=10, help="SIFT calls before and after (best of all)")
    args = parser.parse_args(argv)
    scene = scene_by_name(args.scene)

    t0 = time.perf_counter()
    db = load_db(default_db_path())
    t_db = time.perf_counter() - t0
    recognizer = build_recognizer(db)
    t_recognizer = time.perf_counter() - t0 - t_db
    with SimWorld(scene, noise=True) as world:
        frame = world.camera.capture()
        # warm-up: the JIT-compiled SURF and grid map kernels load (or compile) once per process
        with PerceptionCycle.for_camera(world.camera.calibration, world.cam2shelf, recognizer) as perceive:
            mapper = GridMapper(world.shelf, {e.name: e.size_m for e in db})
            mapper.reset()
            mapper.add(perceive(frame))
    grey = cv2.cvtColor(frame.left, cv2.COLOR_BGR2GRAY)
    sift = cv2.SIFT_create()

    def sift_once() -> None:
        sift.detectAndCompute(grey, None)

    sift_before = best_of(sift_once, args.sift_repeat)
    camera_times = _CameraTimes()
    camera_logger = logging.getLogger("clutter_search.sim.camera")
    camera_logger.addHandler(camera_times)
    camera_logger.setLevel(logging.DEBUG)
    spec = EpisodeSpec(scene=scene, planner=args.planner, config=SearchConfig(frames=args.frames, save_images=False))
    with tempfile.TemporaryDirectory(prefix="episode-cost-") as tmp:
        t0 = time.perf_counter()
        result, run_dir = run_spec(spec, tmp, run_id="episode", db=db, recognizer=recognizer)
        wall = time.perf_counter() - t0
        steps = _step_timings(run_dir / "episode.jsonl")
    camera_logger.removeHandler(camera_times)
    sift_s = min(sift_before, best_of(sift_once, args.sift_repeat))

    parts = {
        "render": camera_times.render_s,
        "noise": camera_times.noise_s,
        "perception": steps.get("perceive_s", 0.0),
        "map and plan": sum(steps.get(k, 0.0) for k in ("map_s", "state_s", "plan_s")),
        "arm": steps.get("act_s", 0.0),
    }
    if camera_times.captures == 0:  # a camera without timing records (older code): captures as a whole
        parts["render"] = steps.get("capture_s", 0.0)
    parts["other"] = wall - sum(parts.values())
    print(f"{scene.name}, planner {args.planner}, simulated UR5e, 1024x768, {args.frames} frame(s) per step: "
          f"{'success' if result.success else 'FAIL'} ({result.status}), {result.steps} steps, "
          f"removal sequence {' -> '.join(result.removal_sequence)}")
    print(f"set-up, once per process (not counted): DB load {t_db:.2f} s, recogniser {t_recognizer:.2f} s")
    print(f"one SIFT detectAndCompute on the 1024x768 left image: {sift_s * 1e3:.1f} ms")
    print(f"episode: {wall:.2f} s = {wall / sift_s:.1f} SIFT calls (goal <= 35, moonshot 20)")
    notes = {
        "render": f"{camera_times.renders} TinyRenderer views for {camera_times.captures} stereo captures",
        "noise": f"{2 * camera_times.captures} images",
    } if camera_times.captures else {"render": "render and noise of the captures (the camera reports no split)"}
    for name, seconds in parts.items():
        print(f"  {name:13s} {seconds:7.2f} s  {seconds / sift_s:6.1f} SIFT  {100 * seconds / wall:5.1f} %  "
              f"{notes.get(name, '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
