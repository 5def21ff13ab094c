"""Speed of the grid-map update and the per-step map queries on real simulated frames, as ratios to the disparity.

Frames: fridge-default, thesis-c (a washed-out glossy face), random_scene(3, 8)
and random_scene(7, 8) at the camera's full resolution (1024x768), each with
the search loop's depth (noisy stereo, as ``perception_cycle.PerceptionCycle``
computes it) and, with ``--rendered``, also with the rendered (true) depth.
Per frame, best of ``--repeat``:

- update stages: ``surface_points`` (back-projection, invalid-depth blobs,
  nearest slab surface per column), ``add_surfaces`` (the rays),
  ``update`` (both; what the loop pays per frame) and, for ``floor="ransac"``,
  ``floor_corrected_pose``;
- per-step queries, with the true objects' footprints as the known objects:
  ``states``, ``explained_masks`` (margin 2, as the segments use it),
  ``hidden_regions`` (target mode; calls ``occluder_sets``) and
  ``segments.find_segments``: the map's share of ``build_search_state``.

The baseline is the loop's disparity of the same frame
(``stereo.compute_disparity``: half-resolution SGBM with WLS, the largest
single stage of the perception cycle), timed interleaved with the map so both
see the same machine load. Goal: update plus one step's queries at most 1/3
of a perception cycle, i.e. a ratio to the disparity well under 1.

    .venv/bin/python benchmarks/gridmap.py [--repeat 5] [--rendered] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
from dataclasses import dataclass

import numpy as np

from clutter_search.gridmap import GridMap
from clutter_search.gridmap_occlusion import explained_masks, footprint_cells, hidden_regions
from clutter_search.interfaces import DepthImage, ShelfGeometry
from clutter_search.sim import OBJECT_TYPES, SimWorld, random_scene, scene_by_name
from clutter_search.perception_cycle import loop_depth
from clutter_search.stereo import StereoRectifier, compute_disparity
from _timing import best_of  # noqa: E402  (benchmarks/ is on sys.path when run as a script)


@dataclass
class Frame:
    """One captured frame: what the map and the baseline need."""

    name: str
    depth: DepthImage
    cam2shelf: np.ndarray
    shelf: ShelfGeometry
    truth: list
    disparity: object  # () -> disparity of this frame (the baseline)


def capture(scene, rendered: bool) -> list[Frame]:
    """The loop's stereo depth of one scene (and the rendered depth when asked)."""
    with SimWorld(scene, noise=True) as world:
        frame = world.camera.capture()
        calibration, cam2shelf, shelf = world.camera.calibration, world.cam2shelf, world.shelf
        z_truth = world.depth_truth()
        truth = world.ground_truth()
    rectifier = StereoRectifier(calibration, source="sim")
    rect = rectifier.rectify(frame)
    config = rectifier.config_for_depth_range(0.4, 2.0, downscale=2)  # the loop's, as loop_depth

    def disparity():
        return compute_disparity(rect.left, rect.right, config)

    depth = loop_depth(rectifier, frame)
    out = [Frame(f"{scene.name} stereo", depth, cam2shelf, shelf, truth, disparity)]
    if rendered:
        true_depth = DepthImage(z_m=z_truth, valid=z_truth < 0.99 * float(z_truth.max()), K=depth.K)
        out.append(Frame(f"{scene.name} rendered", true_depth, cam2shelf, shelf, truth, disparity))
    return out


def true_footprints(gmap: GridMap, truth) -> dict[str, np.ndarray]:
    """key -> footprint cells of every object in the compartment, from its true pose and size."""
    out = {}
    for t in truth:
        pose, size = t.pose_shelf, OBJECT_TYPES[t.name].size_m
        if not (0.0 <= pose[0, 3] <= gmap.shelf.width_m and 0.0 <= pose[1, 3] <= gmap.shelf.depth_m):
            continue
        front = pose[:2, 3] + pose[:2, :2] @ np.array([0.0, -size[1] / 2.0])
        out[t.key] = footprint_cells(gmap, front, size[:2], float(np.arctan2(pose[1, 0], pose[0, 0])))
    return out


