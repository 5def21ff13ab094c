"""Appearance verification of detections: do the model's whole face and the inliers' spread agree with the image?

A few consistent keypoint matches prove only that a patch of the model (a
label corner, a colour band) is in the image; an unknown pack that shares
that patch, or a variant of the product whose other half differs, gives the
same matches. With the fitted homography the whole model view can be
compared with the image: the image is warped into the model view's frame
(at about the image's own resolution, so neither side is judged on detail
the other cannot show), and the orientation of the intensity gradient is
compared where the model has strong edges. The score is the mean cosine of
the angle between the two gradients over those pixels, 0 where the image is
flat there: about 1 for the object itself, about 0 for unrelated artwork.

The score is also given per cell of a grid over the face, because the part
that differs may be a minority of the model's edges; see :func:`face_agreement`.
Something standing in front of the object also differs from the model: given
the depth, pixels clearly nearer than the matched keypoints are not compared
(:func:`verified`, which the perception cycle calls once the disparity is done).

A variant that shares half of a known pack's face can give many matches, all
on the shared half; its face agreement stays high, since the two halves share
colour bands and layout. Every detection, strong or weak, is therefore also
asked whether its inliers cover the face (:func:`inliers_cover_face`): the
model's keypoints that are in view are split into vertical strips of the face
(of a box, the face the homography fits),
and a strip that should hold many of the inliers (in proportion to its keypoints)
but holds almost none is a part of the face the image does not show.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from clutter_search.model_features import ModelImage
from clutter_search.model_geometry import ModelGeometry

if TYPE_CHECKING:  # the recogniser's result type, passed in by the recogniser itself
    from clutter_search.recognition import MatchedDetection

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class AppearanceConfig:
    """How a weak detection's face is compared with the image."""

    #: Width of the frame the comparison is made in, px: the model view resized (never enlarged beyond the
    #: image's own scale of it), so the homography's few-pixel errors are below a gradient's support.
    work_width_px: int = 96
    #: Gaussian blur of both images before the gradients, sigma in work-frame px.
    blur_sigma_px: float = 1.0
    #: Model pixels compared: those whose gradient magnitude is above this quantile of the model's, in [0, 1).
    edge_quantile: float = 0.7
    #: An image pixel whose gradient magnitude is below this share of the median of the compared model
    #: magnitudes counts as flat (cosine 0): a plain surface where the model has print does not agree.
    flat_share: float = 0.1
    #: Cells of the grid over the face, (columns, rows).
    grid: tuple[int, int] = (2, 2)
    #: A cell with fewer compared pixels (inside the image, not hidden) than this has no score (nan).
    min_cell_pixels: int = 20
    #: A face is rejected when its mean agreement (:attr:`FaceAgreement.score`) is below this.
    min_score: float = 0.2
    #: ... or when its worst cell's is below this (a variant differs in part of its face).
    min_cell: float = 0.0
    #: ... or when less than this share of the model's edges could be compared (the rest outside the image
    #: or hidden): what is left is about the matched patch itself, which proves nothing more.
    min_visible: float = 0.25
    #: With depth, image pixels this much nearer (metres) than the median depth at the matched keypoints
    #: stand in front of the object and are not compared: an occluder is not a variant.
    nearer_m: float = 0.05
    #: Vertical strips of the face the inliers must cover (:func:`inliers_cover_face`); 0: no coverage check.
    cover_strips: int = 2
    #: A strip is uncovered when it holds fewer than this share of the inliers it should hold ...
    cover_min_share: float = 0.15
    #: ... of at least this many (its share of the view's keypoints in view, times the inliers): fewer
    #: expected inliers prove nothing, matches of a true object cluster on its strongest print.
    cover_min_expected: float = 10.0
    #: For the coverage test a keypoint is hidden when any pixel with depth within this window (px, odd)
    #: around it is ``nearer_m`` nearer than the matched keypoints: stereo leaves many pixels of a nearer
    #: pack without depth (its shadow band, its plain print), and a hidden strip must not be asked for.
    cover_window_px: int = 31

    def __post_init__(self) -> None:
        if self.work_width_px < 8:
            raise ValueError(f"work_width_px must be at least 8, got {self.work_width_px}")
        if not 0 <= self.edge_quantile < 1:
            raise ValueError(f"edge_quantile must be in [0, 1), got {self.edge_quantile}")
        if len(self.grid) != 2 or min(self.grid) < 1:
            raise ValueError(f"grid must be (columns, rows), each at least 1, got {self.grid}")
        for name in ("min_score", "min_cell"):
            if not -1 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [-1, 1] (a mean cosine), got {getattr(self, name)}")
        if not 0 <= self.min_visible <= 1:
            raise ValueError(f"min_visible must be in [0, 1], got {self.min_visible}")
        if self.cover_strips < 0 or self.cover_strips == 1:
            raise ValueError(f"cover_strips must be 0 (no check) or at least 2, got {self.cover_strips}")
        if not 0 <= self.cover_min_share <= 1:
            raise ValueError(f"cover_min_share must be in [0, 1], got {self.cover_min_share}")
        if self.cover_window_px < 1 or self.cover_window_px % 2 == 0:
            raise ValueError(f"cover_window_px must be odd and positive, got {self.cover_window_px}")
        if self.cover_min_expected <= 0:
            raise ValueError(f"cover_min_expected must be positive, got {self.cover_min_expected}")


