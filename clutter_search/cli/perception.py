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
from clutter_search.features import FEATURES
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
        "detect", help="recognise known objects in one photo (--image), or recognise and localise them in a pair",
        description="Detect the object database's objects. With --left/--right/--calib (a stereo pair): object, "
                    "instance, view angle, position and footprint centre in the shelf frame, blocked, inliers. "
                    "With --image (any ordinary photo, no stereo): object, instance, view angle, inliers and the "
                    "matched view's quad in the image; no positions. The first check after `db add`: does my "
                    "model view find the object in this picture?",
    )
    p.add_argument("--image", type=Path, default=None, help="one photo: recognition only, no positions")
    p.add_argument("--left", type=Path, default=None, help="left image file of a stereo pair")
    p.add_argument("--right", type=Path, default=None, help="right image file of a stereo pair")
    p.add_argument("--calib", type=Path, default=None, help="stereo calibration YAML (with --left/--right)")
    p.add_argument("--db", type=Path, default=None, help="object database (default: the shipped object_db.xml)")
    p.add_argument("--cam2shelf", type=Path, default=None,
                   help="4x4 cam->shelf transform (.npy, or a text file of 16 numbers); "
                        "default: a 'cam2shelf' node of the calibration file, else identity")
    p.add_argument("--feature", default="surf", help=f"feature extractor: {', '.join(FEATURES)} (default surf)")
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

    if args.output.suffix != ".npy":
        return _fail(f"-o {args.output}: expected a .npy file name (the disparity is float32 with NaN, not an image)")
    if not args.output.parent.is_dir():
        return _fail(f"-o {args.output}: no such directory {args.output.parent}")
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
    from clutter_search.atomic_io import atomic_path

    with atomic_path(args.output) as tmp, open(tmp, "wb") as fh:
        np.save(fh, disp.astype(np.float32))
    valid = np.isfinite(disp)
    rng = f", {np.nanmin(disp):.1f}..{np.nanmax(disp):.1f} px" if valid.any() else ""
    print(f"{args.output}: {disp.shape[1]}x{disp.shape[0]} disparity, "
          f"{valid.mean():.1%} valid{rng} (search {config.min_disparity}+{config.num_disparities})")
    return 0


def _read_cam2shelf(path: Path | None, calib_path: Path) -> np.ndarray | None:
    """cam2shelf from --cam2shelf, else the calibration file's ``cam2shelf`` node, else None (not known)."""
    if path is not None:
        return transform_from_file(path, "cam2shelf")
    fs = cv2.FileStorage(str(calib_path), cv2.FILE_STORAGE_READ)
    try:
        node = fs.getNode("cam2shelf")
        m = None if node.empty() else node.mat()
    finally:
        fs.release()
    if m is not None and m.shape == (4, 4):
        from clutter_search.calibration import check_rigid

        return check_rigid(np.asarray(m, dtype=np.float64), f"{calib_path}: cam2shelf")
    return None


def _check_output_image(path: Path | None) -> None:
    """Refuse an image path that cannot be written before any work is done."""
    if path is None:
        return
    if not path.parent.is_dir():
        raise FileNotFoundError(f"--show {path}: no such directory {path.parent}")
    if not cv2.haveImageWriter(str(path)):
        raise ValueError(f"--show {path}: expected an image file name OpenCV can write (.png, .jpg, ...)")


def _write_image(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"--show {path}: could not write the image")
    print(f"wrote {path}", file=sys.stderr)


def _cmd_detect(args: argparse.Namespace) -> int:
    from clutter_search.model_features import RecognitionError
    from clutter_search.objectdb import ObjectDBError, default_db_path, load_db
    from clutter_search.recognition import RecognitionConfig, Recognizer

    given = [v is not None for v in (args.left, args.right, args.calib)]
    if (args.image is not None and any(given)) or (args.image is None and not all(given)):
        return _fail("detect needs either --image PHOTO, or --left, --right and --calib (a stereo pair)")
    db_path = args.db or default_db_path()
    try:
        _check_output_image(args.show)
        if args.image is not None:
            image = _read_image(args.image)
        else:
            frame = _read_pair(args.left, args.right)
            rect = _rectifier(args.calib)
            _check_sizes(rect, frame, args.left)
            cam2shelf = _read_cam2shelf(args.cam2shelf, args.calib)
        db = load_db(db_path)
        if not db.objects:
            raise RecognitionError(f"{db_path}: the object database holds no objects")
        recognizer = Recognizer.from_db(db, RecognitionConfig(feature=args.feature, grouping=args.grouping))
        if args.image is not None:
            return _detect_photo(args, image, recognizer)
        return _detect_pair(args, frame, rect, cam2shelf, recognizer, db)
    except RecognitionError as exc:
        return _fail(f"{db_path}: {exc}" if str(db_path) not in str(exc) else str(exc))
    except (CalibrationError, ObjectDBError, FileNotFoundError, ValueError, RuntimeError, OSError) as exc:
        return _fail(str(exc))


