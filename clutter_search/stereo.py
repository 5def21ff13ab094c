"""Stereo depth: rectification, disparity and metric depth (thesis 4.0.3, 4.0.5).

The left camera of the rectified pair is the ``cam`` frame (docs/architecture.md).
Disparity is computed by semi-global matching (OpenCV StereoSGBM, 3-way
mode) followed by a weighted-least-squares filter guided by the left image
(cv2.ximgproc) whose left-right confidence decides validity; see
benchmarks/stereo.py for the measurements behind the defaults.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from clutter_search.interfaces import CalibrationError, DepthImage, StereoCalibration, StereoFrame

logger = logging.getLogger(__name__)

_SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
}

#: Rows added above and below a rows-of-interest band so that the block
#: matcher and the WLS filter see context at the band's edges.
_ROW_MARGIN = 16


@dataclass(frozen=True)
class StereoConfig:
    """Parameters of the disparity computation (OpenCV SGBM, optionally with the WLS filter).

    Derive the disparity range from the working depth range with :meth:`for_depth_range`.
    """

    #: Smallest disparity searched, pixels.
    min_disparity: int = 0
    #: Width of the disparity range searched, pixels; a positive multiple of 16.
    num_disparities: int = 64
    #: SGBM matching window, pixels (odd).
    block_size: int = 3
    #: SGBM mode: "sgbm", "hh" or "3way".
    mode: str = "3way"
    #: SGBM uniqueness margin, percent.
    uniqueness_ratio: int = 5
    #: SGBM's own left-right check: largest allowed difference, pixels.
    disp12_max_diff: int = 1
    #: SGBM pre-filter clip of the image derivative.
    pre_filter_cap: int = 63
    #: SGBM smoothness penalties P1 and P2 per pixel of the window (times channels x block_size^2).
    p1_per_px: int = 8
    p2_per_px: int = 32
    #: SGBM speckle filter: largest speckle, pixels (0: off), and disparity variation within one.
    speckle_window: int = 0
    speckle_range: int = 2
    #: Apply the WLS filter with a left-right check; then invalid pixels are those whose
    #: left-right confidence is at most ``min_confidence`` (without it SGBM's own checks decide).
    wls: bool = True
    #: WLS regularisation and colour sensitivity; its left-right threshold, pixels.
    wls_lambda: float = 8000.0
    wls_sigma_color: float = 0.8
    wls_lrc_thresh: int = 24
    #: WLS confidence at or below which a pixel is invalid.
    min_confidence: float = 0.0
    #: Pad the images on the left by the disparity range, so the leftmost columns still get a disparity.
    pad_left: bool = True
    #: Match at 1/downscale of the image size and upsample (disparity in full-resolution pixels).
    downscale: int = 1

    def __post_init__(self) -> None:
        if self.downscale < 1:
            raise ValueError(f"downscale must be a positive integer, got {self.downscale}")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ValueError(f"num_disparities must be a positive multiple of 16, got {self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd and positive, got {self.block_size}")
        if self.mode not in _SGBM_MODES:
            raise ValueError(f"mode must be one of {sorted(_SGBM_MODES)}, got {self.mode!r}")

    @classmethod
    def for_depth_range(
        cls, focal_px: float, baseline_m: float, z_min_m: float, z_max_m: float, **overrides: object
    ) -> StereoConfig:
        """Config whose disparity range covers depths z_min_m..z_max_m (metres)."""
        if not 0 < z_min_m < z_max_m:
            raise ValueError(f"need 0 < z_min_m < z_max_m, got {z_min_m}, {z_max_m}")
        fb = focal_px * baseline_m
        d_min = max(0, int(math.floor(fb / z_max_m)) - 1)
        d_max = int(math.ceil(fb / z_min_m)) + 1
        num = max(16, int(math.ceil((d_max - d_min) / 16.0)) * 16)
        return replace(cls(), min_disparity=d_min, num_disparities=num, **overrides)  # type: ignore[arg-type]


# --------------------------------------------------------------------------
# Rectification
# --------------------------------------------------------------------------


def _check_calibration(calib: StereoCalibration, source: str) -> None:
    """Raise CalibrationError naming the field when calib is malformed."""
    for name in ("K1", "K2", "R"):
        m = np.asarray(getattr(calib, name), dtype=np.float64)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)):
            raise CalibrationError(f"{source}: {name} must be a finite 3x3 matrix, got shape {m.shape}")
    for name in ("K1", "K2"):
        k = np.asarray(getattr(calib, name), dtype=np.float64)
        if k[0, 0] <= 0 or k[1, 1] <= 0 or abs(k[2, 2] - 1.0) > 1e-9 or np.any(k[2, :2] != 0):
            raise CalibrationError(f"{source}: {name} is not a camera matrix (fx, fy > 0, last row 0 0 1): "
                                   f"{k.tolist()}")
    for name in ("D1", "D2"):
        d = np.asarray(getattr(calib, name), dtype=np.float64).ravel()
        if d.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise CalibrationError(f"{source}: {name} must hold 4, 5, 8, 12 or 14 finite coefficients, got {d.size}")
    r = np.asarray(calib.R, dtype=np.float64)
    if np.abs(r @ r.T - np.eye(3)).max() > 1e-4 or np.linalg.det(r) < 0:
        raise CalibrationError(f"{source}: R is not a rotation matrix")
    t = np.asarray(calib.T, dtype=np.float64).ravel()
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise CalibrationError(f"{source}: T must be 3 finite numbers, got shape {t.shape}")
    if np.linalg.norm(t) < 1e-6:
        raise CalibrationError(f"{source}: baseline |T| is zero; the pair cannot be rectified")
    w, h = calib.image_size
    if int(w) <= 0 or int(h) <= 0:
        raise CalibrationError(f"{source}: image_size must be positive (width, height), got {calib.image_size}")


class StereoRectifier:
    """Rectification maps of one calibrated pair (cv2.stereoRectify, alpha=0).

    K_rect: 3x3 intrinsics of the rectified left image (the ``cam`` frame).
    baseline_m: distance between the rectified optical centres, metres.
    ``source`` names the calibration file in error messages.
    """

    def __init__(self, calib: StereoCalibration, *, source: str = "calibration") -> None:
        _check_calibration(calib, source)
        self.calibration = calib
        self.source = source
        self.image_size = (int(calib.image_size[0]), int(calib.image_size[1]))
        k1, k2 = (np.asarray(k, dtype=np.float64) for k in (calib.K1, calib.K2))
        d1, d2 = (np.asarray(d, dtype=np.float64).ravel() for d in (calib.D1, calib.D2))
        r = np.asarray(calib.R, dtype=np.float64)
        t = np.asarray(calib.T, dtype=np.float64).reshape(3, 1)
        try:
            r1, r2, p1, p2, q, roi1, roi2 = cv2.stereoRectify(
                k1, d1, k2, d2, self.image_size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0
            )
        except cv2.error as exc:
            raise CalibrationError(f"{source}: cv2.stereoRectify failed: {exc}") from exc
        if not (np.all(np.isfinite(p1)) and np.all(np.isfinite(p2))) or p1[0, 0] <= 0:
            raise CalibrationError(f"{source}: rectification produced a degenerate projection")
        if abs(p2[1, 3]) > 1e-6 * abs(p2[0, 0]) or abs(p2[0, 3]) < 1e-9:
            # stereoRectify chose a vertical pair: the matcher works on rows only.
            raise CalibrationError(
                f"{source}: the cameras are stacked vertically (T = {t.ravel().tolist()}); "
                "only horizontal stereo pairs can be rectified for row matching"
            )
        if p2[0, 3] > 0:
            raise CalibrationError(
                f"{source}: the 'right' camera lies left of the 'left' one (T_x = {float(t[0, 0]):+.4f} m); "
                "left and right are swapped"
            )
        if roi1[2] * roi1[3] < 0.25 * self.image_size[0] * self.image_size[1]:
            raise CalibrationError(
                f"{source}: after rectification only {roi1[2]}x{roi1[3]} px of the left image remain valid; "
                "the calibration's rotation or distortion is implausible"
            )
        self.R1, self.R2, self.P1, self.P2, self.Q = r1, r2, p1, p2, q
        self.K_rect = p1[:3, :3].copy()
        self.baseline_m = float(-p2[0, 3] / p2[0, 0])
        self._maps = (
            cv2.initUndistortRectifyMap(k1, d1, r1, p1, self.image_size, cv2.CV_16SC2),
            cv2.initUndistortRectifyMap(k2, d2, r2, p2, self.image_size, cv2.CV_16SC2),
        )

    @property
    def focal_px(self) -> float:
        return float(self.K_rect[0, 0])

    def config_for_depth_range(self, z_min_m: float, z_max_m: float, **overrides: object) -> StereoConfig:
        """StereoConfig whose disparity range covers z_min_m..z_max_m for this pair."""
        return StereoConfig.for_depth_range(self.focal_px, self.baseline_m, z_min_m, z_max_m, **overrides)

    def check_frame(self, frame: StereoFrame) -> None:
        """Raise CalibrationError if the images do not fit each other or the calibration."""
        hl, wl = frame.left.shape[:2]
        hr, wr = frame.right.shape[:2]
        if (wl, hl) != (wr, hr):
            raise CalibrationError(f"left image is {wl}x{hl} but right image is {wr}x{hr}")
        if frame.left.ndim != frame.right.ndim:
            raise CalibrationError("left and right images differ in channel count")
        if (wl, hl) != self.image_size:
            w, h = self.image_size
            raise CalibrationError(f"images are {wl}x{hl} but {self.source} is for {w}x{h}")

    def rectify(self, frame: StereoFrame) -> StereoFrame:
        """Rectified copy of frame (returned unchanged when already rectified)."""
        self.check_frame(frame)
        if frame.rectified:
            return frame
        (m1x, m1y), (m2x, m2y) = self._maps
        left = cv2.remap(frame.left, m1x, m1y, cv2.INTER_LINEAR)
        right = cv2.remap(frame.right, m2x, m2y, cv2.INTER_LINEAR)
        return StereoFrame(left=left, right=right, stamp_s=frame.stamp_s, rectified=True)


# --------------------------------------------------------------------------
# Disparity and depth
# --------------------------------------------------------------------------


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def _make_sgbm(config: StereoConfig, channels: int) -> cv2.StereoSGBM:
    area = channels * config.block_size * config.block_size
    return cv2.StereoSGBM_create(
        minDisparity=config.min_disparity,
        numDisparities=config.num_disparities,
        blockSize=config.block_size,
        P1=config.p1_per_px * area,
        P2=config.p2_per_px * area,
        disp12MaxDiff=config.disp12_max_diff,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window,
        speckleRange=config.speckle_range,
        preFilterCap=config.pre_filter_cap,
        mode=_SGBM_MODES[config.mode],
    )


def _row_band(rows: object, height: int) -> tuple[int, int]:
    """(start, stop) of the requested rows, clipped to the image."""
    if isinstance(rows, slice):
        start, stop, step = rows.indices(height)
        if step != 1:
            raise ValueError("rows must be a contiguous slice")
    else:
        r = np.asarray(rows, dtype=np.int64).ravel()
        if r.size == 0:
            raise ValueError("rows is empty")
        start, stop = int(r.min()), int(r.max()) + 1
    start, stop = max(0, start), min(height, stop)
    if start >= stop:
        raise ValueError(f"rows {rows!r} select nothing in an image of {height} rows")
    return start, stop


def compute_disparity(
    left_rect: np.ndarray,
    right_rect: np.ndarray,
    config: StereoConfig | None = None,
    rows: slice | np.ndarray | tuple[int, int] | None = None,
) -> np.ndarray:
    """Disparity of the left rectified image, float32 pixels, NaN where invalid.

    left_rect, right_rect: HxW uint8 grey or HxWx3 uint8 BGR rectified images
    of the same size. rows: optional rows of interest (a slice, a (start,
    stop) pair or an index array); only the band spanning them (plus a small
    margin) is matched and every other row is NaN. Returns HxW float32.
    """
    config = config or StereoConfig()
    if left_rect.shape != right_rect.shape:
        raise ValueError(f"left image is {left_rect.shape} but right image is {right_rect.shape}")
    if left_rect.dtype != np.uint8:
        raise ValueError(f"images must be uint8, got {left_rect.dtype}")
    height, width = left_rect.shape[:2]
    out = np.full((height, width), np.nan, dtype=np.float32)
    if rows is not None:
        if isinstance(rows, tuple) and len(rows) == 2:
            rows = slice(int(rows[0]), int(rows[1]))
        start, stop = _row_band(rows, height)
    else:
        start, stop = 0, height
    s = config.downscale
    margin = _ROW_MARGIN * s
    lo, hi = max(0, start - margin), min(height, stop + margin)
    if s == 1:
        disp = _disparity_band(left_rect[lo:hi], right_rect[lo:hi], config)
    else:
        lo, hi = lo - lo % s, min(height, hi + (-hi) % s)
        small = (max(1, width // s), max(1, (hi - lo) // s))
        left_s = cv2.resize(left_rect[lo:hi], small, interpolation=cv2.INTER_AREA)
        right_s = cv2.resize(right_rect[lo:hi], small, interpolation=cv2.INTER_AREA)
        d_min = config.min_disparity // s
        d_num = max(16, -(-(config.min_disparity + config.num_disparities - s * d_min) // (16 * s)) * 16)
        cfg_s = replace(config, min_disparity=d_min, num_disparities=d_num, downscale=1)
        disp = _upsample_disparity(_disparity_band(left_s, right_s, cfg_s), (width, hi - lo), width / small[0])
    out[start:stop] = disp[start - lo : stop - lo]
    return out


def _disparity_band(left: np.ndarray, right: np.ndarray, config: StereoConfig) -> np.ndarray:
    """SGBM (+ WLS) disparity of a rectified pair, float32 px, NaN invalid."""
    guide = left
    left_g, right_g = _grey(left), _grey(right)
    pad = config.min_disparity + config.num_disparities if config.pad_left else 0
    if pad:
        left_g = cv2.copyMakeBorder(left_g, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        right_g = cv2.copyMakeBorder(right_g, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        guide = cv2.copyMakeBorder(guide, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    matcher = _make_sgbm(config, 1)
    raw_left = matcher.compute(left_g, right_g)
    if config.wls:
        right_matcher = cv2.ximgproc.createRightMatcher(matcher)
        raw_right = right_matcher.compute(right_g, left_g)
        wls = cv2.ximgproc.createDisparityWLSFilter(matcher)
        wls.setLambda(config.wls_lambda)
        wls.setSigmaColor(config.wls_sigma_color)
        wls.setLRCthresh(config.wls_lrc_thresh)
        filtered = wls.filter(raw_left, guide, disparity_map_right=raw_right)
        confidence = wls.getConfidenceMap()
        disp = filtered.astype(np.float32) / 16.0
        invalid = (confidence <= config.min_confidence) | (filtered < config.min_disparity * 16)
    else:
        disp = raw_left.astype(np.float32) / 16.0
        invalid = raw_left < config.min_disparity * 16
    disp[invalid] = np.nan
    return disp[:, pad:]


def _upsample_disparity(disp: np.ndarray, size: tuple[int, int], factor: float) -> np.ndarray:
    """Bilinear upsampling to size (w, h) that stays NaN wherever an invalid pixel contributes."""
    valid = np.isfinite(disp)
    filled = np.where(valid, disp, 0.0).astype(np.float32)
    up = cv2.resize(filled, size, interpolation=cv2.INTER_LINEAR)
    weight = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(weight > 0.999, up / np.maximum(weight, 1e-6) * factor, np.nan)
    return out.astype(np.float32)


def depth_from_disparity(
    disparity_px: np.ndarray,
    K_rect: np.ndarray,
    baseline_m: float,
    *,
    z_min_m: float = 0.0,
    z_max_m: float = math.inf,
) -> DepthImage:
    """Metric depth z = f * B / d in the cam frame.

    disparity_px: HxW float32 pixels, NaN invalid. K_rect: 3x3 rectified left
    intrinsics (f = K_rect[0, 0]). Depths outside [z_min_m, z_max_m] are
    marked invalid. Returns a DepthImage (z_m float32 metres, NaN invalid).
    """
    d = np.asarray(disparity_px, dtype=np.float32)
    fb = float(K_rect[0, 0]) * float(baseline_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, np.float32(fb) / d, np.nan).astype(np.float32)
    valid = np.isfinite(z) & (z >= z_min_m) & (z <= z_max_m)
    z[~valid] = np.nan
    return DepthImage(z_m=z, valid=valid, K=np.asarray(K_rect, dtype=np.float64).copy())


def depth_to_thesis_scale(depth: DepthImage, z_min_m: float = 0.3, z_max_m: float = 2.0) -> np.ndarray:
    """The thesis's 0-254 depth image (4.0.5): higher is nearer, 0 invalid or far.

    Linear in z: z_min_m maps to 254, z_max_m and beyond to 0. Returns HxW
    uint8.
    """
    if not 0 <= z_min_m < z_max_m:
        raise ValueError(f"need 0 <= z_min_m < z_max_m, got {z_min_m}, {z_max_m}")
    z = np.where(depth.valid, depth.z_m, z_max_m)
    scaled = 254.0 * (z_max_m - z) / (z_max_m - z_min_m)
    return np.clip(np.rint(scaled), 0, 254).astype(np.uint8)


def compute_depth(
    frame: StereoFrame,
    rectifier: StereoRectifier,
    config: StereoConfig | None = None,
    rows: slice | np.ndarray | tuple[int, int] | None = None,
) -> tuple[StereoFrame, np.ndarray, DepthImage]:
    """Rectify a frame and compute its disparity and depth in one call.

    Returns (rectified frame, HxW float32 disparity in pixels, DepthImage).
    """
    rect = rectifier.rectify(frame)
    disp = compute_disparity(rect.left, rect.right, config, rows)
    depth = depth_from_disparity(disp, rectifier.K_rect, rectifier.baseline_m)
    return rect, disp, depth
