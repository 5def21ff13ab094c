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
    """Nx1x2 float32 sub-pixel inner corners of the board in image, or None.

    The sub-pixel window is at most 11x11 px and smaller than the board's
    squares look in the image: a board lying on the shelf floor, seen at a
    grazing angle, has squares only a few pixels tall, and a window reaching
    the next corner biases the refinement.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, board, flags=flags)
    if not found:
        return None
    grid = corners.reshape(board[1], board[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=a), axis=2).min() for a in (0, 1))
    half = int(np.clip(spacing * 0.4, 2, 5))
    return cv2.cornerSubPix(grey, corners, (half, half), (-1, -1), _SUBPIX)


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
    first inner corner, x along the columns, z = 0 plane) in the camera frame.
    """
    cols, rows = board
    s_px, margin_px = 40, 40
    squares = np.indices((rows + 1, cols + 1)).sum(axis=0) % 2
    texture = np.kron(squares, np.ones((s_px, s_px))).astype(np.uint8) * 255
    texture = cv2.copyMakeBorder(texture, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255)
    # pixel i spans [i - 0.5, i + 0.5]: the first inner corner is at margin + s - 0.5
    return render_plane_view(K, board2cam, texture, square_m / s_px, (margin_px + s_px - 0.5), image_size)


def render_plane_view(
    K: np.ndarray, plane2cam: np.ndarray, texture: np.ndarray, metres_per_px: float, origin_px: float,
    image_size: tuple[int, int], *, background: int = 128,
) -> np.ndarray:
    """HxW uint8 image of a flat printed texture seen by a pinhole camera (tests, demos).

    texture: HxW uint8 print; its pixel (u, v) lies at ((u - origin_px),
    (v - origin_px)) * metres_per_px on the plane's x, y axes (z = 0), pixel
    centres at integer u, v. plane2cam: 4x4 pose of the plane frame in the
    camera frame; K: 3x3 intrinsics. Rendered at 4x the resolution and averaged
    down, as a sensor integrates light over its pixels (plain warping aliases
    squares seen at a grazing angle).
    """
    tex2plane = np.array([[metres_per_px, 0, -origin_px * metres_per_px],
                          [0, metres_per_px, -origin_px * metres_per_px], [0, 0, 1]])
    plane2img = K @ np.column_stack([plane2cam[:3, 0], plane2cam[:3, 1], plane2cam[:3, 3]])
    ss = 4
    # pixel centres: pixel i of the large image covers [i - 0.5, i + 0.5] / ss - 0.5 ... of the small one
    big2small = np.array([[1.0 / ss, 0, 0.5 / ss - 0.5], [0, 1.0 / ss, 0.5 / ss - 0.5], [0, 0, 1]])
    h = np.linalg.inv(big2small) @ plane2img @ tex2plane
    big = cv2.warpPerspective(texture, h, (image_size[0] * ss, image_size[1] * ss), flags=cv2.INTER_LINEAR,
                              borderValue=background)
    return cv2.resize(big, image_size, interpolation=cv2.INTER_AREA)


# ---------------------------------------------------------------------------
# Extrinsics: camera -> shelf from one view of a board lying on the shelf floor
# ---------------------------------------------------------------------------

#: Largest RMS reprojection error of the board's corners accepted for cam2shelf, pixels.
MAX_EXTRINSICS_RMS_PX = 0.5


@dataclass(frozen=True)
class ExtrinsicsResult:
    """cam2shelf: 4x4 float64 rectified left camera -> shelf; rms_px: RMS reprojection error of the corners."""

    cam2shelf: np.ndarray
    rms_px: float
    corners: int


def board2shelf(origin_shelf_m: tuple[float, float, float]) -> np.ndarray:
    """4x4 pose of a board lying on the floor, axes along the shelf's, in the shelf frame.

    origin_shelf_m: shelf position (metres) of the board's front-left inner
    corner; its z is the board's thickness.
    """
    t = np.eye(4)
    t[:3, 3] = origin_shelf_m
    return t


