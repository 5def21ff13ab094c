"""One frame's perception: stereo -> features -> recognition -> localisation and yaw fit.

Only wiring: the work is done by ``stereo``, ``recognition`` and
``localization``. :class:`PerceptionCycle` runs the disparity beside feature
matching and returns the frame's :class:`~clutter_search.interfaces.Observation`
(the loop's ``Perceive``), which also carries the ``cam2shelf`` the grid map needs.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from clutter_search.interfaces import (
    DepthImage,
    Detection,
    Observation,
    ShelfGeometry,
    StereoCalibration,
    StereoFrame,
)
from clutter_search.contour_recognition import ContourRecognizer
from clutter_search.localization import (
    LocalizationConfig,
    keypoint_depths,
    localise,
    localise_all,
    object_depth,
    yaw_from_surface,
)
from clutter_search.recognition import MatchedDetection, Recognizer
from clutter_search.stereo import StereoConfig, StereoRectifier, compute_disparity, depth_from_disparity

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------
# One perception cycle: rectify, disparity, features, match, localise, fit the yaw
# --------------------------------------------------------------------------


def depth_in_range(disparity: np.ndarray, rectifier: StereoRectifier, z_min_m: float, z_max_m: float) -> DepthImage:
    """Metric depth of an HxW disparity (px) computed for z_min_m..z_max_m (``config_for_depth_range``).

    Depths are kept from half the near bound to twice the far one (beyond
    them the disparity search cannot be right), in the rectified left camera.
    """
    return depth_from_disparity(disparity, rectifier.K_rect, rectifier.baseline_m,
                                z_min_m=z_min_m * 0.5, z_max_m=z_max_m * 2.0)


def loop_depth(rectifier: StereoRectifier, frame: StereoFrame, z_min_m: float = 0.4,
               z_max_m: float = 2.0) -> DepthImage:
    """The depth the search loop sees in a raw stereo frame: rectified, half-resolution SGBM, as PerceptionCycle."""
    rect = rectifier.rectify(frame)
    config = rectifier.config_for_depth_range(z_min_m, z_max_m, downscale=2)
    disparity = compute_disparity(rect.left, rect.right, config)
    return depth_in_range(disparity, rectifier, z_min_m, z_max_m)


def compartment_mask(shelf: ShelfGeometry, cam2shelf: np.ndarray, K: np.ndarray, image_size: tuple[int, int], *,
                     front_m: float = 0.05, margin_px: int = 8) -> np.ndarray | None:
    """HxW uint8 mask (1 inside) of where the compartment can appear in the rectified left image, or None.

    The image of the compartment's box (shelf frame x 0..width_m, y
    -front_m..depth_m, z 0..height_m: front_m lets a pack stand out of the
    open front) under the 4x4 cam2shelf and the 3x3 intrinsics K, as the
    convex hull of its eight corners grown by margin_px (calibration error,
    keypoint support). Everything the loop looks for stands in the box, so
    features outside it can only be the shelf's own walls. None when the box
    covers the whole image or a corner is behind the camera (no use, or no
    meaningful outline).
    """
    w, h = image_size
    corners = np.array([[x, y, z, 1.0] for x in (0.0, shelf.width_m) for y in (-front_m, shelf.depth_m)
                        for z in (0.0, shelf.height_m)])
    cam = (np.linalg.inv(np.asarray(cam2shelf, dtype=np.float64)) @ corners.T)[:3]
    if np.any(cam[2] <= 1e-3):
        return None
    uv = (np.asarray(K, dtype=np.float64) @ cam)[:2] / cam[2]
    hull = cv2.convexHull(np.round(uv.T).astype(np.int32))
    mask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    if margin_px > 0:
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * margin_px + 1, 2 * margin_px + 1)))
    return None if mask.all() else mask


class PerceptionCycle:
    """Frame -> Observation, with disparity computed beside recognition.

    rectifier: clutter_search.stereo.StereoRectifier of the camera; recognizer:
    a built clutter_search.recognition.Recognizer (build it once per database
    and reuse it; :meth:`for_camera` starts from the calibration instead);
    cam2shelf: 4x4 float64 rectified left camera -> shelf.
    stereo_config: None derives the disparity range from the depth range
    z_min_m..z_max_m (metres) at half resolution. parallel: run the disparity
    in a worker thread while the features are extracted and matched (both
    release the GIL inside OpenCV). shelf: the compartment; when given,
    features are looked for only where it can appear in the image
    (:func:`compartment_mask`), so the shelf's walls around it cost nothing.
    contour: finds the texture-less objects (``contour_recognition``) in colour
    frames after the SURF detections; their detections (``source="contour"``)
    join the same lists. None: SURF only.
    """

    def __init__(self, rectifier: StereoRectifier, recognizer: Recognizer, cam2shelf: np.ndarray, *,
                 stereo_config: StereoConfig | None = None, localization: LocalizationConfig | None = None,
                 z_min_m: float = 0.4, z_max_m: float = 2.0, parallel: bool = True,
                 shelf: ShelfGeometry | None = None, contour: ContourRecognizer | None = None) -> None:
        self.rectifier = rectifier
        self.contour = contour
        self.recognizer = recognizer
        self.cam2shelf = np.asarray(cam2shelf, dtype=np.float64)
        self.stereo_config = stereo_config or rectifier.config_for_depth_range(z_min_m, z_max_m, downscale=2)
        self.localization = localization or LocalizationConfig()
        self.z_range_m = (z_min_m, z_max_m)
        self.feature_mask = (None if shelf is None else
                             compartment_mask(shelf, self.cam2shelf, rectifier.K_rect, rectifier.image_size))
        self._pool: ThreadPoolExecutor | None = None
        if parallel:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="disparity")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    @classmethod
    def for_camera(cls, calibration: StereoCalibration, cam2shelf: np.ndarray, recognizer: Recognizer,
                   **kwargs: Any) -> PerceptionCycle:
        """The cycle for a camera with this calibration (its rectifier built here)."""
        return cls(StereoRectifier(calibration), recognizer, cam2shelf, **kwargs)

    def __enter__(self) -> PerceptionCycle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __call__(self, frame: StereoFrame) -> Observation:
        t0 = time.perf_counter()
        rect = self.rectifier.rectify(frame)
        t1 = time.perf_counter()
        timings: dict[str, float] = {"rectify": t1 - t0}

        def disparity() -> np.ndarray:
            ts = time.perf_counter()
            d = compute_disparity(rect.left, rect.right, self.stereo_config)
            timings["disparity"] = time.perf_counter() - ts
            return d

        future = self._pool.submit(disparity) if self._pool is not None else None
        disp = disparity() if future is None else None
        tr = time.perf_counter()
        # The weak detections' faces are compared once the depth tells what stands in front of them.
        matched = self.recognizer.detect_matched(rect.left, self.feature_mask, verify=False)
        timings["recognise"] = time.perf_counter() - tr
        if future is not None:
            disp = future.result()
        tl = time.perf_counter()
        depth = depth_in_range(disp, self.rectifier, *self.z_range_m)
        matched = self.recognizer.verify(matched, rect.left, depth.z_m)
        grey = StereoFrame(*(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im
                             for im in (rect.left, rect.right)), rect.stamp_s, True) if matched else rect
        detections = [self._with_fitted_yaw(m, depth, grey) for m in matched]
        keypoints = [m.scene_px for m in matched]
        extents = [self.recognizer.geometry.view_extent_m(m.view) for m in matched]
        locations = localise_all(detections, depth, self.cam2shelf, self.localization,
                                 self.recognizer.geometry.object_sizes_m, keypoints, extents)
        kept = {id(loc.detection) for loc in locations}
        # Detections that failed the size check are dropped; those merely without depth stay.
        detections = [d for d, kp in zip(detections, keypoints) if id(d) in kept
                      or object_depth(d, depth, self.localization, kp) is None]
        t_end = time.perf_counter()
        timings["localise"] = t_end - tl
        if self.contour is not None and rect.left.ndim == 3:  # outlines and colour: a colour head only
            self._add_contour_detections(rect.left, depth, detections, locations)
            timings["contour"] = time.perf_counter() - t_end
            t_end = time.perf_counter()
        timings["total"] = t_end - t0
        image = rect.left if rect.left.ndim == 3 else cv2.cvtColor(rect.left, cv2.COLOR_GRAY2BGR)
        return Observation(locations=list(locations), cam2shelf=self.cam2shelf, depth=depth, image=image,
                           disparity_px=disp, detections=detections,
                           timings_s={f"{k}_s": float(v) for k, v in timings.items()})

    def _add_contour_detections(self, image: np.ndarray, depth: DepthImage, detections: list[Detection],
                                locations: list) -> None:
        """The contour recogniser's detections and their locations, appended (instances after the SURF ones)."""
        first: dict[str, int] = {}
        for det in detections:
            first[det.object_name] = max(first.get(det.object_name, 0), det.instance + 1)
        for det in self.contour.detect(image, depth, first):
            detections.append(det)
            loc = localise(det, depth, self.cam2shelf, self.localization)
            if loc is not None:
                locations.append(loc)

    def _with_fitted_yaw(self, match: MatchedDetection, depth: DepthImage, rect: StereoFrame) -> Detection:
        """The detection with the yaw of :func:`yaw_from_surface` as its view angle, where that fit works."""
        det = match.detection
        surface = self.recognizer.geometry.surface_points_obj(match.view, match.model_px)
        if surface is None:
            return det
        z = keypoint_depths(depth, match.scene_px, self.localization, rect, self.rectifier.baseline_m)
        yaw = yaw_from_surface(surface, match.scene_px, depth, self.cam2shelf, self.localization, z)
        if yaw is None:
            logger.debug("%s#%d: no yaw fit, view angle %.0f deg", det.object_name, det.instance,
                         det.view_angle_deg)
            return det
        return replace(det, view_angle_deg=yaw)


def build_recognizer(db: Any, feature: str | None = None, **config: Any) -> Any:
    """A Recognizer over every view of ``db`` (features cached on disk by the recogniser)."""
    from clutter_search.recognition import RecognitionConfig, Recognizer

    if feature is not None:
        config["feature"] = feature
    return Recognizer.from_db(db, RecognitionConfig(**config))
