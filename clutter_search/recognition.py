"""Recognise known objects in the left image by local features (thesis 4.0.2, 4.0.7, 5.1).

The thesis matched the scene against every model image in turn and split
instances by binning matched points in 40x40 px boxes. Here:

- every model view's features are computed once and cached on disk, keyed
  by the image content and the feature parameters (:class:`ModelFeatureCache`);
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
  model keypoint lies (:meth:`Recognizer.surface_points_obj`), from which
  localization fits the yaw to the stereo points to a few degrees;
- homographies that are not plausible images of the model (not convex, too
  small, too skewed, mirrored, too few or too clustered inliers) are dropped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from clutter_search.features import Feature, create_feature
from clutter_search.interfaces import Detection

logger = logging.getLogger(__name__)

_CACHE_VERSION = 1

#: Per-extractor defaults: SURF at hessianThreshold 400 finds as many objects in
#: the simulated shelves as at 100 (OpenCV's default) in half the time.
_DEFAULT_FEATURE_PARAMS: dict[str, tuple[tuple[str, Any], ...]] = {"surf": (("hessianThreshold", 400.0),)}


class RecognitionError(ValueError):
    """The model set cannot be used for recognition (empty, unreadable, featureless)."""


@dataclass(frozen=True)
class ModelImage:
    """One model view of an object.

    image: HxW or HxWx3 uint8 (BGR), or HxWx4 BGRA whose alpha marks the
    object (features are taken only where alpha > 0). angle_deg: the yaw of
    the object in this view. source: file it came from, for messages.
    """

    object_name: str
    angle_deg: float
    image: np.ndarray
    source: str = ""


@dataclass(frozen=True)
class RecognitionConfig:
    """Parameters of the recogniser.

    feature, feature_params: extractor name for ``create_feature`` and its
    keyword arguments for the scene (None: the defaults measured in
    benchmarks/recognition.py and perception.py, SURF hessianThreshold 400);
    model_feature_params: for the model views (None: the scene's). ratio: ratio-test threshold against the nearest
    descriptor of another object. neighbours: k of the k-NN query.
    grouping: "ransac" (repeated RANSAC fits) or "boxes" (thesis 4.0.2,
    box_px square bins of the model corner predicted by each match).
    min_inliers: smallest accepted instance. min_inlier_fraction: its
    inliers must be at least this share of the scene keypoints inside its
    quad. Each instance is a similarity
    transform of the model view, replaced by a homography when at least
    homography_min_inliers support one (0: never). ransac_reproj_px: inlier
    threshold. max_rotation_deg: largest in-image turn (objects stand upright). max_instances: per object view. min_area_px, scale_range,
    max_skew: homography sanity limits (scale is sqrt(area ratio) of the
    image quad to the model image; skew compares opposite side lengths).
    min_inlier_spread: inliers must span at least this fraction of the
    quad's extent in both directions. flann_checks, flann_trees: index
    accuracy for float descriptors. interpolate_angle: report the yaw
    between the best view and its neighbours (a parabola through the inlier
    counts of the views that found the same instance) instead of the best
    view's own angle. seed: for the randomised kd-trees (set into OpenCV's
    RNG of the calling thread when the index is built).
    """

    feature: str = "surf"
    feature_params: tuple[tuple[str, Any], ...] | None = None
    model_feature_params: tuple[tuple[str, Any], ...] | None = None
    ratio: float = 0.8
    neighbours: int = 8
    grouping: str = "ransac"
    box_px: int = 40
    min_inliers: int = 5
    min_inlier_fraction: float = 0.02
    homography_min_inliers: int = 15
    ransac_reproj_px: float = 4.0
    max_rotation_deg: float = 40.0
    max_instances: int = 6
    min_area_px: float = 300.0
    scale_range: tuple[float, float] = (0.15, 4.0)
    max_skew: float = 2.5
    min_inlier_spread: float = 0.2
    overlap_iou: float = 0.3
    flann_checks: int = 32
    flann_trees: int = 4
    interpolate_angle: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.grouping not in ("ransac", "boxes"):
            raise ValueError(f"grouping must be 'ransac' or 'boxes', got {self.grouping!r}")
        if not 0 < self.ratio <= 1:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 4:
            raise ValueError(f"min_inliers must be at least 4 (a homography), got {self.min_inliers}")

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


def default_cache_dir() -> Path:
    """Model-feature cache folder: $XDG_CACHE_HOME/clutter-search/model-features."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "clutter-search" / "model-features"