def _shelf_ordered(corners: np.ndarray, board: tuple[int, int], square_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(Nx3 float32 board points, Nx2 float32 image points) in shelf-aligned order.

    findChessboardCorners may start its row-by-row order at any corner of
    the board. A board on the floor seen from the front has the shelf's x
    (to the right) pointing right in the image and y (into the shelf) up, so
    the grid axis closer to the image's horizontal becomes x, its sign to the
    right; the other becomes y, its sign up. The origin is then the front-left
    inner corner whatever the detection order.
    """
    cols, rows = board
    grid = corners.reshape(rows, cols, 2)
    along_cols = grid[:, -1] - grid[:, 0]
    along_rows = grid[-1, :] - grid[0, :]
    horizontal = [abs(v[:, 0]).mean() / np.linalg.norm(v, axis=1).mean() for v in (along_cols, along_rows)]
    if horizontal[1] > horizontal[0]:
        grid = grid.transpose(1, 0, 2)  # x runs along the detected rows' index instead
    if (grid[:, -1, 0] - grid[:, 0, 0]).mean() < 0:
        grid = grid[:, ::-1]
    if (grid[-1, :, 1] - grid[0, :, 1]).mean() > 0:  # image v grows downwards: y must decrease it
        grid = grid[::-1]
    ny, nx = grid.shape[:2]
    obj = board_points((nx, ny), square_m)
    return obj, np.ascontiguousarray(grid.reshape(-1, 2), dtype=np.float32)


def cam2shelf_from_board(
    image: np.ndarray,
    calib: StereoCalibration,
    board: tuple[int, int],
    square_m: float,
    origin_shelf_m: tuple[float, float, float],
    *,
    rectified: bool = False,
    max_rms_px: float = MAX_EXTRINSICS_RMS_PX,
) -> ExtrinsicsResult:
    """cam2shelf from the left image of a board lying on the shelf floor, axes along the shelf's.

    image: HxW(x3) uint8 left image, unrectified (a Bumblebee2 recording)
    unless ``rectified``. The board's front-left inner corner lies at
    origin_shelf_m. The corners are found in the image as taken and moved
    into the rectified image (cv2.undistortPoints with the rectification),
    where the board's pose is solved (cv2.solvePnP, refined with
    Levenberg-Marquardt) with the rectified intrinsics: the result maps the
    rectified left camera, the perception's ``cam`` frame. Resampling the
    image instead would blur squares only a few pixels tall. CalibrationError
    when the board is not found or the RMS reprojection error exceeds max_rms_px.
    """
    from clutter_search.stereo import StereoRectifier

    rect = StereoRectifier(calib)
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if (grey.shape[1], grey.shape[0]) != rect.image_size:
        raise CalibrationError(f"image is {grey.shape[1]}x{grey.shape[0]}, calibration is for "
                               f"{rect.image_size[0]}x{rect.image_size[1]}")
    corners = find_corners(grey, board)
    if corners is None:
        raise CalibrationError(f"board {board[0]}x{board[1]} (inner corners) not found in the image")
    if not rectified:
        corners = cv2.undistortPoints(corners, calib.K1, calib.D1, R=rect.R1, P=rect.P1)
    obj, img = _shelf_ordered(corners, board, square_m)
    ok, rvec, tvec = cv2.solvePnP(obj, img, rect.K_rect, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("cv2.solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, rect.K_rect, None, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, rect.K_rect, None)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))
    if rms > max_rms_px:
        raise CalibrationError(f"board corners reproject with {rms:.2f} px RMS, more than {max_rms_px} px: "
                               "blurred or moving image, a bent board, or a wrong calibration")
    board2cam = np.eye(4)
    board2cam[:3, :3], board2cam[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    cam2shelf = board2shelf(origin_shelf_m) @ np.linalg.inv(board2cam)
    logger.info("cam2shelf from %d corners: RMS %.3f px, camera at %s m in the shelf frame", len(obj), rms,
                np.round(cam2shelf[:3, 3], 4).tolist())
    return ExtrinsicsResult(cam2shelf, rms, len(obj))


def transform_disagreement(a2b: np.ndarray, a2b_estimate: np.ndarray) -> tuple[float, float]:
    """(distance in metres, angle in degrees) between two 4x4 estimates of one rigid transform.

    E.g. the camera->base chain ``shelf2base @ cam2shelf`` against a camera->base
    from hand-eye calibration: they disagree by this much where the camera is.
    """
    delta = np.linalg.inv(np.asarray(a2b_estimate, dtype=float)) @ np.asarray(a2b, dtype=float)
    cos = np.clip((np.trace(delta[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(delta[:3, 3])), float(np.degrees(np.arccos(cos)))
