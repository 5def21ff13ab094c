"""The grid map's numba kernels: rays over the cells and one pass over the depth pixels.

The per-pixel work of :class:`clutter_search.gridmap.GridMap` (back-projection,
the invalid-depth estimates, the nearest slab surface per column) and its rays
(evidence, and the occluders of :mod:`clutter_search.gridmap_occlusion`) are
numba kernels, one pass over the pixels or cells each instead of a few dozen
full-image numpy temporaries. They compute the same floating-point
expressions in the same order as the vectorised numpy formulas:
:func:`bresenham_rays` is the reference the ray kernels walk
(``tests/test_gridmap.py`` pins them against it, ``benchmarks/gridmap.py``
times them). Arrays are as in the ``GridMap`` methods that call them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

OBSTACLE, OBSERVED, HIDDEN = 0, 1, 2  # evidence channels (R, G, B as in the thesis)

def bresenham_rays(
    start_rc: tuple[int, int], end_rc: np.ndarray, n_steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bresenham lines from one start cell through many end cells, continued past them.

    The integer error recursion of the thesis's 4.0.4 in closed form, for all
    rays at once (stepping one cell per step along the major axis, in the
    direction of the end cell, no endpoint swap so the continuation is right).

    Parameters
    ----------
    start_rc: (row, col) of the start cell; may lie outside any map.
    end_rc: Nx2 int (row, col) of the end cells, none equal to the start.
    n_steps: steps per ray (columns of the output).

    Returns
    -------
    rows, cols: N x n_steps int64 cells, step k in column k (k = 0 is the start).
    end_step: (N,) int64, the step index at which each ray reaches its end cell.
    """
    end_rc = np.asarray(end_rc, dtype=np.int64).reshape(-1, 2)
    r0, c0 = int(start_rc[0]), int(start_rc[1])
    dr = end_rc[:, 0] - r0
    dc = end_rc[:, 1] - c0
    adr, adc = np.abs(dr), np.abs(dc)
    if np.any((adr == 0) & (adc == 0)):
        raise ValueError("bresenham_rays: an end cell equals the start cell")
    sr = np.where(dr < 0, -1, 1)
    sc = np.where(dc < 0, -1, 1)
    steep = adr > adc
    major = np.where(steep, adr, adc)[:, None]
    minor = np.where(steep, adc, adr)[:, None]
    k = np.arange(n_steps, dtype=np.int64)[None, :]
    # error_k = major//2 - k*minor + m_k*major stays in [0, major): m_k = ceil((k*minor - major//2) / major)
    m = -((major // 2 - k * minor) // major)
    rows = np.where(steep[:, None], r0 + sr[:, None] * k, r0 + sr[:, None] * m)
    cols = np.where(steep[:, None], c0 + sc[:, None] * m, c0 + sc[:, None] * k)
    return rows, cols, major[:, 0]


@njit(cache=True, inline="always")
def _ray_cell(r0: int, c0: int, sr: int, sc: int, steep: bool, major: int, minor: int, k: int) -> tuple[int, int]:
    """Step k of a ray of :func:`bresenham_rays` (same closed form), as (row, col)."""
    m = -((major // 2 - k * minor) // major)
    if steep:
        return r0 + sr * k, c0 + sc * m
    return r0 + sr * m, c0 + sc * k


@njit(cache=True, inline="always")
def _ray_params(r0: int, c0: int, r1: int, c1: int) -> tuple[int, int, bool, int, int]:
    """(sr, sc, steep, major, minor) of the ray from (r0, c0) towards (r1, c1)."""
    dr, dc = r1 - r0, c1 - c0
    sr = -1 if dr < 0 else 1
    sc = -1 if dc < 0 else 1
    adr, adc = abs(dr), abs(dc)
    steep = adr > adc
    if steep:
        return sr, sc, steep, adr, adc
    return sr, sc, steep, adc, adr


@njit(cache=True, inline="always")
def _major_steps_on_map(r0: int, c0: int, sr: int, sc: int, steep: bool, n_rows: int, n_cols: int) -> tuple[int, int]:
    """Steps [lo, hi) of a ray at which its major-axis coordinate lies on the map (outside them
    the ray is off the map, so the kernels skip them)."""
    start, sign, size = (r0, sr, n_rows) if steep else (c0, sc, n_cols)
    if sign > 0:
        return max(0, -start), max(0, size - start)
    return max(0, start - (size - 1)), max(0, start + 1)


def pixel_geometry(
    K: np.ndarray, cam2shelf: np.ndarray, shape: tuple[int, int], col_step: int, row_step: int
) -> tuple[np.ndarray, np.ndarray, tuple[float, ...]]:
    """The pixel kernels' geometry of an (h, w) image of every ``row_step``-th row and ``col_step``-th column.

    K: 3x3 intrinsics of the full image; cam2shelf: 4x4 float64. Returns
    ray_x (w,) = (u - cx) / fx and ray_y (h,) = (v - cy) / fy of the columns
    and rows used, and pose = cam2shelf[:3] row-major as a 12-tuple, so that
    the kernels keep them in registers and divide by no focal length per pixel.
    """
    K = np.asarray(K, dtype=np.float64)
    ray_x = (np.arange(shape[1], dtype=np.float64) * col_step - K[0, 2]) / K[0, 0]
    ray_y = (np.arange(shape[0], dtype=np.float64) * row_step - K[1, 2]) / K[1, 1]
    return ray_x, ray_y, tuple(float(v) for v in np.asarray(cam2shelf, dtype=np.float64)[:3].ravel())


@njit(cache=True, inline="always")
def _depth_ok(z, valid, r, c):
    """A usable depth pixel: ``depth.valid``, finite and z > 0."""
    zr = np.float64(z[r, c])
    return valid[r, c] and np.isfinite(zr) and zr > 0.0


@njit(cache=True, inline="always")
def _shelf_point(ray_x, ray_y, z_m, pose):
    """Shelf point (x, y, z) of the pixel with normalised coordinates (ray_x, ray_y) at camera z."""
    x_cam, y_cam = ray_x * z_m, ray_y * z_m
    return (
        pose[0] * x_cam + pose[1] * y_cam + pose[2] * z_m + pose[3],
        pose[4] * x_cam + pose[5] * y_cam + pose[6] * z_m + pose[7],
        pose[8] * x_cam + pose[9] * y_cam + pose[10] * z_m + pose[11],
    )


@njit(cache=True, inline="always")
def _shelf_ray(ray_x, ray_y, pose):
    """Viewing ray of that pixel in the shelf frame, scaled so that camera z = 1."""
    return (
        ray_x * pose[0] + ray_y * pose[1] + 1.0 * pose[2],
        ray_x * pose[4] + ray_y * pose[5] + 1.0 * pose[6],
        ray_x * pose[8] + ray_y * pose[9] + 1.0 * pose[10],
    )


@njit(cache=True)
def backproject(z, valid, ray_x, ray_y, pose):
    """``GridMap._backproject``: (h, w, 3) shelf points (the camera's position where invalid), (h, w) validity."""
    h, w = z.shape
    pts = np.empty((h, w, 3))
    ok = np.empty((h, w), np.bool_)
    for r in range(h):
        for c in range(w):
            ok[r, c] = _depth_ok(z, valid, r, c)
            zz = np.float64(z[r, c]) if ok[r, c] else 0.0
            pts[r, c, 0], pts[r, c, 1], pts[r, c, 2] = _shelf_point(ray_x[c], ray_y[r], zz, pose)
    return pts, ok


@njit(cache=True, error_model="numpy")
def invalid_blob_depth(z, valid, ray_x, ray_y, pose, fy, width_m, depth_m, height_m,
                       slab_lo, slab_hi, wall_margin_m, min_height_m, blob_z):
    """``GridMap.invalid_blob_points`` into blob_z: (h, w) float64 camera z of the blob pixels (NaN elsewhere).

    One bottom-up sweep over the rows (the valid pixel below each invalid one
    is seen first), then the columns' slab cover.
    """
    h, w = z.shape
    t0, t1, t2 = pose[3], pose[7], pose[11]
    blob_z[:] = np.nan  # the candidates' camera z, then the blobs'
    y_below = np.full(w, np.nan)  # per column: shelf y of the nearest valid pixel below if floor, else NaN
    y_floor = np.empty(w)
    ok = np.empty(w, np.bool_)
    enters = np.empty(w, np.bool_)
    row_pts = np.empty((w, 3))
    ray = np.empty((w, 3))
    for r in range(h - 1, -1, -1):
        for c in range(w):
            ok[c] = _depth_ok(z, valid, r, c)
            enters[c] = False
            y_floor[c] = np.nan
            if ok[c]:
                x, y, zz = _shelf_point(ray_x[c], ray_y[r], np.float64(z[r, c]), pose)
                row_pts[c, 0], row_pts[c, 1], row_pts[c, 2] = x, y, zz
                floor = zz < slab_lo and x >= 0.0 and x <= width_m and y >= 0.0 and y <= depth_m - wall_margin_m
                y_below[c] = y if floor else np.nan
                continue
            ray[c, 0], ray[c, 1], ray[c, 2] = _shelf_ray(ray_x[c], ray_y[r], pose)
            if t1 < 0.0:  # in front of the shelf: the ray must pass the open front
                if not ray[c, 1] > 0.0:
                    continue
                s0 = -t1 / ray[c, 1]
                x0, z0 = t0 + s0 * ray[c, 0], t2 + s0 * ray[c, 2]
                if not (x0 >= 0.0 and x0 <= width_m and z0 >= 0.0 and z0 <= height_m):
                    continue
            enters[c] = True
            y_floor[c] = y_below[c]
        # Each invalid run between two valid pixels of the row is one face: the mean of its
        # floor estimates places all of it (ragged per-column ranges would shadow each other).
        c = 0
        while c < w:
            if ok[c]:
                c += 1
                continue
            end, total, count = c, 0.0, 0
            while end < w and not ok[end]:
                if np.isfinite(y_floor[end]):  # its floor estimates, summed left to right
                    total += y_floor[end]
                    count += 1
                end += 1
            if c == 0 or end == w:  # image-edge bands (SGBM leaves the leftmost columns invalid)
                c = end
                continue
            # Else its side neighbours, compared in shelf y (exact for the back wall and for faces
            # turned to the front): the nearer; both on a wall: a texture hole in it.
            lp, rp = row_pts[c - 1], row_pts[end]
            on_wall = (
                (lp[0] < wall_margin_m or lp[0] > width_m - wall_margin_m or lp[1] > depth_m - wall_margin_m)
                and (rp[0] < wall_margin_m or rp[0] > width_m - wall_margin_m or rp[1] > depth_m - wall_margin_m)
            )
            if count > 0:
                y_est = total / count
            elif on_wall:
                y_est = np.nan
            else:
                y_est = min(lp[1], rp[1])
            for j in range(c, end):
                if not enters[j] or not ray[j, 1] > 0.0:
                    continue
                scale = (y_est - t1) / ray[j, 1]  # camera z
                if not np.isfinite(scale):
                    continue
                x, y, zz = t0 + ray[j, 0] * scale, t1 + ray[j, 1] * scale, t2 + ray[j, 2] * scale
                if zz >= slab_lo and zz <= slab_hi and x >= 0.0 and x <= width_m and y >= 0.0 and y <= depth_m:
                    blob_z[r, j] = scale
            c = end
    # Metres of slab the candidates cover at their range (camera z / fy), summed top-down per column.
    column_height_m = np.zeros(w)
    for r in range(h):
        for c in range(w):
            if blob_z[r, c] == blob_z[r, c]:
                column_height_m[c] += blob_z[r, c] / fy
    low = column_height_m < min_height_m
    for r in range(h):
        for c in range(w):
            if low[c]:
                blob_z[r, c] = np.nan
    return blob_z


@njit(cache=True, inline="always")
def _slab_xy(z, valid, blob_z, r, c, ray_x, ray_y, pose, slab_lo, slab_hi):
    """(in the slab, x, y) of pixel (r, c): its blob estimate if any, else its depth."""
    b = blob_z[r, c]
    if np.isfinite(b):
        rx, ry, _ = _shelf_ray(ray_x[c], ray_y[r], pose)
        return True, pose[3] + rx * b, pose[7] + ry * b
    if not _depth_ok(z, valid, r, c):
        return False, 0.0, 0.0
    x, y, zz = _shelf_point(ray_x[c], ray_y[r], np.float64(z[r, c]), pose)
    return zz >= slab_lo and zz <= slab_hi, x, y


@njit(cache=True)
def nearest_slab_surfaces(z, valid, blob_z, ray_x, ray_y, pose, slab_lo, slab_hi,
                          quantile, min_points, rng):
    """Per column, the slab point at the ``quantile`` of the horizontal ranges (ties: the upper
    row, as a stable sort): (w, 2) float64 shelf x-y and (w,) bool, whether it has ``min_points``.
    rng: (h, w) float64 work array (the horizontal ranges from the camera, NaN outside the slab)."""
    h, w = z.shape
    t0, t1 = pose[3], pose[7]
    count = np.zeros(w, np.int64)
    for r in range(h):
        for c in range(w):  # _slab_xy written out: numba makes this loop ~4x faster so
            rng[r, c] = np.nan
            b = blob_z[r, c]
            if b == b:
                rx, ry, _ = _shelf_ray(ray_x[c], ray_y[r], pose)
                rng[r, c] = np.hypot(pose[3] + rx * b - t0, pose[7] + ry * b - t1)
                count[c] += 1
            elif _depth_ok(z, valid, r, c):
                x, y, zz = _shelf_point(ray_x[c], ray_y[r], np.float64(z[r, c]), pose)
                if zz >= slab_lo and zz <= slab_hi:
                    rng[r, c] = np.hypot(x - t0, y - t1)
                    count[c] += 1
    pick = np.zeros(w, np.int64)
    for c in range(w):
        pick[c] = int(np.floor(quantile * max(count[c] - 1, 0)))
    # Per column the pick + 1 nearest so far, sorted; rows arrive in order, so ties stay stable.
    best_rng = np.empty((w, pick.max() + 1))
    best_row = np.zeros((w, pick.max() + 1), np.int64)
    size = np.zeros(w, np.int64)
    for r in range(h):
        for c in range(w):
            v = rng[r, c]
            k = pick[c]
            if np.isnan(v) or (size[c] == k + 1 and not v < best_rng[c, k]):
                continue
            j = size[c] if size[c] < k + 1 else k
            while j > 0 and v < best_rng[c, j - 1]:
                best_rng[c, j] = best_rng[c, j - 1]
                best_row[c, j] = best_row[c, j - 1]
                j -= 1
            best_rng[c, j] = v
            best_row[c, j] = r
            if size[c] < k + 1:
                size[c] += 1
    xy = np.zeros((w, 2))
    for c in range(w):
        r = best_row[c, pick[c]]  # row 0 in an empty column, as argsort of all-inf ranges
        inside, x, y = _slab_xy(z, valid, blob_z, r, c, ray_x, ray_y, pose, slab_lo, slab_hi)
        if not inside:  # an empty column (kept only when min_points < 1): row 0's back-projection
            zz = np.float64(z[r, c]) if _depth_ok(z, valid, r, c) else 0.0
            x, y, _ = _shelf_point(ray_x[c], ray_y[r], zz, pose)
        xy[c, 0], xy[c, 1] = x, y
    return xy, count >= min_points


@njit(cache=True)
def cast_rays(evidence, r0, c0, far, end_step, wall, n_steps):
    """Add one vote per on-map cell of each ray (see ``GridMap.add_surfaces``)."""
    n_rows, n_cols = evidence.shape[0], evidence.shape[1]
    for i in range(far.shape[0]):
        sr, sc, steep, major, minor = _ray_params(r0, c0, far[i, 0], far[i, 1])
        lo, hi = _major_steps_on_map(r0, c0, sr, sc, steep, n_rows, n_cols)
        e = end_step[i]
        for k in range(lo, min(hi, n_steps)):
            if k < e or (k == e and wall[i]):
                channel = OBSERVED
            elif k == e:
                channel = OBSTACLE
            elif wall[i]:
                break
            else:
                channel = HIDDEN
            r, c = _ray_cell(r0, c0, sr, sc, steep, major, minor, k)
            if 0 <= r < n_rows and 0 <= c < n_cols:
                evidence[r, c, channel] += 1.0


@njit(cache=True)
def crossed_bits(bits, r0, c0, cells, stop_bit):
    """OR of ``bits`` over the on-map cells before each end cell on its ray from (r0, c0);
    a ray stops at the first cell with ``stop_bit`` (the caller maps any code with it to one value)."""
    n_rows, n_cols = bits.shape
    out = np.zeros(cells.shape[0], np.int64)
    for i in range(cells.shape[0]):
        sr, sc, steep, major, minor = _ray_params(r0, c0, cells[i, 0], cells[i, 1])
        lo, hi = _major_steps_on_map(r0, c0, sr, sc, steep, n_rows, n_cols)
        code = np.int64(0)
        for k in range(lo, min(hi, major)):
            r, c = _ray_cell(r0, c0, sr, sc, steep, major, minor, k)
            if 0 <= r < n_rows and 0 <= c < n_cols:
                code |= bits[r, c]
                if code & stop_bit:
                    break
        out[i] = code
    return out