# --------------------------------------------------------------------------
# Model features, cached
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class ViewFeatures:
    """Keypoints of one model view: points Nx2 float32 (px), descriptors NxD."""

    points: np.ndarray
    sizes: np.ndarray
    descriptors: np.ndarray


class ModelFeatureCache:
    """Features of model images, computed once per (image content, feature params).

    Entries live in memory and, when ``directory`` is given, as .npz files
    written atomically (temp file + rename), so concurrent processes never
    read a half-written entry.
    """

    def __init__(self, directory: Path | str | None = None) -> None:
        self.directory = Path(directory) if directory is not None else None
        self._memory: dict[str, ViewFeatures] = {}
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(image: np.ndarray, config: RecognitionConfig) -> str:
        h = hashlib.sha256()
        h.update(json.dumps([_CACHE_VERSION, cv2.__version__, config.feature, sorted(config.model_params)],
                            default=str).encode())
        h.update(str((image.shape, image.dtype.str)).encode())
        h.update(np.ascontiguousarray(image).tobytes())
        return h.hexdigest()

    def get(self, image: np.ndarray, config: RecognitionConfig, feature: Feature) -> ViewFeatures:
        key = self.key(image, config)
        if key in self._memory:
            self.hits += 1
            return self._memory[key]
        path = self.directory / f"{key}.npz" if self.directory is not None else None
        if path is not None and path.exists():
            try:
                with np.load(path) as z:
                    vf = ViewFeatures(z["points"], z["sizes"], z["descriptors"])
                self._memory[key] = vf
                self.hits += 1
                return vf
            except (OSError, ValueError, KeyError) as exc:
                logger.warning("ignoring unreadable cache entry %s: %s", path, exc)
        self.misses += 1
        vf = _extract(image, feature)
        self._memory[key] = vf
        if path is not None:
            self._write(path, vf)
        return vf

    def _write(self, path: Path, vf: ViewFeatures) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, points=vf.points, sizes=vf.sizes, descriptors=vf.descriptors)
            os.replace(tmp, path)
        except OSError as exc:
            logger.warning("could not write model-feature cache %s: %s", path, exc)


def _extract(image: np.ndarray, feature: Feature) -> ViewFeatures:
    mask = None
    if image.ndim == 3 and image.shape[2] == 4:
        mask = (image[:, :, 3] > 0).astype(np.uint8) * 255
        # Keypoints whose support straddles the silhouette describe background.
        mask = cv2.erode(mask, np.ones((5, 5), np.uint8))
        image = image[:, :, :3]
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    kps, desc = feature.extractor.detectAndCompute(grey, mask)
    if desc is None or len(kps) == 0:
        dim = feature.extractor.descriptorSize() if hasattr(feature.extractor, "descriptorSize") else 0
        dtype = np.uint8 if feature.norm in (cv2.NORM_HAMMING, cv2.NORM_HAMMING2) else np.float32
        return ViewFeatures(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros((0, dim), dtype))
    pts = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
    sizes = np.array([k.size for k in kps], dtype=np.float32)
    return ViewFeatures(pts, sizes, np.ascontiguousarray(desc))


# --------------------------------------------------------------------------
# The recogniser
# --------------------------------------------------------------------------


