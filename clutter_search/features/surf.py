"""Native SURF, a drop-in for ``cv2.xfeatures2d.SURF_create`` (pip OpenCV ships none).

Follows opencv_contrib's ``modules/xfeatures2d/src/surf.cpp`` step by step, in
the same float32 arithmetic and order of operations, so that on the reference
set (tests/data/surf) the keypoints equal OpenCV's nonfree SURF bit for bit,
in OpenCV's order, and the descriptors agree to 2e-7:

- detector: int32 integral image of the 8-bit image; box-filter Hessian layers
  of size ``(9 + 6*layer) << octave`` sampled every ``1 << octave`` pixels,
  each box weight divided by its own area, ``det = Dxx*Dyy - 0.81*Dxy**2``;
  strict 3x3x3 non-maximum suppression on the middle layers of each octave;
  one Newton step (Cramer's rule, as cv::Matx::solve), rejected when any
  offset exceeds 1; keypoints sorted as OpenCV's ``KeypointGreater``;
- orientation: 109 Haar samples (wavelet ``4s``) within radius ``6s``,
  Gaussian weights sigma ``2.5s``, the strongest sum over a sliding pi/3
  window in 5 degree steps, angles via OpenCV's polynomial ``fastAtan2``;
- descriptor: a rotated ``21s`` window sampled bilinearly to 8 bits, reduced
  to a 21 x 21 patch with OpenCV's INTER_AREA rules, 2x2 Haar gradients
  weighted with sigma 3.3 (cv::getGaussianKernel), 4x4 sub-regions in
  OpenCV's 64 or 128 layout, one L2 normalisation.

Windows smaller than 21 px (keypoint size below 7.5, only possible with
keypoints handed to ``compute``) are enlarged bilinearly, which may differ
from OpenCV's fixed-point resize by a grey level.

The hot loops are numba kernels (``cache=True``: compiled once per machine,
about 20 s, then loaded in about a second) that release the GIL. A small
thread pool (``set_num_threads``, the analogue of ``cv2.setNumThreads``)
hands them chunks of rows or keypoints on demand, as OpenCV's parallel_for_
hands out stripes: on cores shared with other processes, a thread that is
descheduled holds up one chunk, not half of the work (numba's prange splits
the work statically, which measured up to 2x slower here under load).
"""

from __future__ import annotations

import logging
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import cv2
import numpy as np
from numba import njit

logger = logging.getLogger(__name__)
#: whether this process said that the kernels are being loaded (``NativeSURF._run``)
_KERNELS_ANNOUNCED = False

# Constants of surf.cpp (SURFInvoker and fastHessianDetector).
ORI_RADIUS = 6
ORI_WIN_DEG = 60
ORI_SEARCH_INC_DEG = 5
ORI_SIGMA = 2.5
DESC_SIGMA = 3.3
PATCH_SZ = 20
HAAR_SIZE0 = 9
HAAR_SIZE_INC = 6

# Box patterns of a 9x9 filter: x0, y0, x1, y1, weight (surf.cpp calcLayerDetAndTrace).
_DX_9 = np.array([[0, 2, 3, 7, 1], [3, 2, 6, 7, -2], [6, 2, 9, 7, 1]], np.int64)
_DY_9 = np.array([[2, 0, 7, 3, 1], [2, 3, 7, 6, -2], [2, 6, 7, 9, 1]], np.int64)
_DXY_9 = np.array([[1, 1, 4, 4, 1], [5, 1, 8, 4, -1], [1, 5, 4, 8, -1], [5, 5, 8, 8, 1]], np.int64)
_DM_9 = np.array([[0, 0, 9, 9, 1]], np.int64)
# Haar wavelets of a 4x4 window for the orientation.
_HX_4 = np.array([[0, 0, 2, 4, -1], [2, 0, 4, 4, 1]], np.int64)
_HY_4 = np.array([[0, 0, 4, 2, 1], [0, 2, 4, 4, -1]], np.int64)


def _orientation_samples() -> tuple[np.ndarray, np.ndarray]:
    """Offsets (n x 2 int, x then y) and float32 weights of the disc samples."""
    g = cv2.getGaussianKernel(2 * ORI_RADIUS + 1, ORI_SIGMA, cv2.CV_32F).ravel()
    pts, wts = [], []
    for i in range(-ORI_RADIUS, ORI_RADIUS + 1):
        for j in range(-ORI_RADIUS, ORI_RADIUS + 1):
            if i * i + j * j <= ORI_RADIUS * ORI_RADIUS:
                pts.append((i, j))
                wts.append(g[i + ORI_RADIUS] * g[j + ORI_RADIUS])
    return np.array(pts, np.int64), np.array(wts, np.float32)


_ORI_PTS, _ORI_WTS = _orientation_samples()
# OpenCV's PATCH_SZ Gaussian (n = 20 is even; cv::getGaussianKernel's bit-exact rule).
_G_DESC = cv2.getGaussianKernel(PATCH_SZ, DESC_SIGMA, cv2.CV_32F).ravel()
_DESC_WTS = (_G_DESC[:, None] * _G_DESC[None, :]).astype(np.float32)


# --------------------------------------------------------------------------
# Scalar helpers (OpenCV rounding and float32 arithmetic)
# --------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _round(x):
    # cvRound: round half to even.
    return int(np.rint(x))


@njit(cache=True)
def _resize_haar(src, old_size, new_size, width_step):
    """Box offsets into a flat integral image and float32 weights (resizeHaarPattern)."""
    n = src.shape[0]
    ofs = np.empty((n, 4), np.int64)
    w = np.empty(n, np.float32)
    ratio = np.float32(new_size) / np.float32(old_size)
    for k in range(n):
        dx1 = _round(ratio * np.float32(src[k, 0]))
        dy1 = _round(ratio * np.float32(src[k, 1]))
        dx2 = _round(ratio * np.float32(src[k, 2]))
        dy2 = _round(ratio * np.float32(src[k, 3]))
        ofs[k, 0] = dy1 * width_step + dx1
        ofs[k, 1] = dy2 * width_step + dx1
        ofs[k, 2] = dy1 * width_step + dx2
        ofs[k, 3] = dy2 * width_step + dx2
        w[k] = np.float32(src[k, 4]) / (np.float32(dx2 - dx1) * np.float32(dy2 - dy1))
    return ofs, w


