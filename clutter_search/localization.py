"""Where a detection lies in 3D, and whether something stands in front of it (thesis 3.2, 4.0.7, 5.3).

The thesis measured depth at the middle of the matched descriptors (where
the object surely is) and declared an obstacle when the depth over the
object's whole surface came out nearer than that by more than 5 grey levels
(about 4 cm on its 0-254 scale). Here the depth at the descriptor centroid
is a robust median over nearby valid pixels, x and y follow from the
pinhole model, and the obstacle check compares metric depths over the
object's projected quad with a configurable margin.

The yaw: the best model view's angle is only good to half the view spacing
(+-15 deg with views every 30 deg), and the inlier counts of neighbouring
views hardly tell more. Where the object's shape and size are known, each
matched keypoint is a known point of the object's outline (object frame,
from the model view) and, through the stereo depth at its pixel, a measured
point on the shelf floor plane; a 2D rigid fit of the one to the other gives
the yaw (:func:`yaw_from_surface`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from clutter_search.interfaces import DepthImage, Detection, ObjectLocation, StereoFrame

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LocalizationConfig:
    """Parameters of localisation and the obstacle check."""

    #: Half-size of the square window around the centroid whose valid depths give z, px
    #: (see :func:`object_depth` when too few are valid).
    centroid_radius_px: int = 6
    #: Valid pixels needed in that window.
    min_valid_px: int = 12
    #: A surface nearer than the object's centroid depth by more than this counts as in front, metres.
    obstacle_margin_m: float = 0.04
    #: Share of the quad's valid pixels that must be in front for the object to be blocked.
    obstacle_fraction: float = 0.04
    #: Pixels in front needed for blocked, whatever the share.
    obstacle_min_px: int = 40
    #: The quad is first shrunk towards its centre by this fraction, since stereo depth bleeds across edges.
    quad_shrink: float = 0.15
    #: Detections whose quad is more than this many times taller or shorter than the object's known height
    #: are dropped.
    size_ratio_max: float = 2.0
    #: Where the model view's metric extent is known (``model_geometry.ModelGeometry.view_extent_m``), the
    #: quad's pixel size gives the depth of the object's centre; the surface depth must lie between that
    #: less the footprint's radius and that, each widened by this fraction (stereo and the model views'
    #: parallel-projection approximation), or the detection is dropped: another object of a similar look
    #: but another size, taken for it.
    scale_depth_tolerance: float = 0.06
    #: Only detections with fewer inliers get that scale check: more matches are evidence enough, and the
    #: scale of a model view up to 15 deg off the object's turn, fitted to matches that may lie on one
    #: face, can be off by more than the tolerance (see docs/decisions.md).
    scale_check_max_inliers: int = 10
    #: Matched keypoints with a valid depth that give the object's depth when its centroid has none
    #: (:func:`object_depth`).
    min_keypoint_depths: int = 3
    #: Matches with a valid depth that fit within ``yaw_residual_m`` needed for the yaw fit
    #: (:func:`yaw_from_surface`).
    yaw_min_points: int = 5
    #: A matched keypoint's depth is the median valid depth within this many px of it (:func:`keypoint_depths`).
    yaw_depth_radius_px: int = 2
    #: Largest distance of a match from the fitted rigid turn and shift that still fits, metres.
    yaw_residual_m: float = 0.006
    #: Half-side of the patches with which keypoint depths are matched again at full resolution, px
    #: (patches of (2 polish_half_px + 1)^2 px, :func:`keypoint_depths`).
    polish_half_px: int = 5
    #: That match searches this many px either side of the keypoint's disparity.
    polish_search_px: int = 3
    #: A polish that moves a keypoint's depth by more than this, metres, is not taken.
    polish_max_m: float = 0.004


def depth_near(depth: DepthImage, u: float, v: float, config: LocalizationConfig,
               grows: tuple[int, ...] = (1, 2, 4)) -> float | None:
    """Median valid depth (metres) in a window around pixel (u, v), or None when there is none.

    The window is centroid_radius_px times each of grows in turn, until one
    holds min_valid_px valid pixels.
    """
    h, w = depth.z_m.shape
    ui, vi = int(round(u)), int(round(v))
    for grow in grows:
        r = config.centroid_radius_px * grow
        u0, u1 = max(0, ui - r), min(w, ui + r + 1)
        v0, v1 = max(0, vi - r), min(h, vi + r + 1)
        if u0 >= u1 or v0 >= v1:
            return None
        window = depth.z_m[v0:v1, u0:u1][depth.valid[v0:v1, u0:u1]]
        if window.size >= config.min_valid_px:
            return float(np.median(window))
    return None


def object_depth(detection: Detection, depth: DepthImage, config: LocalizationConfig,
                 keypoints_px: np.ndarray | None = None) -> float | None:
    """Depth (metres) of the detection's surface at its centroid, or None when there is none.

    The median valid depth around the centroid; where that window holds too
    few, the median of the valid depths at the detection's matched keypoints
    (keypoints_px: Nx2 float64 px) or, without them, of a window widened up
    to 4x. The keypoints lie on the object, a wider window need not: stereo
    leaves a band without depth along the left edge of a nearer object (the
    right camera cannot see behind it), and there a wider window reads the
    nearer object's depth (a carton 20 cm behind a box, localised on the box).
    """
    u, v = detection.centroid_px
    if keypoints_px is None:
        return depth_near(depth, u, v, config)
    z = depth_near(depth, u, v, config, grows=(1,))
    if z is not None:
        return z
    z_kp = _depths_at(depth, keypoints_px, config.yaw_depth_radius_px)
    z_kp = z_kp[np.isfinite(z_kp)]
    return float(np.median(z_kp)) if len(z_kp) >= config.min_keypoint_depths else None


def point_from_pixel(K: np.ndarray, u: float, v: float, z_m: float) -> np.ndarray:
    """Pinhole back-projection: (3,) float64 point in the cam frame, metres."""
    return np.array([(u - K[0, 2]) * z_m / K[0, 0], (v - K[1, 2]) * z_m / K[1, 1], z_m], dtype=np.float64)


def _quad_mask(quad_px: np.ndarray, shape: tuple[int, int], shrink: float) -> np.ndarray:
    centre = quad_px.mean(axis=0)
    q = centre + (quad_px - centre) * (1.0 - shrink)
    mask = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(mask, np.rint(q).astype(np.int32), 1)
    return mask.astype(bool)


def obstacle_gap(detection: Detection, depth: DepthImage, z_object_m: float,
                 config: LocalizationConfig) -> tuple[bool, float]:
    """(blocked, gap in metres) of the surface over the detection's quad against z_object_m.

    gap: how much nearer than z_object_m the nearest thing in front is (the
    5th percentile of the depths in front); 0 when nothing is in front.
    """
    inside = _quad_mask(detection.quad_px, depth.z_m.shape, config.quad_shrink) & depth.valid
    z = depth.z_m[inside]
    if z.size == 0:
        return False, 0.0
    front = z[z < z_object_m - config.obstacle_margin_m]
    if front.size < max(config.obstacle_min_px, config.obstacle_fraction * z.size):
        return False, 0.0
    return True, float(z_object_m - np.percentile(front, 5))


def localise(
    detection: Detection,
    depth: DepthImage,
    cam2shelf: np.ndarray,
    config: LocalizationConfig | None = None,
    keypoints_px: np.ndarray | None = None,
) -> ObjectLocation | None:
    """3D location of a detection and the obstacle check; None when no depth is near its centroid.

    depth: DepthImage registered to the rectified left image the detection
    came from. cam2shelf: 4x4 float64 transform. keypoints_px: Nx2 float64
    px of its matched keypoints, if known (see :func:`object_depth`). The
    location is the object's surface point at the descriptor centroid.
    """
    config = config or LocalizationConfig()
    u, v = detection.centroid_px
    z = object_depth(detection, depth, config, keypoints_px)
    if z is None:
        logger.info("no valid depth near %s#%d at (%.0f, %.0f); not localised",
                    detection.object_name, detection.instance, u, v)
        return None
    point_cam = point_from_pixel(depth.K, u, v, z)
    point_shelf = (np.asarray(cam2shelf, dtype=np.float64) @ np.append(point_cam, 1.0))[:3]
    blocked, gap = obstacle_gap(detection, depth, z, config)
    return ObjectLocation(detection=detection, point_cam=point_cam, point_shelf=point_shelf,
                          blocked=blocked, blocked_gap_m=gap)


def yaw_from_surface(
    surface_obj_m: np.ndarray,
    scene_px: np.ndarray,
    depth: DepthImage,
    cam2shelf: np.ndarray,
    config: LocalizationConfig | None = None,
    z_m: np.ndarray | None = None,
) -> float | None:
    """Object yaw relative to the line of sight (degrees in [0, 360), as a model view angle), or None.

    surface_obj_m: Nx2 float64 object-frame x-y (metres) of matched surface
    points (model_geometry.ModelGeometry.surface_points_obj); scene_px: Nx2 float64 their
    pixels in the image depth is registered to; cam2shelf: 4x4 float64;
    z_m: N float64 their depths (metres, NaN unknown), by default
    :func:`keypoint_depths` without polish. The points, back-projected with
    these depths and taken to the shelf's x-y plane, are fitted by a
    rotation and shift of surface_obj_m (two-point hypotheses, then least
    squares over the points within yaw_residual_m, twice): the rotation is
    the shelf yaw; plus the bearing of the camera ray to the fitted centre
    it is the view angle (as in the benchmark's truth;
    search_state.shelf_yaw_rad undoes it). None with fewer than
    yaw_min_points such points.
    """
    config = config or LocalizationConfig()
    z = keypoint_depths(depth, scene_px, config) if z_m is None else np.asarray(z_m, dtype=np.float64)
    ok = np.isfinite(z)
    if ok.sum() < config.yaw_min_points:
        return None
    K = depth.K
    u, v = scene_px[ok, 0], scene_px[ok, 1]
    point_cam = np.column_stack([(u - K[0, 2]) * z[ok] / K[0, 0], (v - K[1, 2]) * z[ok] / K[1, 1], z[ok]])
    cam2shelf = np.asarray(cam2shelf, dtype=np.float64)
    measured = (point_cam @ cam2shelf[:3, :3].T + cam2shelf[:3, 3])[:, :2]
    model = np.asarray(surface_obj_m, dtype=np.float64)[ok]
    yaw, shift = _rigid_2d_ransac(model, measured, config.yaw_residual_m)
    for _ in range(2):
        keep = _rigid_residuals(model, measured, yaw, shift) <= config.yaw_residual_m
        if keep.sum() < config.yaw_min_points:
            return None
        yaw, shift = _rigid_2d(model[keep], measured[keep])
    ray = shift - cam2shelf[:2, 3]
    bearing = np.arctan2(ray[0], ray[1])  # from +y towards +x
    return float(np.degrees(yaw + bearing) % 360.0)


def _rigid_2d_ransac(model: np.ndarray, measured: np.ndarray, inlier_m: float,
                     pairs: int = 300) -> tuple[float, np.ndarray]:
    """(rotation rad, shift (2,)) of the two-point rigid fit that most Nx2 pairs follow within inlier_m.

    Hypotheses from every pair of points (at most ``pairs`` of them, drawn
    with a fixed seed, so the same matches give the same yaw) at least
    2 inlier_m apart on the object; ties go to the smaller residual sum.
    """
    n = len(model)
    i, j = np.triu_indices(n, 1)
    if len(i) > pairs:
        pick = np.random.default_rng(0).choice(len(i), pairs, replace=False)
        i, j = i[pick], j[pick]
    dm, dq = model[j] - model[i], measured[j] - measured[i]
    apart = np.linalg.norm(dm, axis=1) >= 2 * inlier_m
    if not apart.any():
        return _rigid_2d(model, measured)
    i, j, dm, dq = i[apart], j[apart], dm[apart], dq[apart]
    yaws = np.arctan2(dq[:, 1], dq[:, 0]) - np.arctan2(dm[:, 1], dm[:, 0])
    c, s = np.cos(yaws), np.sin(yaws)
    turned_i = np.column_stack([c * model[i, 0] - s * model[i, 1], s * model[i, 0] + c * model[i, 1]])
    shifts = measured[i] - turned_i
    # M hypotheses x N points
    px = c[:, None] * model[None, :, 0] - s[:, None] * model[None, :, 1] + shifts[:, :1]
    py = s[:, None] * model[None, :, 0] + c[:, None] * model[None, :, 1] + shifts[:, 1:]
    residual = np.hypot(px - measured[None, :, 0], py - measured[None, :, 1])
    inliers = residual <= inlier_m
    score = inliers.sum(axis=1) - np.where(inliers, residual, 0.0).sum(axis=1) / (inlier_m * n + 1e-12)
    best = int(np.argmax(score))
    return float(yaws[best]), shifts[best]


def _rigid_residuals(model: np.ndarray, measured: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    """N: distance of each turned and shifted Nx2 model point from its measured point."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.linalg.norm(model @ np.array([[c, s], [-s, c]]) + shift - measured, axis=1)


