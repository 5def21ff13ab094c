"""Recognise known objects in the left image by local features (thesis 4.0.2, 4.0.7, 5.1).

The thesis matched the scene against every model image in turn and split
instances by binning matched points in 40x40 px boxes. Here:

- every model view's features are computed once and cached on disk, keyed
  by the image content and the feature parameters
  (:class:`~clutter_search.model_features.ModelFeatureCache`);
- the scene descriptors are matched against all model views in one k-NN
  query of one index over the stacked model descriptors, with a ratio test
  against the nearest descriptor of a *different object* (views of the same
  object share features, so a plain 1st/2nd ratio would reject them);
- per view, instances are found by repeated RANSAC homographies, each
  removing its inliers (default), or by the thesis's corner-box binning;
- the views of one object that found the same instance compete; the view
  with the most inliers wins and its angle is the yaw estimate (to +-15 deg
  with views every 30 deg); with the object's shape and size known, each
  match also tells where on the object's outline (object frame, metres) its
  model keypoint lies (``Recognizer.geometry``, a
  :class:`~clutter_search.model_geometry.ModelGeometry`), from which
  localization fits the yaw to the stereo points to a few degrees;
- homographies that are not plausible images of the model (not convex, too
  small, too skewed, mirrored, too few or too clustered inliers) are dropped;
- an instance with few inliers must also agree with its model view over the
  whole face, not only where it matched (:mod:`~clutter_search.appearance_check`).
"""

from __future__ import annotations

import dataclasses

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from clutter_search.appearance_check import AppearanceConfig, face_agrees, inliers_cover_face, verified
from clutter_search.features import Feature, create_feature
from clutter_search.interfaces import Detection
from clutter_search.model_features import (
    ModelFeatureCache,
    ModelImage,
    RecognitionError,
    default_cache_dir,
    model_images_from_db,
)
from clutter_search.model_geometry import ModelGeometry
from clutter_search.recognition_instances import view_instances

logger = logging.getLogger(__name__)

#: Per-extractor defaults of the scene's keyword arguments (SURF: hessianThreshold 400, see docs/decisions.md).
_DEFAULT_FEATURE_PARAMS: dict[str, tuple[tuple[str, Any], ...]] = {"surf": (("hessianThreshold", 400.0),)}


