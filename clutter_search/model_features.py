"""The model set: its view images, read from an object database, and their features, computed once.

A model view's features depend only on its image content and the
extractor's parameters, so :class:`ModelFeatureCache` keys them by both and
keeps them in memory and, given a folder, on disk (one .npz per view,
written atomically, so concurrent processes never read a half-written
entry). :class:`~clutter_search.recognition.Recognizer` asks it for every view.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from clutter_search.atomic_io import atomic_path
from clutter_search.features import Feature

logger = logging.getLogger(__name__)

#: Bump when the cached content changes meaning: older entries then miss.
_CACHE_VERSION = 1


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


def model_images_from_db(db: Any) -> list[ModelImage]:
    """Load every model view image of an ObjectDB's textured entries (image paths relative to ``db.folder``).

    Texture-less entries are left out: they carry no texture to match (their views come with silhouettes
    for an outline matcher instead).
    """
    folder = Path(getattr(db, "folder", "."))
    models = []
    for obj in db.objects:
        if getattr(obj, "textureless", False):
            continue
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


def default_cache_dir() -> Path:
    """Model-feature cache folder: $XDG_CACHE_HOME/clutter-search/model-features."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(root) / "clutter-search" / "model-features"


@dataclass(frozen=True)
class ViewFeatures:
    """Keypoints of one model view: points Nx2 float32 (px), sizes N float32 (px), descriptors NxD."""

    points: np.ndarray
    sizes: np.ndarray
    descriptors: np.ndarray


class ModelFeatureCache:
    """Features of model images, computed once per (image content, extractor name and parameters).

    directory: where the .npz entries live; None keeps them in memory only.
    hits, misses: entries found (in memory or on disk) and computed.
    """

    def __init__(self, directory: Path | str | None = None) -> None:
        self.directory = Path(directory) if directory is not None else None
        self._memory: dict[str, ViewFeatures] = {}
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(image: np.ndarray, feature_name: str, params: tuple[tuple[str, Any], ...]) -> str:
        """Hex SHA-256 of the cache version, OpenCV's version, the extractor and the image content."""
        h = hashlib.sha256()
        h.update(json.dumps([_CACHE_VERSION, cv2.__version__, feature_name, sorted(params)], default=str).encode())
        h.update(str((image.shape, image.dtype.str)).encode())
        h.update(np.ascontiguousarray(image).tobytes())
        return h.hexdigest()

    def get(self, image: np.ndarray, feature: Feature, params: tuple[tuple[str, Any], ...]) -> ViewFeatures:
        """The features ``feature`` (built with keyword arguments ``params``) finds in the model image."""
        key = self.key(image, feature.name, params)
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
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
                # Never one this cache wrote (those appear whole, see _write): a copy cut short, a full disk.
                logger.warning("ignoring unreadable cache entry %s (computing it again): %s", path, exc)
        self.misses += 1
        vf = _extract(image, feature)
        self._memory[key] = vf
        if path is not None:
            self._write(path, vf)
        return vf

    def _write(self, path: Path, vf: ViewFeatures) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp, open(tmp, "wb") as fh:
                np.savez(fh, points=vf.points, sizes=vf.sizes, descriptors=vf.descriptors)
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
