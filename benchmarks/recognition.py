"""Recognition and localisation against simulated ground truth (issue 4), and the thesis's Tables 5.1/5.2.

Part 1, random scenes (``random_scene(seed, n)``, sensor noise on): every
object type of the simulator in the database with 12 views (every 30 deg,
taken at 1 m); per scene the full perception cycle
(clutter_search.perception_cycle.PerceptionCycle) against the simulator's truth.

- precision: detections whose centroid lies on an instance of the detected
  type (segmentation) not already claimed by another detection;
- recall: of the instances with visible fraction >= 0.5;
- view-angle error: the detection's view angle (the yaw fitted to the stereo
  points where it could be, else the best view's angle) against the
  instance's yaw as the camera sees it (shelf yaw plus the azimuth of the
  viewing ray), wrapped to +-180;
- position error: localised surface point against the true surface point at
  the same pixel (rendered depth), for instances 0.6-1.2 m away; also the
  top-view error of the object centre (surface point pushed back by half the
  footprint along the ray) against the true centre;
- recall is also given without the instances that the simulated lamp's
  mirror reflection washes out (over half their visible pixels changed):
  no texture, nothing to recognise until a push turns them;
- obstacle check: blocked against truth (>= 4 % of the instance's silhouette
  covered by something more than the margin nearer);
- with ``--unknown K``, K object types (every n-th of the sorted names, see
  :func:`unknown_types`) are left out of the database but still placed in
  the scenes, as the things on a real shelf the database does not know: a
  detection on one of them is a false positive (``--details`` lists which
  known type it was taken for), recall counts the known types only;
- with ``--distractors K``, K objects of the distractor types no database
  knows (some made to be taken for known ones) join each scene: detections
  on them are false positives;
- with ``--textureless T``, T plain packs join each scene and the contour
  recogniser looks for them (the database's texture-less entries); its
  detections are scored apart, against the texture-less types only, and the
  SURF ones against the textured types only;
- ``--camera-effects``: the scene camera's real-camera effects
  (sim/camera_effects.py); the database stays as it was built.

Part 2, thesis 5.1.1: one object, database of a single view (1 m, 0 deg),
camera moved 0.2-1.6 m away (Table 5.1) and object turned -60..60 deg at
1 m (Table 5.2); inliers and found, printed beside the thesis's numbers.

    .venv/bin/python benchmarks/recognition.py [--scenes 50] [--feature surf|sift] [--model-scale 2]
        [--db object_db.xml] [--unknown 4] [--distractors 2] [--textureless 2] [--camera-effects all]
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from clutter_search.cli.arguments import add_camera_effects_option
from clutter_search.contour_recognition import ContourModel, ContourRecognizer, contour_models
from clutter_search.localization import LocalizationConfig, point_from_pixel
from clutter_search.model_features import ModelFeatureCache, ModelImage, default_cache_dir
from clutter_search.perception_cycle import PerceptionCycle
from clutter_search.recognition import RecognitionConfig, Recognizer
from clutter_search.sim import (
    ALL_TYPES,
    OBJECT_TYPES,
    TEXTURELESS_TYPES,
    Bumblebee2Config,
    ObjectPlacement,
    SceneSpec,
    SimWorld,
    random_scene,
)
from clutter_search.sim.camera_effects import CameraEffects
from clutter_search.sim.models import render_model_views
from clutter_search.sim.objects import texture_path
from clutter_search.stereo import StereoRectifier

ANGLES_DEG = tuple(range(0, 360, 30))

# Thesis Tables 5.1 and 5.2: {distance cm or angle deg: (descriptors, found)}.
THESIS_5_1 = {
    "object one (paper box)": {20: (20, 1), 40: (57, 1), 60: (60, 1), 80: (65, 1), 100: (160, 1), 120: (80, 1),
                               140: (25, 1), 160: (25, 1)},
    "object two (plastic bottle)": {40: (10, 1), 60: (8, 1), 80: (10, 1), 100: (75, 1), 120: (14, 1), 140: (2, 0),
                                    160: (0, 0)},
}
THESIS_5_2 = {
    "object one (paper box)": {-60: (4, 0), -50: (2, 0), -40: (16, 1), -30: (20, 1), -20: (115, 1), 0: (140, 1),
                               20: (130, 1), 30: (60, 1), 40: (14, 1), 50: (2, 0), 60: (0, 0)},
    "object two (plastic bottle)": {-40: (2, 0), -30: (4, 0), -20: (12, 1), 0: (36, 1), 20: (20, 1), 30: (12, 1),
                                    40: (2, 0)},
}
THESIS_OBJECTS = {"object one (paper box)": "tea_box", "object two (plastic bottle)": "water_bottle"}


# --------------------------------------------------------------------------
# Model views (rendered once, cached)
# --------------------------------------------------------------------------


def model_images(type_names, angles_deg=ANGLES_DEG, scale: int = 1) -> list[ModelImage]:
    """Model views of simulated objects at 1 m, rendered at ``scale`` x the camera's resolution, cached."""
    base = Bumblebee2Config()
    cam = base.at_resolution(base.image_size[0] * scale, base.image_size[1] * scale)
    folder = default_cache_dir().parent / "bench-model-views"
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name in type_names:
        key = hashlib.sha256(repr((name, tuple(angles_deg), scale, cam)).encode()
                             + texture_path(OBJECT_TYPES[name]).read_bytes()).hexdigest()[:16]
        path = folder / f"{name}-{key}.npz"
        if path.exists():
            with np.load(path) as z:
                views = [z[f"v{i}"] for i in range(len(angles_deg))]
        else:
            views = render_model_views(name, angles_deg, 1.0, camera_config=cam)
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **{f"v{i}": v for i, v in enumerate(views)})
            tmp.replace(path)
        out.extend(ModelImage(name, float(a), v, source=f"{name}@{a}") for a, v in zip(angles_deg, views))
    return out