@njit(cache=True, inline="always")
def _haar(flat, base, ofs, w):
    # calcHaarPattern: float terms, double sum, float result.
    d = 0.0
    for k in range(ofs.shape[0]):
        s = flat[base + ofs[k, 0]] + flat[base + ofs[k, 3]] - flat[base + ofs[k, 1]] - flat[base + ofs[k, 2]]
        d += np.float32(s) * w[k]
    return np.float32(d)


@njit(cache=True, inline="always")
def _fast_atan2_deg(y, x):
    """OpenCV's fastAtan2 (float32 polynomial), degrees in [0, 360)."""
    # OpenCV forms the coefficients as float * float: atan2_p1 = 0.99978784f * (float)(180/CV_PI).
    deg = np.float32(180.0 / math.pi)
    p1 = np.float32(0.9997878412794807) * deg
    p3 = np.float32(-0.3258083974640975) * deg
    p5 = np.float32(0.1555786518463281) * deg
    p7 = np.float32(-0.04432655554792128) * deg
    eps = np.float32(2.220446049250313e-16)
    ax = abs(x)
    ay = abs(y)
    if ax >= ay:
        c = ay / (ax + eps)
        c2 = c * c
        a = (((p7 * c2 + p5) * c2 + p3) * c2 + p1) * c
    else:
        c = ax / (ay + eps)
        c2 = c * c
        a = np.float32(90) - (((p7 * c2 + p5) * c2 + p3) * c2 + p1) * c
    if x < 0:
        a = np.float32(180) - a
    if y < 0:
        a = np.float32(360) - a
    return a


# --------------------------------------------------------------------------
# Threads
# --------------------------------------------------------------------------

_CHUNKS_PER_THREAD = 8
_pool_lock = threading.Lock()
_pool: ThreadPoolExecutor | None = None
_n_threads = max(1, os.cpu_count() or 1)


def set_num_threads(n: int) -> None:
    """Threads the SURF kernels run on (like cv2.setNumThreads); n >= 1."""
    global _pool, _n_threads
    if int(n) != n or n < 1:
        raise ValueError(f"SURF: thread count must be an integer >= 1, got {n}")
    with _pool_lock:
        if _pool is not None and int(n) != _n_threads:
            _pool.shutdown(wait=True)
            _pool = None
        _n_threads = int(n)


def get_num_threads() -> int:
    """Threads the SURF kernels run on."""
    return _n_threads