def _rigid_2d(model: np.ndarray, measured: np.ndarray) -> tuple[float, np.ndarray]:
    """(rotation rad, shift (2,)) minimising |R model + shift - measured|^2 over Nx2 point pairs."""
    a, b = model - model.mean(axis=0), measured - measured.mean(axis=0)
    yaw = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b)))
    c, s = np.cos(yaw), np.sin(yaw)
    return yaw, measured.mean(axis=0) - model.mean(axis=0) @ np.array([[c, s], [-s, c]])


def keypoint_depths(depth: DepthImage, px: np.ndarray, config: LocalizationConfig | None = None,
                    rectified: StereoFrame | None = None, baseline_m: float = 0.0) -> np.ndarray:
    """N float64 depths (metres, NaN where none) at Nx2 float64 pixels px.

    The median valid depth within yaw_depth_radius_px of each. Given the
    rectified pair the depth came from and its baseline, each is polished
    at full resolution (the disparity is matched at half): the left patch
    around the pixel against the right image's row within polish_search_px
    of its disparity, sub-pixel by a parabola through the squared
    differences. A polish that moves a depth by more than polish_max_m (a
    repeated texture's other minimum) or ends at the search's edge is not taken.
    """
    config = config or LocalizationConfig()
    z = _depths_at(depth, px, config.yaw_depth_radius_px)
    if rectified is None or baseline_m <= 0:
        return z
    left, right = (cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im
                   for im in (rectified.left, rectified.right))
    fb = depth.K[0, 0] * baseline_m
    half, search = config.polish_half_px, config.polish_search_px
    h, w = left.shape
    todo = np.flatnonzero(np.isfinite(z))
    centre = np.rint(px[todo]).astype(np.int64)
    first = centre[:, 0] - np.rint(fb / z[todo]).astype(np.int64) - search  # leftmost right-image centre tried
    fits = ((centre[:, 1] >= half) & (centre[:, 1] + half < h) & (centre[:, 0] >= half) & (centre[:, 0] + half < w)
            & (first >= half) & (first + 2 * search + half < w))
    todo, centre, first = todo[fits], centre[fits], first[fits]
    out = z.copy()
    if len(todo) == 0:
        return out
    offsets = np.arange(-half, half + 1)
    rows = centre[:, 1, None, None] + offsets[None, :, None]
    patch_left = left[rows, centre[:, 0, None, None] + offsets[None, None, :]].astype(np.float32)
    shifts = np.arange(2 * search + 1)
    cols = first[:, None, None] + shifts[None, :, None] + offsets[None, None, :]  # N x shifts x patch columns
    patch_right = right[rows[:, None, :, :], cols[:, :, None, :]].astype(np.float32)  # N x shifts x rows x cols
    ssd = ((patch_right - patch_left[:, None]) ** 2).sum(axis=(2, 3))
    k = np.argmin(ssd, axis=1)
    inner = (k > 0) & (k < 2 * search)
    n = np.arange(len(k))
    below, at, above = ssd[n, np.maximum(k - 1, 0)], ssd[n, k], ssd[n, np.minimum(k + 1, 2 * search)]
    curve = below - 2 * at + above
    sub = np.where(curve > 0, 0.5 * (below - above) / np.where(curve > 0, curve, 1.0), 0.0)
    disparity = centre[:, 0] - (first + k + sub)
    z_new = fb / np.where(disparity > 0, disparity, np.nan)
    take = inner & (np.abs(z_new - z[todo]) <= config.polish_max_m)
    out[todo[take]] = z_new[take]
    return out


