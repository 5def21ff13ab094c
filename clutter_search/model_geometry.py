"""What the model views show of their objects in metres: surface points under keypoints, view extents.

With an object's shape ("box" or "cylinder") and size known, each keypoint
of a model view lies on a known point of the object's outline (object frame,
metres), from which localisation fits the yaw to the stereo points
(``localization.yaw_from_surface``); and a whole view spans a known width and
height at the object, which the localiser checks against the stereo depth
(``localization.scale_agrees_with_depth``). Both scale the view's pixels by
the object's silhouette in it, found from its alpha or its plain background.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from clutter_search.model_features import ModelImage
from clutter_search.objectdb.database import FITTED_SHAPES

#: How far (degrees) a cylinder's surface may turn from a view's line of sight and still count as the face
#: one homography of the view fits (:meth:`ModelGeometry.face_positions`).
CYLINDER_FACE_DEG = 50.0
#: Grey levels by which an object pixel differs from a model view's plain background (its corner pixel).
_BACKGROUND_TOLERANCE = 24


class ModelGeometry:
    """The metric geometry of a model set's views.

    views: the model views, indexed as ``recognition.MatchedDetection.view``.
    object_sizes_m: (width, depth, height) in metres per object name, where
    known. object_shapes: "box" or "cylinder" per object name, where known.
    """

    def __init__(
        self,
        views: Sequence[ModelImage],
        object_sizes_m: Mapping[str, tuple[float, float, float]] | None = None,
        object_shapes: Mapping[str, str] | None = None,
    ) -> None:
        self.views = tuple(views)
        self.object_sizes_m = dict(object_sizes_m or {})
        self.object_shapes = dict(object_shapes or {})
        self._silhouette_cols: dict[int, tuple[int, int] | None] = {}

    def surface_points_obj(self, view: int, model_px: np.ndarray) -> np.ndarray | None:
        """Nx2 float64 object-frame x-y (metres) of the surface under each Nx2 keypoint model_px (px) of a view.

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
        known = self._known(view)
        if known is None:
            return None
        shape, size, cols = known
        theta = math.radians(self.views[view].angle_deg)
        turn = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        width, depth = float(size[0]), float(size[1])
        if shape == "cylinder":
            outline = None
            x_min, x_max = -0.5 * width, 0.5 * width
        else:
            outline = np.array([[-width, -depth], [width, -depth], [width, depth], [-width, depth]]) * 0.5 @ turn.T
            x_min, x_max = float(outline[:, 0].min()), float(outline[:, 0].max())
        x = x_min + (model_px[:, 0] - cols[0]) / (cols[1] - cols[0]) * (x_max - x_min)
        x = np.clip(x, x_min, x_max)
        y = (-np.sqrt(np.maximum(0.25 * width * width - x * x, 0.0)) if outline is None
             else _nearest_outline_y(outline, x))
        # The camera-aligned points turned back by the view angle: object frame.
        return np.column_stack([x, y]) @ turn

    def face_positions(self, view: int, model_px: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(N int face, N float position across it in [0, 1]) of the surface under each Nx2 keypoint model_px.

        A box's faces are 0 front (-y), 1 right (+x), 2 back (+y), 3 left (-x) of the object frame, positions
        along +x or +y. A cylinder has one face, the part whose surface turns less than
        ``CYLINDER_FACE_DEG`` from the view's line of sight (what one homography of its view fits; the
        rest is -1), positions across it. None where :meth:`surface_points_obj` is.
        """
        known = self._known(view)
        points = self.surface_points_obj(view, model_px)
        if known is None or points is None:
            return None
        shape, size, cols = known
        width, depth = float(size[0]), float(size[1])
        if shape == "cylinder":
            half = math.sin(math.radians(CYLINDER_FACE_DEG))
            across = (np.asarray(model_px, np.float64)[:, 0] - cols[0]) / (cols[1] - cols[0]) * 2.0 - 1.0
            face = np.where(np.abs(across) < half, 0, -1)
            return face, np.clip((across + half) / (2 * half), 0.0, 1.0)
        x, y = points[:, 0], points[:, 1]
        gaps = np.column_stack([np.abs(y + depth / 2), np.abs(x - width / 2), np.abs(y - depth / 2),
                                np.abs(x + width / 2)])
        face = np.argmin(gaps, axis=1)
        along = np.where(face % 2 == 0, (x + width / 2) / width, (y + depth / 2) / depth)
        return face, np.clip(along, 0.0, 1.0)

    def view_extent_m(self, view: int) -> tuple[float, float] | None:
        """(width, height) in metres that the whole image of model view ``view`` spans at the object.

        From the object's known width seen at the view's angle (box: its
        rectangle's extent across the line of sight; cylinder: the diameter)
        over its silhouette's columns, as in :meth:`surface_points_obj`. A
        detection's quad spans as much at the object's centre, so its pixel
        size and the stereo depth must agree. None where the shape, the size
        or the silhouette is unknown.
        """
        known = self._known(view)
        if known is None:
            return None
        shape, size, cols = known
        m = self.views[view]
        theta = math.radians(m.angle_deg)
        across = (float(size[0]) if shape == "cylinder"
                  else abs(size[0] * math.cos(theta)) + abs(size[1] * math.sin(theta)))
        m_per_px = across / (cols[1] - cols[0])
        h, w = m.image.shape[:2]
        return w * m_per_px, h * m_per_px

    def _known(self, view: int) -> tuple[str, tuple[float, float, float], tuple[int, int]] | None:
        """(shape, size_m, silhouette columns) of a view's object; None when any of them is unknown."""
        name = self.views[view].object_name
        shape = self.object_shapes.get(name)
        size = self.object_sizes_m.get(name)
        cols = self._silhouette(view)
        if shape not in FITTED_SHAPES or size is None or cols is None:
            return None
        return shape, size, cols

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