@dataclass(frozen=True)
class RecognitionConfig:
    """Parameters of the recogniser; pixels are scene-image pixels unless a field says otherwise."""

    #: Extractor name for ``features.create_feature``.
    feature: str = "surf"
    #: Keyword arguments of the scene's extractor; None: ``_DEFAULT_FEATURE_PARAMS`` of the extractor.
    feature_params: tuple[tuple[str, Any], ...] | None = None
    #: Keyword arguments of the model views' extractor; None: the scene's.
    model_feature_params: tuple[tuple[str, Any], ...] | None = None
    #: Ratio-test threshold against the nearest descriptor of another object, in (0, 1].
    ratio: float = 0.8
    #: k of the k-NN query.
    neighbours: int = 8
    #: "ransac" (repeated RANSAC fits) or "boxes" (thesis 4.0.2: bins of the model corner each match predicts).
    grouping: str = "ransac"
    #: Side of the "boxes" grouping's square bins, px.
    box_px: int = 40
    #: Inliers of the smallest accepted instance (at least 4, a homography).
    min_inliers: int = 5
    #: An instance's inliers must be at least this share of the scene keypoints inside its quad.
    min_inlier_fraction: float = 0.02
    #: Each instance is a similarity transform of the model view, replaced by a homography when at
    #: least this many inliers support one (0: never).
    homography_min_inliers: int = 15
    #: RANSAC inlier threshold, px.
    ransac_reproj_px: float = 4.0
    #: Largest in-image turn of an instance, degrees (objects stand upright).
    max_rotation_deg: float = 40.0
    #: Most instances per object view.
    max_instances: int = 6
    #: Smallest quad area, px^2 (a homography sanity limit, as the next three).
    min_area_px: float = 300.0
    #: (low, high) scale of the quad: sqrt of its area over the model image's.
    scale_range: tuple[float, float] = (0.15, 4.0)
    #: Largest ratio of opposite quad sides, and of the quad's aspect to the model image's.
    max_skew: float = 2.5
    #: A homography's inliers must span at least this fraction of the model image in both directions.
    min_inlier_spread: float = 0.2
    #: Candidates of one object whose quads overlap by more than this IoU are one instance.
    overlap_iou: float = 0.3
    #: FLANN checks of the k-NN query (float descriptors).
    flann_checks: int = 32
    #: FLANN randomised kd-trees of the index (float descriptors).
    flann_trees: int = 4
    #: Report the yaw between the best view and its neighbours (a parabola through the inlier counts
    #: of the views that found the same instance) instead of the best view's own angle.
    interpolate_angle: bool = True
    #: Seed of the randomised kd-trees (set into OpenCV's RNG of the calling thread when the index is built).
    seed: int = 0
    #: A scene image narrower than this (px) is doubled (bicubic), as often as it takes, before its
    #: features are extracted; keypoints are mapped back to its own pixels. SURF's smallest filter
    #: (9 px) misses the detail of objects half a 1024 px image's size (SIFT doubles its input for the
    #: same reason; bilinear doubling lost fridge-default's soda can at 512x384, bicubic keeps it). 0: never.
    upsample_below_width_px: int = 800
    #: Instances with fewer inliers than this have their whole face compared with the image
    #: (:mod:`~clutter_search.appearance_check`): a few matches on a label corner an unknown pack shares
    #: with a known one are not enough. 0: never.
    verify_below_inliers: int = 12
    #: How the face is compared, and what it must reach.
    appearance: AppearanceConfig = AppearanceConfig()

    def __post_init__(self) -> None:
        if self.grouping not in ("ransac", "boxes"):
            raise ValueError(f"grouping must be 'ransac' or 'boxes', got {self.grouping!r}")
        if not 0 < self.ratio <= 1:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 4:
            raise ValueError(f"min_inliers must be at least 4 (a homography), got {self.min_inliers}")
        if self.verify_below_inliers < 0:
            raise ValueError(f"verify_below_inliers must be 0 (never) or more, got {self.verify_below_inliers}")

    @property
    def scene_params(self) -> tuple[tuple[str, Any], ...]:
        if self.feature_params is not None:
            return tuple(self.feature_params)
        return _DEFAULT_FEATURE_PARAMS.get(self.feature, ())

    @property
    def model_params(self) -> tuple[tuple[str, Any], ...]:
        return self.scene_params if self.model_feature_params is None else tuple(self.model_feature_params)

    def make_feature(self) -> Feature:
        """The scene's extractor."""
        return create_feature(self.feature, **dict(self.scene_params))

    def make_model_feature(self) -> Feature:
        """The model views' extractor (computed once, so it may afford more keypoints)."""
        return create_feature(self.feature, **dict(self.model_params))


@dataclass
class _Candidate:
    object_index: int
    view: int
    inliers: int
    quad: np.ndarray
    centroid: tuple[float, float]
    model2scene: np.ndarray = field(repr=False)
    scene_idx: np.ndarray = field(repr=False)
    model_px: np.ndarray = field(repr=False)
    scene_px: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class MatchedDetection:
    """A detection with the keypoint matches behind it.

    view: index into Recognizer.views of the winning model view.
    model_px: Nx2 float64 inlier keypoints in that view's image (px);
    scene_px: Nx2 float64 the matching keypoints in the scene image (px).
    """

    detection: Detection
    view: int
    model_px: np.ndarray = field(repr=False)
    scene_px: np.ndarray = field(repr=False)