def _depths_at(depth: DepthImage, px: np.ndarray, radius: int) -> np.ndarray:
    """N float64: median valid depth (metres) within radius px of each Nx2 pixel; NaN with under 3 valid."""
    h, w = depth.z_m.shape
    if len(px) == 0:
        return np.zeros(0)
    offsets = np.arange(-radius, radius + 1)
    centre = np.rint(px).astype(np.int64)
    rows = centre[:, 1, None, None] + offsets[None, :, None]
    cols = centre[:, 0, None, None] + offsets[None, None, :]
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    rows, cols = np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)
    z = np.where(inside & depth.valid[rows, cols], depth.z_m[rows, cols], np.nan).reshape(len(px), -1)
    enough = np.count_nonzero(np.isfinite(z), axis=1) >= 3
    out = np.full(len(px), np.nan)
    if enough.any():
        out[enough] = np.nanmedian(z[enough], axis=1)
    return out


def quad_height_m(detection: Detection, K: np.ndarray, z_m: float) -> float:
    """Metric height of the detection's quad at depth z_m: mean of its left and right edges."""
    q = detection.quad_px
    px = 0.5 * (np.linalg.norm(q[3] - q[0]) + np.linalg.norm(q[2] - q[1]))
    return float(px * z_m / K[1, 1])