def time_frame(frame: Frame, repeat: int) -> dict[str, float]:
    """Seconds per stage (best of ``repeat``), the baseline under ``disparity``."""
    from clutter_search.segments import find_segments

    d, pose = frame.depth, frame.cam2shelf
    gmap = GridMap(frame.shelf)
    gmap.update(d, pose)  # warm-up (numba kernels, caches)
    ransac = GridMap(frame.shelf, floor="ransac")
    ransac.update(d, pose)
    surfaces = gmap.surface_points(d, pose)
    footprints = true_footprints(gmap, frame.truth)

    def update():
        gmap.reset()
        gmap.update(d, pose)

    stages = {
        "disparity": frame.disparity,
        "surface_points": lambda: gmap.surface_points(d, pose),
        "add_surfaces": lambda: gmap.add_surfaces(surfaces),
        "update": update,
        "floor_corrected_pose": lambda: ransac.floor_corrected_pose(d, pose),
        "states": gmap.states,
        "explained_masks": lambda: explained_masks(gmap, footprints, 2),
        "hidden_regions": lambda: hidden_regions(gmap, footprints, (0.07, 0.07), 1),
        "find_segments": lambda: find_segments(gmap, footprints, explain_margin_cells=2),
    }
    # Interleave the stages so that every one sees the same machine load.
    times: dict[str, list[float]] = {k: [] for k in stages}
    for _ in range(repeat):
        for name, fn in stages.items():
            if name == "add_surfaces":
                gmap.reset()
                gmap.update(d, pose)  # the camera cell of this frame
            times[name].append(best_of(fn, 1))
        update()  # leave one frame's evidence for the queries
    out = {k: min(v) for k, v in times.items()}
    out["queries"] = out["hidden_regions"] + out["find_segments"]
    out["update+queries"] = out["update"] + out["queries"]
    return out


COLUMNS = ("surface_points", "add_surfaces", "update", "floor_corrected_pose", "states", "explained_masks",
           "hidden_regions", "find_segments", "queries", "update+queries")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timing repetitions (best of)")
    parser.add_argument("--rendered", action="store_true", help="also the rendered (true) depth of each frame")
    parser.add_argument("--profile", action="store_true", help="cProfile 10 updates and queries of the first frame")
    args = parser.parse_args()

    scenes = [scene_by_name("fridge-default"), scene_by_name("thesis-c"), random_scene(3, 8), random_scene(7, 8)]
    frames = [f for s in scenes for f in capture(s, args.rendered)]
    h, w = frames[0].depth.z_m.shape
    print(f"{len(frames)} frames at {w}x{h}; times in ms, best of {args.repeat}; "
          "ratio = stage / the loop's disparity of the same frame")
    if args.profile:
        f = frames[0]
        gmap = GridMap(f.shelf)
        gmap.update(f.depth, f.cam2shelf)
        footprints = true_footprints(gmap, f.truth)
        profiler = cProfile.Profile()
        profiler.enable()
        for _ in range(10):
            gmap.update(f.depth, f.cam2shelf)
            hidden_regions(gmap, footprints, (0.07, 0.07), 1)
        profiler.disable()
        pstats.Stats(profiler).sort_stats("tottime").print_stats(15)

    results = {f.name: time_frame(f, args.repeat) for f in frames}
    print(f"{'stage':22s}" + "".join(f"{name:>26s}" for name in results))
    for stage in ("disparity",) + COLUMNS:
        cells = "".join(f"{t[stage] * 1e3:15.1f} ms ({t[stage] / t['disparity']:5.3f})" for t in results.values())
        print(f"{stage:22s}{cells}")
    ratios = {c: [t[c] / t["disparity"] for t in results.values()] for c in COLUMNS}
    print("median ratio to the disparity: " + ", ".join(f"{c} {statistics.median(v):.3f}" for c, v in ratios.items()))
    print(f"update + one step's queries: worst ratio {max(ratios['update+queries']):.3f} to the disparity "
          "(goal: well under 1, i.e. at most ~1/3 of a perception cycle)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
