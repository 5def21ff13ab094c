"""Instances of one model view among its matches in the scene, each checked for plausibility.

Part of :class:`~clutter_search.recognition.Recognizer`: given the matches of
one model view (model and scene keypoints, px), repeated RANSAC fits (or the
thesis's corner boxes, ``grouping="boxes"``) each take their inliers as one
instance; a fit is a similarity transform of the view, or a homography when
enough inliers support one, and an instance whose transform is no plausible
image of the view (mirrored, not convex, too small, too skewed, turned too
far, inliers too clustered) is dropped.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import cv2
import numpy as np

from clutter_search.model_features import ModelImage

if TYPE_CHECKING:  # the recogniser's config, passed in by the recogniser itself
    from clutter_search.recognition import RecognitionConfig

logger = logging.getLogger(__name__)


def view_instances(config: RecognitionConfig, view: ModelImage, scene_pts: np.ndarray, model_pts: np.ndarray,
                   scale: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The plausible instances of ``view`` among N matches, in the order found.

    scene_pts, model_pts: Nx2 float64 matched keypoints in the scene and in
    the view's image, px; scale: N scene over model keypoint sizes (only the
    "boxes" grouping uses them). Returns per instance (3x3 float64 model view
    -> scene transform, N bool inlier mask, 4x2 float64 scene quad of the
    view's image corners, px).
    """
    fit = _ViewFit(config, view)
    groups = fit.ransac_groups(scene_pts, model_pts) if config.grouping == "ransac" \
        else fit.box_groups(scene_pts, model_pts, scale)
    out = []
    for H, inl in groups:
        quad = fit.quad(H)
        if fit.plausible(H, quad, scene_pts[inl]):
            out.append((H, inl, quad))
    return out


