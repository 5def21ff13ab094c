"""Checkerboard stereo calibration (cv2.findChessboardCorners + cv2.stereoCalibrate).

Input: a directory of image pairs ``left_*.png`` / ``right_*.png`` with the
same suffixes (a ``clutter-search record`` directory qualifies). The board
is given by its inner corners (columns x rows, e.g. 9x6) and square size.
The result is a StereoCalibration (left-to-right R, T in metres) and the
RMS reprojection error in pixels.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from clutter_search.interfaces import CalibrationError, StereoCalibration

logger = logging.getLogger(__name__)

_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


@dataclass(frozen=True)
class CalibrationResult:
    """rms_px: stereoCalibrate's RMS reprojection error; used/skipped: pair names."""

    calibration: StereoCalibration
    rms_px: float
    used: tuple[str, ...]
    skipped: tuple[str, ...]


def parse_board(text: str) -> tuple[int, int]:
    """(columns, rows) of inner corners from ``"9x6"``."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"board {text!r}: expected inner corners as COLSxROWS, e.g. 9x6") from None
    if cols < 2 or rows < 2:
        raise ValueError(f"board {text!r}: need at least 2x2 inner corners")
    return cols, rows


def board_points(board: tuple[int, int], square_m: float) -> np.ndarray:
    """Nx3 float32 inner-corner positions on the board plane (z = 0), metres, row by row."""
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
    return np.hstack([grid * square_m, np.zeros((len(grid), 1), np.float32)])


def find_corners(image: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Nx1x2 float32 sub-pixel inner corners of the board in image, or None."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, board, flags=flags)
    if not found:
        return None
    return cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), _SUBPIX)


def image_pairs(directory: str | os.PathLike) -> list[tuple[Path, Path]]:
    """(left, right) paths of the pairs in directory, by matching suffix."""
    d = Path(directory)
    if not d.is_dir():
        raise CalibrationError(f"{d}: no such image directory")
    pairs = []
    for left in sorted(d.glob("left_*.png")):
        right = d / ("right_" + left.name[len("left_") :])
        if right.is_file():
            pairs.append((left, right))
    if not pairs:
        raise CalibrationError(f"{d}: no left_*.png / right_*.png pairs")
    return pairs


def calibrate_stereo(
    pairs: list[tuple[np.ndarray, np.ndarray]] | list[tuple[Path, Path]],
    board: tuple[int, int],
    square_m: float,
    *,
    min_pairs: int = 5,
) -> CalibrationResult:
    """Calibrate both cameras and their relative pose from checkerboard pairs (images or paths)."""
    obj = board_points(board, square_m)
    obj_pts, left_pts, right_pts, used, skipped = [], [], [], [], []
    size = None
    for k, (a, b) in enumerate(pairs):
        name = a.name if isinstance(a, Path) else f"pair {k}"
        left = cv2.imread(str(a), cv2.IMREAD_GRAYSCALE) if isinstance(a, Path) else a
        right = cv2.imread(str(b), cv2.IMREAD_GRAYSCALE) if isinstance(b, Path) else b
        if left is None or right is None:
            raise CalibrationError(f"{name}: unreadable image")
        if size is None:
            size = (left.shape[1], left.shape[0])
        if (left.shape[1], left.shape[0]) != size or left.shape[:2] != right.shape[:2]:
            raise CalibrationError(f"{name}: image size differs from the first pair's {size}")
        cl, cr = find_corners(left, board), find_corners(right, board)
        if cl is None or cr is None:
            skipped.append(name)
            missing = "both" if cl is None and cr is None else ("left" if cl is None else "right")
            logger.info("%s: board not found in %s", name, missing)
            continue
        obj_pts.append(obj)
        left_pts.append(cl)
        right_pts.append(cr)
        used.append(name)
    if len(used) < min_pairs:
        raise CalibrationError(f"board {board[0]}x{board[1]} found in only {len(used)} pairs; need {min_pairs}")
    _, k1, d1, _, _ = cv2.calibrateCamera(obj_pts, left_pts, size, None, None)
    _, k2, d2, _, _ = cv2.calibrateCamera(obj_pts, right_pts, size, None, None)
    rms, k1, d1, k2, d2, r, t, _, _ = cv2.stereoCalibrate(
        obj_pts, left_pts, right_pts, k1, d1, k2, d2, size,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6),
        flags=cv2.CALIB_USE_INTRINSIC_GUESS,
    )
    calib = StereoCalibration(k1, d1.ravel(), k2, d2.ravel(), r, t.ravel(), size)
    logger.info("stereo calibration from %d pairs: RMS %.3f px, baseline %.4f m", len(used), rms, calib.baseline_m)
    return CalibrationResult(calib, float(rms), tuple(used), tuple(skipped))


def render_board_view(
    K: np.ndarray, board2cam: np.ndarray, board: tuple[int, int], square_m: float, image_size: tuple[int, int]
) -> np.ndarray:
    """HxW uint8 image of a checkerboard (white margin) seen by a pinhole camera (tests, demos).

    K: 3x3 intrinsics. board2cam: 4x4 pose of the board frame (origin at the
    first inner corner, z = 0 plane) in the camera frame.
    """
    cols, rows = board
    s_px, margin_px = 40, 40
    squares = np.indices((rows + 1, cols + 1)).sum(axis=0) % 2
    texture = np.kron(squares, np.ones((s_px, s_px))).astype(np.uint8) * 255
    texture = cv2.copyMakeBorder(texture, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255)
    scale = square_m / s_px
    # pixel i spans [i - 0.5, i + 0.5]: the first inner corner is at margin + s - 0.5
    offset = (margin_px + s_px - 0.5) * scale
    tex2board = np.array([[scale, 0, -offset], [0, scale, -offset], [0, 0, 1]])
    plane2img = K @ np.column_stack([board2cam[:3, 0], board2cam[:3, 1], board2cam[:3, 3]])
    h = plane2img @ tex2board
    img = cv2.warpPerspective(texture, h, image_size, flags=cv2.INTER_LINEAR, borderValue=128)
    return img