def centre_depth_from_quad(detection: Detection, K: np.ndarray, view_extent_m: tuple[float, float]) -> float:
    """Depth (metres) at which a model view spanning view_extent_m (width, height) appears as the quad."""
    q = detection.quad_px
    w_px = 0.5 * (np.linalg.norm(q[1] - q[0]) + np.linalg.norm(q[2] - q[3]))
    h_px = 0.5 * (np.linalg.norm(q[3] - q[0]) + np.linalg.norm(q[2] - q[1]))
    return float(0.5 * (K[0, 0] * view_extent_m[0] / w_px + K[1, 1] * view_extent_m[1] / h_px))


def scale_agrees_with_depth(detection: Detection, K: np.ndarray, z_m: float, view_extent_m: tuple[float, float],
                            size_m: tuple[float, float, float], config: LocalizationConfig) -> bool:
    """Whether surface depth z_m (metres) fits the object's centre depth implied by the quad's size.

    The surface seen at the keypoints lies between the centre's depth less
    the footprint's radius (size_m: width, depth, height) and the centre's
    depth; both bounds widened by scale_depth_tolerance of the depth.
    """
    z_c = centre_depth_from_quad(detection, K, view_extent_m)
    radius = 0.5 * float(np.hypot(size_m[0], size_m[1]))
    tol = config.scale_depth_tolerance * z_m
    ok = z_c - radius - tol <= z_m <= z_c + tol
    if not ok:
        logger.info("dropped %s#%d: surface at %.3f m, its quad's size puts its centre at %.3f m",
                    detection.object_name, detection.instance, z_m, z_c)
    return ok