class _ViewFit:
    """The fits of one model view: the config, the view, and its image corners (4x2 float64 px)."""

    def __init__(self, config: RecognitionConfig, view: ModelImage) -> None:
        self.config = config
        self.view = view
        h, w = view.image.shape[:2]
        self.corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)

    def fit(self, scene_pts: np.ndarray, model_pts: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """Model view -> scene transform (3x3) and inlier mask.

        A similarity (scale, rotation, shift) first: it needs two points and
        stays sane when the inliers cluster on one label. With enough inliers
        a homography replaces it if it explains at least as many and is plausible.
        """
        cfg = self.config
        mp, sp = model_pts.reshape(-1, 1, 2), scene_pts.reshape(-1, 1, 2)
        A, inl = cv2.estimateAffinePartial2D(mp, sp, method=cv2.RANSAC, ransacReprojThreshold=cfg.ransac_reproj_px,
                                             maxIters=2000, confidence=0.995, refineIters=10)
        if A is None:
            return None, np.zeros(len(scene_pts), bool)
        H = np.vstack([A, [0.0, 0.0, 1.0]])
        inl = inl.ravel().astype(bool)
        if cfg.homography_min_inliers and inl.sum() >= cfg.homography_min_inliers:
            Hh, inl_h = cv2.findHomography(mp, sp, cv2.RANSAC, cfg.ransac_reproj_px, maxIters=2000, confidence=0.995)
            if Hh is not None:
                inl_h = inl_h.ravel().astype(bool)
                if inl_h.sum() >= inl.sum() and not self.implausible(Hh, self.quad(Hh), scene_pts[inl_h]):
                    return Hh, inl_h
        return H, inl

    def quad(self, H: np.ndarray) -> np.ndarray:
        """4x2 float64 scene px of the view's image corners under the 3x3 transform H."""
        return cv2.perspectiveTransform(self.corners.reshape(-1, 1, 2), H).reshape(4, 2)

    def ransac_groups(self, scene_pts: np.ndarray, model_pts: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """(transform, N bool inliers) per instance: each fit on the matches the earlier ones left."""
        cfg = self.config
        remaining = np.ones(len(scene_pts), bool)
        groups = []
        while remaining.sum() >= cfg.min_inliers and len(groups) < cfg.max_instances:
            sel = np.flatnonzero(remaining)
            H, inl = self.fit(scene_pts[sel], model_pts[sel])
            if H is None or inl.sum() < cfg.min_inliers:
                if not groups:
                    m = self.view
                    logger.debug("%s@%g deg: %d matches, best fit has %d inliers", m.object_name,
                                 m.angle_deg, len(sel), int(inl.sum()))
                break
            mask = np.zeros(len(scene_pts), bool)
            mask[sel[inl]] = True
            # Each scene point belongs to one instance: the next fit sees the rest.
            remaining &= ~mask
            groups.append((H, mask))
        return groups

    def box_groups(self, scene_pts: np.ndarray, model_pts: np.ndarray,
                   scale: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Thesis 4.0.2: shift each match to the model's top-left corner, bin in box_px boxes.

        The shift is scaled by the keypoint size ratio (the thesis assumed
        the model's scale); a box's members are the votes within box_px of
        the fullest bin's median vote, so a cluster on a bin border stays whole.
        """
        cfg = self.config
        if scale is None or len(scale) != len(model_pts):
            scale = np.ones(len(model_pts))
        corner = scene_pts - scale[:, None] * model_pts
        free = np.ones(len(corner), bool)
        groups = []
        while free.sum() >= cfg.min_inliers and len(groups) < cfg.max_instances:
            idx = np.flatnonzero(free)
            bins = np.floor(corner[idx] / cfg.box_px).astype(np.int64)
            keys, inverse, counts = np.unique(bins, axis=0, return_inverse=True, return_counts=True)
            peak = np.argmax(counts)
            centre = np.median(corner[idx[inverse.ravel() == peak]], axis=0)
            members = idx[np.abs(corner[idx] - centre).max(axis=1) <= cfg.box_px]
            free[members] = False
            if len(members) < cfg.min_inliers:
                if counts[peak] < cfg.min_inliers:
                    break
                continue
            H, inl = self.fit(scene_pts[members], model_pts[members])
            if H is None or inl.sum() < cfg.min_inliers:
                continue
            mask = np.zeros(len(scene_pts), bool)
            mask[members[inl]] = True
            groups.append((H, mask))
        return groups

    def plausible(self, H: np.ndarray, quad: np.ndarray, inlier_pts: np.ndarray) -> bool:
        """Whether the transform is a plausible image of the view (the reason it is not is logged)."""
        reason = self.implausible(H, quad, inlier_pts)
        if reason:
            m = self.view
            logger.debug("rejected %s@%g deg (%d inliers): %s", m.object_name, m.angle_deg, len(inlier_pts), reason)
        return not reason

    def implausible(self, H: np.ndarray, quad: np.ndarray, inlier_pts: np.ndarray) -> str:
        """Why the homography is no plausible image of the model view ('' when it is)."""
        cfg = self.config
        if not np.all(np.isfinite(quad)) or np.linalg.det(H[:2, :2]) <= 0:
            return "mirrored or degenerate"
        if not cv2.isContourConvex(quad.astype(np.float32).reshape(-1, 1, 2)):
            return "quad not convex"
        area = cv2.contourArea(quad.astype(np.float32))
        model = self.corners
        model_area = model[2, 0] * model[2, 1]
        if area < cfg.min_area_px:
            return f"area {area:.0f} px < {cfg.min_area_px:.0f}"
        scale = np.sqrt(area / model_area)
        if not cfg.scale_range[0] <= scale <= cfg.scale_range[1]:
            return f"scale {scale:.2f} outside {cfg.scale_range}"
        sides = np.linalg.norm(np.roll(quad, -1, axis=0) - quad, axis=1)
        skew = max(sides[0] / sides[2], sides[2] / sides[0], sides[1] / sides[3], sides[3] / sides[1])
        if skew > cfg.max_skew:
            return f"opposite sides differ {skew:.1f}x"
        aspect_model = model[2, 0] / model[2, 1]
        aspect = (sides[0] + sides[2]) / (sides[1] + sides[3])
        if not 1 / cfg.max_skew <= aspect / aspect_model <= cfg.max_skew:
            return f"aspect changed {aspect / aspect_model:.2f}x"
        top = quad[1] - quad[0]
        rotation = abs(np.degrees(np.arctan2(top[1], top[0])))
        if rotation > cfg.max_rotation_deg:
            return f"turned {rotation:.0f} deg in the image"
        if np.allclose(H[2], [0.0, 0.0, 1.0]) and np.isclose(sides[0], sides[2]):
            return ""  # a similarity: no extrapolation risk from clustered inliers
        # Inliers must spread over the object, not sit in one corner of a wild homography.
        mp = cv2.perspectiveTransform(inlier_pts.reshape(-1, 1, 2), np.linalg.inv(H)).reshape(-1, 2)
        spread = min(np.ptp(mp[:, 0]) / model[2, 0], np.ptp(mp[:, 1]) / model[2, 1])
        if spread < cfg.min_inlier_spread:
            return f"inliers span only {spread:.2f} of the model"
        return ""
