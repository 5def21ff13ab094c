"""Online discovery: an unknown thing the loop clears goes into the object database as ``unknown_<n>``.

Seed 001 (Duceux & Filliat) learns objects while it explores. Here the loop
already isolates them: a segment no entry explains (``segments``) that it
pushes and then clears (``planners.common``, rules 4 and 5). With discovery on,
:meth:`Discovery.see` keeps, at each push and clear of a segment, the thing's
crop from the step's last frame; once the clear succeeded,
:meth:`Discovery.learn` adds it to the database with its measured size and
the ``provisional`` flag.

A view of the thing (:func:`segment_view`): the pixels whose stereo point
(shelf frame, from ``cam2shelf``) stands above the floor, seen from the
camera within the bearings of the segment's cells (a segment is the thing's
front face, a cell or two thick) grown by ``grow_m`` at each side, and from
``grow_m`` in front of those cells to ``behind_m`` behind them (a cylinder's
sides curve back); their largest blob, each column filled between its top
and bottom pixel, taken up through the invalid depth just above it (at most
``up_m``: stereo loses a face's top rows against what stands behind it) and
closed (plain faces leave holes), is the thing's mask. The view is its
bounding box plus a margin, stored as a BGRA PNG whose alpha is the mask
(features are taken only there, ``model_features``) and a ``mask_XXX.png``
silhouette. A view whose mask touches the image border, or is smaller than
``min_mask_px``, is not kept.

Its angle is the turn of its visible face: the principal direction of the
mask's points in the top view against the camera's right, stored in [0, 360)
degrees (about 0 for a cylinder, whose visible arc is symmetric about the
ray). Views of the same angle (within ``angle_step_deg``) are one: the
largest mask is kept. Its size: width the extent of the points across the
viewing ray; height the larger of their upper height quantile and the ray
through the mask's top edge at the face's depth; each the median over the
views. The depth cannot be seen from the front and is taken equal to the
width. Its shape is ``unknown`` (no yaw fit, no outline check of the views,
``model_geometry``).

A thing whose views give the recogniser's features fewer than
``min_keypoints`` keypoints (a plain pack) goes in as a texture-less entry:
the contour recogniser finds it by outline, size and colour (the median
colour of its masks). The database written is the one the episode uses
(see ``wiring``); the write is staged and atomic as ``objectdb.editing``'s.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from clutter_search.gridmap import GridMap
from clutter_search.interfaces import Observation, Segment
from clutter_search.localization import point_from_pixel
from clutter_search.objectdb import (
    MODELS_DIR,
    ModelView,
    ObjectDB,
    ObjectEntry,
    add_entry,
    db_digest,
    load_db,
    view_filename,
)
from clutter_search.object_segmentation import points_from_depth
from clutter_search.tracking import SegmentMatch, times_handled

logger = logging.getLogger(__name__)

#: Name prefix of learned entries: ``unknown_1``, ``unknown_2``, ...
LEARNED_PREFIX = "unknown_"


@dataclass(frozen=True)
class DiscoveryConfig:
    """How an unknown thing's views and size are taken from the frames (see the module docstring)."""

    #: The thing's points lie this far beside and in front of its segment's cells (as seen from the camera), m ...
    grow_m: float = 0.015
    #: ... and up to this far behind them (a cylinder's sides curve back by its radius), metres.
    behind_m: float = 0.06
    #: Invalid depth up to this high above a column's top counts as the thing's (stereo loses a face's top
    #: rows against what stands behind it), metres at the face.
    up_m: float = 0.03
    #: Points at most this high above the floor are the floor, metres.
    floor_clear_m: float = 0.01
    #: Side of the square closing the mask's holes, pixels.
    close_px: int = 9
    #: Background kept around the mask in a view, pixels.
    margin_px: int = 12
    #: Fewest mask pixels of a kept view.
    min_mask_px: int = 600
    #: Views whose angles lie this close are one (the largest mask is kept), degrees.
    angle_step_deg: float = 15.0
    #: Most views of one learned entry.
    max_views: int = 6
    #: Keypoints the recogniser's features must find in the best view for a textured entry; fewer: texture-less.
    min_keypoints: int = 25
    #: Quantiles of the points' extents (across the ray, and height) taken as the thing's edges.
    extent_quantiles: tuple[float, float] = (0.02, 0.98)