def _run_tasks(kernel, n_tasks: int, *args) -> None:
    """Run kernel(t0, t1, *args) over 0..n_tasks in chunks taken by the pool's threads on demand."""
    global _pool
    n_chunks = min(n_tasks, _n_threads * _CHUNKS_PER_THREAD) if _n_threads > 1 else 1
    if n_chunks <= 1:
        if n_tasks > 0:
            kernel(0, n_tasks, *args)
        return
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=_n_threads, thread_name_prefix="surf")
        pool = _pool
    bounds = np.linspace(0, n_tasks, n_chunks + 1).astype(np.int64)
    futures = [pool.submit(kernel, int(a), int(b), *args) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    for f in futures:
        f.result()


# --------------------------------------------------------------------------
# Detector
# --------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _box(flat, b, p0, p1, p2, p3, w):
    # One calcHaarPattern term: float32 (p0 + p3 - p1 - p2) * w, widened for the float64 sum.
    return np.float64(np.float32(flat[b + p0] + flat[b + p3] - flat[b + p1] - flat[b + p2]) * w)


@njit(cache=True, inline="always")
def _det_row(flat, row, j_first, j_end, step, margin, ox, wx, oy, wy, oxy, wxy, drow):
    """Samples j_first..j_end-1 of one row of the Hessian determinant; row: uint64 offset of the row's first box
    corner in flat.

    Offsets and weights are copied to locals first: numba cannot tell that the
    det stores leave them unchanged and would reload them every pixel.
    """
    x0a, x0b, x0c, x0d = ox[0, 0], ox[0, 1], ox[0, 2], ox[0, 3]
    x1a, x1b, x1c, x1d = ox[1, 0], ox[1, 1], ox[1, 2], ox[1, 3]
    x2a, x2b, x2c, x2d = ox[2, 0], ox[2, 1], ox[2, 2], ox[2, 3]
    y0a, y0b, y0c, y0d = oy[0, 0], oy[0, 1], oy[0, 2], oy[0, 3]
    y1a, y1b, y1c, y1d = oy[1, 0], oy[1, 1], oy[1, 2], oy[1, 3]
    y2a, y2b, y2c, y2d = oy[2, 0], oy[2, 1], oy[2, 2], oy[2, 3]
    q0a, q0b, q0c, q0d = oxy[0, 0], oxy[0, 1], oxy[0, 2], oxy[0, 3]
    q1a, q1b, q1c, q1d = oxy[1, 0], oxy[1, 1], oxy[1, 2], oxy[1, 3]
    q2a, q2b, q2c, q2d = oxy[2, 0], oxy[2, 1], oxy[2, 2], oxy[2, 3]
    q3a, q3b, q3c, q3d = oxy[3, 0], oxy[3, 1], oxy[3, 2], oxy[3, 3]
    wx0, wx1, wx2 = wx[0], wx[1], wx[2]
    wy0, wy1, wy2 = wy[0], wy[1], wy[2]
    wq0, wq1, wq2, wq3 = wxy[0], wxy[1], wxy[2], wxy[3]
    c081 = np.float32(0.81)
    ustep = np.uint64(step)
    for j in range(j_first, j_end):
        b = row + np.uint64(j) * ustep
        dx = np.float32(_box(flat, b, x0a, x0b, x0c, x0d, wx0)
                        + _box(flat, b, x1a, x1b, x1c, x1d, wx1)
                        + _box(flat, b, x2a, x2b, x2c, x2d, wx2))
        dy = np.float32(_box(flat, b, y0a, y0b, y0c, y0d, wy0)
                        + _box(flat, b, y1a, y1b, y1c, y1d, wy1)
                        + _box(flat, b, y2a, y2b, y2c, y2d, wy2))
        dxy = np.float32(_box(flat, b, q0a, q0b, q0c, q0d, wq0)
                         + _box(flat, b, q1a, q1b, q1c, q1d, wq1)
                         + _box(flat, b, q2a, q2b, q2c, q2d, wq2)
                         + _box(flat, b, q3a, q3b, q3c, q3d, wq3))
        drow[j + margin] = dx * dy - c081 * dxy * dxy


@njit(cache=True, nogil=True)
def _octave_det(t0, t1, sum_img, sizes, step, window, dets):
    """Fill dets (L x rows x cols float32, Hessian determinants) for tasks t0..t1 of one octave.

    Task t is row window[0] + t // L of layer t % L, so any range holds rows
    of every layer; window (4,) int64: the rows r0..r1-1 and columns
    c0..c1-1 of dets to fill (dets index i holds the filter centred near
    pixel i * step in every layer). Layers whose filter exceeds the image,
    and dets outside the window, stay zero (surf.cpp leaves them unset and
    never reads them; :func:`_octave_maxima` reads only inside the window).
    """
    rows1, cols1 = sum_img.shape
    n_lay = sizes.shape[0]
    flat = sum_img.ravel()
    # Unsigned offsets: numba then skips negative-index wraparound on every load.
    oxs = np.zeros((n_lay, 3, 4), np.uint64)
    oys = np.zeros((n_lay, 3, 4), np.uint64)
    oxys = np.zeros((n_lay, 4, 4), np.uint64)
    wxs = np.zeros((n_lay, 3), np.float32)
    wys = np.zeros((n_lay, 3), np.float32)
    wxys = np.zeros((n_lay, 4), np.float32)
    samples_i = np.zeros(n_lay, np.int64)
    samples_j = np.zeros(n_lay, np.int64)
    margins = np.zeros(n_lay, np.int64)
    for lay in range(n_lay):
        size = sizes[lay]
        if size > rows1 - 1 or size > cols1 - 1:
            continue
        o, w = _resize_haar(_DX_9, 9, size, cols1)
        oxs[lay] = o.astype(np.uint64)
        wxs[lay] = w
        o, w = _resize_haar(_DY_9, 9, size, cols1)
        oys[lay] = o.astype(np.uint64)
        wys[lay] = w
        o, w = _resize_haar(_DXY_9, 9, size, cols1)
        oxys[lay] = o.astype(np.uint64)
        wxys[lay] = w
        samples_i[lay] = 1 + (rows1 - 1 - size) // step
        samples_j[lay] = 1 + (cols1 - 1 - size) // step
        margins[lay] = (size // 2) // step
    for t in range(t0, t1):
        lay = t % n_lay
        m = margins[lay]
        i = window[0] + t // n_lay - m
        if i < 0 or i >= samples_i[lay]:
            continue
        j_first = max(0, window[2] - m)
        j_end = min(samples_j[lay], window[3] - m)
        _det_row(flat, np.uint64(i * step * cols1), j_first, j_end, step, m, oxs[lay], wxs[lay], oys[lay],
                 wys[lay], oxys[lay], wxys[lay], dets[lay, i + m])


@njit(cache=True, inline="always")
def _is_strict_max(v, det0, det1, det2, i, j):
    """v = det1[i, j] exceeds all 26 neighbours in the 3x3x3 block."""
    for di in range(-1, 2):
        for dj in range(-1, 2):
            if (di != 0 or dj != 0) and not v > det1[i + di, j + dj]:
                return False
    for di in range(-1, 2):
        for dj in range(-1, 2):
            if not (v > det0[i + di, j + dj] and v > det2[i + di, j + dj]):
                return False
    return True


@njit(cache=True)
def _maxima_row(flat, cols1, ox, wx, oy, wy, mask_sum, use_mask, om, wm, det0, det1, det2, i, j_first, j_end,
                size, size_prev, step, octave, threshold, out):
    """Interpolated maxima of row i, columns j_first..j_end-1, of a middle layer into out (rows x 6); returns the count.

    flat: the int32 integral image flattened (cols1 wide); ox, wx, oy, wy: the
    layer's Dxx / Dyy boxes, for the trace (Laplacian sign) at each maximum.
    """
    mflat = mask_sum.ravel()
    half = np.float32(0.5)
    two = np.float32(2)
    four = np.float32(4)
    n = 0
    for j in range(j_first, j_end):
        v = det1[i, j]
        if not v > threshold:
            continue
        sum_i = step * (i - (size // 2) // step)
        sum_j = step * (j - (size // 2) // step)
        if use_mask:
            mval = _haar(mflat, sum_i * mask_sum.shape[1] + sum_j, om, wm)
            if mval < 0.5:
                continue
        if not _is_strict_max(v, det0, det1, det2, i, j):
            continue
        # N9[l][3*r + c] of surf.cpp: layer l, row i-1+r, column j-1+c.
        b0 = -(det1[i, j + 1] - det1[i, j - 1]) / two
        b1 = -(det1[i + 1, j] - det1[i - 1, j]) / two
        b2 = -(det2[i, j] - det0[i, j]) / two
        a00 = det1[i, j - 1] - two * v + det1[i, j + 1]
        a01 = (det1[i + 1, j + 1] - det1[i + 1, j - 1] - det1[i - 1, j + 1] + det1[i - 1, j - 1]) / four
        a02 = (det2[i, j + 1] - det2[i, j - 1] - det0[i, j + 1] + det0[i, j - 1]) / four
        a11 = det1[i - 1, j] - two * v + det1[i + 1, j]
        a12 = (det2[i + 1, j] - det2[i - 1, j] - det0[i + 1, j] + det0[i - 1, j]) / four
        a22 = det0[i, j] - two * v + det2[i, j]
        a10 = a01
        a20 = a02
        a21 = a12
        # cv::Matx33f::solve(DECOMP_LU) for 3x3: Cramer's rule in float32.
        d = a00 * (a11 * a22 - a21 * a12) - a01 * (a10 * a22 - a20 * a12) + a02 * (a10 * a21 - a20 * a11)
        if d == 0:
            continue
        d = np.float32(1) / d
        x0 = d * (b0 * (a11 * a22 - a12 * a21) - a01 * (b1 * a22 - a12 * b2) + a02 * (b1 * a21 - a11 * b2))
        x1 = d * (a00 * (b1 * a22 - a12 * b2) - b0 * (a10 * a22 - a12 * a20) + a02 * (a10 * b2 - b1 * a20))
        x2 = d * (a00 * (a11 * b2 - b1 * a21) - a01 * (a10 * b2 - b1 * a20) + b0 * (a10 * a21 - a11 * a20))
        if not ((x0 != 0 or x1 != 0 or x2 != 0) and abs(x0) <= 1 and abs(x1) <= 1 and abs(x2) <= 1):
            continue
        center_i = np.float32(sum_i) + np.float32(size - 1) * half
        center_j = np.float32(sum_j) + np.float32(size - 1) * half
        # The trace only matters at maxima, so it is computed here, as surf.cpp sums it.
        base = sum_i * cols1 + sum_j
        tr = _haar(flat, base, ox, wx) + _haar(flat, base, oy, wy)
        out[n, 0] = center_j + x0 * np.float32(step)
        out[n, 1] = center_i + x1 * np.float32(step)
        out[n, 2] = np.float32(_round(np.float32(size) + x2 * np.float32(size - size_prev)))
        out[n, 3] = v
        out[n, 4] = octave
        out[n, 5] = np.float32(1) if tr > 0 else (np.float32(-1) if tr < 0 else np.float32(0))
        n += 1
    return n


@njit(cache=True, nogil=True)
def _octave_maxima(t0, t1, sum_img, mask_sum, use_mask, dets, sizes, step, octave, threshold, window,
                   slots, counts):
    """Interpolated maxima of tasks t0..t1 of an octave into slots / counts.

    Task t is row window[0] + t // M of middle layer 1 + t % M, searched in
    columns window[2]..window[3]-1 (window: the rows and columns of dets that
    may hold a kept keypoint); its keypoints go to slots[t, :counts[t]] as x,
    y, size, response, octave, class_id (strict maxima in a row are at least
    2 apart, so a row has room for them all).
    """
    rows1, cols1 = sum_img.shape
    flat = sum_img.ravel()
    layer_rows = (rows1 - 1) // step
    layer_cols = (cols1 - 1) // step
    n_mid = sizes.shape[0] - 2
    for t in range(t0, t1):
        lay = 1 + t % n_mid
        i = window[0] + t // n_mid
        # Only where the layer above has a full 3x3 neighbourhood (surf.cpp's margin).
        margin = (sizes[lay + 1] // 2) // step + 1
        if i < margin or i >= layer_rows - margin:
            continue
        size = sizes[lay]
        if use_mask:
            om, wm = _resize_haar(_DM_9, 9, size, mask_sum.shape[1])
        else:
            om, wm = _resize_haar(_DM_9, 9, 9, 10)
        ox, wx = _resize_haar(_DX_9, 9, size, cols1)
        oy, wy = _resize_haar(_DY_9, 9, size, cols1)
        counts[t] = _maxima_row(flat, cols1, ox, wx, oy, wy, mask_sum, use_mask, om, wm, dets[lay - 1], dets[lay],
                                dets[lay + 1], i, max(margin, window[2]), min(layer_cols - margin, window[3]), size,
                                sizes[lay - 1], step, octave, threshold, slots[t])


@njit(cache=True)
def _compact(slots, counts):
    """Rows slots[t, :counts[t]] of all tasks, stacked: K x 6 float32."""
    found = np.empty((counts.sum(), slots.shape[2]), np.float32)
    k = 0
    for t in range(counts.shape[0]):
        for r in range(counts[t]):
            found[k] = slots[t, r]
            k += 1
    return found


def _search_window(bbox: tuple[int, int, int, int] | None, step: int, shape: tuple[int, int]) -> np.ndarray:
    """Rows and columns (r0, r1, c0, c1) of an octave's dets where a keypoint inside bbox can be found.

    bbox: (y0, y1, x0, x1) pixels, inclusive, of the mask's non-zero part, or
    None for the whole image; shape: (rows, cols) of the octave's dets. A det
    at index j is centred within [j * step - 0.5, (j + 1) * step) and its
    interpolated keypoint moves by at most one step, so the window keeps
    every index whose keypoint can round into bbox, with a spare index each
    side. The maxima need one more det around the window (see _fast_hessian).
    """
    if bbox is None:
        return np.array([0, shape[0], 0, shape[1]], np.int64)
    y0, y1, x0, x1 = bbox
    return np.array([max(0, y0 // step - 3), min(shape[0], y1 // step + 4),
                     max(0, x0 // step - 3), min(shape[1], x1 // step + 4)], np.int64)


def _mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1), inclusive, of the non-zero pixels of an HxW mask; None if it has none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])


def _fast_hessian(sum_img: np.ndarray, mask_sum: np.ndarray | None, n_octaves: int,
                  n_layers: int, threshold: float, bbox: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Detected keypoints, K x 6 float32 (x, y, size, response, octave, class_id), sorted.

    bbox: (y0, y1, x0, x1) inclusive pixels outside which every keypoint is
    dropped anyway (the mask's non-zero part): the determinants are computed
    only where a keypoint inside it can come from, which gives the same
    keypoints as the whole image at the cost of the box.
    """
    rows, cols = sum_img.shape[0] - 1, sum_img.shape[1] - 1
    use_mask = mask_sum is not None
    msum = mask_sum if use_mask else np.zeros((1, 1), np.int32)
    found = []
    step = 1
    thr = np.float32(threshold)
    for octave in range(n_octaves):
        if rows // step < 1 or cols // step < 1:
            break
        sizes = np.array([(HAAR_SIZE0 + HAAR_SIZE_INC * layer) << octave for layer in range(n_layers + 2)], np.int64)
        dets = np.zeros((n_layers + 2, rows // step, cols // step), np.float32)
        search = _search_window(bbox, step, dets.shape[1:])
        # the maxima's 3x3 neighbourhoods reach one det beyond the searched window
        filled = np.array([max(0, search[0] - 1), min(dets.shape[1], search[1] + 1),
                           max(0, search[2] - 1), min(dets.shape[2], search[3] + 1)], np.int64)
        _run_tasks(_octave_det, max(0, filled[1] - filled[0]) * (n_layers + 2), sum_img, sizes, step, filled, dets)
        n_tasks = max(0, search[1] - search[0]) * n_layers
        slots = np.empty((n_tasks, dets.shape[2] // 2 + 1, 6), np.float32)
        counts = np.zeros(n_tasks, np.int64)
        _run_tasks(_octave_maxima, n_tasks, sum_img, msum, use_mask, dets, sizes, step, octave, thr, search,
                   slots, counts)
        found.append(_compact(slots, counts))
        step *= 2
    kps = np.concatenate(found) if found else np.empty((0, 6), np.float32)
    # KeypointGreater: response, size, octave, y descending, then x ascending.
    order = np.lexsort((kps[:, 0], -kps[:, 1], -kps[:, 4], -kps[:, 2], -kps[:, 3]))
    return kps[order]


# --------------------------------------------------------------------------
# Orientation and descriptor
# --------------------------------------------------------------------------


@njit(cache=True)
def _area_tab(ssize, dsize, scale):
    """computeResizeAreaTab: (dst index, src index, float32 weight) rows."""
    di = np.empty(ssize * 2 + 2, np.int64)
    si = np.empty(ssize * 2 + 2, np.int64)
    al = np.empty(ssize * 2 + 2, np.float32)
    k = 0
    for dx in range(dsize):
        fsx1 = dx * scale
        fsx2 = fsx1 + scale
        cell = min(scale, ssize - fsx1)
        sx1 = int(math.ceil(fsx1))
        sx2 = int(math.floor(fsx2))
        sx2 = min(sx2, ssize - 1)
        sx1 = min(sx1, sx2)
        if sx1 - fsx1 > 1e-3:
            di[k] = dx
            si[k] = sx1 - 1
            al[k] = np.float32((sx1 - fsx1) / cell)
            k += 1
        for sx in range(sx1, sx2):
            di[k] = dx
            si[k] = sx
            al[k] = np.float32(1.0 / cell)
            k += 1
        if fsx2 - sx2 > 1e-3:
            di[k] = dx
            si[k] = sx2
            al[k] = np.float32(min(min(fsx2 - sx2, 1.0), cell) / cell)
            k += 1
    return di[:k], si[:k], al[:k]


@njit(cache=True, inline="always")
def _linear_taps(k, scale, n):
    """Source taps (clamped to 0..n-1) and weight of output pixel k when enlarging by 1/scale."""
    f = (k + 0.5) * scale - 0.5
    k0 = int(math.floor(f))
    return min(max(k0, 0), n - 1), min(max(k0 + 1, 0), n - 1), f - k0


@njit(cache=True)
def _resize_area_t(win_t, patch):
    """cv::resize(win -> patch, INTER_AREA) for 8 bits, OpenCV's arithmetic; win_t = win.T.

    win_t: n x n uint8, the window transposed (win_t[j, i] = win[i, j]), so the
    inner loops run over window rows in contiguous memory and vectorise while
    every output keeps OpenCV's order of float32 operations.
    patch: m x m uint8 output (m = 21).
    """
    n = win_t.shape[0]
    m = patch.shape[0]
    if n == m:
        for i in range(m):
            for j in range(m):
                patch[i, j] = win_t[j, i]
        return
    scale = 1.0 / (m / n)
    if scale < 1.0:
        # Enlarging: plain bilinear with OpenCV's pixel-centre convention.
        for i in range(m):
            ya, yb, by = _linear_taps(i, scale, n)
            for j in range(m):
                xa, xb, bx = _linear_taps(j, scale, n)
                v = ((1 - by) * ((1 - bx) * win_t[xa, ya] + bx * win_t[xb, ya])
                     + by * ((1 - bx) * win_t[xa, yb] + bx * win_t[xb, yb]))
                patch[i, j] = min(max(_round(v), 0), 255)
        return
    iscale = _round(scale)
    if abs(scale - iscale) < 2.220446049250313e-16:
        # resizeAreaFast: integer sums; 2x2 rounds half up, others via float 1/area.
        fscale = np.float32(1) / np.float32(iscale * iscale)
        for i in range(m):
            for j in range(m):
                t = 0
                for a in range(iscale):
                    for b in range(iscale):
                        t += np.int64(win_t[j * iscale + b, i * iscale + a])
                if iscale == 2:
                    patch[i, j] = (t + 2) >> 2
                else:
                    patch[i, j] = min(max(_round(np.float32(t) * fscale), 0), 255)
        return
    xdi, xsi, xal = _area_tab(n, m, scale)
    ydi, ysi, yal = _area_tab(n, m, scale)
    # Horizontal pass for every window row at once: bt[dx, row] (ResizeArea_Invoker's buf).
    bt = np.zeros((m, n), np.float32)
    for t in range(xdi.shape[0]):
        dst = bt[xdi[t]]
        src = win_t[xsi[t]]
        alpha = xal[t]
        for r in range(n):
            dst[r] += np.float32(src[r]) * alpha
    # Vertical pass: ytab rows grouped by output row, summed in table order.
    acc = np.zeros(m, np.float32)
    prev = -1
    for k in range(ydi.shape[0]):
        beta = yal[k]
        dy = ydi[k]
        sy = ysi[k]
        if dy != prev:
            if prev >= 0:
                for t in range(m):
                    patch[prev, t] = min(max(_round(acc[t]), 0), 255)
            for t in range(m):
                acc[t] = beta * bt[t, sy]
            prev = dy
        else:
            for t in range(m):
                acc[t] += beta * bt[t, sy]
    if prev >= 0:
        for t in range(m):
            patch[prev, t] = min(max(_round(acc[t]), 0), 255)


@njit(cache=True)
def _sample_rotated_t(img, img_f32, cx, cy, sin_dir, cos_dir, win_t):
    """Fill win_t (n x n uint8, transposed) with surf.cpp's rotated bilinear window.

    Window pixel (i, j) sits at start_i + j * (cos, -sin) with start_i the
    float32 running sum start_0 + i * (sin, cos) and the j steps added in
    float64, exactly as surf.cpp walks it; here j is the outer loop so the
    inner loop over rows i is element-wise.
    """
    nrows, ncols = img.shape
    n = win_t.shape[0]
    # Float32 pixels (img_f32: the image flattened) load faster than uint8 here.
    cols = ncols
    win_offset = -np.float32(n - 1) / np.float32(2)
    sx = cx + win_offset * cos_dir + win_offset * sin_dir
    sy = cy - win_offset * sin_dir + win_offset * cos_dir
    px = np.empty(n, np.float64)
    py = np.empty(n, np.float64)
    for i in range(n):
        px[i] = sx
        py[i] = sy
        sx += sin_dir
        sy += cos_dir
    one = np.float32(1)
    magic = np.float32(8388608.0)
    cos64 = np.float64(cos_dir)
    sin64 = np.float64(sin_dir)
    # Scratch rows: where a whole window column lies inside the bilinear area,
    # three element-wise loops (positions, pixel loads, blend) that LLVM
    # vectorises; elsewhere surf.cpp's per-pixel test with the nearest clamped
    # pixel outside.
    fa = np.empty(n, np.float32)
    fb = np.empty(n, np.float32)
    qi = np.empty(n, np.int64)
    v = np.empty((4, n), np.float32)
    for j in range(n):
        out = win_t[j]
        # Positions are linear in i, so the end points bound the column (1 px spare).
        inside = (min(px[0], px[n - 1]) >= 1.0 and max(px[0], px[n - 1]) <= ncols - 3.0
                  and min(py[0], py[n - 1]) >= 1.0 and max(py[0], py[n - 1]) <= nrows - 3.0)
        if inside:
            for i in range(n):
                x = px[i]
                y = py[i]
                # x, y >= 1 here, so truncation is floor (and avoids a libm call).
                ix = int(x)
                iy = int(y)
                fa[i] = np.float32(x - np.float64(ix))
                fb[i] = np.float32(y - np.float64(iy))
                qi[i] = iy * cols + ix
                px[i] = x + cos64
                py[i] = y - sin64
            for i in range(n):
                q = qi[i]
                v[0, i] = img_f32[q]
                v[1, i] = img_f32[q + 1]
                v[2, i] = img_f32[q + cols]
                v[3, i] = img_f32[q + cols + 1]
            for i in range(n):
                a = fa[i]
                b = fb[i]
                val = (v[0, i] * (one - a) * (one - b) + v[1, i] * a * (one - b)
                       + v[2, i] * (one - a) * b + v[3, i] * a * b)
                # Round half to even (cvRound) for 0 <= val < 2**23 without libm's rintf.
                out[i] = np.uint8((val + magic) - magic)
        else:
            for i in range(n):
                x = px[i]
                y = py[i]
                ix = int(math.floor(x))
                iy = int(math.floor(y))
                if 0 <= ix < ncols - 1 and 0 <= iy < nrows - 1:
                    a = np.float32(x - ix)
                    b = np.float32(y - iy)
                    val = (np.float32(img[iy, ix]) * (one - a) * (one - b)
                           + np.float32(img[iy, ix + 1]) * a * (one - b)
                           + np.float32(img[iy + 1, ix]) * (one - a) * b
                           + np.float32(img[iy + 1, ix + 1]) * a * b)
                    out[i] = _round(val)
                else:
                    out[i] = img[min(max(_round(y), 0), nrows - 1), min(max(_round(x), 0), ncols - 1)]
                px[i] = x + cos64
                py[i] = y - sin64


@njit(cache=True)
def _sample_upright_t(img, cx, cy, win_t):
    """Fill win_t (n x n uint8, transposed) with the upright window (direction 270), clamped."""
    nrows, ncols = img.shape
    n = win_t.shape[0]
    win_offset = -np.float32(n - 1) / np.float32(2)
    sx0 = _round(cx + win_offset)
    sy0 = _round(cy - win_offset)
    for j in range(n):
        src = img[min(max(sy0 - j, 0), nrows - 1)]
        out = win_t[j]
        for i in range(n):
            out[i] = src[min(max(sx0 + i, 0), ncols - 1)]


@njit(cache=True)
def _orientation(flat, rows1, cols1, cx, cy, s, gws, ori_pts, ori_wts):
    """Dominant direction (float32 degrees) at (cx, cy), scale s, or -1 if no sample fits.

    flat: the (rows1 x cols1) int32 integral image, flattened; gws: Haar
    wavelet size 2*round(2s); ori_pts, ori_wts: disc offsets and weights.
    """
    n_ori = ori_pts.shape[0]
    ox, wx = _resize_haar(_HX_4, 4, gws, cols1)
    oy, wy = _resize_haar(_HY_4, 4, gws, cols1)
    # Box offsets and weights in locals: the stores below would otherwise force reloads.
    x0a, x0b, x0c, x0d = ox[0, 0], ox[0, 1], ox[0, 2], ox[0, 3]
    x1a, x1b, x1c, x1d = ox[1, 0], ox[1, 1], ox[1, 2], ox[1, 3]
    y0a, y0b, y0c, y0d = oy[0, 0], oy[0, 1], oy[0, 2], oy[0, 3]
    y1a, y1b, y1c, y1d = oy[1, 0], oy[1, 1], oy[1, 2], oy[1, 3]
    wx0, wx1, wy0, wy1 = wx[0], wx[1], wy[0], wy[1]
    xs = np.empty(n_ori, np.float32)
    ys = np.empty(n_ori, np.float32)
    angs = np.empty(n_ori, np.int64)
    half = np.float32(gws - 1) / np.float32(2)
    na = 0
    for t in range(n_ori):
        x = _round(cx + np.float32(ori_pts[t, 0]) * s - half)
        y = _round(cy + np.float32(ori_pts[t, 1]) * s - half)
        if y < 0 or y >= rows1 - gws or x < 0 or x >= cols1 - gws:
            continue
        b = y * cols1 + x
        vx = np.float32(_box(flat, b, x0a, x0b, x0c, x0d, wx0) + _box(flat, b, x1a, x1b, x1c, x1d, wx1))
        vy = np.float32(_box(flat, b, y0a, y0b, y0c, y0d, wy0) + _box(flat, b, y1a, y1b, y1c, y1d, wy1))
        xs[na] = vx * ori_wts[t]
        ys[na] = vy * ori_wts[t]
        angs[na] = _round(_fast_atan2_deg(ys[na], xs[na]))
        na += 1
    if na == 0:
        return np.float32(-1)
    # Window sums in sample order, as surf.cpp adds them, but visiting only
    # the ~12 windows (start angle a0, step 5) each sample falls in:
    # |bin - a0| < 30 or > 330  <=>  a0 in [bin - 29, bin + 29] mod 360.
    n_win = 360 // ORI_SEARCH_INC_DEG
    wsx = np.zeros(n_win, np.float32)
    wsy = np.zeros(n_win, np.float32)
    reach = ORI_WIN_DEG // 2 - 1
    for t in range(na):
        lo = angs[t] - reach
        first = lo + (-lo) % ORI_SEARCH_INC_DEG
        for a0 in range(first, angs[t] + reach + 1, ORI_SEARCH_INC_DEG):
            w = (a0 % 360) // ORI_SEARCH_INC_DEG
            wsx[w] += xs[t]
            wsy[w] += ys[t]
    bestx = np.float32(0)
    besty = np.float32(0)
    best = np.float32(0)
    for w in range(n_win):
        mod = wsx[w] * wsx[w] + wsy[w] * wsy[w]
        if mod > best:
            best = mod
            bestx = wsx[w]
            besty = wsy[w]
    return _fast_atan2_deg(-besty, bestx)


@njit(cache=True)
def _descriptor_from_patch(patch, desc_wts, extended, vec):
    """OpenCV's 64 (or 128, extended) SURF vector of a 21 x 21 uint8 patch into vec, L2-normalised.

    desc_wts: 20 x 20 float32 Gaussian weights of the 2x2 Haar gradients.
    """
    dsize = vec.shape[0]
    dxs = np.empty((PATCH_SZ, PATCH_SZ), np.float32)
    dys = np.empty((PATCH_SZ, PATCH_SZ), np.float32)
    for i in range(PATCH_SZ):
        for j in range(PATCH_SZ):
            dw = desc_wts[i, j]
            p00 = np.int64(patch[i, j])
            p01 = np.int64(patch[i, j + 1])
            p10 = np.int64(patch[i + 1, j])
            p11 = np.int64(patch[i + 1, j + 1])
            dxs[i, j] = np.float32(p01 - p00 + p11 - p10) * dw
            dys[i, j] = np.float32(p10 - p00 + p11 - p01) * dw
    square_mag = 0.0
    o = 0
    for i in range(4):
        for j in range(4):
            if extended:
                v0 = v1 = v2 = v3 = v4 = v5 = v6 = v7 = np.float32(0)
                for y in range(i * 5, i * 5 + 5):
                    for x in range(j * 5, j * 5 + 5):
                        tx = dxs[y, x]
                        ty = dys[y, x]
                        if ty >= 0:
                            v0 += tx
                            v1 += abs(tx)
                        else:
                            v2 += tx
                            v3 += abs(tx)
                        if tx >= 0:
                            v4 += ty
                            v5 += abs(ty)
                        else:
                            v6 += ty
                            v7 += abs(ty)
                vec[o] = v0
                vec[o + 1] = v1
                vec[o + 2] = v2
                vec[o + 3] = v3
                vec[o + 4] = v4
                vec[o + 5] = v5
                vec[o + 6] = v6
                vec[o + 7] = v7
                for t in range(8):
                    square_mag += vec[o + t] * vec[o + t]
                o += 8
            else:
                v0 = v1 = v2 = v3 = np.float32(0)
                for y in range(i * 5, i * 5 + 5):
                    for x in range(j * 5, j * 5 + 5):
                        tx = dxs[y, x]
                        ty = dys[y, x]
                        v0 += tx
                        v1 += ty
                        v2 += abs(tx)
                        v3 += abs(ty)
                vec[o] = v0
                vec[o + 1] = v1
                vec[o + 2] = v2
                vec[o + 3] = v3
                for t in range(4):
                    square_mag += vec[o + t] * vec[o + t]
                o += 4
    scale = np.float32(1.0 / (math.sqrt(square_mag) + 1.1920928955078125e-07))
    for t in range(dsize):
        vec[t] = vec[t] * scale


@njit(cache=True, nogil=True)
def _describe(k0, k1, img, img_f32, sum_img, kp, upright, extended, want_desc, ori_pts, ori_wts, desc_wts,
              angles, desc):
    """Orientation (and descriptors) of keypoints k0..k1 of kp (K x 3 float32: x, y, size).

    Writes angles (K float32 degrees; left at -1 where the keypoint cannot
    be described) and, when want_desc, desc (K x 64 or K x 128 float32).
    """
    rows1, cols1 = sum_img.shape
    flat = sum_img.ravel()
    for k in range(k0, k1):
        cx = kp[k, 0]
        cy = kp[k, 1]
        s = kp[k, 2] * np.float32(1.2) / np.float32(9.0)
        gws = 2 * _round(np.float32(2) * s)
        # surf.cpp drops wavelets larger than the image; sizes below ~1.9 px (gws 0,
        # only from keypoints given to compute) have no wavelet at all: dropped too.
        if rows1 < gws or cols1 < gws or gws < 2:
            continue
        direction = np.float32(270.0)
        if not upright:
            direction = _orientation(flat, rows1, cols1, cx, cy, s, gws, ori_pts, ori_wts)
            if direction < 0:
                continue
        angles[k] = direction
        if not want_desc:
            continue

        win_size = int(np.float32(PATCH_SZ + 1) * s)
        win_t = np.empty((win_size, win_size), np.uint8)
        if not upright:
            rad = direction * np.float32(math.pi / 180)
            _sample_rotated_t(img, img_f32, cx, cy, -np.sin(rad), np.cos(rad), win_t)
        else:
            _sample_upright_t(img, cx, cy, win_t)
        patch = np.empty((PATCH_SZ + 1, PATCH_SZ + 1), np.uint8)
        _resize_area_t(win_t, patch)
        _descriptor_from_patch(patch, desc_wts, extended, desc[k])


# --------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------


def _gray_from_image(image: np.ndarray) -> np.ndarray:
    """Validate an 8-bit grey/BGR/BGRA image and return it as HxW uint8 grey."""
    if image is None:
        raise ValueError("SURF: image is None; expected an HxW or HxWx3 uint8 array")
    image = np.asarray(image)
    if image.size == 0:
        raise ValueError(f"SURF: image is empty (shape {image.shape})")
    if image.dtype != np.uint8:
        raise ValueError(f"SURF: image dtype is {image.dtype}; expected uint8 (8-bit) data")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(image), code)
    raise ValueError(
        f"SURF: image shape {image.shape} has the wrong channel count; expected HxW, HxWx1, HxWx3 (BGR) or HxWx4"
    )


def _check_mask(mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    """Validate a detection mask (HxW uint8, same size as the image)."""
    if mask is None:
        return None
    mask = np.asarray(mask)
    if mask.size == 0:
        return None
    if mask.dtype != np.uint8:
        raise ValueError(f"SURF: mask dtype is {mask.dtype}; expected uint8")
    if mask.ndim == 3 and mask.shape[2] == 1:
        mask = mask[:, :, 0]
    if mask.shape != shape:
        raise ValueError(f"SURF: mask shape {mask.shape} differs from the image's {shape}; expected HxW uint8")
    return mask


def _integral(img: np.ndarray) -> np.ndarray:
    """(H+1) x (W+1) int32 integral image with a zero first row and column (as surf.cpp)."""
    return cv2.integral(img, sdepth=cv2.CV_32S)


def _keypoints_to_array(keypoints: Sequence[cv2.KeyPoint]) -> np.ndarray:
    """K x 7 float64 rows x, y, size, angle, response, octave, class_id."""
    return np.array([(k.pt[0], k.pt[1], k.size, k.angle, k.response, k.octave, k.class_id) for k in keypoints],
                    np.float64).reshape(-1, 7)


# --------------------------------------------------------------------------
# The Feature2D-shaped object
# --------------------------------------------------------------------------


class SURF:
    """SURF with OpenCV's xfeatures2d.SURF interface (see SURF_create)."""

    def __init__(self, hessianThreshold: float = 100, nOctaves: int = 4, nOctaveLayers: int = 3,
                 extended: bool = False, upright: bool = False) -> None:
        self.setHessianThreshold(hessianThreshold)
        self.setNOctaves(nOctaves)
        self.setNOctaveLayers(nOctaveLayers)
        self.setExtended(extended)
        self.setUpright(upright)

    # -- OpenCV getters and setters ------------------------------------------------
    def getHessianThreshold(self) -> float:
        return self._threshold

    def setHessianThreshold(self, hessianThreshold: float) -> None:
        t = float(hessianThreshold)
        if not t >= 0:
            raise ValueError(f"SURF: hessianThreshold must be >= 0, got {hessianThreshold}")
        self._threshold = t

    def getNOctaves(self) -> int:
        return self._n_octaves

    def setNOctaves(self, nOctaves: int) -> None:
        if int(nOctaves) != nOctaves or nOctaves < 1 or nOctaves > 16:
            raise ValueError(f"SURF: nOctaves must be an integer in 1..16, got {nOctaves}")
        self._n_octaves = int(nOctaves)

    def getNOctaveLayers(self) -> int:
        return self._n_layers

    def setNOctaveLayers(self, nOctaveLayers: int) -> None:
        if int(nOctaveLayers) != nOctaveLayers or nOctaveLayers < 1:
            raise ValueError(f"SURF: nOctaveLayers must be an integer >= 1, got {nOctaveLayers}")
        self._n_layers = int(nOctaveLayers)

    def getExtended(self) -> bool:
        return self._extended

    def setExtended(self, extended: bool) -> None:
        self._extended = bool(extended)

    def getUpright(self) -> bool:
        return self._upright

    def setUpright(self, upright: bool) -> None:
        self._upright = bool(upright)

    def descriptorSize(self) -> int:
        return 128 if self._extended else 64

    def descriptorType(self) -> int:
        return cv2.CV_32F

    def defaultNorm(self) -> int:
        return cv2.NORM_L2

    def getDefaultName(self) -> str:
        return "Feature2D.SURF"

    def empty(self) -> bool:
        return False

    # -- Feature2D ------------------------------------------------------------------
    def detect(self, image: np.ndarray, mask: np.ndarray | None = None) -> tuple[cv2.KeyPoint, ...]:
        """Keypoints of an 8-bit image (HxW grey, HxWx3 BGR or HxWx4 BGRA), oriented unless upright.

        mask: optional HxW uint8; keypoints only where it is non-zero. Keypoints
        whose orientation cannot be sampled are dropped, as OpenCV does.
        """
        kps, _ = self._run(image, mask, None, want_desc=False)
        return kps

    def compute(self, image: np.ndarray, keypoints: Sequence[cv2.KeyPoint],
                descriptors: np.ndarray | None = None) -> tuple[tuple[cv2.KeyPoint, ...], np.ndarray]:
        """Descriptors (N x 64/128 float32) of given keypoints; drops those it cannot describe.

        The orientation is recomputed (set to 270 degrees when upright), as OpenCV does.
        """
        return self._run(image, None, keypoints, want_desc=True)

    def detectAndCompute(self, image: np.ndarray, mask: np.ndarray | None = None,
                         descriptors: np.ndarray | None = None, useProvidedKeypoints: bool = False
                         ) -> tuple[tuple[cv2.KeyPoint, ...], np.ndarray]:
        """Keypoints and their N x 64 (or N x 128 when extended) float32 descriptors.

        With no keypoints the descriptors are an empty 0 x 64 (0 x 128) array,
        where OpenCV's SURF returns None.
        """
        if useProvidedKeypoints:
            raise ValueError("SURF: useProvidedKeypoints needs keypoints; call compute(image, keypoints)")
        return self._run(image, mask, None, want_desc=True)

    def _run(self, image, mask, keypoints, want_desc):
        """Validate, detect (unless keypoints are given), orient and describe."""
        global _KERNELS_ANNOUNCED
        if not _KERNELS_ANNOUNCED:
            # the first call in a process loads (after an install: compiles) the numba kernels
            logger.info("native SURF: loading its numba kernels (the first run after an install compiles "
                        "them: about a minute)")
            _KERNELS_ANNOUNCED = True
        gray = _gray_from_image(image)
        mask = _check_mask(mask, gray.shape)
        sum_img = _integral(gray)
        if keypoints is None:
            msum = bbox = None
            if mask is not None:
                msum = _integral(np.minimum(mask, 1))
                bbox = _mask_bbox(mask) or (0, -1, 0, -1)
            det = _fast_hessian(sum_img, msum, self._n_octaves, self._n_layers, self._threshold, bbox)
            if mask is not None and len(det):
                px = np.rint(det[:, 0]).astype(np.int64).clip(0, gray.shape[1] - 1)
                py = np.rint(det[:, 1]).astype(np.int64).clip(0, gray.shape[0] - 1)
                det = det[mask[py, px] != 0]
            base = np.empty((len(det), 7), np.float64)
            base[:, [0, 1, 2]] = det[:, [0, 1, 2]]
            base[:, 4:] = det[:, 3:]
        else:
            base = _keypoints_to_array(keypoints)
        # Largest keypoints (window area ~ size**2) first, so the chunks handed out
        # last are the cheap ones and the threads finish together.
        order = np.argsort(-base[:, 2], kind="stable")
        xys = np.ascontiguousarray(base[order, :3], np.float32)
        n = len(order)
        angles_o = np.full(n, -1.0, np.float32)
        desc_o = np.zeros((n if want_desc else 0, self.descriptorSize()), np.float32)
        _run_tasks(_describe, n, gray, gray.astype(np.float32).ravel(), sum_img, xys, self._upright,
                   self._extended, want_desc, _ORI_PTS, _ORI_WTS, _DESC_WTS, angles_o, desc_o)
        angles = np.empty_like(angles_o)
        angles[order] = angles_o
        desc = np.empty_like(desc_o)
        if want_desc:
            desc[order] = desc_o
        keep = angles >= 0
        base = base[keep]
        ang = angles[keep]
        out = tuple(
            cv2.KeyPoint(float(r[0]), float(r[1]), float(r[2]), float(a), float(r[4]), int(r[5]), int(r[6]))
            for r, a in zip(base.tolist(), ang.tolist())
        )
        if not want_desc:
            return out, None
        return out, np.ascontiguousarray(desc[keep])


def SURF_create(hessianThreshold: float = 100, nOctaves: int = 4, nOctaveLayers: int = 3,
                extended: bool = False, upright: bool = False) -> SURF:
    """Native SURF with cv2.xfeatures2d.SURF_create's parameters and defaults."""
    return SURF(hessianThreshold, nOctaves, nOctaveLayers, extended, upright)