@dataclass(frozen=True)
class FaceAgreement:
    """The agreement of a model view's face with the image.

    score: mean gradient-orientation cosine over the compared model pixels
    (the model's edge pixels inside the image and not hidden), in [-1, 1];
    cells: (rows, columns) float64 the same per grid cell (nan where a cell
    has fewer than ``min_cell_pixels`` compared pixels); visible: share of
    the model's edge pixels that were compared.
    """

    score: float
    cells: np.ndarray
    visible: float

    @property
    def worst_cell(self) -> float:
        """The lowest cell score (nan when no cell is inside the image)."""
        finite = self.cells[np.isfinite(self.cells)]
        return float(finite.min()) if finite.size else float("nan")


def grey_of(image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(HxW uint8 grey, HxW bool object mask or None) of an HxW, HxWx3 BGR or HxWx4 BGRA image."""
    if image.ndim == 2:
        return image, None
    if image.shape[2] == 4:
        return cv2.cvtColor(image[:, :, :3], cv2.COLOR_BGR2GRAY), image[:, :, 3] > 0
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), None


def _gradients(grey: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    img = grey.astype(np.float32)
    if sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    return cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)


def face_agreement(model: np.ndarray, scene_grey: np.ndarray, model2scene: np.ndarray,
                   config: AppearanceConfig = AppearanceConfig(),
                   hidden: np.ndarray | None = None) -> FaceAgreement:
    """How well the image agrees with the model view over the view's whole face.

    model: hxw, hxwx3 BGR or hxwx4 BGRA uint8 model view (alpha marks the
    object); scene_grey: HxW uint8 image; model2scene: 3x3 float64
    homography from model-view px to image px; hidden: HxW bool image
    pixels not to compare (something nearer stands in front of the object
    there), counted as outside the image.
    """
    model_grey, object_mask = grey_of(model)
    h, w = model_grey.shape
    quad = cv2.perspectiveTransform(np.array([[[0, 0]], [[w, 0]], [[w, h]], [[0, h]]], np.float64), model2scene)
    scale = np.sqrt(max(cv2.contourArea(quad.reshape(4, 2).astype(np.float32)), 1.0) / (w * h))
    f = min(config.work_width_px / w, scale, 1.0)
    size = (max(8, round(w * f)), max(8, round(h * f)))
    work2model = np.diag([w / size[0], h / size[1], 1.0])
    work_model = cv2.resize(model_grey, size, interpolation=cv2.INTER_AREA)
    # The image sampled at the work frame's pixels: warp by work -> model -> image, inverse-mapped.
    work2scene = model2scene @ work2model
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    work_scene = cv2.warpPerspective(scene_grey, work2scene, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
    seen = np.full(scene_grey.shape[:2], 255, np.uint8)
    if hidden is not None:
        seen[hidden] = 0
    inside = cv2.warpPerspective(seen, work2scene, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0) == 255
    if object_mask is not None:
        object_mask = cv2.resize(object_mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    mx, my = _gradients(work_model, config.blur_sigma_px)
    sx, sy = _gradients(work_scene, config.blur_sigma_px)
    mag_m, mag_s = np.hypot(mx, my), np.hypot(sx, sy)
    considered = mag_m > 0 if object_mask is None else (mag_m > 0) & object_mask
    cols, rows = config.grid
    if not considered.any():
        return FaceAgreement(float("nan"), np.full((rows, cols), np.nan), 0.0)
    edges = considered & (mag_m > np.quantile(mag_m[considered], config.edge_quantile))
    compared = edges & inside
    visible = float(compared.sum() / max(1, edges.sum()))
    ys, xs = np.nonzero(compared)
    label = (ys * rows // size[1]) * cols + xs * cols // size[0]
    counts = np.bincount(label, minlength=rows * cols)
    # The image's gradient counts as 0 where it is flat: a plain surface where the model has print.
    flat_below = config.flat_share * float(np.median(mag_m[edges])) if edges.any() else np.inf
    m_at, s_at = mag_m[ys, xs], mag_s[ys, xs]
    cosine = np.where(s_at < flat_below, 0.0,
                      (mx[ys, xs] * sx[ys, xs] + my[ys, xs] * sy[ys, xs]) / np.maximum(m_at * s_at, 1e-6))
    means = np.bincount(label, weights=cosine, minlength=rows * cols) / np.maximum(counts, 1)
    scored = counts >= config.min_cell_pixels
    cells = np.where(scored, means, np.nan).reshape(rows, cols)
    score = float(cosine.mean()) if len(cosine) else float("nan")
    return FaceAgreement(score, cells, visible)


def face_agrees(view: ModelImage, inliers: int, model2scene: np.ndarray, scene_grey: np.ndarray,
                config: AppearanceConfig, hidden: np.ndarray | None = None) -> bool:
    """Whether the image agrees with the model view over its whole face (:func:`face_agreement`), not only
    where it matched; a rejection is logged at debug with its scores.

    inliers: the instance's (for the message); model2scene, scene_grey, hidden: as :func:`face_agreement`.
    """
    agreement = face_agreement(view.image, scene_grey, model2scene, config, hidden)
    # nan (nothing compared) fails the comparisons: nothing confirms the matches.
    ok = (agreement.score >= config.min_score and agreement.worst_cell >= config.min_cell
          and agreement.visible >= config.min_visible)
    if not ok:
        logger.debug("rejected %s@%g deg (%d inliers): face agreement %.2f (min %.2f), worst cell %.2f "
                     "(min %.2f), %.0f%% of its edges compared (min %.0f%%)", view.object_name, view.angle_deg,
                     inliers, agreement.score, config.min_score, agreement.worst_cell, config.min_cell,
                     100 * agreement.visible, 100 * config.min_visible)
    return ok


def inliers_cover_face(geometry: ModelGeometry, view: int, view_points_px: np.ndarray, inliers_px: np.ndarray,
                       model2scene: np.ndarray, image_shape: tuple[int, ...], config: AppearanceConfig,
                       hidden: np.ndarray | None = None) -> bool:
    """Whether the inliers cover every strip of their face that is in view, in proportion to its keypoints.

    The face is the one of the object's faces (:meth:`ModelGeometry.face_positions`) that holds most
    inliers: one homography fits one face of a box, the part of a cylinder turned towards the camera;
    it is cut into ``cover_strips`` vertical strips. Without the object's shape and size the strips cut
    the view's whole image. geometry: the recogniser's view geometry; view: index into geometry.views;
    view_points_px: Kx2 float all the view's model keypoints (px in the view); inliers_px: Nx2 float the
    detection's inlier keypoints in the view; model2scene: 3x3 float64 homography view px -> image px;
    image_shape: (H, W, ...) of the image; hidden: HxW bool image pixels where something nearer stands
    (their keypoints are not in view). A strip expected to hold ``cover_min_expected`` or more inliers
    that holds fewer than ``cover_min_share`` of them fails; a rejection is logged at debug.
    """
    strips = config.cover_strips
    if not strips or len(view_points_px) == 0 or len(inliers_px) == 0:
        return True
    h, w = image_shape[:2]
    at = cv2.perspectiveTransform(np.asarray(view_points_px, np.float64).reshape(-1, 1, 2), model2scene).reshape(-1, 2)
    u, v = np.round(at[:, 0]).astype(int), np.round(at[:, 1]).astype(int)
    in_view = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    if hidden is not None:
        in_view[in_view] = ~hidden[v[in_view], u[in_view]]
    points_strip, inliers_strip = _strips(geometry, view, view_points_px, inliers_px, strips)
    points_strip = points_strip[in_view & (points_strip >= 0)]
    inliers_strip = inliers_strip[inliers_strip >= 0]
    if len(points_strip) == 0 or len(inliers_strip) == 0:
        return True
    keypoints = np.bincount(points_strip, minlength=strips)
    held = np.bincount(inliers_strip, minlength=strips)
    expected = len(inliers_strip) * keypoints / keypoints.sum()
    uncovered = (expected >= config.cover_min_expected) & (held < config.cover_min_share * expected)
    if uncovered.any():
        m = geometry.views[view]
        logger.debug("rejected %s@%g deg (%d inliers): inliers per strip of its face %s where %s were expected",
                     m.object_name, m.angle_deg, len(inliers_px), held.tolist(), np.round(expected, 1).tolist())
    return not uncovered.any()


def _strips(geometry: ModelGeometry, view: int, points_px: np.ndarray, inliers_px: np.ndarray,
            strips: int) -> tuple[np.ndarray, np.ndarray]:
    """(K int, N int): the strip of the inliers' face under each of the view's keypoints and inliers, -1 off it."""
    faces = geometry.face_positions(view, points_px), geometry.face_positions(view, inliers_px)
    if faces[0] is None or faces[1] is None:
        width = geometry.views[view].image.shape[1]
        return tuple(np.clip((np.asarray(p)[:, 0] * strips // width).astype(int), 0, strips - 1)
                     for p in (points_px, inliers_px))
    (points_face, points_along), (inliers_face, inliers_along) = faces
    on = inliers_face[inliers_face >= 0]
    if len(on) == 0:
        return np.full(len(points_px), -1), np.full(len(inliers_px), -1)
    main = np.bincount(on).argmax()
    return tuple(np.where(face == main, np.minimum((along * strips).astype(int), strips - 1), -1)
                 for face, along in ((points_face, points_along), (inliers_face, inliers_along)))


def nearer_than_keypoints(depth_z_m: np.ndarray | None, keypoints_px: np.ndarray, margin_m: float,
                          compared_z_m: np.ndarray | None = None) -> np.ndarray | None:
    """HxW bool: pixels more than margin_m nearer than the median valid depth at the Nx2 float keypoints (px);
    None without depth there.

    depth_z_m: HxW float depth (metres, NaN where none); compared_z_m: HxW float depth the pixels are judged
    by, when not depth_z_m itself (e.g. :func:`nearest_in_window`'s).
    """
    if depth_z_m is None or len(keypoints_px) == 0:
        return None
    h, w = depth_z_m.shape
    u = np.clip(np.round(keypoints_px[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.round(keypoints_px[:, 1]).astype(int), 0, h - 1)
    z = depth_z_m[v, u]
    z = z[np.isfinite(z)]
    if len(z) == 0:
        return None
    with np.errstate(invalid="ignore"):
        return (depth_z_m if compared_z_m is None else compared_z_m) < float(np.median(z)) - margin_m


def nearest_in_window(depth_z_m: np.ndarray, window_px: int) -> np.ndarray:
    """HxW float32: the nearest valid depth (metres; inf where none) in the window_px x window_px window
    around each pixel of the HxW depth (NaN where none)."""
    far = np.where(np.isfinite(depth_z_m), depth_z_m, np.inf).astype(np.float32)
    return cv2.erode(far, np.ones((window_px, window_px), np.uint8)) if window_px > 1 else far


def verified(geometry: ModelGeometry, view_points_px: Sequence[np.ndarray], matched: Sequence[MatchedDetection],
             image: np.ndarray, depth_z_m: np.ndarray | None, below_inliers: int,
             config: AppearanceConfig) -> list[MatchedDetection]:
    """The detections whose inliers cover their faces (:func:`inliers_cover_face`) and, those with fewer
    than below_inliers inliers, whose faces agree with the image (:func:`face_agrees`).

    geometry: the recogniser's view geometry (its views indexed by ``MatchedDetection.view``); view_points_px: per view,
    its Kx2 float model keypoints (px); image: HxW or HxWx3 uint8 image the detections were found in;
    depth_z_m: HxW float depth (metres, NaN where none) registered to it, or None; where given, what stands
    nearer than a detection's keypoints is not compared (:func:`nearer_than_keypoints`). below_inliers 0:
    no face comparison.
    """
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    views = geometry.views
    nearest = None  # the window's nearest depth, once per image (the coverage test's hidden pixels)
    kept = []
    for m in matched:
        d = m.detection
        weak = d.inliers < below_inliers
        if not weak and not config.cover_strips:
            kept.append(m)
            continue
        h, w = views[m.view].image.shape[:2]
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
        model2scene = cv2.getPerspectiveTransform(corners, d.quad_px.astype(np.float32)).astype(np.float64)
        if depth_z_m is not None and nearest is None:
            nearest = nearest_in_window(depth_z_m, config.cover_window_px)
        behind = nearer_than_keypoints(depth_z_m, m.scene_px, config.nearer_m, nearest)
        if not inliers_cover_face(geometry, m.view, view_points_px[m.view], m.model_px, model2scene, grey.shape,
                                  config, behind):
            continue
        if weak and not face_agrees(views[m.view], d.inliers, model2scene, grey, config,
                                    nearer_than_keypoints(depth_z_m, m.scene_px, config.nearer_m)):
            continue
        kept.append(m)
    return kept