@dataclass(frozen=True)
class SegmentView:
    """One frame's view of an unknown thing.

    image_bgra: hxwx4 uint8, alpha 255 on the thing. mask: hxw bool, the
    alpha. angle_deg: the turn of its visible face, degrees in [0, 360).
    width_m, height_m: its measured extent across the viewing ray and above
    the floor, metres. distance_m: median camera depth of its points, metres.
    """

    step: int
    image_bgra: np.ndarray
    mask: np.ndarray
    angle_deg: float
    width_m: float
    height_m: float
    distance_m: float


def shelf_points(observation: Observation) -> tuple[np.ndarray, np.ndarray]:
    """(HxWx3 float64 shelf-frame points of the depth pixels, metres; HxW bool valid) of an observation."""
    depth = observation.depth
    z = np.asarray(depth.z_m, dtype=np.float64)
    valid = np.asarray(depth.valid, dtype=bool) & np.isfinite(z) & (z > 0)
    cam = np.where(valid[..., None], points_from_depth(depth), 0.0)
    cam2shelf = np.asarray(observation.cam2shelf, dtype=np.float64)
    return cam @ cam2shelf[:3, :3].T + cam2shelf[:3, 3], valid


def _thing_mask(points: np.ndarray, valid: np.ndarray, px_per_m: float, gmap: GridMap, seg: Segment,
                config: DiscoveryConfig) -> np.ndarray:
    """HxW bool: the thing's pixels (see the module docstring), all False when none.

    points, valid: as :func:`shelf_points`. px_per_m: image pixels per metre at the thing's face (fy / depth).
    """
    rel_face = gmap.xy_of(seg.cells) - gmap.camera_xy
    face_range = np.hypot(rel_face[:, 0], rel_face[:, 1])
    face_bearing = np.arctan2(rel_face[:, 0], rel_face[:, 1])
    rel = points[..., :2] - gmap.camera_xy
    ranges, bearings = np.hypot(rel[..., 0], rel[..., 1]), np.arctan2(rel[..., 0], rel[..., 1])
    side = config.grow_m / float(face_range.min())
    on = (valid & (bearings >= face_bearing.min() - side) & (bearings <= face_bearing.max() + side)
          & (ranges >= face_range.min() - config.grow_m) & (ranges <= face_range.max() + config.behind_m)
          & (points[..., 2] > config.floor_clear_m) & (points[..., 2] < gmap.shelf.height_m))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(on.astype(np.uint8), connectivity=8)
    if n < 2:
        return on
    blob = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    rows = np.arange(blob.shape[0])[:, None]
    has = blob.any(axis=0)
    top = np.where(has, blob.argmax(axis=0), blob.shape[0])
    bottom = np.where(has, blob.shape[0] - 1 - blob[::-1].argmax(axis=0), -1)
    # stereo loses the top rows of a face against what stands behind: the invalid run just above each column's
    # top, up to up_m at the face's depth, is the thing's too
    last_valid = np.maximum.accumulate(np.where(valid, rows, -1), axis=0)
    above = last_valid[np.clip(top - 1, 0, None), np.arange(blob.shape[1])]
    up_px = config.up_m * px_per_m
    top = np.where(has & (top - 1 - above <= up_px), above + 1, top)
    filled = ((rows >= top) & (rows <= bottom)).astype(np.uint8)
    closed = cv2.morphologyEx(filled, cv2.MORPH_CLOSE, np.ones((config.close_px, config.close_px), np.uint8))
    return closed > 0


def _face_turn_deg(xy: np.ndarray, camera_xy: np.ndarray) -> float:
    """The turn of the visible face (Nx2 shelf x-y points) against the camera's right, degrees in [0, 360)."""
    centre = xy.mean(axis=0)
    ahead = centre - camera_xy
    ahead /= max(float(np.linalg.norm(ahead)), 1e-12)
    right = np.array([ahead[1], -ahead[0]])
    rel = xy - centre
    along, across = rel @ ahead, rel @ right
    _, vectors = np.linalg.eigh(np.cov(np.stack([across, along])))
    direction = vectors[:, -1]
    # counter-clockwise seen from above turns the face's far end away from the camera (+along at +across)
    turn = math.degrees(math.atan2(direction[1], direction[0]))
    turn = (turn + 90.0) % 180.0 - 90.0
    return round(turn) % 360.0


