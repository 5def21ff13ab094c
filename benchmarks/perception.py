"""Speed of one full perception cycle at 1024x768, as a ratio to one OpenCV SIFT detectAndCompute.

The cycle (clutter_search.perception_cycle.PerceptionCycle): rectify, disparity (in a
worker thread, beside the features), features of the left image, matching
against every model view of the database in one k-NN query, instances,
yaw fits, localisation and obstacle checks. The baseline is cv2.SIFT_create()
.detectAndCompute on the same left image, timed in the same run. Goal: at
most 2.0. Also the growth of the cycle from 12 models (12 objects x 1 view)
to 144 (12 x 12); goal: less than 2x.

Features are looked for where the compartment can appear in the image, as
the loop does (``compartment_mask``); --whole-image for the whole image.

    .venv/bin/python benchmarks/perception.py [--feature surf] [--repeat 5] [--whole-image] [--textureless 2]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
from pathlib import Path

import cv2

from clutter_search.model_features import ModelFeatureCache, default_cache_dir
from clutter_search.perception_cycle import PerceptionCycle
from clutter_search.recognition import RecognitionConfig, Recognizer
from clutter_search.sim import OBJECT_TYPES, SimWorld, random_scene
from clutter_search.stereo import StereoRectifier
from _timing import best_of  # noqa: E402  (benchmarks/ is on sys.path when run as a script)


def _model_images():
    """benchmarks/recognition.py's cached model views (imported by path: benchmarks is no package)."""
    spec = importlib.util.spec_from_file_location("_bench_recognition", Path(__file__).with_name("recognition.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.model_images



def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--feature", default="surf", help="feature extractor of the cycle (surf, sift, orb)")
    parser.add_argument("--repeat", type=int, default=5, help="timing repetitions (best of)")
    parser.add_argument("--seed", type=int, default=7, help="random scene seed")
    parser.add_argument("--model-scale", type=int, default=2, help="model views rendered at this x resolution")
    parser.add_argument("--textureless", type=int, default=0, metavar="T",
                        help="T texture-less packs join the scene's 8 objects and the contour recogniser (the shipped "
                        "database's texture-less entries) runs in the cycle too")
    parser.add_argument("--serial", action="store_true", help="disparity after recognition, not beside it")
    parser.add_argument("--whole-image", action="store_true",
                        help="features from the whole image, not only where the compartment can appear (the loop's)")
    args = parser.parse_args()

    model_images = _model_images()
    names = sorted(OBJECT_TYPES)[:12]
    all_views = model_images(names, tuple(range(0, 360, 30)), args.model_scale)
    front_views = [m for m in all_views if m.angle_deg == 0.0]
    cache = ModelFeatureCache(default_cache_dir())
    config = RecognitionConfig(feature=args.feature)

    scene = random_scene(args.seed, 8 + args.textureless, textureless=args.textureless)
    with SimWorld(scene, noise=True) as world:
        frame = world.camera.capture()
        calib = world.camera.calibration
        cam2shelf = world.cam2shelf
        shelf = None if args.whole_image else world.shelf
        contour = None
        if args.textureless:
            from clutter_search.contour_recognition import ContourRecognizer, contour_models
            from clutter_search.objectdb import load_db
            from clutter_search.wiring import default_db_path

            contour = ContourRecognizer(contour_models(load_db(default_db_path())), world.shelf, cam2shelf)
    rect = StereoRectifier(calib, source="sim")
    grey = cv2.cvtColor(frame.left, cv2.COLOR_BGR2GRAY)
    sift = cv2.SIFT_create()
    w, h = calib.image_size
    print(f"scene {scene.name} at {w}x{h}, cycle feature {args.feature}, "
          + ("with the contour recogniser, " if contour is not None else "") +
          f"{'serial' if args.serial else 'disparity beside recognition'}, "
          f"features {'from the whole image' if args.whole_image else 'where the compartment can appear'}")

    rows = {}
    for label, views in (("12 models (12 objects x 1 view)", front_views),
                         ("144 models (12 objects x 12 views)", all_views)):
        recognizer = Recognizer(views, config, cache, {n: OBJECT_TYPES[n].size_m for n in names},
                                {n: OBJECT_TYPES[n].shape for n in names})  # shapes: the yaw fit runs
        with PerceptionCycle(rect, recognizer, cam2shelf, parallel=not args.serial, shelf=shelf,
                             contour=contour) as perceive:
            perceive(frame)  # warm-up: thread pool, first-call allocations
            stage_runs = []

            def cycle():
                stage_runs.append(perceive(frame))

            # Interleave baseline and cycle so both see the same machine load.
            t_sift, t_cycle = [], []
            for _ in range(args.repeat):
                t_sift.append(best_of(lambda: sift.detectAndCompute(grey, None), 1))
                t_cycle.append(best_of(cycle, 1))
        base, cyc = min(t_sift), min(t_cycle)
        stages = {k: statistics.median(r.timings_s.get(f"{k}_s", 0.0) for r in stage_runs)
                  for k in ("rectify", "disparity", "recognise", "localise", "contour")}
        n_det = len(stage_runs[-1].detections)
        rows[label] = cyc
        print(f"{label:36s} cycle {cyc * 1e3:7.1f} ms  SIFT {base * 1e3:6.1f} ms  ratio {cyc / base:5.2f} "
              f"(goal <= 2.0)  [{', '.join(f'{k} {v * 1e3:.0f}' for k, v in stages.items())} ms; "
              f"{n_det} detections]")
    small, big = rows.values()
    print(f"growth 12 -> 144 models: {big / small:.2f}x (goal < 2x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