def _detect_photo(args: argparse.Namespace, image: np.ndarray, recognizer) -> int:
    """Recognition on one photo: what was found where in the image, no positions."""
    from clutter_search.drawing import draw_detections

    detections = recognizer.detect(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    rows = [{"key": f"{d.object_name}#{d.instance}", "object": d.object_name, "instance": d.instance,
             "view_angle_deg": round(float(d.view_angle_deg), 1), "inliers": d.inliers,
             "centroid_px": [round(d.centroid_px[0], 1), round(d.centroid_px[1], 1)],
             "quad_px": np.round(np.asarray(d.quad_px, dtype=float), 1).tolist()} for d in detections]
    if args.json:
        print(json.dumps({"image": str(args.image), "detections": rows}, indent=2))
    else:
        print(f"{'object':18s} {'inst':>4s} {'view':>6s} {'inliers':>7s}  centre (px)")
        for r in rows:
            u, v = r["centroid_px"]
            print(f"{r['object']:18s} {r['instance']:4d} {r['view_angle_deg']:6.0f} {r['inliers']:7d}  "
                  f"({u:.0f}, {v:.0f})")
        print(f"{len(rows)} detection(s) in {args.image} (one image: no positions; a stereo pair gives them)")
    if args.show is not None:
        _write_image(args.show, draw_detections(image, detections))
    return 0


def _detect_pair(args: argparse.Namespace, frame: StereoFrame, rect, cam2shelf: np.ndarray | None, recognizer,
                 db) -> int:
    """Recognition and localisation on a stereo pair; positions in the shelf frame when cam2shelf is known."""
    from clutter_search.drawing import draw_detections
    from clutter_search.gridmap_occlusion import footprint_centre
    from clutter_search.localization import LocalizationConfig
    from clutter_search.perception_cycle import PerceptionCycle
    from clutter_search.search_state import shelf_yaw_rad

    if cam2shelf is None:
        logger.warning("no cam2shelf (--cam2shelf, or a cam2shelf node in %s): positions are given in the "
                       "rectified left camera frame only", args.calib)
    loc_cfg = LocalizationConfig() if args.margin is None else LocalizationConfig(obstacle_margin_m=args.margin)
    with PerceptionCycle(rect, recognizer, np.eye(4) if cam2shelf is None else cam2shelf,
                         localization=loc_cfg) as perceive:
        result = perceive(frame)
    sizes = {e.name: e.size_m for e in db}
    camera_xy = None if cam2shelf is None else cam2shelf[:2, 3]
    by_det = {id(loc.detection): loc for loc in result.locations}
    rows = []
    for det in result.detections:
        loc = by_det.get(id(det))
        in_shelf = loc is not None and cam2shelf is not None
        size = sizes.get(det.object_name)
        yaw = shelf_yaw_rad(loc, camera_xy) if in_shelf else None
        rows.append({
            "key": f"{det.object_name}#{det.instance}",
            "object": det.object_name,
            "instance": det.instance,
            "view_angle_deg": det.view_angle_deg,
            "inliers": det.inliers,
            "centroid_px": [round(det.centroid_px[0], 1), round(det.centroid_px[1], 1)],
            "position_shelf_m": [round(float(v), 4) for v in loc.point_shelf] if in_shelf else None,
            "centre_shelf_m": ([round(float(v), 4) for v in footprint_centre(loc.point_shelf, size, yaw)]
                               if in_shelf and size is not None else None),
            # in (-180, 180]
            "yaw_shelf_deg": round(180.0 - float(np.degrees(np.pi - yaw)) % 360.0, 1) if yaw is not None else None,
            "position_cam_m": None if loc is None else [round(float(v), 4) for v in loc.point_cam],
            "blocked": None if loc is None else loc.blocked,
            "blocked_gap_m": None if loc is None else round(loc.blocked_gap_m, 4),
        })
    frames = {"position_shelf_m": "shelf: the visible surface point at the matched keypoints' centroid",
              "centre_shelf_m": "shelf: x, y of the object's footprint centre (database size, fitted yaw)",
              "yaw_shelf_deg": "shelf: about z, 0 = front facing the open front (-y)",
              "position_cam_m": "rectified left camera (x right, y down, z forward)"}
    if cam2shelf is None:
        frames = {"position_cam_m": frames["position_cam_m"],
                  "note": "no cam2shelf known: shelf-frame fields are null (give --cam2shelf)"}
    if args.json:
        print(json.dumps({"frames": frames, "detections": rows,
                          "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()}}, indent=2))
    else:
        frame_name = "shelf" if cam2shelf is not None else "camera"
        print(f"{'object':18s} {'inst':>4s} {'view':>6s} {'x_m':>7s} {'y_m':>7s} {'z_m':>7s} {'yaw':>6s} "
              f"{'blocked':>8s} {'inliers':>7s}   ({frame_name} frame)")
        for r in rows:
            pos = r["position_shelf_m"] if cam2shelf is not None else r["position_cam_m"]
            xyz = " ".join(f"{v:7.3f}" for v in pos) if pos else f"{'-':>7s} {'-':>7s} {'-':>7s}"
            yaw = f"{r['yaw_shelf_deg']:6.0f}" if r["yaw_shelf_deg"] is not None else f"{'-':>6s}"
            blocked = "-" if r["blocked"] is None else (f"{r['blocked_gap_m']:.3f}m" if r["blocked"] else "no")
            print(f"{r['object']:18s} {r['instance']:4d} {r['view_angle_deg']:6.0f} {xyz} {yaw} {blocked:>8s} "
                  f"{r['inliers']:7d}")
        print(f"{len(rows)} detections in {result.timings_s['total_s']:.2f} s")
    if args.show is not None:
        _write_image(args.show, draw_detections(result.image, [by_det.get(id(d), d) for d in result.detections]))
    return 0
