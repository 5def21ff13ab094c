"""Texture-less objects found by their outline: blobs standing on the shelf floor, matched by size, shape and colour.

After seed 000 (Astua et al. 2014: contours plus per-object thresholds). A
plain one-colour pack gives SURF nothing to match, but stereo still sees it
stand out of the shelf, and the database knows its size, its outline from
every model view, and its colour. Per frame:

1. **Standing pixels** (at half resolution): those whose stereo point lies
   inside the compartment, above its floor and in front of its back wall
   (shelf frame, from ``cam2shelf``), joined with the pixels without depth
   closed in by them (plain faces leave holes in the disparity), less the
   pixels on a depth step.
2. **Blobs, per model.** The standing pixels of the model's chromaticity
   (colour with the brightness divided out: lamp, exposure and vignetting
   change brightness, not chromaticity) and of a brightness within a wide
   band around the model's, split into connected regions of at least
   ``min_area_px``. Columns where the surface goes on above the top edge at
   the blob's depth are cut away (a plain band of a larger printed face); the
   blob grows upward through its colour where stereo left its top rows
   without depth.
3. **Size.** The blob's top edge must stand at the model's height above the
   floor (the camera looks at the shelf from the front and slightly down, so
   the top edge is the part least often hidden): the height must lie between
   the blob's highest stereo points and the ray through its outline's top at
   the depth next to it. The blob must be no wider or taller than the
   model's outline.
4. **Outline.** Each model view's silhouette, scaled to the blob's depth,
   is slid along the blob's top edge; the best placement must hold nearly
   all of the blob and cover a fair share of the silhouette (at least half
   visible). Its view angle becomes the detection's.

Each match becomes a :class:`~clutter_search.interfaces.Detection` with
``source="contour"`` (no inliers; its quad the box of the placed silhouette,
the hidden part too, so the obstacle check sees what stands in front; its
centroid the blob's), located by
:func:`~clutter_search.localization.localise` like a SURF detection.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from clutter_search.interfaces import DepthImage, Detection, ShelfGeometry
from clutter_search.objectdb.database import ObjectDB, ObjectDBError

logger = logging.getLogger(__name__)

__all__ = ["ContourConfig", "ContourModel", "ContourRecognizer", "ContourView", "contour_models", "width_across_m"]


@dataclass(frozen=True)
class ContourView:
    """One model view's outline.

    mask: hxw bool, True on the object (the view's silhouette, cropped).
    angle_deg: the view's angle (the model views' convention).
    metres_per_px: size of one mask pixel on the object, metres (the view's
    distance over its focal length).
    """

    angle_deg: float
    mask: np.ndarray
    metres_per_px: float


@dataclass(frozen=True)
class ContourModel:
    """A texture-less database entry: its name, shape, size (w, d, h metres), colour and outlines."""

    name: str
    shape: str
    size_m: tuple[float, float, float]
    #: Mean BGR of the object's pixels in the model views (0..255), under the database's light.
    colour_bgr: tuple[float, float, float]
    views: tuple[ContourView, ...]

    @classmethod
    def from_views(cls, name: str, shape: str, size_m: tuple[float, float, float],
                   views: Sequence[tuple[float, np.ndarray, np.ndarray]]) -> ContourModel:
        """The model of an entry's views: (angle_deg, hxwx3 uint8 BGR image, hxw bool silhouette) each.

        Each view's scale comes from the object's known width across the line of sight at the view's angle
        over its silhouette's width (views are far enough for a parallel projection), so no focal length is
        needed. The colour is the mean of every silhouette pixel of every view. ValueError naming the entry
        and view when a silhouette is empty or does not fit its image.
        """
        pixels, outlines = [], []
        for angle, bgr, mask in views:
            mask = np.asarray(mask, bool)
            if mask.shape != bgr.shape[:2] or not mask.any():
                raise ValueError(f"{name} view {angle:g} deg: silhouette {mask.shape} with {int(mask.sum())} "
                                 f"object pixels; expected a non-empty mask of the image's size {bgr.shape[:2]}")
            ys, xs = np.nonzero(mask)
            pixels.append(bgr[mask].astype(np.float64))
            across = width_across_m(shape, size_m, float(angle))
            outlines.append(ContourView(float(angle), mask[ys.min():ys.max() + 1, xs.min():xs.max() + 1],
                                        across / float(xs.max() - xs.min() + 1)))
        colour = np.concatenate(pixels).mean(axis=0)
        return cls(name, shape, tuple(size_m), tuple(float(c) for c in colour), tuple(outlines))

    @property
    def chroma(self) -> np.ndarray:
        """(3,) float: colour / sum of its channels."""
        c = np.asarray(self.colour_bgr, np.float64)
        return c / max(c.sum(), 1e-6)


def width_across_m(shape: str, size_m: tuple[float, float, float], angle_deg: float) -> float:
    """How wide the object looks across the line of sight when turned by angle_deg, metres (parallel view).

    Box: its (width, depth) rectangle's extent; cylinder: the diameter.
    """
    if shape == "cylinder":
        return float(size_m[0])
    a = math.radians(angle_deg)
    return abs(size_m[0] * math.cos(a)) + abs(size_m[1] * math.sin(a))


@dataclass(frozen=True)
class ContourConfig:
    """Thresholds of the contour recogniser (shared by every texture-less model)."""

    #: Stereo points this far above the compartment floor stand on it, metres.
    floor_margin_m: float = 0.012
    #: ... and this far inside the side walls and in front of the back wall.
    wall_margin_m: float = 0.012
    #: Neighbouring pixels whose depths differ by more than this lie on different surfaces, metres.
    depth_step_m: float = 0.012
    #: Smallest blob looked at, pixels at 1024 px image width (scaled with the area).
    min_area_px: int = 500
    #: Blobs are cut and measured at about this image width, pixels (an integer fraction of the image's).
    work_width_px: int = 512
    #: A pixel has the model's colour when its chromaticity is this near (sum of absolute differences).
    chroma_tol: float = 0.05
    #: A pixel's brightness over the model's must lie in this band (lamp, exposure, vignetting, shading).
    brightness_range: tuple[float, float] = (0.5, 1.7)
    #: Valid stereo points needed in a blob (share of its pixels) to measure it.
    depth_share_min: float = 0.15
    #: A blob grows upward through at most this many pixels of its colour that lack depth (its top rows,
    #: which stereo leaves without depth or cuts at the edge's depth step), working pixels.
    grow_up_rows: int = 12
    #: The model's height must lie within this of the blob's top edge (between its two estimates), metres.
    height_tol_m: float = 0.012
    #: At the best placement, this share of the blob must lie inside the scaled silhouette ...
    inside_min: float = 0.88
    #: ... and the blob must cover this share of the silhouette.
    cover_min: float = 0.25


@dataclass(frozen=True)
class _Scene:
    """A frame at the working resolution, cut to the box of its standing pixels (hxw)."""

    candidate: np.ndarray  # hxw bool: may stand on the floor (not known background), not on a depth step
    z: np.ndarray  # hxw float32 depth, NaN without
    zs: np.ndarray  # hxw float32 height above the floor of each stereo point, metres
    chroma: np.ndarray  # hxwx3 float32 colour over its channel sum
    brightness: np.ndarray  # hxw float32 channel sum
    K: np.ndarray  # 3x3 intrinsics of the working resolution (full image, not the box)
    factor: int  # full-resolution pixels per working pixel
    offset: tuple[int, int]  # (x, y) of the box in working pixels
    min_area: float  # smallest blob, working pixels


@dataclass(frozen=True)
class _Blob:
    mask: np.ndarray  # hxw bool inside its bounding box
    x0: int
    y0: int
    z_m: float  # median depth of its valid points
    top_m: float  # top edge above the floor by the ray through the outline's edge, metres (an upper bound)
    top_low_m: float  # the same from its own stereo points (97th percentile of their heights; a lower bound)


class ContourRecognizer:
    """Finds texture-less models in a frame (see the module docstring).

    models: the texture-less database entries; shelf: the compartment;
    cam2shelf: 4x4 float64 rectified left camera -> shelf frame.
    """

    def __init__(self, models: Sequence[ContourModel], shelf: ShelfGeometry, cam2shelf: np.ndarray,
                 config: ContourConfig | None = None) -> None:
        self.models = tuple(models)
        self.shelf = shelf
        self.cam2shelf = np.asarray(cam2shelf, np.float64)
        self.config = config or ContourConfig()

    def detect(self, image: np.ndarray, depth: DepthImage, first_instance: dict[str, int] | None = None
               ) -> list[Detection]:
        """Detections (``source="contour"``) in the HxWx3 uint8 BGR rectified left image with its depth.

        first_instance: name -> the first free instance number (after the SURF detections of the frame).
        A blob that two models fit goes to the better fit.
        """
        if not self.models:
            return []
        scene = self._scene(image, depth)
        if scene is None:
            return []
        fits: list[tuple[float, ContourModel, float, tuple[float, float, float, float], _Blob]] = []
        for model in self.models:
            for blob in self._blobs(scene, model):
                fit = self._fit(blob, model, scene.K)
                if fit is not None:
                    fits.append((fit[0], model, fit[1], fit[2], blob))
        fits.sort(key=lambda f: -f[0])
        taken = np.zeros(scene.z.shape, bool)
        counts = dict(first_instance or {})
        out = []
        f, (ox, oy) = scene.factor, scene.offset
        for score, model, angle, box, blob in fits:
            h, w = blob.mask.shape
            window = taken[blob.y0:blob.y0 + h, blob.x0:blob.x0 + w]
            if (window & blob.mask).sum() > 0.2 * blob.mask.sum():
                continue  # the pixels of a better fit
            window |= blob.mask
            ys, xs = np.nonzero(blob.mask)
            x0, y0 = (blob.x0 + ox) * f, (blob.y0 + oy) * f  # full-resolution pixels
            # the quad: the whole placed silhouette, hidden parts too (the obstacle check looks for what hides it)
            bx0, by0, bx1, by1 = (x0 + box[0] * f, y0 + box[1] * f, x0 + box[2] * f, y0 + box[3] * f)
            quad = np.array([[bx0, by0], [bx1, by0], [bx1, by1], [bx0, by1]], np.float64)
            centroid = (x0 + (xs.mean() + 0.5) * f - 0.5, y0 + (ys.mean() + 0.5) * f - 0.5)
            instance = counts.get(model.name, 0)
            counts[model.name] = instance + 1
            out.append(Detection(object_name=model.name, instance=instance, view_angle_deg=float(angle), inliers=0,
                                 quad_px=quad, centroid_px=(float(centroid[0]), float(centroid[1])),
                                 source="contour"))
            logger.debug("contour: %s#%d at %.2f m, top %.3f m, score %.2f, view %.0f deg", model.name, instance,
                         blob.z_m, blob.top_m, score, angle)
        return out

    # -- blobs ------------------------------------------------------------

    def _scene(self, image: np.ndarray, depth: DepthImage) -> _Scene | None:
        """What every model's blobs are cut from, at the working resolution and within the standing pixels' box:
        the pixels that may stand on the floor, their depths and heights, their colour. None: nothing stands."""
        c = self.config
        f = max(1, round(depth.z_m.shape[1] / c.work_width_px))
        H, W = (n // f * f for n in depth.z_m.shape)  # whole working pixels only (image and depth alike)
        image = image[:H, :W]
        z = np.where(depth.valid[:H, :W], depth.z_m[:H, :W], np.nan).astype(np.float32)[::f, ::f]
        h, w = z.shape
        K = depth.K.copy()
        K[:2] /= f
        K[0, 2], K[1, 2] = (depth.K[0, 2] + 0.5) / f - 0.5, (depth.K[1, 2] + 0.5) / f - 0.5
        u = (np.arange(w, dtype=np.float32) - K[0, 2]) / K[0, 0]
        v = (np.arange(h, dtype=np.float32) - K[1, 2]) / K[1, 1]
        R, t = self.cam2shelf[:3, :3].astype(np.float32), self.cam2shelf[:3, 3].astype(np.float32)
        # shelf-frame coordinates of every pixel's stereo point (NaN without depth)
        xs = (R[0, 0] * u[None, :] + R[0, 1] * v[:, None] + R[0, 2]) * z + t[0]
        ys = (R[1, 0] * u[None, :] + R[1, 1] * v[:, None] + R[1, 2]) * z + t[1]
        zs = (R[2, 0] * u[None, :] + R[2, 1] * v[:, None] + R[2, 2]) * z + t[2]
        m, s = c.wall_margin_m, self.shelf
        with np.errstate(invalid="ignore"):
            standing = ((zs > c.floor_margin_m) & (zs < s.height_m - m) & (xs > m) & (xs < s.width_m - m)
                        & (ys < s.depth_m - m) & (ys > -0.05))
        rows, cols = np.nonzero(standing)
        if rows.size == 0:
            return None
        pad = 8
        r0, r1 = max(0, rows.min() - pad), min(h, rows.max() + 1 + pad)
        c0, c1 = max(0, cols.min() - pad), min(w, cols.max() + 1 + pad)
        box = (slice(r0, r1), slice(c0, c1))
        z, zs, standing = z[box], zs[box], standing[box]
        background = np.isfinite(z) & ~standing
        with np.errstate(invalid="ignore"):
            step = np.zeros(z.shape, bool)
            step[:, 1:] |= np.abs(np.diff(z, axis=1)) > c.depth_step_m
            step[1:, :] |= np.abs(np.diff(z, axis=0)) > c.depth_step_m
        # holes of plain faces: pixels without depth closed in by standing ones (a closing keeps every standing one)
        filled = cv2.morphologyEx(standing.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
        candidate = filled & ~background & ~(cv2.dilate(step.astype(np.uint8), np.ones((3, 3))) > 0)
        small = cv2.resize(image, (W // f, H // f), interpolation=cv2.INTER_AREA)
        bgr = small[box].astype(np.float32)
        brightness = bgr.sum(axis=2)
        chroma = bgr / np.maximum(brightness, 1.0)[:, :, None]
        return _Scene(candidate=candidate, z=z, zs=zs, chroma=chroma, brightness=brightness, K=K,
                      factor=f, offset=(int(c0), int(r0)), min_area=c.min_area_px * (w / 1024.0) ** 2)

    def _blobs(self, scene: _Scene, model: ContourModel) -> list[_Blob]:
        """The connected regions of standing pixels in the model's colour, cut along depth steps."""
        c = self.config
        ratio = scene.brightness / max(float(sum(model.colour_bgr)), 1.0)
        colour = ((np.abs(scene.chroma - model.chroma).sum(axis=2) < c.chroma_tol)
                  & (ratio >= c.brightness_range[0]) & (ratio <= c.brightness_range[1]))
        # a few off pixels (noise, a seam) inside a face do not split it
        colour = cv2.morphologyEx(colour.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
        n, labels, stats, _ = cv2.connectedComponentsWithStats((scene.candidate & colour).astype(np.uint8),
                                                               connectivity=4)
        blobs = []
        for label in range(1, n):
            x0, y0, bw, bh, area = stats[label]
            if area < scene.min_area:
                continue
            mask = labels[y0:y0 + bh, x0:x0 + bw] == label
            zb = scene.z[y0:y0 + bh, x0:x0 + bw][mask]
            ok = np.isfinite(zb)
            if ok.sum() < max(8, c.depth_share_min * area):
                continue
            z_m = float(np.median(zb[ok]))
            trimmed = _without_patch_columns(scene.z, mask, int(x0), int(y0), z_m, c.depth_step_m)
            if trimmed is None:
                continue  # all of it a patch inside a larger face: the surface goes on above its top edge
            mask, dx, dy = trimmed
            if mask.sum() < scene.min_area:
                continue
            mask, bx, by = _grown_up(mask, int(x0) + dx, int(y0) + dy, colour, scene.z, c.grow_up_rows)
            h, w = mask.shape
            window = (slice(by, by + h), slice(bx, bx + w))
            depths, heights = scene.z[window][mask], scene.zs[window][mask]
            kept = np.isfinite(depths)
            if kept.sum() < 8:  # the columns with depth were the ones cut away
                continue
            blobs.append(_Blob(mask=mask, x0=bx, y0=by, z_m=float(np.median(depths[kept])),
                               top_m=self._top_height(scene, mask, bx, by),
                               top_low_m=float(np.percentile(heights[kept], 97))))
        return blobs

    def _top_height(self, scene: _Scene, mask: np.ndarray, x0: int, y0: int, rows_per_column: int = 3) -> float:
        """Height above the floor of the blob's top edge, metres: the ray through the edge (the median over
        the columns of each column's first row) at the depth next to the edge (the median of each column's
        first ``rows_per_column`` depths from the top). Stereo depth bleeds across an edge, the image's edge
        does not; and the depth next to it is the edge's own, also where the camera sees a top face from
        above (its far edge is the outline's top)."""
        bh, bw = mask.shape
        columns = np.flatnonzero(mask.any(axis=0))
        rows = mask[:, columns].argmax(axis=0)
        v_top = y0 + float(np.median(rows)) - 0.5  # the edge, half a pixel above the first row's centre
        u_mid = x0 + float(np.median(columns))
        z = np.where(mask, scene.z[y0:y0 + bh, x0:x0 + bw], np.nan)
        near_edge = []
        for col in columns:
            finite = z[:, col][np.isfinite(z[:, col])]
            near_edge.extend(finite[:rows_per_column])
        if not near_edge:
            return float("nan")
        ox, oy = scene.offset
        ray = np.linalg.solve(scene.K, [u_mid + ox, v_top + oy, 1.0])
        point = self.cam2shelf[:3, :3] @ (ray * float(np.median(near_edge))) + self.cam2shelf[:3, 3]
        return float(point[2])

    # -- matching ---------------------------------------------------------

    def _fit(self, blob: _Blob, model: ContourModel, K: np.ndarray
             ) -> tuple[float, float, tuple[float, float, float, float]] | None:
        """(score, view angle, the placed silhouette's box in the blob's pixels) of the model's best outline
        fit to the blob, or None when a check fails."""
        c = self.config
        # the top edge lies between the blob's highest stereo points (its top rows may lack depth) and the
        # ray through its outline at the depth next to the edge (too high where a top face is seen from above)
        low, high = min(blob.top_low_m, blob.top_m), max(blob.top_low_m, blob.top_m)
        height_error = max(0.0, low - model.size_m[2], model.size_m[2] - high)
        if height_error > c.height_tol_m:
            return None
        metres_per_px = blob.z_m / K[0, 0]
        best = None
        for view in model.views:
            fit = _outline_fit(blob.mask, view, metres_per_px)
            if fit is None:
                continue
            inside, cover, box = fit
            if inside >= c.inside_min and cover >= c.cover_min:
                score = inside + cover - height_error / c.height_tol_m
                if best is None or score > best[0]:
                    best = (score, view.angle_deg, box)
        return best


def _grown_up(mask: np.ndarray, x0: int, y0: int, colour: np.ndarray, z: np.ndarray,
              max_rows: int) -> tuple[np.ndarray, int, int]:
    """The blob grown upward, column by column, through up to max_rows pixels of the model's colour without
    depth; its new mask and (x0, y0).

    Stereo leaves a plain face's top rows without depth or cuts them off at the depth step of its top
    edge, so the standing pixels stop short of the edge; the colour does not.
    """
    h, w = mask.shape
    columns = np.flatnonzero(mask.any(axis=0))
    tops = mask[:, columns].argmax(axis=0)
    new_tops = tops.copy()
    for i, (col, top) in enumerate(zip(columns, tops)):
        row = y0 + top - 1
        while row >= 0 and y0 + top - row <= max_rows and colour[row, x0 + col] and not np.isfinite(z[row, x0 + col]):
            row -= 1
        new_tops[i] = row + 1 - y0
    lift = int(max(0, -new_tops.min()))
    grown = np.zeros((h + lift, w), bool)
    grown[lift:] = mask
    for col, top, new in zip(columns, tops, new_tops):
        grown[new + lift:top + lift, col] = True
    return grown, x0, y0 - lift


def _without_patch_columns(z: np.ndarray, mask: np.ndarray, x0: int, y0: int, z_m: float, step_m: float,
                           rows: int = 3) -> tuple[np.ndarray, int, int] | None:
    """The blob without its columns where the surface goes on above the top edge, cropped, and its shift (x, y).

    Per column, ``rows`` pixels above the blob's first row, the row right above it left out (stereo depth
    bleeds across an edge by a pixel): the surface goes on when most of those with depth lie within step_m
    of z_m. An object's top edge has something farther, nearer or nothing
    above it; a plain patch of a larger face (a label's white band next to a white tub) has more of its
    own face. Those columns go, the widest run of the others stays; None when none stay.
    """
    columns = np.flatnonzero(mask.any(axis=0))
    tops = y0 + mask[:, columns].argmax(axis=0)
    keep = np.zeros(mask.shape[1], bool)
    for col, top in zip(columns, tops):
        above = z[max(0, top - rows - 1):max(0, top - 1), col + x0]
        above = above[np.isfinite(above)]
        keep[col] = above.size == 0 or np.mean(np.abs(above - z_m) < step_m) <= 0.5
    if not keep.any():
        return None
    # the widest run of kept columns
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    starts, ends = edges[::2], edges[1::2]
    widest = int(np.argmax(ends - starts))
    a, b = int(starts[widest]), int(ends[widest])
    rows_kept = np.flatnonzero(mask[:, a:b].any(axis=1))
    return mask[rows_kept[0]:rows_kept[-1] + 1, a:b], a, int(rows_kept[0])


def _outline_fit(blob: np.ndarray, view: ContourView, metres_per_px: float,
                 cell_m: float = 0.004) -> tuple[float, float, tuple[float, float, float, float]] | None:
    """(share of the blob inside, share of the silhouette covered, the silhouette's box) at the best placement
    along the top edge; the box (x0, y0, x1, y1) in the blob's pixels, relative to its mask's corner.

    Both outlines are resampled to square cells of cell_m metres (the blob at
    metres_per_px, its depth over the focal length; the silhouette at its
    view's), so a fit costs the same at any distance and resolution.
    Placements keep the silhouette's top within a cell of the blob's and slide
    it sideways wherever it overlaps. None when the blob is wider or taller
    than the silhouette allows.
    """
    blob_cells = _to_cells(blob, metres_per_px / cell_m)
    sil = _to_cells(view.mask, view.metres_per_px / cell_m)
    bh, bw = blob_cells.shape
    sh, sw = sil.shape
    if bw > sw * 1.1 + 1 or bh > sh * 1.1 + 1:
        return None
    slack = 1
    # the silhouette in a canvas the blob slides over: blob placements from the silhouette's left to right
    canvas = np.zeros((sh + 2 * slack + bh, sw + 2 * bw), np.float32)
    canvas[slack:slack + sh, bw:bw + sw] = sil
    scores = cv2.matchTemplate(canvas, blob_cells, cv2.TM_CCORR)[: 2 * slack + 1]
    row, col = np.unravel_index(int(np.argmax(scores)), scores.shape)
    overlap = float(scores[row, col])
    px = cell_m / metres_per_px  # blob pixels per cell
    box = ((bw - col) * px, (slack - row) * px, (bw - col + sw) * px, (slack - row + sh) * px)
    return overlap / max(float(blob_cells.sum()), 1.0), overlap / max(float(sil.sum()), 1.0), box


def _to_cells(mask: np.ndarray, scale: float) -> np.ndarray:
    """hxw bool mask resampled by scale (cells per pixel), float32 0/1 by majority."""
    h, w = mask.shape
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    cells = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    return (cells >= 0.5).astype(np.float32)


@lru_cache(maxsize=4)
def contour_models(db: ObjectDB) -> tuple[ContourModel, ...]:
    """The texture-less entries of ``db`` as contour models (each view's image and silhouette read from disk).

    Kept per database (evaluation workers build many episodes on one). ObjectDBError naming the file when an
    image or a silhouette cannot be read.
    """
    models = []
    for entry in db:
        if not entry.textureless:
            continue
        views = []
        for i, view in enumerate(entry.views):
            image_path, mask_path = db.image_path(view), db.mask_path(view)
            image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
            mask = None if mask_path is None else cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
            if image is None or mask is None:
                what, path = ("image", image_path) if image is None else ("mask", mask_path)
                raise ObjectDBError(db.path, f"{entry.name}.views[{i}].{what}", "a file OpenCV can read",
                                    got=str(path))
            views.append((view.angle_deg, image, mask > 127))
        models.append(ContourModel.from_views(entry.name, entry.shape, entry.size_m, views))
    return tuple(models)