def segment_view(observation: Observation, gmap: GridMap, seg: Segment, step: int,
                 config: DiscoveryConfig = DiscoveryConfig()) -> SegmentView | None:
    """The thing of segment ``seg`` (cells of ``gmap``) as the observation's image shows it; None when no
    usable view (too small, on the image border, no depth or no image)."""
    if observation.depth is None or observation.image is None or gmap.camera_xy is None:
        return None
    if np.shape(observation.image)[:2] != np.shape(observation.depth.z_m):
        logger.debug("no view of segment %d: image and depth differ in size", seg.segment_id)
        return None
    points, valid = shelf_points(observation)
    face_m = float(np.linalg.norm(np.asarray(seg.contact_shelf)[:2] - gmap.camera_xy))
    mask = _thing_mask(points, valid, float(observation.depth.K[1, 1]) / face_m, gmap, seg, config)
    h, w = mask.shape
    if int(mask.sum()) < config.min_mask_px or mask[0].any() or mask[-1].any() or mask[:, 0].any() \
            or mask[:, -1].any():
        return None
    ys, xs = np.nonzero(mask)
    m = config.margin_px
    y0, y1, x0, x1 = max(ys.min() - m, 0), min(ys.max() + m + 1, h), max(xs.min() - m, 0), min(xs.max() + m + 1, w)
    crop = mask[y0:y1, x0:x1]
    image = np.asarray(observation.image)
    bgr = image[y0:y1, x0:x1] if image.ndim == 3 else cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_GRAY2BGR)
    bgra = np.dstack([bgr, crop.astype(np.uint8) * 255])
    seen = points[mask & valid]
    if len(seen) < 3:
        return None
    lo, hi = config.extent_quantiles
    centre = seen[:, :2].mean(axis=0)
    ahead = centre - gmap.camera_xy
    ahead /= max(float(np.linalg.norm(ahead)), 1e-12)
    across = (seen[:, :2] - centre) @ np.array([ahead[1], -ahead[0]])
    height = max(float(np.quantile(seen[:, 2], hi)), _top_height_m(mask, valid, observation))
    return SegmentView(step, bgra, crop, _face_turn_deg(seen[:, :2], gmap.camera_xy),
                       float(np.quantile(across, hi) - np.quantile(across, lo)), height,
                       float(np.median(np.asarray(observation.depth.z_m)[mask & valid])))


def _top_height_m(mask: np.ndarray, valid: np.ndarray, observation: Observation) -> float:
    """Height above the floor (metres) of the HxW mask's top edge: in each of the middle half of its columns, the
    ray through its top pixel at the camera depth of the column's valid pixels (the face is upright); the median.
    """
    z_m = np.asarray(observation.depth.z_m, dtype=np.float64)
    K = np.asarray(observation.depth.K, dtype=np.float64)
    cols = np.flatnonzero(mask.any(axis=0))
    quarter = len(cols) // 4
    heights = []
    for u in cols[quarter:len(cols) - quarter]:
        on = mask[:, u] & valid[:, u]
        if not on.any():
            continue
        z = float(np.median(z_m[on, u]))
        v = int(np.argmax(mask[:, u]))
        cam = point_from_pixel(K, u, v, z)
        heights.append(float((np.asarray(observation.cam2shelf)[:3, :3] @ cam)[2] + observation.cam2shelf[2, 3]))
    return float(np.median(heights)) if heights else 0.0


def distinct_views(views: list[SegmentView], config: DiscoveryConfig) -> list[SegmentView]:
    """One view per angle (the largest mask within ``angle_step_deg``), at most ``max_views``, by angle."""
    kept: list[SegmentView] = []
    for view in sorted(views, key=lambda v: -int(v.mask.sum())):
        near = any(abs((view.angle_deg - k.angle_deg + 180.0) % 360.0 - 180.0) < config.angle_step_deg
                   for k in kept)
        if not near and len(kept) < config.max_views:
            kept.append(view)
    return sorted(kept, key=lambda v: v.angle_deg)


def next_free_name(db: ObjectDB) -> str:
    """``unknown_<n>`` with the smallest n >= 1 that neither the database nor its models folder holds."""
    taken = {int(m.group(1)) for name in db.names if (m := re.fullmatch(rf"{LEARNED_PREFIX}(\d+)", name))}
    n = 1
    while n in taken or os.path.lexists(db.folder / MODELS_DIR / f"{LEARNED_PREFIX}{n}"):
        n += 1
    return f"{LEARNED_PREFIX}{n}"