class Recognizer:
    """Finds instances of the model set's objects in an image.

    Build it once per object database (model features come from the cache);
    call :meth:`detect` (or :meth:`detect_matched`) per frame.
    object_sizes_m: (width, depth, height) in metres per object name, where
    known; object_shapes: "box" or "cylinder" per object name, where known.
    Both go to ``geometry``, the views' :class:`ModelGeometry`, whose sizes
    the localiser also checks detections against.
    """

    def __init__(
        self,
        models: Sequence[ModelImage],
        config: RecognitionConfig | None = None,
        cache: ModelFeatureCache | None = None,
        object_sizes_m: dict[str, tuple[float, float, float]] | None = None,
        object_shapes: dict[str, str] | None = None,
    ) -> None:
        self.config = config or RecognitionConfig()
        if not models:
            raise RecognitionError("the object database holds no model images")
        self.feature = self.config.make_feature()
        model_feature = self.config.make_model_feature()
        self.cache = cache if cache is not None else ModelFeatureCache(default_cache_dir())
        names: list[str] = []
        for m in models:
            if m.object_name not in names:
                names.append(m.object_name)
            if m.image is None or m.image.size == 0 or m.image.dtype != np.uint8:
                raise RecognitionError(f"model image {m.source or m.object_name!r} is empty or not 8-bit")
        self.object_names: tuple[str, ...] = tuple(names)
        self.views: tuple[ModelImage, ...] = tuple(models)
        self.geometry = ModelGeometry(self.views, object_sizes_m, object_shapes)
        view_obj, descs, owner, points, sizes = [], [], [], [], []
        logger.info("preparing the recogniser: %d objects, %d model views (%s features, cached in %s)",
                    len(names), len(models), self.config.feature, self.cache.directory or "memory only")
        for vi, m in enumerate(models):
            misses = self.cache.misses
            vf = self.cache.get(m.image, model_feature, self.config.model_params)
            if self.cache.misses > misses and self.cache.misses % 20 == 1:
                logger.info("model features: computing view %d of %d (%s at %g deg)", vi + 1, len(models),
                            m.object_name, m.angle_deg)
            view_obj.append(names.index(m.object_name))
            if len(vf.points):
                descs.append(vf.descriptors)
                points.append(vf.points)
                sizes.append(vf.sizes)
                owner.append(np.full(len(vf.points), vi, dtype=np.int32))
            else:
                logger.warning("model view %s (%s at %g deg) has no features",
                               m.source, m.object_name, m.angle_deg)
        if not descs:
            raise RecognitionError("no model image yields any features; cannot recognise anything")
        self._view_object = np.array(view_obj, dtype=np.int32)
        self._descriptors = np.concatenate(descs)
        self._owner_view = np.concatenate(owner)
        self._owner_object = self._view_object[self._owner_view]
        self._model_points = np.concatenate(points).astype(np.float64)
        self._model_sizes = np.concatenate(sizes).astype(np.float64)
        #: Per view, its Kx2 float64 model keypoints (px), for the appearance check's coverage test.
        self._view_points = tuple(self._model_points[self._owner_view == v] for v in range(len(models)))
        self._binary = self.feature.norm in (cv2.NORM_HAMMING, cv2.NORM_HAMMING2)
        self._index = self._build_index()
        logger.info("recogniser: %d objects, %d views, %d model descriptors (cache %d hits, %d computed)",
                    len(names), len(models), len(self._descriptors), self.cache.hits, self.cache.misses)

    @classmethod
    def from_db(cls, db: Any, config: RecognitionConfig | None = None,
                cache: ModelFeatureCache | None = None) -> Recognizer:
        """Recogniser over every view of every object of an ObjectDB (clutter_search.objectdb)."""
        sizes = {o.name: tuple(o.size_m) for o in db.objects if getattr(o, "size_m", None) is not None}
        shapes = {o.name: o.shape for o in db.objects if getattr(o, "shape", None) is not None}
        return cls(model_images_from_db(db), config, cache, sizes, shapes)

    # -- matching -----------------------------------------------------------

    def _build_index(self) -> Any:
        if self._binary:
            return None
        # FLANN's randomised kd-trees draw from OpenCV's (thread-local) RNG: seed
        # it so the same database gives the same index, and the same detections.
        cv2.setRNGSeed(self.config.seed)
        return cv2.flann_Index(self._descriptors.astype(np.float32),
                               dict(algorithm=1, trees=self.config.flann_trees))

    def _knn(self, desc: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, distances) of the k nearest model descriptors, N x k each."""
        k = min(k, len(self._descriptors))
        if self._binary:
            bf = cv2.BFMatcher(self.feature.norm)
            rows = bf.knnMatch(desc, self._descriptors, k=k)
            idx = np.full((len(desc), k), -1, np.int64)
            dist = np.full((len(desc), k), np.inf, np.float64)
            for i, row in enumerate(rows):
                for j, m in enumerate(row):
                    idx[i, j], dist[i, j] = m.trainIdx, m.distance
            return idx, dist
        idx, dist = self._index.knnSearch(desc.astype(np.float32), k, params=dict(checks=self.config.flann_checks))
        return idx.astype(np.int64).reshape(-1, k), np.sqrt(np.maximum(dist, 0)).astype(np.float64).reshape(-1, k)

    def match(self, scene_desc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ratio-tested matches of scene descriptors to model descriptors.

        Returns (scene index, model descriptor index, view index), int arrays
        of equal length; a scene keypoint matches at most one object but may
        match several views of it (one model keypoint per view).
        """
        n = len(scene_desc)
        if n == 0:
            e = np.zeros(0, np.int64)
            return e, e, e
        idx, dist = self._knn(scene_desc, self.config.neighbours)
        ok_idx = idx >= 0
        idx_c = np.where(ok_idx, idx, 0)
        obj = np.where(ok_idx, self._owner_object[idx_c], -1)
        view = np.where(ok_idx, self._owner_view[idx_c], -1)
        other = obj != obj[:, :1]
        has_other = other.any(axis=1)
        first_other = np.argmax(other, axis=1)
        # Without another object among the k, the k-th distance bounds it from below.
        d_other = np.where(has_other, dist[np.arange(n), first_other], dist[:, -1])
        accept = (~other) & ok_idx & (dist < self.config.ratio * d_other[:, None])
        if not has_other.all():
            # With no other object in reach the ratio is unknown: keep only the best.
            accept[~has_other, 1:] = False
        # One model keypoint per (scene keypoint, view): the nearest, i.e. the first.
        k = idx.shape[1]
        for j in range(1, k):
            dup = (view[:, :j] == view[:, j:j + 1]).any(axis=1)
            accept[:, j] &= ~dup
        s_idx, col = np.nonzero(accept)
        return s_idx, idx[s_idx, col], view[s_idx, col]

    # -- detection ----------------------------------------------------------

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None) -> list[Detection]:
        """Detections in an HxW or HxWx3 uint8 image (the rectified left image)."""
        return [m.detection for m in self.detect_matched(image, mask)]

    def detect_matched(self, image: np.ndarray, mask: np.ndarray | None = None,
                       verify: bool = True) -> list[MatchedDetection]:
        """:meth:`detect`, each detection with its keypoint matches.

        verify: compare the faces of weak instances with the image before the views compete, with no
        depth (everything in the quad must agree); False leaves that to :meth:`verify`, given the depth.
        """
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        factor = 1
        while grey.shape[1] * factor < self.config.upsample_below_width_px:
            factor *= 2
        if factor > 1:
            grey = cv2.resize(grey, None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC)
            if mask is not None:
                mask = cv2.resize(mask, (grey.shape[1], grey.shape[0]), interpolation=cv2.INTER_NEAREST)
        kps, desc = self.feature.extractor.detectAndCompute(grey, mask)
        if desc is None or not kps:
            return []
        pts = np.array([k.pt for k in kps], dtype=np.float64)
        sizes = np.array([k.size for k in kps], dtype=np.float64)
        found = self._from_features(pts, desc, sizes, grey if verify else None)
        # Matched in the doubled image, whose pixels the thresholds (areas, scales, RANSAC) are tuned for;
        # reported in the image's own. Pixel i of the doubled image is at (i + 0.5) / factor - 0.5.
        return found if factor == 1 else [_scaled(m, 1.0 / factor) for m in found]

    def _from_features(self, scene_points: np.ndarray, scene_desc: np.ndarray,
                       scene_sizes: np.ndarray, grey: np.ndarray | None) -> list[MatchedDetection]:
        """Detections from the scene's features.

        scene_points: Nx2 px; scene_desc: NxD; scene_sizes: N keypoint
        diameters in px (only the "boxes" grouping uses them, for scale);
        grey: HxW uint8 the image they come from, for the appearance check (None: no check).
        """
        s_idx, m_idx, views = self.match(scene_desc)
        order = np.argsort(views, kind="stable")
        s_idx, m_idx, views = s_idx[order], m_idx[order], views[order]
        bounds = np.flatnonzero(np.diff(views)) + 1
        candidates: list[_Candidate] = []
        for s, m, v in zip(np.split(s_idx, bounds), np.split(m_idx, bounds), np.split(views, bounds)):
            if len(s) < self.config.min_inliers:
                continue
            scale = scene_sizes[s] / np.maximum(self._model_sizes[m], 1e-6)
            candidates.extend(self._instances(int(v[0]), scene_points[s], self._model_points[m], s, scale))
        if self.config.min_inlier_fraction > 0:
            candidates = [c for c in candidates if self._dense_enough(c, scene_points)]
        if grey is not None:
            candidates = [c for c in candidates if self._face_checked(c, grey)]
        return self._select(candidates)

    def _face_checked(self, c: _Candidate, grey: np.ndarray) -> bool:
        """Without depth: whether c's inliers cover its face, and, when it is weak, its face agrees with grey."""
        cfg = self.config
        view = self.views[c.view]
        if not inliers_cover_face(self.geometry, c.view, self._view_points[c.view], c.model_px, c.model2scene,
                                  grey.shape, cfg.appearance):
            return False
        return c.inliers >= cfg.verify_below_inliers or face_agrees(view, c.inliers, c.model2scene, grey,
                                                                     cfg.appearance)

    def _dense_enough(self, c: _Candidate, scene_points: np.ndarray) -> bool:
        """Whether the inliers are a large enough share of the scene keypoints inside the quad.

        A patch shared with an unknown object (a word, a photo) can give a few
        consistent matches; the rest of that object's keypoints then fail to match.
        """
        inside = int(_inside_convex(c.quad, scene_points).sum())
        ok = c.inliers >= self.config.min_inlier_fraction * inside
        if not ok:
            m = self.views[c.view]
            logger.debug("rejected %s@%g deg: %d inliers of %d keypoints in its quad", m.object_name,
                         m.angle_deg, c.inliers, inside)
        return ok

    def verify(self, matched: Sequence[MatchedDetection], image: np.ndarray,
               depth_z_m: np.ndarray | None = None) -> list[MatchedDetection]:
        """The detections whose inliers cover their faces and, the weak ones, whose faces agree with the image.

        For :meth:`detect_matched` with ``verify=False``, once the depth is known
        (:func:`~clutter_search.appearance_check.verified`). image: the HxW or HxWx3 uint8 image they were
        found in; depth_z_m: HxW float depth (metres, NaN where none) registered to it, or None.
        """
        return verified(self.geometry, self._view_points, matched, image, depth_z_m,
                        self.config.verify_below_inliers, self.config.appearance)

    def _instances(self, view: int, scene_pts: np.ndarray, model_pts: np.ndarray,
                   scene_idx: np.ndarray, scale: np.ndarray) -> list[_Candidate]:
        out = []
        for H, inl, quad in view_instances(self.config, self.views[view], scene_pts, model_pts, scale):
            c = scene_pts[inl].mean(axis=0)
            out.append(_Candidate(int(self._view_object[view]), view, int(inl.sum()), quad,
                                  (float(c[0]), float(c[1])), H, scene_idx[inl], model_pts[inl], scene_pts[inl]))
        return out

    def _select(self, candidates: list[_Candidate]) -> list[MatchedDetection]:
        """Best view per instance; suppress overlapping candidates, numbering instances left to right."""
        candidates.sort(key=lambda c: -c.inliers)
        kept: list[_Candidate] = []
        support: dict[int, dict[int, int]] = {}  # kept index -> {view: inliers} of its object's views
        for c in candidates:
            clash = None
            for ki, k in enumerate(kept):
                iou = _quad_iou(c.quad, k.quad)
                shared = len(np.intersect1d(c.scene_idx, k.scene_idx)) > 0.3 * len(c.scene_idx)
                same_obj = k.object_index == c.object_index
                if (same_obj and (iou > self.config.overlap_iou or shared or _inside(c.centroid, k.quad))) \
                        or (not same_obj and (iou > 0.6 or shared)):
                    clash = ki
                    break
            if clash is None:
                support[len(kept)] = {c.view: c.inliers}
                kept.append(c)
                continue
            k = kept[clash]
            if k.object_index == c.object_index:
                support[clash].setdefault(c.view, c.inliers)
            m, mk = self.views[c.view], self.views[k.view]
            logger.debug("%s@%g deg (%d inliers) suppressed by %s@%g deg (%d)", m.object_name, m.angle_deg,
                         c.inliers, mk.object_name, mk.angle_deg, k.inliers)
        detections = []
        for oi, name in enumerate(self.object_names):
            mine = sorted((i for i, c in enumerate(kept) if c.object_index == oi), key=lambda i: kept[i].centroid[0])
            for inst, i in enumerate(mine):
                c = kept[i]
                angle = (self._interpolated_angle(c.view, support[i]) if self.config.interpolate_angle
                         else float(self.views[c.view].angle_deg))
                det = Detection(
                    object_name=name, instance=inst, view_angle_deg=angle,
                    inliers=c.inliers, quad_px=c.quad.astype(np.float64), centroid_px=c.centroid,
                )
                detections.append(MatchedDetection(det, c.view, c.model_px, c.scene_px))
        return detections

    def _interpolated_angle(self, view: int, support: dict[int, int]) -> float:
        """Yaw between the best view and its angular neighbours, by a parabola through their inlier counts."""
        best = self.views[view]
        angles = sorted({float(self.views[v].angle_deg) % 360.0 for v in np.flatnonzero(
            self._view_object == self._view_object[view])})
        if len(angles) < 3:
            return float(best.angle_deg)
        a0 = float(best.angle_deg) % 360.0
        i = angles.index(a0)
        prev_a, next_a = angles[i - 1], angles[(i + 1) % len(angles)]
        counts = {float(self.views[v].angle_deg) % 360.0: n for v, n in support.items()}
        n0, n_prev, n_next = counts.get(a0, 0), counts.get(prev_a, 0), counts.get(next_a, 0)
        step_prev, step_next = (a0 - prev_a) % 360.0, (next_a - a0) % 360.0
        denom = n_prev - 2 * n0 + n_next
        if denom >= 0 or abs(step_prev - step_next) > 1e-6:
            return float(best.angle_deg)
        offset = 0.5 * (n_prev - n_next) / denom * step_next  # in (-step/2, step/2) since n0 is the max
        return float((a0 + offset) % 360.0)