# --------------------------------------------------------------------------
# Scoring
# --------------------------------------------------------------------------


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def apparent_yaw_deg(pose_shelf: np.ndarray, cam2shelf: np.ndarray) -> float:
    """Yaw of the object relative to the camera's line of sight to it (what a model view angle means)."""
    yaw = math.degrees(math.atan2(pose_shelf[1, 0], pose_shelf[0, 0]))
    ray = pose_shelf[:3, 3] - cam2shelf[:3, 3]
    azimuth = math.degrees(math.atan2(ray[0], ray[1]))
    return wrap_deg(yaw + azimuth)


@dataclass
class Tally:
    tp: int = 0
    fp: int = 0
    relevant: int = 0
    found_relevant: int = 0
    washed: int = 0
    washed_found: int = 0
    angle_err: list[float] = field(default_factory=list)
    angle_err_by_shape: dict[str, list[float]] = field(default_factory=dict)
    pos_err: list[float] = field(default_factory=list)
    centre_err: list[float] = field(default_factory=list)
    blocked: dict[tuple[bool, bool], int] = field(default_factory=dict)
    times: list[float] = field(default_factory=list)
    fp_notes: list[str] = field(default_factory=list)
    miss_notes: list[str] = field(default_factory=list)
    other_notes: list[str] = field(default_factory=list)
    fp_on_unknown: int = 0
    #: detected type -> how often an instance of an unknown type was taken for it
    taken_for: dict[str, int] = field(default_factory=dict)