def _surface_depth(depth: DepthImage, keypoints_px: np.ndarray | None, z_centroid_m: float,
                   config: LocalizationConfig) -> float:
    """Median depth (metres) at the matched keypoints (Nx2 px), which lie on the object; else z_centroid_m.

    The centroid's window may read a nearer object that covers the middle of a partly hidden one.
    """
    if keypoints_px is None:
        return z_centroid_m
    z = _depths_at(depth, keypoints_px, config.yaw_depth_radius_px)
    z = z[np.isfinite(z)]
    return float(np.median(z)) if len(z) >= config.min_keypoint_depths else z_centroid_m


def localise_all(
    detections: Iterable[Detection],
    depth: DepthImage,
    cam2shelf: np.ndarray,
    config: LocalizationConfig | None = None,
    object_sizes_m: dict[str, tuple[float, float, float]] | None = None,
    keypoints_px: Sequence[np.ndarray] | None = None,
    view_extents_m: Sequence[tuple[float, float] | None] | None = None,
) -> list[ObjectLocation]:
    """:func:`localise` for each detection, dropping those without depth and,
    when object_sizes_m gives (width, depth, height) metres, those whose
    metric height is implausible and, where view_extents_m gives the metric
    (width, height) of the detection's model view (model_geometry.ModelGeometry.view_extent_m),
    those with few inliers whose quad's size disagrees with their depth
    (:func:`scale_agrees_with_depth`). keypoints_px: per detection, its
    matched keypoints (Nx2 px), if known."""
    config = config or LocalizationConfig()
    detections = list(detections)
    keypoints = list(keypoints_px) if keypoints_px is not None else [None] * len(detections)
    extents = list(view_extents_m) if view_extents_m is not None else [None] * len(detections)
    out = []
    for det, kp, extent in zip(detections, keypoints, extents, strict=True):
        loc = localise(det, depth, cam2shelf, config, kp)
        if loc is None:
            continue
        size = (object_sizes_m or {}).get(det.object_name)
        if size is not None:
            z = float(loc.point_cam[2])
            ratio = quad_height_m(det, depth.K, z) / float(size[2])
            if not 1.0 / config.size_ratio_max <= ratio <= config.size_ratio_max:
                logger.info("dropped %s#%d: %.2fx its known height at %.2f m", det.object_name, det.instance,
                            ratio, loc.point_cam[2])
                continue
            weak = det.inliers < config.scale_check_max_inliers
            if weak and extent is not None and not scale_agrees_with_depth(
                    det, depth.K, _surface_depth(depth, kp, z, config), extent, size, config):
                continue
        out.append(loc)
    return out