def _scaled(m: MatchedDetection, k: float) -> MatchedDetection:
    """m with its scene pixels (quad, centroid, keypoints) taken to an image k times the size (pixel centres)."""
    def to(px: np.ndarray) -> np.ndarray:
        return (np.asarray(px, dtype=np.float64) + 0.5) * k - 0.5

    d = m.detection
    u, v = to(np.asarray(d.centroid_px))
    detection = dataclasses.replace(d, quad_px=to(d.quad_px), centroid_px=(float(u), float(v)))
    return dataclasses.replace(m, detection=detection, scene_px=to(m.scene_px))


def _inside_convex(quad: np.ndarray, points: np.ndarray) -> np.ndarray:
    """N bool: which Nx2 points lie inside the convex 4x2 quad (either winding)."""
    edges = np.roll(quad, -1, axis=0) - quad
    rel = points[:, None, :] - quad[None, :, :]
    cross = edges[None, :, 0] * rel[:, :, 1] - edges[None, :, 1] * rel[:, :, 0]
    return np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)


def _quad_iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = a.astype(np.float32), b.astype(np.float32)
    inter, _ = cv2.intersectConvexConvex(pa, pb)
    union = cv2.contourArea(pa) + cv2.contourArea(pb) - inter
    return float(inter / union) if union > 0 else 0.0


def _inside(point: tuple[float, float], quad: np.ndarray) -> bool:
    return cv2.pointPolygonTest(quad.astype(np.float32).reshape(-1, 1, 2), point, False) >= 0
