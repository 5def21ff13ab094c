"""The loop's camera edge: every frame is checked before perception, timeouts and refused frames are retaken.

:func:`frame_problem` says what is wrong with a stereo frame, or None: the
views differ from the calibration's image size or from each other, a view is
blank (all black, a lens cap, a dropped transfer: near-constant grey), or the
right view is shifted vertically against the left by more than rectification
leaves (the pair no longer fits its calibration: a knocked camera, views of
two different moments or cameras). :func:`capture_checked` takes a frame,
retaking it after a :class:`~clutter_search.interfaces.CameraTimeout` or a
refused frame up to ``retries`` times, and raises a
:class:`~clutter_search.interfaces.CameraError` (code ``timeout`` or
``bad_frame``) when the retries are used up. The same check runs for the
simulated, replayed and real cameras (``wiring``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from clutter_search.interfaces import CameraError, CameraTimeout, StereoCalibration, StereoCamera, StereoFrame

logger = logging.getLogger(__name__)

#: A frame -> what is wrong with it (one line for the log), or None for a usable frame.
FrameCheck = Callable[[StereoFrame], "str | None"]

#: Width the views are shrunk to before the vertical-shift check (its cost does not grow with the resolution).
_SHIFT_CHECK_WIDTH_PX = 256


@dataclass(frozen=True)
class FrameCheckConfig:
    """What the loop accepts as a usable stereo frame."""

    #: A view whose grey levels vary less than this (standard deviation, grey levels 0-255) is blank.
    blank_std_max: float = 2.0
    #: Largest vertical shift of the right view against the left, as a fraction of the image height
    #: (rectified pairs: 0; the raw Bumblebee2 pair: a few pixels).
    row_shift_max: float = 0.03
    #: A shift is only measured when the phase correlation has a peak at least this strong (0..1): a shelf
    #: left nearly empty, its walls at several depths, can give none, and then no shift is read from noise
    #: (how the value was chosen: docs/decisions.md).
    shift_peak_min: float = 0.05


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def row_shift_px(left: np.ndarray, right: np.ndarray) -> tuple[float, float]:
    """Vertical shift of ``right`` against ``left`` (HxW[x3] uint8 views of one size), pixels of the full image,
    and the strength of the correlation peak it was read from (``cv2.phaseCorrelate``'s response, 0..1).

    Phase correlation of the two views shrunk to a fixed width: the scene's
    horizontal disparity moves the peak along x only, so its y is the shift.
    """
    height, width = left.shape[:2]
    scale = min(1.0, _SHIFT_CHECK_WIDTH_PX / width)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    a, b = (cv2.resize(_grey(v), size, interpolation=cv2.INTER_AREA).astype(np.float32) for v in (left, right))
    window = cv2.createHanningWindow(size, cv2.CV_32F)
    (_, dy), peak = cv2.phaseCorrelate(a, b, window)
    return abs(dy) / scale, float(peak)


def frame_problem(frame: StereoFrame, calibration: StereoCalibration,
                  config: FrameCheckConfig = FrameCheckConfig()) -> str | None:
    """What makes ``frame`` unusable with ``calibration`` (one line), or None."""
    views = {"left": np.asarray(frame.left), "right": np.asarray(frame.right)}
    width, height = calibration.image_size
    for name, view in views.items():
        if view.dtype != np.uint8 or view.ndim not in (2, 3) or (view.ndim == 3 and view.shape[2] != 3):
            return f"{name} view is {view.dtype} {view.shape}, expected HxW or HxWx3 uint8"
        if view.shape[:2] != (height, width):
            return (f"{name} view is {view.shape[1]}x{view.shape[0]} px, the calibration is for "
                    f"{width}x{height} px")
    if views["left"].ndim != views["right"].ndim:
        return "left and right views differ in channel count"
    for name, view in views.items():
        spread = float(_grey(view).std())
        if spread < config.blank_std_max:
            return (f"{name} view is blank (grey levels vary by {spread:.1f}, less than "
                    f"{config.blank_std_max}; mean {float(view.mean()):.0f})")
    shift, peak = row_shift_px(views["left"], views["right"])
    if peak < config.shift_peak_min:
        logger.debug("vertical shift not measured: no correlation peak (%.2f < %.2f)", peak, config.shift_peak_min)
    elif shift > config.row_shift_max * height:
        return (f"right view is shifted {shift:.0f} px vertically against the left, more than "
                f"{config.row_shift_max:.0%} of the height: the pair does not fit its calibration")
    return None


def check_for(calibration: StereoCalibration, config: FrameCheckConfig = FrameCheckConfig()) -> FrameCheck:
    """The FrameCheck of a camera with ``calibration``."""
    return lambda frame: frame_problem(frame, calibration, config)


def capture_checked(camera: StereoCamera, check: FrameCheck | None, retries: int,
                    events: list[dict[str, Any]]) -> StereoFrame:
    """A usable frame from ``camera``: timeouts and refused frames are retaken up to ``retries`` times.

    Each retake is appended to ``events`` (``{"try": n, "timeout" | "refused": reason}``)
    and logged. CameraError (code ``timeout`` or ``bad_frame``) when the
    last try fails too; other camera errors pass through. check: None takes
    every frame (toy cameras).
    """
    for attempt in range(1, retries + 2):
        try:
            frame = camera.capture()
        except CameraTimeout as exc:
            events.append({"try": attempt, "timeout": exc.reason})
            logger.warning("camera timeout (try %d of %d): %s", attempt, retries + 1, exc.reason)
            continue
        problem = None if check is None else check(frame)
        if problem is None:
            return frame
        events.append({"try": attempt, "refused": problem})
        logger.warning("frame refused (try %d of %d): %s", attempt, retries + 1, problem)
    last = events[-1]
    code = "timeout" if "timeout" in last else "bad_frame"
    raise CameraError(f"no usable frame in {retries + 1} tries; last: {last.get('timeout') or last.get('refused')}",
                      code=code)
