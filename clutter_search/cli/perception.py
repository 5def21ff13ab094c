"""``clutter-search disparity`` and ``clutter-search detect``: perception on a stereo pair of image files."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from clutter_search.calibration import transform_from_file
from clutter_search.interfaces import CalibrationError, StereoFrame

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "disparity", help="disparity of a stereo pair (float32 pixels, NaN invalid) to a .npy file",
        description="Compute the disparity of the left image of a stereo pair (SGBM + WLS, see benchmarks/stereo.py).",
    )
    p.add_argument("left", type=Path, help="left image file")
    p.add_argument("right", type=Path, help="right image file")
    p.add_argument("--calib", type=Path, help="stereo calibration YAML; the pair is rectified first")
    p.add_argument("--num-disparities", type=int, help="disparity search range, a multiple of 16 "
                   "(default: from --z-min/--z-max with --calib, else 64)")
    p.add_argument("--min-disparity", type=int, default=None, help="smallest disparity searched (default 0)")
    p.add_argument("--z-min", type=float, default=0.4, help="nearest depth of interest with --calib, metres")
    p.add_argument("--z-max", type=float, default=3.0, help="farthest depth of interest with --calib, metres")
    p.add_argument("--downscale", type=int, default=1, help="match at 1/N resolution (faster)")
    p.add_argument("--no-wls", action="store_true", help="plain SGBM, without the WLS filter")
    p.add_argument("-o", "--output", type=Path, required=True, help="output .npy file")
    p.set_defaults(func=_cmd_disparity)

    p = subparsers.add_parser(
        "detect", help="recognise and localise known objects in a stereo pair",
        description="Detect the object database's objects in a stereo pair: object, instance, view angle, "
                    "position in the shelf frame, blocked, inliers.",
    )
    p.add_argument("--left", type=Path, required=True, help="left image file")
    p.add_argument("--right", type=Path, required=True, help="right image file")
    p.add_argument("--calib", type=Path, required=True, help="stereo calibration YAML")
    p.add_argument("--db", type=Path, default=None, help="object database (default: the checkout's object_db.xml)")
    p.add_argument("--cam2shelf", type=Path, default=None,
                   help="4x4 cam->shelf transform (.npy, or a text file of 16 numbers); "
                        "default: a 'cam2shelf' node of the calibration file, else identity")
    p.add_argument("--feature", default="surf", help="feature extractor (surf, sift, orb; default surf)")
    p.add_argument("--grouping", choices=("ransac", "boxes"), default="ransac",
                   help="instance separation: repeated RANSAC (default) or the thesis's 40x40 px boxes")
    p.add_argument("--margin", type=float, default=None, help="obstacle margin, metres (default 0.04)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--show", type=Path, default=None, help="write the left image with the detections drawn")
    p.set_defaults(func=_cmd_detect)


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{path}: not a readable image")
    return img


def _read_pair(left: Path, right: Path) -> StereoFrame:
    frame = StereoFrame(_read_image(left), _read_image(right), 0.0)
    if frame.left.shape != frame.right.shape:
        h, w = frame.left.shape[:2]
        hr, wr = frame.right.shape[:2]
        raise CalibrationError(f"left image {left} is {w}x{h} but right image {right} is {wr}x{hr}")
    return frame


def _rectifier(calib_path: Path):
    from clutter_search.calibration import calibration_from_yaml
    from clutter_search.stereo import StereoRectifier

    return StereoRectifier(calibration_from_yaml(calib_path), source=str(calib_path))


def _check_sizes(rect, frame: StereoFrame, left: Path) -> None:
    try:
        rect.check_frame(frame)
    except CalibrationError as exc:
        raise CalibrationError(f"{left}: {exc}") from None


def _cmd_disparity(args: argparse.Namespace) -> int:
    from clutter_search.stereo import StereoConfig, compute_disparity

    try:
        frame = _read_pair(args.left, args.right)
        overrides = {"downscale": args.downscale, "wls": not args.no_wls}
        if args.calib is not None:
            rect = _rectifier(args.calib)
            _check_sizes(rect, frame, args.left)
            frame = rect.rectify(frame)
            config = rect.config_for_depth_range(args.z_min, args.z_max, **overrides)
        else:
            config = StereoConfig(**overrides)
        if args.num_disparities is not None:
            config = replace(config, num_disparities=args.num_disparities)
        if args.min_disparity is not None:
            config = replace(config, min_disparity=args.min_disparity)
        disp = compute_disparity(frame.left, frame.right, config)
    except (CalibrationError, FileNotFoundError, ValueError) as exc:
        return _fail(str(exc))
    np.save(args.output, disp.astype(np.float32))
    valid = np.isfinite(disp)
    rng = f", {np.nanmin(disp):.1f}..{np.nanmax(disp):.1f} px" if valid.any() else ""
    print(f"{args.output}: {disp.shape[1]}x{disp.shape[0]} disparity, "
          f"{valid.mean():.1%} valid{rng} (search {config.min_disparity}+{config.num_disparities})")
    return 0


def _read_cam2shelf(path: Path | None, calib_path: Path) -> np.ndarray:
    if path is not None:
        return transform_from_file(path, "cam2shelf")
    fs = cv2.FileStorage(str(calib_path), cv2.FILE_STORAGE_READ)
    try:
        node = fs.getNode("cam2shelf")
        m = None if node.empty() else node.mat()
    finally:
        fs.release()
    if m is not None and m.shape == (4, 4):
        return np.asarray(m, dtype=np.float64)
    logger.warning("no cam2shelf given: shelf-frame positions are camera-frame positions")
    return np.eye(4)


def _cmd_detect(args: argparse.Namespace) -> int:
    from clutter_search.localization import LocalizationConfig
    from clutter_search.perception_cycle import PerceptionCycle
    from clutter_search.objectdb import ObjectDBError, default_db_path, load_db
    from clutter_search.drawing import draw_detections
    from clutter_search.model_features import RecognitionError
    from clutter_search.recognition import RecognitionConfig, Recognizer

    db_path = args.db or default_db_path()
    try:
        frame = _read_pair(args.left, args.right)
        rect = _rectifier(args.calib)
        _check_sizes(rect, frame, args.left)
        cam2shelf = _read_cam2shelf(args.cam2shelf, args.calib)
        db = load_db(db_path)
        if not db.objects:
            raise RecognitionError(f"{db_path}: the object database holds no objects")
        recognizer = Recognizer.from_db(db, RecognitionConfig(feature=args.feature, grouping=args.grouping))
        loc_cfg = LocalizationConfig() if args.margin is None else LocalizationConfig(obstacle_margin_m=args.margin)
        with PerceptionCycle(rect, recognizer, cam2shelf, localization=loc_cfg) as perceive:
            result = perceive(frame)
    except RecognitionError as exc:
        return _fail(f"{db_path}: {exc}" if str(db_path) not in str(exc) else str(exc))
    except (CalibrationError, ObjectDBError, FileNotFoundError, ValueError) as exc:
        return _fail(str(exc))

    by_det = {id(loc.detection): loc for loc in result.locations}
    rows = []
    for det in result.detections:
        loc = by_det.get(id(det))
        rows.append({
            "key": f"{det.object_name}#{det.instance}",
            "object": det.object_name,
            "instance": det.instance,
            "view_angle_deg": det.view_angle_deg,
            "inliers": det.inliers,
            "centroid_px": [round(det.centroid_px[0], 1), round(det.centroid_px[1], 1)],
            "position_shelf_m": None if loc is None else [round(float(v), 4) for v in loc.point_shelf],
            "position_cam_m": None if loc is None else [round(float(v), 4) for v in loc.point_cam],
            "blocked": None if loc is None else loc.blocked,
            "blocked_gap_m": None if loc is None else round(loc.blocked_gap_m, 4),
        })
    if args.json:
        print(json.dumps({"detections": rows, "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()}},
                         indent=2))
    else:
        print(f"{'object':18s} {'inst':>4s} {'view':>6s} {'x_m':>7s} {'y_m':>7s} {'z_m':>7s} {'blocked':>8s} "
              f"{'inliers':>7s}")
        for r in rows:
            pos = r["position_shelf_m"]
            xyz = " ".join(f"{v:7.3f}" for v in pos) if pos else f"{'-':>7s} {'-':>7s} {'-':>7s}"
            blocked = "-" if r["blocked"] is None else (f"{r['blocked_gap_m']:.3f}m" if r["blocked"] else "no")
            print(f"{r['object']:18s} {r['instance']:4d} {r['view_angle_deg']:6.0f} {xyz} {blocked:>8s} "
                  f"{r['inliers']:7d}")
        print(f"{len(rows)} detections in {result.timings_s['total_s']:.2f} s")
    if args.show is not None:
        cv2.imwrite(str(args.show), draw_detections(result.image, [by_det.get(id(d), d) for d in result.detections]))
    return 0