def unknown_types(names: list[str], k: int) -> tuple[str, ...]:
    """k of the sorted type names, evenly spread (every len/k-th from the first): left out of the database."""
    names = sorted(names)
    if not 0 <= k < len(names):
        raise ValueError(f"--unknown must be in 0..{len(names) - 1}, got {k}")
    return tuple(names[i * len(names) // k] for i in range(k))


def truly_blocked(world: SimWorld, key: str, seg: np.ndarray, z_true: np.ndarray, margin_m: float) -> bool:
    sil = world.silhouette(key)
    body = world.body_id(key)
    own = seg == body
    if not own.any():
        return False
    z_obj = float(np.median(z_true[own]))
    nearer = sil & ~own & (z_true < z_obj - margin_m)
    return nearer.sum() >= 0.04 * max(1, sil.sum())


def washed_out(world: SimWorld, seg: np.ndarray) -> dict[str, float]:
    """Share of each glossy instance's visible pixels that the lamp's reflection changed (left view)."""
    glossy = [k for k in world.instance_keys() if world.object_type(k).glossy]
    if not glossy:
        return {}
    washed = world.camera.render("left").bgr.astype(np.int16)
    post, world.camera.postprocess = world.camera.postprocess, None
    try:
        plain = world.camera.render("left").bgr.astype(np.int16)
    finally:
        world.camera.postprocess = post
    changed = np.abs(washed - plain).max(axis=2) > 40
    out = {}
    for k in glossy:
        own = seg == world.body_id(k)
        out[k] = float(changed[own].mean()) if own.any() else 0.0
    return out


def score_scene(world: SimWorld, result, tally: Tally, loc_cfg: LocalizationConfig, scene_name: str,
                unknown: frozenset[str] = frozenset()) -> None:
    truths = {t.key: t for t in world.ground_truth()}
    seg = world.segmentation()
    washed = washed_out(world, seg)
    z_true = world.depth_truth()
    K = world.camera.config.K
    cam2shelf = world.cam2shelf
    claimed: set[str] = set()
    locs = {id(loc.detection): loc for loc in result.locations}
    h, w = seg.shape
    for det in result.detections:
        u, v = det.centroid_px
        ui, vi = min(w - 1, max(0, int(round(u)))), min(h - 1, max(0, int(round(v))))
        key = world.key_of_body(int(seg[vi, ui]))
        if key is None or truths[key].name != det.object_name:
            # The centroid may fall in a gap; accept the same-type instance whose bbox holds it.
            key = next((k for k, t in truths.items() if t.name == det.object_name and t.bbox_px is not None
                        and t.bbox_px[0] <= u <= t.bbox_px[2] and t.bbox_px[1] <= v <= t.bbox_px[3]
                        and k not in claimed), None)
        if key is None or key in claimed:
            tally.fp += 1
            under = world.key_of_body(int(seg[vi, ui]))
            note = ""
            if under is not None and truths[under].name in unknown:
                tally.fp_on_unknown += 1
                tally.taken_for[det.object_name] = tally.taken_for.get(det.object_name, 0) + 1
                note = f", unknown {truths[under].name} taken for {det.object_name}"
            tally.fp_notes.append(f"{scene_name}: {det.object_name}#{det.instance} at ({u:.0f},{v:.0f}) "
                                  f"on {under} ({det.inliers} inliers{note})")
            continue
        claimed.add(key)
        tally.tp += 1
        t = truths[key]
        truth_angle = apparent_yaw_deg(t.pose_shelf, cam2shelf)
        tally.angle_err.append(abs(wrap_deg(det.view_angle_deg - truth_angle)))
        tally.angle_err_by_shape.setdefault(ALL_TYPES[t.name].shape, []).append(tally.angle_err[-1])
        if tally.angle_err[-1] > 15:
            tally.other_notes.append(f"{scene_name}: {key} view angle {det.view_angle_deg:.0f}, "
                                     f"truth {truth_angle:.0f} ({det.inliers} inliers)")
        loc = locs.get(id(det))
        if loc is None:
            continue
        zt = float(z_true[vi, ui])
        if world.key_of_body(int(seg[vi, ui])) == key and 0.6 <= zt <= 1.2:
            tally.pos_err.append(float(np.linalg.norm(loc.point_cam - point_from_pixel(K, u, v, zt))))
            if tally.pos_err[-1] > 0.02:
                tally.other_notes.append(f"{scene_name}: {key} position off {tally.pos_err[-1] * 100:.1f} cm "
                                         f"at ({u:.0f},{v:.0f}), z {loc.point_cam[2]:.3f} vs {zt:.3f}")
            ray = loc.point_shelf[:2] - cam2shelf[:2, 3]
            half_depth = 0.5 * ALL_TYPES[t.name].size_m[1]
            centre = loc.point_shelf[:2] + half_depth * ray / np.linalg.norm(ray)
            tally.centre_err.append(float(np.linalg.norm(centre - t.pose_shelf[:2, 3])))
        truth_b = truly_blocked(world, key, seg, z_true, loc_cfg.obstacle_margin_m)
        tally.blocked[(truth_b, loc.blocked)] = tally.blocked.get((truth_b, loc.blocked), 0) + 1
    for key, t in truths.items():
        if t.visible_fraction >= 0.5 and t.name not in unknown:
            tally.relevant += 1
            found = key in claimed
            tally.found_relevant += found
            if washed.get(key, 0.0) > 0.5:
                tally.washed += 1
                tally.washed_found += found
            if not found:
                tally.miss_notes.append(f"{scene_name}: {key} (visible {t.visible_fraction:.2f}, "
                                        f"washed out {washed.get(key, 0.0):.0%})")


def run_scenes(args, recognizer: Recognizer, unknown: frozenset[str] = frozenset(),
               contour: tuple[ContourModel, ...] = ()) -> tuple[Tally, Tally]:
    """(textured tally, texture-less tally) over the scenes. The textured one scores the SURF detections
    against the database's textured types (texture-less and distractor instances count as unknown); the
    texture-less one the contour recogniser's against the texture-less types."""
    tally, plain_tally = Tally(), Tally()
    loc_cfg = LocalizationConfig()
    plain = frozenset(TEXTURELESS_TYPES)
    not_plain = frozenset(ALL_TYPES) - plain
    camera = Bumblebee2Config(effects=CameraEffects.parse(args.camera_effects))
    for i in range(args.scenes):
        seed = args.seed + i
        n = 4 + (i % 5)
        scene = random_scene(seed, n + args.textureless + args.distractors, unknown=args.distractors,
                             textureless=args.textureless)
        with SimWorld(scene, camera_config=camera, noise=True) as world:
            frame = world.camera.capture()
            rect = StereoRectifier(world.camera.calibration, source="sim")
            finder = ContourRecognizer(contour, world.shelf, world.cam2shelf) if contour else None
            with PerceptionCycle(rect, recognizer, world.cam2shelf, localization=loc_cfg, contour=finder) as perceive:
                t0 = time.perf_counter()
                result = perceive(frame)
                tally.times.append(time.perf_counter() - t0)
            score_scene(world, _only(result, "surf"), tally, loc_cfg, scene.name, unknown | plain | _distractors())
            if contour:
                score_scene(world, _only(result, "contour"), plain_tally, loc_cfg, scene.name, not_plain)
        logging.getLogger("bench").info("%s: %d detections, tp %d fp %d", scene.name, len(result.detections),
                                        tally.tp, tally.fp)
    return tally, plain_tally


def _distractors() -> frozenset[str]:
    return frozenset(ALL_TYPES) - frozenset(OBJECT_TYPES) - frozenset(TEXTURELESS_TYPES)


def _only(result, source: str) -> SimpleNamespace:
    """The perception result with only one recogniser's detections and locations."""
    return SimpleNamespace(detections=[d for d in result.detections if d.source == source],
                           locations=[loc for loc in result.locations if loc.detection.source == source])


# --------------------------------------------------------------------------
# Thesis Tables 5.1 / 5.2
# --------------------------------------------------------------------------


def single_object_trial(type_name: str, recognizer: Recognizer, distance_m: float, yaw_deg: float) -> int:
    """Inliers of the best detection of type_name (0 when not found), object alone, camera distance_m away."""
    obj = OBJECT_TYPES[type_name]
    x, y = 0.30, 0.20
    # As the model views: the scene camera's pitch, the object's centre on the optical axis.
    pitch = math.radians(Bumblebee2Config().pitch_deg)
    cam = Bumblebee2Config(rig_xyz_shelf_m=(x + 0.06, y - distance_m * math.cos(pitch),
                                            obj.size_m[2] / 2 + distance_m * math.sin(pitch)))
    scene = SceneSpec("thesis-5.1", (ObjectPlacement(type_name, 0, x, y, yaw_deg),))
    with SimWorld(scene, camera_config=cam, noise=True, settle_steps=0) as world:
        frame = world.camera.capture()
    dets = [d for d in recognizer.detect(frame.left) if d.object_name == type_name]
    return max((d.inliers for d in dets), default=0)


def run_tables(args, cache: ModelFeatureCache) -> None:
    cfg = RecognitionConfig(feature=args.feature)
    for table, title, key in ((THESIS_5_1, "Table 5.1: distance (cm), model at 100 cm", "distance"),
                              (THESIS_5_2, "Table 5.2: rotation (deg) at 100 cm", "rotation")):
        print(f"\n{title}; 'thesis' = descriptors/found in the thesis, 'sim' = inliers/found here")
        for label, thesis in table.items():
            type_name = THESIS_OBJECTS[label]
            rec = Recognizer(model_images([type_name], (0,), args.model_scale), cfg, cache)
            print(f"  {label} -> {type_name}")
            cols, th, sim = [], [], []
            for x, (n_th, f_th) in thesis.items():
                inl = (single_object_trial(type_name, rec, x / 100.0, 0.0) if key == "distance"
                       else single_object_trial(type_name, rec, 1.0, float(x)))
                cols.append(f"{x:>7d}")
                th.append(f"{n_th:>4d}/{'y' if f_th else 'n'}")
                sim.append(f"{inl:>4d}/{'y' if inl else 'n'}")
            print("    " + f"{key:>9s}" + "".join(cols))
            print("    " + f"{'thesis':>9s}" + "".join(f"{s:>7s}" for s in th))
            print("    " + f"{'sim':>9s}" + "".join(f"{s:>7s}" for s in sim))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=1000, help="seed of the first scene")
    parser.add_argument("--feature", default="surf", help="feature extractor (surf, sift, orb)")
    parser.add_argument("--model-scale", type=int, default=2,
                        help="render model views at this multiple of the camera resolution (still at 1 m)")
    parser.add_argument("--db", default=None, help="use this object database (e.g. object_db.xml) instead of "
                        "rendering model views at --model-scale")
    parser.add_argument("--no-tables", action="store_true", help="skip the thesis tables")
    parser.add_argument("--details", action="store_true", help="list every false positive and miss")
    parser.add_argument("--unknown", type=int, default=0, metavar="K",
                        help="leave K object types (every n-th sorted name) out of the database but keep them in "
                        "the scenes; detections on them are false positives, recall is over the known types")
    parser.add_argument("--textureless", type=int, default=0, metavar="T",
                        help="T texture-less packs in each scene (besides its 4-8 textured ones), found by the contour "
                        "recogniser from the database's texture-less entries (--db, else the shipped one); scored "
                        "apart from the textured types")
    parser.add_argument("--distractors", type=int, default=0, metavar="K",
                        help="K distractor objects (types no database knows, some made to look like known ones) in "
                        "each scene; detections on them are false positives")
    add_camera_effects_option(parser)  # the model views stay as the database has them
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")

    cache = ModelFeatureCache(default_cache_dir())
    unknown = frozenset(unknown_types(list(OBJECT_TYPES), args.unknown))
    names = sorted(set(OBJECT_TYPES) - unknown)
    t0 = time.perf_counter()
    if args.db:
        from clutter_search.objectdb import ObjectDB, load_db

        db = load_db(args.db)
        db = ObjectDB(db.path, tuple(o for o in db.objects if o.name not in unknown))
        recognizer = Recognizer.from_db(db, RecognitionConfig(feature=args.feature), cache)
        source = args.db
    else:
        models = model_images(names, ANGLES_DEG, args.model_scale)
        sizes = {n: OBJECT_TYPES[n].size_m for n in names}
        shapes = {n: OBJECT_TYPES[n].shape for n in names}
        recognizer = Recognizer(models, RecognitionConfig(feature=args.feature), cache, sizes, shapes)
        source = f"{len(names)} objects x {len(ANGLES_DEG)} views rendered at 1 m, model scale {args.model_scale}"
    print(f"database: {source}; feature {args.feature}; built in {time.perf_counter() - t0:.1f} s")
    if unknown:
        print(f"unknown (left out of the database, kept in the scenes): {', '.join(sorted(unknown))}")
    if args.scenes:
        contour = ()
        if args.textureless:
            from clutter_search.objectdb import load_db
            from clutter_search.wiring import default_db_path

            contour = contour_models(load_db(args.db or default_db_path()))
        tally, plain_tally = run_scenes(args, recognizer, unknown, contour)
        print(f"{args.scenes} random scenes" + (f", {args.distractors} distractors" if args.distractors else "")
              + (f", {args.textureless} texture-less" if args.textureless else "") + " each")
        print_tally("textured objects (SURF)", tally, args.details, bool(unknown or args.distractors),
                    goals=("99%", "95%"))
        if contour:
            print_tally("texture-less objects (contour)", plain_tally, args.details, True, goals=("98%", "85%"))
    if not args.no_tables:
        run_tables(args, cache)
    return 0


def print_tally(title: str, tally: Tally, details: bool, unknown: bool, goals: tuple[str, str]) -> None:
    """The figures of one tally: precision and recall against their goals, errors, obstacle check, times."""
    det = tally.tp + tally.fp
    precision = tally.tp / det if det else 1.0
    recall = tally.found_relevant / tally.relevant if tally.relevant else 1.0
    ae = np.array(tally.angle_err or [np.nan])
    pe = np.array(tally.pos_err or [np.nan])
    ce = np.array(tally.centre_err or [np.nan])
    print(f"{title}: {tally.relevant} instances with visible fraction >= 0.5, {det} detections")
    print(f"  precision            {precision:7.2%}  (goal >= {goals[0]})   tp {tally.tp}, fp {tally.fp}")
    if unknown:
        taken = ", ".join(f"{n} {c}" for n, c in sorted(tally.taken_for.items(), key=lambda x: -x[1]))
        print(f"    on unknown objects fp {tally.fp_on_unknown}" + (f"; taken for: {taken}" if taken else ""))
    print(f"  recall (vis >= 0.5)  {recall:7.2%}  (goal >= {goals[1]})   {tally.found_relevant}/{tally.relevant}"
          + ("  (known types only)" if unknown else ""))
    readable = tally.relevant - tally.washed
    print(f"    without glossy washout {(tally.found_relevant - tally.washed_found) / max(1, readable):7.2%}  "
          f"{tally.found_relevant - tally.washed_found}/{readable}; washed-out (>50% of pixels) found "
          f"{tally.washed_found}/{tally.washed} (the push exists for these)")
    print(f"  view-angle error     median {np.median(ae):5.1f} deg, p95 {np.percentile(ae, 95):5.1f}, "
          f"max {ae.max():5.1f}; within 15 deg: {np.mean(ae <= 15):.1%}  (goal <= 15 deg)")
    for shape, errs in sorted(tally.angle_err_by_shape.items()):
        e = np.array(errs)
        print(f"    {shape:18s} median {np.median(e):5.1f} deg, p95 {np.percentile(e, 95):5.1f}, "
              f"max {e.max():5.1f}; within 15 deg: {np.mean(e <= 15):.1%}  (n={len(e)})")
    print(f"  position error       median {np.median(pe) * 100:5.2f} cm, p95 {np.percentile(pe, 95) * 100:5.2f}, "
          f"max {pe.max() * 100:5.2f}; within 2 cm: {np.mean(pe <= 0.02):.1%}  (n={len(tally.pos_err)}, "
          "surface point, 0.6-1.2 m; goal <= 2 cm)")
    print(f"  centre error (x-y)   median {np.median(ce) * 100:5.2f} cm, p95 {np.percentile(ce, 95) * 100:5.2f}, "
          f"within 2 cm: {np.mean(ce <= 0.02):.1%}")
    b = tally.blocked
    print(f"  obstacle check       truth blocked: {b.get((True, True), 0)} flagged / "
          f"{b.get((True, True), 0) + b.get((True, False), 0)}; truth free: {b.get((False, True), 0)} "
          f"falsely flagged / {b.get((False, True), 0) + b.get((False, False), 0)}")
    if tally.times:
        print(f"  perception cycle     median {np.median(tally.times):.2f} s")
    if details:
        for note in tally.fp_notes:
            print("  FP  ", note)
        for note in tally.miss_notes:
            print("  MISS", note)
        for note in tally.other_notes:
            print("  OFF ", note)

if __name__ == "__main__":
    sys.exit(main())