@dataclass
class _Candidate:
    object_index: int
    view: int
    inliers: int
    quad: np.ndarray
    centroid: tuple[float, float]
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
    call :meth:`detect` per frame.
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
        #: (width, depth, height) in metres per object name, where known; the
        #: localiser checks detections against them.
        self.object_sizes_m = dict(object_sizes_m or {})
        #: "box" or "cylinder" per object name, where known (with the size: see surface_points_obj).
        self.object_shapes = dict(object_shapes or {})
        self._silhouette_cols: dict[int, tuple[int, int] | None] = {}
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
        view_obj, view_corners, descs, owner, points, sizes = [], [], [], [], [], []
        for vi, m in enumerate(models):
            vf = self.cache.get(m.image, self.config, model_feature)
            h, w = m.image.shape[:2]
            view_obj.append(names.index(m.object_name))
            view_corners.append(np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64))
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
        self._view_corners = view_corners
        self._descriptors = np.concatenate(descs)
        self._owner_view = np.concatenate(owner)
        self._owner_object = self._view_object[self._owner_view]
        self._model_points = np.concatenate(points).astype(np.float64)
        self._model_sizes = np.concatenate(sizes).astype(np.float64)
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

    def detect_matched(self, image: np.ndarray, mask: np.ndarray | None = None) -> list[MatchedDetection]:
        """:meth:`detect`, each detection with its keypoint matches."""
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        kps, desc = self.feature.extractor.detectAndCompute(grey, mask)
        if desc is None or not kps:
            return []
        pts = np.array([k.pt for k in kps], dtype=np.float64)
        sizes = np.array([k.size for k in kps], dtype=np.float64)
        return self.detect_features_matched(pts, desc, sizes)

    def detect_features(self, scene_points: np.ndarray, scene_desc: np.ndarray,
                        scene_sizes: np.ndarray | None = None) -> list[Detection]:
        """Detections from precomputed scene features.

        scene_points: Nx2 px; scene_desc: NxD; scene_sizes: N keypoint
        diameters in px (only the "boxes" grouping uses them, for scale).
        """
        return [m.detection for m in self.detect_features_matched(scene_points, scene_desc, scene_sizes)]

    def detect_features_matched(self, scene_points: np.ndarray, scene_desc: np.ndarray,
                                scene_sizes: np.ndarray | None = None) -> list[MatchedDetection]:
        """:meth:`detect_features`, each detection with its keypoint matches."""
        if scene_sizes is None:
            scene_sizes = np.ones(len(scene_points))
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
        return self._select(candidates)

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

    def _instances(self, view: int, scene_pts: np.ndarray, model_pts: np.ndarray,
                   scene_idx: np.ndarray, scale: np.ndarray) -> list[_Candidate]:
        cfg = self.config
        groups = (self._ransac_groups(view, scene_pts, model_pts) if cfg.grouping == "ransac"
                  else self._box_groups(view, scene_pts, model_pts, scale))
        out = []
        for H, inl in groups:
            quad = self._quad(view, H)
            if not self._plausible(view, H, quad, scene_pts[inl]):
                continue
            c = scene_pts[inl].mean(axis=0)
            out.append(_Candidate(int(self._view_object[view]), view, int(inl.sum()), quad,
                                  (float(c[0]), float(c[1])), scene_idx[inl], model_pts[inl], scene_pts[inl]))
        return out

    def _fit(self, view: int, scene_pts: np.ndarray, model_pts: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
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
                if inl_h.sum() >= inl.sum() and not self._implausible(view, Hh, self._quad(view, Hh), scene_pts[inl_h]):
                    return Hh, inl_h
        return H, inl

    def _quad(self, view: int, H: np.ndarray) -> np.ndarray:
        return cv2.perspectiveTransform(self._view_corners[view].reshape(-1, 1, 2), H).reshape(4, 2)

    def _ransac_groups(self, view: int, scene_pts: np.ndarray, model_pts: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        cfg = self.config
        remaining = np.ones(len(scene_pts), bool)
        groups = []
        while remaining.sum() >= cfg.min_inliers and len(groups) < cfg.max_instances:
            sel = np.flatnonzero(remaining)
            H, inl = self._fit(view, scene_pts[sel], model_pts[sel])
            if H is None or inl.sum() < cfg.min_inliers:
                if not groups:
                    m = self.views[view]
                    logger.debug("%s@%g deg: %d matches, best fit has %d inliers", m.object_name,
                                 m.angle_deg, len(sel), int(inl.sum()))
                break
            mask = np.zeros(len(scene_pts), bool)
            mask[sel[inl]] = True
            # Each scene point belongs to one instance: the next fit sees the rest.
            remaining &= ~mask
            groups.append((H, mask))
        return groups

    def _box_groups(self, view: int, scene_pts: np.ndarray, model_pts: np.ndarray,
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
            H, inl = self._fit(view, scene_pts[members], model_pts[members])
            if H is None or inl.sum() < cfg.min_inliers:
                continue
            mask = np.zeros(len(scene_pts), bool)
            mask[members[inl]] = True
            groups.append((H, mask))
        return groups

    def _plausible(self, view: int, H: np.ndarray, quad: np.ndarray, inlier_pts: np.ndarray) -> bool:
        reason = self._implausible(view, H, quad, inlier_pts)
        if reason:
            m = self.views[view]
            logger.debug("rejected %s@%g deg (%d inliers): %s", m.object_name, m.angle_deg, len(inlier_pts), reason)
        return not reason

    def _implausible(self, view: int, H: np.ndarray, quad: np.ndarray, inlier_pts: np.ndarray) -> str:
        """Why the homography is no plausible image of the model view ('' when it is)."""
        cfg = self.config
        if not np.all(np.isfinite(quad)) or np.linalg.det(H[:2, :2]) <= 0:
            return "mirrored or degenerate"
        if not cv2.isContourConvex(quad.astype(np.float32).reshape(-1, 1, 2)):
            return "quad not convex"
        area = cv2.contourArea(quad.astype(np.float32))
        model = self._view_corners[view]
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

    # -- where on the object a model keypoint lies ------------------------------

    def surface_points_obj(self, match: MatchedDetection) -> np.ndarray | None:
        """Nx2 float64 object-frame x-y (metres) of the surface under each of match.model_px.

        The model view looks at the object along its +y turned by the view
        angle (positive: counter-clockwise seen from above); a keypoint's
        column, scaled by the object's silhouette in the view to its known
        width seen at that angle, picks the point of the outline (box
        rectangle or cylinder circle, size_m (width, depth)) nearest the
        camera. Views are far enough (1 m against objects of 5-25 cm) for
        that scaling to be parallel. None when the object's shape or size is
        unknown or the view's silhouette cannot be told from its background
        (no alpha, and no plain background all round the image's border).
        """
        view = self.views[match.view]
        shape = self.object_shapes.get(view.object_name)
        size = self.object_sizes_m.get(view.object_name)
        cols = self._silhouette(match.view)
        if shape not in ("box", "cylinder") or size is None or cols is None:
            return None
        theta = math.radians(view.angle_deg)
        turn = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        width, depth = float(size[0]), float(size[1])
        if shape == "cylinder":
            outline = None
            x_min, x_max = -0.5 * width, 0.5 * width
        else:
            outline = np.array([[-width, -depth], [width, -depth], [width, depth], [-width, depth]]) * 0.5 @ turn.T
            x_min, x_max = float(outline[:, 0].min()), float(outline[:, 0].max())
        x = x_min + (match.model_px[:, 0] - cols[0]) / (cols[1] - cols[0]) * (x_max - x_min)
        x = np.clip(x, x_min, x_max)
        y = (-np.sqrt(np.maximum(0.25 * width * width - x * x, 0.0)) if outline is None
             else _nearest_outline_y(outline, x))
        # The camera-aligned points turned back by the view angle: object frame.
        return np.column_stack([x, y]) @ turn

    def view_extent_m(self, view: int) -> tuple[float, float] | None:
        """(width, height) in metres that the whole image of model view ``view`` spans at the object.

        From the object's known width seen at the view's angle (box: its
        rectangle's extent across the line of sight; cylinder: the diameter)
        over its silhouette's columns, as in :meth:`surface_points_obj`. A
        detection's quad spans as much at the object's centre, so its pixel
        size and the stereo depth must agree. None where the shape, the size
        or the silhouette is unknown.
        """
        m = self.views[view]
        shape = self.object_shapes.get(m.object_name)
        size = self.object_sizes_m.get(m.object_name)
        cols = self._silhouette(view)
        if shape not in ("box", "cylinder") or size is None or cols is None:
            return None
        theta = math.radians(m.angle_deg)
        across = (float(size[0]) if shape == "cylinder"
                  else abs(size[0] * math.cos(theta)) + abs(size[1] * math.sin(theta)))
        m_per_px = across / (cols[1] - cols[0])
        h, w = m.image.shape[:2]
        return w * m_per_px, h * m_per_px

    def _silhouette(self, view: int) -> tuple[int, int] | None:
        """(first, last + 1) image column of the object in a model view, from its alpha or plain background."""
        if view not in self._silhouette_cols:
            img = self.views[view].image
            if img.ndim == 3 and img.shape[2] == 4:
                obj = img[:, :, 3] > 0
            else:
                colour = img if img.ndim == 2 else img[:, :, :3]
                diff = np.abs(colour.astype(np.int16) - colour[0, 0].astype(np.int16))
                obj = (diff.max(axis=2) if diff.ndim == 3 else diff) > _BACKGROUND_TOLERANCE
                border = np.concatenate([obj[0], obj[-1], obj[:, 0], obj[:, -1]])
                if border.mean() > 0.1:  # a photo, not an object on a plain background
                    obj = np.zeros_like(obj)
            cols = np.flatnonzero(obj.any(axis=0))
            self._silhouette_cols[view] = (int(cols[0]), int(cols[-1]) + 1) if len(cols) >= 2 else None
        return self._silhouette_cols[view]


#: Grey levels by which an object pixel differs from a model view's plain background (its corner pixel).
_BACKGROUND_TOLERANCE = 24


def _nearest_outline_y(outline: np.ndarray, x: np.ndarray) -> np.ndarray:
    """N: smallest y where the vertical lines at x (N) cross the closed 4x2 outline polygon."""
    y = np.full(len(x), np.inf)
    for p0, p1 in zip(outline, np.roll(outline, -1, axis=0)):
        dx = p1[0] - p0[0]
        if abs(dx) < 1e-12:
            continue
        t = (x - p0[0]) / dx
        on = (t >= -1e-9) & (t <= 1 + 1e-9)
        y = np.where(on, np.minimum(y, p0[1] + t * (p1[1] - p0[1])), y)
    return np.where(np.isfinite(y), y, outline[:, 1].min())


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


def model_images_from_db(db: Any) -> list[ModelImage]:
    """Load every model view image of an ObjectDB (image paths relative to ``db.folder``)."""
    folder = Path(getattr(db, "folder", "."))
    models = []
    for obj in db.objects:
        for view in obj.views:
            path = str(folder / view.image_path)
            img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
            if img is None:
                raise RecognitionError(f"cannot read model image {path} of object {obj.name!r}")
            if img.dtype != np.uint8:
                img = cv2.convertScaleAbs(img, alpha=255.0 / max(1, int(img.max())))
            models.append(ModelImage(obj.name, float(view.angle_deg), img, source=path))
    if not models:
        raise RecognitionError("the object database lists no model images")
    return models


def draw_detections(image: np.ndarray, detections: Iterable[Detection],
                    labels: Sequence[str] | None = None) -> np.ndarray:
    """Copy of image (BGR) with each detection's quad, centroid and label drawn."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    for i, det in enumerate(detections):
        colour = tuple(int(c) for c in cv2.applyColorMap(np.uint8([[37 * i % 256]]), cv2.COLORMAP_HSV)[0, 0])
        cv2.polylines(out, [np.rint(det.quad_px).astype(np.int32).reshape(-1, 1, 2)], True, colour, 2)
        u, v = (int(round(x)) for x in det.centroid_px)
        cv2.circle(out, (u, v), 4, colour, -1)
        text = labels[i] if labels is not None else f"{det.object_name}#{det.instance} {det.view_angle_deg:g}deg"
        cv2.putText(out, text, (u + 6, v - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return out
