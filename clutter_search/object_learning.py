"""Learning an object from the camera (``clutter-search db learn``): its views, size, shape and texture.

Each view is one stereo capture of the object alone on the shelf floor,
turned to the view's angle. :class:`ViewLearner` computes its depth,
segments it (:mod:`clutter_search.object_segmentation`) and keeps the crop
around the object with its mask (the model view, BGRA with the mask as
alpha, so features, the fitted yaw and the appearance check see only the
object) and what the depth measured: the object's height above the floor and
its width across the line of sight. :func:`learned_entry` turns all the
views into an :class:`~clutter_search.objectdb.ObjectEntry`:

- height: median over the views;
- shape ("auto"): the width across the line of sight, as a function of the
  view angle, is the top-view outline's width in that direction: constant
  for a cylinder, ``w |cos a| + d |sin a|`` for a box. A cylinder when the
  widths' spread is below ``cylinder_max_spread`` of their median;
- width and depth: a cylinder's diameter is the median width; a box's (w, d)
  the least-squares fit of ``w |cos a| + d |sin a|`` to the widths, fitted
  again without views a face short of it (a plain face stereo missed);
- texture-less when few of the object's pixels have a strong grey gradient
  (a plain pack: recognised by its outline, size and colour, not features);
  its colour the median of its pixels over every view.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np

from clutter_search.interfaces import DepthImage, StereoFrame
from clutter_search.object_segmentation import (
    SegmentationConfig,
    ViewRefused,
    ViewSegment,
    ViewSegmenter,
    points_from_depth,
)
from clutter_search.stereo import StereoConfig, StereoRectifier, compute_disparity, depth_from_disparity

logger = logging.getLogger(__name__)

__all__ = ["LearnConfig", "LearnedView", "ViewLearner", "ViewRefused", "learned_entry_fields"]


@dataclass(frozen=True)
class LearnConfig:
    """How learning views are measured and turned into a database entry."""

    #: Depth range the stereo search covers, metres (the object stands 0.3-1.2 m away).
    z_min_m: float = 0.3
    z_max_m: float = 1.5
    #: Stereo matching at 1/downscale of the image size (depth for segmentation, not for localisation).
    stereo_downscale: int = 2
    #: The stereo's WLS filter (its edges follow the image's, so the mask does too).
    stereo_wls: bool = False
    #: The height is measured on the mask grown by this, pixels (the filtered depth's mask is a little low).
    height_grow_px: int = 6
    #: The depth's mask is refined to the image's edges (GrabCut) within this band inside its outline, pixels:
    #: unfiltered stereo fattens the object by up to twenty pixels on its left (the occluded side).
    refine_band_px: int = 20
    #: Margin around the object's mask in the stored crop, pixels.
    margin_px: int = 8
    #: Columns of the mask's left and right ends whose stereo points give its width, pixels.
    edge_band_px: int = 6
    #: A cylinder when the widths across the line of sight spread (max - min) by less than this share of their
    #: median; a box's spread is at least ``hypot(w, d) / max(w, d) - 1`` (over 0.4 for a cube).
    cylinder_max_spread: float = 0.15
    #: A box's view this much narrower than its fitted outline lost a face (plain, no stereo): left out of the
    #: fit, metres.
    short_view_m: float = 0.015
    #: Grey gradient (Sobel magnitude, 8-bit levels) above which an object pixel counts as textured ...
    texture_gradient: float = 60.0
    #: ... and the share of such pixels below which the object is texture-less.
    textureless_max_share: float = 0.02
    #: The segmentation's thresholds.
    segmentation: SegmentationConfig = SegmentationConfig()


@dataclass(frozen=True)
class LearnedView:
    """One accepted learning view.

    angle_deg: the object's turn, degrees. image_bgra: hxwx4 uint8, the crop
    around the object (rectified left image), alpha 255 on the object and 0
    elsewhere. height_m: the object's top above the floor, metres.
    width_m: its width across the line of sight, metres. distance_m: the
    depth of its centre, metres. texture_share: share of its pixels with a
    strong grey gradient.
    """

    angle_deg: float
    image_bgra: np.ndarray
    height_m: float
    width_m: float
    distance_m: float
    texture_share: float

    @property
    def mask(self) -> np.ndarray:
        """hxw uint8: 255 on the object, 0 elsewhere (the silhouette the database stores)."""
        return np.where(self.image_bgra[:, :, 3] > 0, 255, 0).astype(np.uint8)

    def summary(self) -> str:
        """One line for the operator: what the view measured."""
        h, w = self.image_bgra.shape[:2]
        return (f"{self.angle_deg:g} deg: object {w}x{h} px at {self.distance_m:.2f} m, {self.width_m * 100:.1f} cm "
                f"wide across the view, {self.height_m * 100:.1f} cm tall")


class ViewLearner:
    """Turns stereo frames of one calibrated camera into learned views."""

    def __init__(self, rectifier: StereoRectifier, config: LearnConfig = LearnConfig()) -> None:
        self.rectifier = rectifier
        self.config = config
        self.stereo: StereoConfig = rectifier.config_for_depth_range(
            config.z_min_m, config.z_max_m, downscale=config.stereo_downscale, wls=config.stereo_wls)
        # without the filter: its smoothing rounds the object's top off (the height), not its sides
        self.stereo_raw = replace(self.stereo, wls=False)
        self.segmenter = ViewSegmenter(config.segmentation)

    def _depth(self, rect: StereoFrame, stereo: StereoConfig) -> DepthImage:
        disparity = compute_disparity(rect.left, rect.right, stereo)
        return depth_from_disparity(disparity, self.rectifier.K_rect, self.rectifier.baseline_m)

    def _height(self, segment: ViewSegment, raw: DepthImage) -> float:
        """The object's top above the floor, metres: 98th percentile of the unfiltered stereo points on its
        mask (grown by ``height_grow_px``) no farther than its own points."""
        c = self.config
        grown = cv2.dilate(segment.mask.astype(np.uint8), np.ones((2 * c.height_grow_px + 1,) * 2, np.uint8)) > 0
        z_far = float(np.percentile(segment.points_cam[:, 2], 99)) + c.segmentation.depth_step_m
        points = points_from_depth(raw)[grown & raw.valid]
        points = points[points[:, 2] <= z_far]
        if len(points) < c.segmentation.min_blob_px // 4:
            return segment.height_m
        return float(np.percentile(segment.heights_m(points), 98))

    def learn(self, frame: StereoFrame, angle_deg: float) -> LearnedView:
        """The learned view of one frame; ViewRefused (the reason in words) when it shows no single whole object."""
        rect = self.rectifier.rectify(frame)
        depth = self._depth(rect, self.stereo)
        segment = self.segmenter.segment(depth)
        c = self.config
        raw = depth if self.stereo == self.stereo_raw else self._depth(rect, self.stereo_raw)
        height = self._height(segment, raw)
        left = rect.left if rect.left.ndim == 3 else cv2.cvtColor(rect.left, cv2.COLOR_GRAY2BGR)
        silhouette = refined_mask(left, segment.mask, c.refine_band_px)
        ys, xs = np.nonzero(silhouette)
        h, w = silhouette.shape
        if len(xs) == 0:
            raise ViewRefused("no object is left once its outline is fitted to the image: retake the view")
        if xs.min() == 0 or ys.min() == 0 or xs.max() == w - 1 or ys.max() == h - 1:
            # the depth's blob was clear of the border, but the image's edges run on to it: cut off there
            raise ViewRefused(f"the object's outline in the image touches the image border (columns "
                              f"{xs.min()}-{xs.max()}, rows {ys.min()}-{ys.max()} of the {w}x{h} image): "
                              "stand it nearer the middle of the view")
        x0, y0, x1, y1 = int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1
        x0, y0 = max(0, x0 - c.margin_px), max(0, y0 - c.margin_px)
        x1, y1 = min(w, x1 + c.margin_px), min(h, y1 + c.margin_px)
        crop = np.dstack([left[y0:y1, x0:x1], np.where(silhouette[y0:y1, x0:x1], 255, 0).astype(np.uint8)])
        width, distance = self._width_across(segment, (xs.min(), xs.max() + 1), depth.K)
        return LearnedView(float(angle_deg), np.ascontiguousarray(crop), height, width, distance,
                           self._texture_share(crop))

    def _width_across(self, segment: ViewSegment, columns: tuple[int, int], K: np.ndarray) -> tuple[float, float]:
        """(width across the line of sight, depth of the centre), metres, from the silhouette's end columns.

        columns: (first, one past the last) column of the silhouette. Its ends are rays through them; each
        end's depth is the median of the stereo points in a band of columns there.
        """
        points = segment.points_cam
        u = points[:, 0] / points[:, 2] * K[0, 0] + K[0, 2]
        x0, x1 = columns
        band = self.config.edge_band_px
        ends = []
        for col, inside in ((x0, u < x0 + band), (x1 - 1, u > x1 - 1 - band)):
            z = float(np.median(points[inside, 2])) if np.any(inside) else float(np.median(points[:, 2]))
            ends.append(np.array([(col - K[0, 2]) * z / K[0, 0], 0.0, z]))
        up = segment.floor_normal_cam
        ray = np.median(points, axis=0)
        across = np.cross(up, ray)
        across /= np.linalg.norm(across)
        width = abs(float((ends[1] - ends[0]) @ across)) + float(np.linalg.norm(ray)) / K[0, 0]  # one pixel more
        return width, float(np.median(points[:, 2]))

    def _texture_share(self, crop_bgra: np.ndarray) -> float:
        grey = cv2.cvtColor(crop_bgra[:, :, :3], cv2.COLOR_BGR2GRAY).astype(np.float32)
        mag = cv2.magnitude(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
        inner = cv2.erode(crop_bgra[:, :, 3], np.ones((7, 7), np.uint8)) > 0  # not the outline itself
        return float(np.mean(mag[inner] > self.config.texture_gradient)) if inner.any() else 0.0


def refined_mask(image_bgr: np.ndarray, mask: np.ndarray, band_px: int, iterations: int = 1) -> np.ndarray:
    """HxW bool: ``mask`` (HxW bool, from depth) fitted to the image's edges by GrabCut, as its convex hull.

    image_bgr: HxWx3 uint8. Pixels more than ``band_px`` inside the mask stay object, those more than
    ``band_px`` outside it (``2 band_px`` below it) background; GrabCut's colour models decide the band
    between (stereo's foreground fattening, the rows at the floor).
    """
    k = np.ones((2 * band_px + 1,) * 2, np.uint8)
    labels = np.full(mask.shape, cv2.GC_BGD, np.uint8)
    grown = cv2.dilate(mask.astype(np.uint8), k) > 0
    # the depth's mask lacks the object's lowest rows (points that near the floor are taken for it)
    for rows in range(1, 2 * band_px + 1):
        grown[rows:] |= mask[:-rows]
    labels[grown] = cv2.GC_PR_BGD
    labels[mask] = cv2.GC_PR_FGD
    labels[cv2.erode(mask.astype(np.uint8), k) > 0] = cv2.GC_FGD
    ys, xs = np.nonzero(mask)
    m = 2 * band_px + 10  # background around the band for GrabCut's colour model
    y0, x0 = max(0, ys.min() - m), max(0, xs.min() - m)
    y1, x1 = ys.max() + 1 + m, xs.max() + 1 + m
    window = labels[y0:y1, x0:x1].copy()
    models = (np.zeros((1, 65)), np.zeros((1, 65)))
    cv2.grabCut(np.ascontiguousarray(image_bgr[y0:y1, x0:x1]), window, None, *models, iterations,
                cv2.GC_INIT_WITH_MASK)
    inside = ((window == cv2.GC_FGD) | (window == cv2.GC_PR_FGD)).astype(np.uint8)
    out = np.zeros(mask.shape, np.uint8)
    points = cv2.findNonZero(inside)
    if points is None:
        return mask
    cv2.fillConvexPoly(out[y0:y1, x0:x1], cv2.convexHull(points), 1)
    return out.astype(bool)


@dataclass(frozen=True)
class LearnedFields:
    """What the views say about the object as a whole (the entry's metadata)."""

    #: "box" or "cylinder".
    shape: str
    #: (width, depth, height), metres.
    size_m: tuple[float, float, float]
    #: A plain pack: few textured pixels.
    textureless: bool
    #: Median (blue, green, red) of the object's pixels over every view, 0-255.
    color_bgr: tuple[int, int, int]
    #: Median distance of the views, metres.
    distance_m: float


def learned_entry_fields(views: Sequence[LearnedView], shape: str = "auto",
                         config: LearnConfig = LearnConfig()) -> LearnedFields:
    """The entry's shape, size, texture and colour from all views (see the module docstring).

    shape: "auto" (guessed from the widths), "box" or "cylinder". ValueError if there are no views.
    """
    if not views:
        raise ValueError("no views to learn from")
    widths = np.array([v.width_m for v in views])
    angles = np.radians([v.angle_deg for v in views])
    height = float(np.median([v.height_m for v in views]))
    if shape == "auto":
        spread = (widths.max() - widths.min()) / np.median(widths)
        shape = "cylinder" if spread < config.cylinder_max_spread or len(views) < 3 else "box"
        logger.info("widths across the views spread by %.0f%% of their median: %s", 100 * spread, shape)
    if shape == "cylinder":
        diameter = float(np.median(widths))
        size = (diameter, diameter, height)
    else:
        w, d = _box_sides(widths, angles, config.short_view_m)
        size = (w, d, height)
    textureless = float(np.median([v.texture_share for v in views])) < config.textureless_max_share
    pixels = np.concatenate([v.image_bgra[v.image_bgra[:, :, 3] > 0][:, :3] for v in views])
    color = tuple(int(c) for c in np.median(pixels, axis=0).round())
    distance = float(np.median([v.distance_m for v in views]))
    return LearnedFields(shape, size, textureless, color, distance)


def _box_sides(widths: np.ndarray, angles_rad: np.ndarray, short_m: float) -> tuple[float, float]:
    """(width, depth) of a box, metres, from its widths across the line of sight (metres) at its view angles.

    Least squares of ``w |cos a| + d |sin a|``, then again without the views ``short_m`` or more narrower
    than the fit: a plain face without stereo texture can be missing from a view (it never makes one wider).
    """
    basis = np.column_stack([np.abs(np.cos(angles_rad)), np.abs(np.sin(angles_rad))])
    if len(widths) < 2:
        return float(np.median(widths)), float(np.median(widths))
    keep = np.ones(len(widths), bool)
    (w, d), *_ = np.linalg.lstsq(basis, widths, rcond=None)
    short = widths < basis @ (w, d) - short_m
    if short.any() and np.count_nonzero(~short) >= 2:
        logger.info("%d view(s) narrower than the box fits: %s deg", short.sum(),
                    ", ".join(f"{math.degrees(a):g}" for a in angles_rad[short]))
        keep = ~short
        (w, d), *_ = np.linalg.lstsq(basis[keep], widths[keep], rcond=None)
    if np.count_nonzero(keep) < 2 or not (w > 0 and d > 0):
        return float(np.median(widths)), float(np.median(widths))  # too few angles to tell width from depth
    return float(w), float(d)


def view_angles_deg(n_views: int) -> list[float]:
    """``n_views`` angles evenly spaced over a full turn, degrees, from 0."""
    if n_views < 1:
        raise ValueError(f"views: expected at least 1, got {n_views}")
    return [360.0 * k / n_views for k in range(n_views)]


def angle_label(angle_deg: float) -> str:
    """An angle as the operator reads it: "30" or "12.5"."""
    return f"{angle_deg:g}" if not math.isclose(angle_deg, round(angle_deg)) else str(int(round(angle_deg)))
