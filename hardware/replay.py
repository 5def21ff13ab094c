"""Record stereo frames to a directory and replay them as a StereoCamera.

A recording directory holds ``calib.yml`` (clutter_search.calibration's
OpenCV YAML), ``left_NNNNNN.png`` and ``right_NNNNNN.png`` numbered from 0,
and ``frames.json`` with each frame's capture stamp and whether it is
rectified (optional: without it, stamps are the frame numbers and frames are
unrectified).
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Callable
from pathlib import Path

import cv2

from clutter_search.atomic_io import atomic_write
from clutter_search.calibration import calibration_from_yaml, calibration_to_yaml
from clutter_search.interfaces import StereoCalibration, StereoCamera, StereoFrame

logger = logging.getLogger(__name__)

CALIB_NAME = "calib.yml"
INDEX_NAME = "frames.json"
_LEFT = re.compile(r"^left_(\d{6})\.png$")


class ReplayError(ValueError):
    """A recording directory is missing files or has inconsistent frames."""


class ReplayEnd(EOFError):
    """A non-looping replay has no frames left."""


def _write_png(path: Path, image) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write PNG")


def record(
    camera: StereoCamera,
    n_frames: int,
    out_dir: str | os.PathLike,
    *,
    with_calibration: bool = True,
    before_frame: Callable[[int], None] | None = None,
) -> Path:
    """Capture n_frames from camera into out_dir (created); returns the directory.

    with_calibration False: no calib.yml (an uncalibrated camera's raw pairs, for
    ``clutter-search calibrate``; such a directory does not replay).
    before_frame(i): called before frame i is taken (e.g. to wait while the board is moved).
    """
    if n_frames < 1:
        raise ValueError(f"n_frames: expected >= 1, got {n_frames}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if any(out.glob("left_*.png")):
        raise ReplayError(f"{out}: already holds a recording; choose an empty directory")
    if with_calibration:
        calibration_to_yaml(camera.calibration, out / CALIB_NAME)
    index = []
    for i in range(n_frames):
        if before_frame is not None:
            before_frame(i)
        frame = camera.capture()
        _write_png(out / f"left_{i:06d}.png", frame.left)
        _write_png(out / f"right_{i:06d}.png", frame.right)
        index.append({"frame": i, "stamp_s": frame.stamp_s, "rectified": frame.rectified})
        logger.info("recorded frame %d", i)
    atomic_write(out / INDEX_NAME, json.dumps(index, indent=1))
    return out


class ReplayCamera:
    """Replays a recording directory frame by frame; ``loop`` starts over at the end."""

    def __init__(self, directory: str | os.PathLike, *, loop: bool = False) -> None:
        self.directory = Path(directory)
        self.loop = loop
        if not self.directory.is_dir():
            raise ReplayError(f"{self.directory}: no such recording directory")
        self._calibration = calibration_from_yaml(self.directory / CALIB_NAME)
        numbers = sorted(int(m.group(1)) for p in self.directory.iterdir() if (m := _LEFT.match(p.name)))
        if not numbers:
            raise ReplayError(f"{self.directory}: no left_NNNNNN.png frames")
        if numbers != list(range(len(numbers))):
            raise ReplayError(f"{self.directory}: frames must be numbered 0..{len(numbers) - 1} without gaps")
        missing = [i for i in numbers if not (self.directory / f"right_{i:06d}.png").is_file()]
        if missing:
            raise ReplayError(f"{self.directory}: right images missing for frames {missing}")
        self.n_frames = len(numbers)
        self._index = self._read_index()
        self._next = 0

    def _read_index(self) -> list[dict]:
        path = self.directory / INDEX_NAME
        if not path.is_file():
            return [{"frame": i, "stamp_s": float(i), "rectified": False} for i in range(self.n_frames)]
        try:
            index = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ReplayError(f"{path}: not JSON ({exc})") from None
        if not isinstance(index, list) or len(index) != self.n_frames:
            raise ReplayError(f"{path}: expected a list of {self.n_frames} frame records")
        return index

    @property
    def calibration(self) -> StereoCalibration:
        return self._calibration

    def capture(self) -> StereoFrame:
        if self._next >= self.n_frames:
            if not self.loop:
                raise ReplayEnd(f"{self.directory}: all {self.n_frames} frames replayed")
            self._next = 0
        i = self._next
        self._next += 1
        images = []
        for side in ("left", "right"):
            path = self.directory / f"{side}_{i:06d}.png"
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ReplayError(f"{path}: unreadable PNG")
            images.append(img)
        w, h = self._calibration.image_size
        if images[0].shape[:2] != (h, w) or images[1].shape != images[0].shape:
            raise ReplayError(f"{self.directory}: frame {i} is {images[0].shape[1]}x{images[0].shape[0]}, "
                              f"calibration says {w}x{h}")
        rec = self._index[i]
        return StereoFrame(images[0], images[1], float(rec["stamp_s"]), rectified=bool(rec.get("rectified", False)))