def add_learned(db_path: str | os.PathLike[str], views: list[SegmentView], *, textureless: bool) -> ObjectEntry:
    """Add the thing of ``views`` to the database at ``db_path`` as the next ``unknown_<n>``; returns its entry.

    Each view's BGRA image and its mask go to ``models/<name>/view_XXX.png`` and ``mask_XXX.png``, installed
    as ``objectdb.add_entry`` installs any entry (staged, then the database file replaced atomically; on any
    error both as before).
    """
    db = load_db(db_path)
    name = next_free_name(db)
    dest = db.folder / MODELS_DIR / name
    model_views = []
    for view in views:
        image_name = view_filename(view.angle_deg)
        model_views.append(ModelView(view.angle_deg, dest / image_name, dest / image_name.replace("view_", "mask_", 1)))
    width = float(np.median([v.width_m for v in views]))
    size = (width, width, float(np.median([v.height_m for v in views])))
    color = None
    if textureless:
        pixels = np.concatenate([v.image_bgra[v.mask][:, :3] for v in views])
        color = tuple(int(c) for c in np.median(pixels, axis=0).round())
    entry = ObjectEntry(name, "unknown", size, tuple(model_views), float(np.median([v.distance_m for v in views])),
                        textureless, color, provisional=True)
    add_entry(db_path, entry, [v.image_bgra for v in views], [v.mask.astype(np.uint8) * 255 for v in views])
    return entry


@dataclass
class Discovery:
    """The loop's memory of the unknown things it pushed, and their learning once cleared.

    db_path: the database learned things go into. gmap: the map the segments' cells are of (the mapper's).
    count_keypoints: hxwx4 BGRA view -> keypoints the recogniser's features find under its alpha (None: every
    thing is taken as textured). match: when a segment is an earlier one again (``SearchConfig.segment_match``).
    """

    db_path: Path
    gmap: GridMap
    match: SegmentMatch
    count_keypoints: Callable[[np.ndarray], int] | None = None
    config: DiscoveryConfig = DiscoveryConfig()
    #: (segment, its view) of every push and clear so far (a view may be None: not usable).
    seen: list[tuple[Segment, SegmentView | None]] = field(default_factory=list)

    def see(self, step: int, seg: Segment, observation: Observation) -> None:
        """Keep the view of the segment the loop is about to push or clear, from the step's last frame."""
        self.seen.append((seg, segment_view(observation, self.gmap, seg, step, self.config)))

    def learn(self, seg: Segment) -> dict[str, Any]:
        """Add the cleared segment's thing to the database (every kept view of it, this step's and the pushes'
        before); returns the record the episode log keeps: name, size, views, database, or why not."""
        views = [v for s, v in self.seen if v is not None and times_handled(seg, [s], self.match)]
        views = distinct_views(views, self.config)
        if not views:
            logger.warning("cleared segment %d: no usable view of it (on the image border, or too small); "
                           "not learned", seg.segment_id)
            return {"learned": False, "reason": "no usable view", "db": str(self.db_path)}
        keypoints = max(self.count_keypoints(v.image_bgra) for v in views) if self.count_keypoints else None
        textureless = keypoints is not None and keypoints < self.config.min_keypoints
        try:
            entry = add_learned(self.db_path, views, textureless=textureless)
        except (OSError, ValueError) as exc:  # ObjectDBError is a ValueError; the arm has moved, the episode goes on
            logger.warning("could not learn the cleared thing into %s: %s", self.db_path, exc)
            return {"learned": False, "reason": str(exc), "db": str(self.db_path)}
        logger.info("learned %s into %s: %d view(s), %s m%s", entry.name, self.db_path, len(views),
                    " x ".join(f"{v:.3f}" for v in entry.size_m), ", texture-less" if textureless else "")
        return {"learned": True, "name": entry.name, "size_m": list(entry.size_m), "views": len(views),
                "angles_deg": [v.angle_deg for v in views], "steps": [v.step for v in views],
                "keypoints": keypoints, "textureless": textureless, "provisional": True, "db": str(self.db_path),
                "db_digest": db_digest(load_db(self.db_path))}  # what a resumed episode's database must be
