"""The grid map: a metric top view of the compartment, observed / obstacle / hidden.

Thesis 4.0.4-4.0.5. Each depth frame gives, per image column, the nearest
surface among the points at object height above the shelf floor (the height
slab). A Bresenham ray from the camera's cell to that surface, continued to
the map edge, adds evidence: observed (green) before the surface, obstacle
(red) at it, hidden (blue) behind it. Evidence counts add up over frames; a
cell's state is its strongest channel (ties: obstacle, then hidden, then
observed, so equal evidence never declares a cell free); a cell no ray has
touched is unobserved.

Grid layout: ``row = floor(y / cell_m)`` (row 0 at the open front),
``col = floor(x / cell_m)`` in the shelf frame; arrays are (rows, cols).
Images put the open front at the bottom, as the thesis's figure 4.7.

The camera may stand outside the map (in front of the shelf): rays are
clipped to it. Heights for the slab come from the configured cam2shelf
(``floor="nominal"``) or, after seed 004's table removal, from the shelf
floor plane fitted by RANSAC to the depth points near the nominal floor
(``floor="ransac"``), which absorbs errors in the camera's height and tilt.

A surface within ``wall_margin_m`` of the compartment's back
or side walls is the wall: the ray is observed up to it, nothing is hidden.

Invalid depth is not free space. A glossy face washed out at the mirror
angle (``sim.glossy``) gives no disparity, and the textured compartment
behind it would otherwise show through the same columns (the back wall above
the object) and mark the face's cells observed. So an invalid pixel with
valid depth on both sides in its row, whose viewing ray enters the
compartment, gets an estimated shelf y (the face's distance into the shelf):
1. the valid floor point just below it in its column (an object stands on
   the floor: that is its base's front edge), averaged over its row's
   invalid run (one face, so its columns agree);
2. else the nearer (smaller y) of its nearest valid neighbours left and
   right in its row, unless both are walls (a texture hole in a wall).
The nearer, because at each border the face either occludes the neighbour
(which is then farther) or is occluded by it (nearer): the nearer bound
never puts free space where the face is, while the farther (or the median)
puts a face standing before the back wall at the wall, which is the bug.
Columns where such pixels, placed at their estimate, cover at least
``invalid_min_height_m`` of the height slab count them as slab points, so
the blob becomes an obstacle like any surface (and, unless a known
footprint explains it, an unknown segment).

Speed: the per-pixel work (back-projection, the invalid-depth estimates,
the nearest slab surface per column) and the rays (evidence, occluders)
are numba kernels, one pass over the pixels or cells each instead of a few
dozen full-image numpy temporaries; they compute the same floating-point
expressions in the same order as the vectorised formulas they replaced
(``benchmarks/gridmap.py`` times them, ``tests/test_gridmap.py`` pins the
rays against :func:`bresenham_rays`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from enum import IntEnum
from pathlib import Path

import cv2
import numpy as np
from numba import njit

from clutter_search.interfaces import DepthImage, HiddenRegion, ObjectLocation, ShelfGeometry

logger = logging.getLogger(__name__)

OBSTACLE, OBSERVED, HIDDEN = 0, 1, 2  # evidence channels (R, G, B as in the thesis)


class CellState(IntEnum):
    UNOBSERVED = 0
    OBSERVED = 1
    OBSTACLE = 2
    HIDDEN = 3


# BGR colours of the thesis's figure 4.7.
STATE_COLOURS_BGR = {
    CellState.UNOBSERVED: (0, 0, 0),
    CellState.OBSERVED: (0, 200, 0),
    CellState.OBSTACLE: (0, 0, 230),
    CellState.HIDDEN: (230, 0, 0),
}

_MAX_KNOWN_OCCLUDERS = 62  # one bit each in an int64, plus one for "unknown"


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


# ----------------------------------------------------------------------
# numba kernels (see the module docstring); arrays as in the methods that call them
# ----------------------------------------------------------------------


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


# Pixel geometry: ray_x (w,) = (u - cx) / fx and ray_y (h,) = (v - cy) / fy of the columns and
# rows used, and pose = cam2shelf[:3] row-major as a 12-tuple, so that the kernels keep them in
# registers and divide by no focal length per pixel.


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
def _backproject_kernel(z, valid, ray_x, ray_y, pose):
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
def _invalid_blob_depth(z, valid, ray_x, ray_y, pose, fy, width_m, depth_m, height_m,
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
def _nearest_slab_surfaces(z, valid, blob_z, ray_x, ray_y, pose, slab_lo, slab_hi,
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
def _cast_rays(evidence, r0, c0, far, end_step, wall, n_steps):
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
def _crossed_bits(bits, r0, c0, cells, stop_bit):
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


def fit_floor_plane(
    points_shelf: np.ndarray,
    *,
    seed: int = 0,
    iterations: int = 200,
    inlier_m: float = 0.004,
    max_tilt_rad: float = np.deg2rad(15.0),
    min_inliers: int = 200,
) -> np.ndarray | None:
    """RANSAC plane through floor points, refined by least squares on its inliers.

    points_shelf: Mx3 float64 candidate points, metres, shelf frame (already
    restricted to near the nominal floor). Planes tilted more than
    ``max_tilt_rad`` from horizontal are rejected, so walls never win.

    Returns (4,) float64 [nx, ny, nz, d] with nz > 0 and |n| = 1, so that
    ``points @ n + d`` is the height above the floor; None when no plane has
    ``min_inliers`` inliers.
    """
    pts = np.asarray(points_shelf, dtype=np.float64).reshape(-1, 3)
    if len(pts) < max(3, min_inliers):
        return None
    rng = np.random.default_rng(seed)
    triples = pts[rng.integers(0, len(pts), size=(iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = normals[ok] / length[ok, None]
    normals *= np.where(normals[:, 2] < 0, -1.0, 1.0)[:, None]
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0])
    flat = normals[:, 2] >= np.cos(max_tilt_rad)
    normals, offsets = normals[flat], offsets[flat]
    if len(normals) == 0:
        return None
    counts = (np.abs(pts @ normals.T + offsets) < inlier_m).sum(axis=0)
    best = int(np.argmax(counts))
    if counts[best] < min_inliers:
        return None
    inliers = pts[np.abs(pts @ normals[best] + offsets[best]) < inlier_m]
    centre = inliers.mean(axis=0)
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    if normal[2] < 0:
        normal = -normal
    return np.append(normal, -normal @ centre)


def floor_correction(plane: np.ndarray) -> np.ndarray:
    """4x4 float64 transform taking the plane [n, d] (``fit_floor_plane``) to z = 0, n to +z.

    The smallest rotation turning n into +z, then a shift along z; applied
    to points, their new z is their height above the plane.
    """
    n, d = np.asarray(plane[:3], dtype=np.float64), float(plane[3])
    v = np.cross(n, [0.0, 0.0, 1.0])
    s, c = float(np.linalg.norm(v)), float(n[2])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    R = np.eye(3) + vx + (vx @ vx) * ((1.0 - c) / (s * s) if s > 1e-12 else 0.0)
    out = np.eye(4)
    out[:3, :3] = R
    out[2, 3] = d
    return out


class GridMap:
    """Top-view evidence map of one compartment (see the module docstring).

    Parameters
    ----------
    shelf: compartment size; the map covers x in [0, width_m], y in [0, depth_m].
    cell_m: cell side, metres.
    slab_z_m: (low, high) heights above the floor, metres, of the points used.
    nearest_quantile: per column, the surface is this quantile of the slab
        points' horizontal range (0 = the nearest point; a little above 0
        ignores stray stereo points in front).
    min_points_per_column: columns with fewer slab points cast no ray.
    wall_margin_m: surfaces this close to the back or side walls are walls.
    column_step: use every n-th image column.
    explain_range_m: how far in front of a known object's footprint along
        the viewing ray its surface may appear (depth noise); see
        :meth:`explained_masks`.
    invalid_min_height_m: per image column, invalid-depth pixels placed at
        their estimated range (see the module docstring) must cover this much
        of the slab, metres, to count as a surface; None: invalid depth is
        ignored (the thesis's map).
    floor: "nominal" (heights are shelf z) or "ransac" (heights above the
        floor plane fitted to points within ``floor_search_m`` of z = 0
        inside the compartment; falls back to nominal when no plane fits).
    """

    def __init__(
        self,
        shelf: ShelfGeometry,
        cell_m: float = 0.005,
        *,
        slab_z_m: tuple[float, float] = (0.02, 0.25),
        nearest_quantile: float = 0.05,
        min_points_per_column: int = 3,
        wall_margin_m: float = 0.025,
        column_step: int = 1,
        explain_range_m: float = 0.03,
        invalid_min_height_m: float | None = 0.03,
        floor: str = "nominal",
        floor_search_m: float = 0.05,
    ) -> None:
        if cell_m <= 0:
            raise ValueError(f"cell_m must be positive, got {cell_m}")
        if not slab_z_m[0] < slab_z_m[1]:
            raise ValueError(f"slab_z_m must be (low, high) with low < high, got {slab_z_m}")
        if not 0.0 <= nearest_quantile < 1.0:
            raise ValueError(f"nearest_quantile must be in [0, 1), got {nearest_quantile}")
        self.shelf = shelf
        self.cell_m = float(cell_m)
        self.slab_z_m = (float(slab_z_m[0]), float(slab_z_m[1]))
        self.nearest_quantile = float(nearest_quantile)
        self.min_points_per_column = int(min_points_per_column)
        self.wall_margin_m = float(wall_margin_m)
        self.column_step = max(1, int(column_step))
        self.explain_range_m = float(explain_range_m)
        self.invalid_min_height_m = None if invalid_min_height_m is None else float(invalid_min_height_m)
        if floor not in ("nominal", "ransac"):
            raise ValueError(f"floor must be 'nominal' or 'ransac', got {floor!r}")
        self.floor = floor
        self.floor_search_m = float(floor_search_m)
        self.floor_plane: np.ndarray | None = None
        self.shape = (int(np.ceil(shelf.depth_m / cell_m - 1e-9)), int(np.ceil(shelf.width_m / cell_m - 1e-9)))
        self.evidence = np.zeros(self.shape + (3,), dtype=np.float32)
        self.camera_xy: np.ndarray | None = None
        self.frames = 0
        self._work: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------
    # cells and metres
    # ------------------------------------------------------------------

    @property
    def cell_area_m2(self) -> float:
        return self.cell_m * self.cell_m

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Cells of shelf x-y points: (..., 2) metres -> (..., 2) int64 (row, col), unclipped."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack(
            [np.floor(xy[..., 1] / self.cell_m), np.floor(xy[..., 0] / self.cell_m)], axis=-1
        ).astype(np.int64)

    def xy_of(self, cells: np.ndarray) -> np.ndarray:
        """Shelf x-y of cell centres: (..., 2) int (row, col) -> (..., 2) float64 metres."""
        cells = np.asarray(cells, dtype=np.float64)
        return np.stack([(cells[..., 1] + 0.5) * self.cell_m, (cells[..., 0] + 0.5) * self.cell_m], axis=-1)

    def inside(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])

    def mask_of(self, cells: np.ndarray) -> np.ndarray:
        """Boolean (rows, cols) mask of Nx2 (row, col) cells; cells off the map are dropped."""
        mask = np.zeros(self.shape, dtype=bool)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        keep = self.inside(cells[:, 0], cells[:, 1])
        mask[cells[keep, 0], cells[keep, 1]] = True
        return mask

    def _camera_cell(self) -> tuple[int, int]:
        if self.camera_xy is None:
            raise ValueError("the grid map has no camera position yet: call update() first")
        r, c = self.cell_of(self.camera_xy)
        return int(r), int(c)

    def _steps_to_leave(self, start: tuple[int, int]) -> int:
        """Steps along any ray from ``start`` after which it is surely off the map."""
        r0, c0 = start
        rows, cols = self.shape
        far_r = max(abs(r0), abs(r0 - rows))
        far_c = max(abs(c0), abs(c0 - cols))
        return int(max(far_r, far_c)) + 2

    # ------------------------------------------------------------------
    # evidence
    # ------------------------------------------------------------------

    def reset(self) -> None:
        """Forget all evidence (keeps the geometry)."""
        self.evidence[:] = 0.0
        self.frames = 0

    @staticmethod
    def _pixel_geometry(
        K: np.ndarray, cam2shelf: np.ndarray, shape: tuple[int, int], col_step: int, row_step: int
    ) -> tuple[np.ndarray, np.ndarray, tuple[float, ...]]:
        """The kernels' pixel geometry (see above the kernels) of an (h, w) subsampled image."""
        K = np.asarray(K, dtype=np.float64)
        ray_x = (np.arange(shape[1], dtype=np.float64) * col_step - K[0, 2]) / K[0, 0]
        ray_y = (np.arange(shape[0], dtype=np.float64) * row_step - K[1, 2]) / K[1, 1]
        return ray_x, ray_y, tuple(float(v) for v in np.asarray(cam2shelf, dtype=np.float64)[:3].ravel())

    @classmethod
    def _backproject(
        cls, depth: DepthImage, cam2shelf: np.ndarray, col_step: int, row_step: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Shelf-frame points of the depth pixels: (h, w, 3) float64 metres and (h, w) validity.

        Every ``row_step``-th row and ``col_step``-th column; invalid pixels
        (not ``depth.valid``, not finite or z <= 0) get the camera's position.
        """
        z = np.asarray(depth.z_m)[::row_step, ::col_step]
        valid = np.asarray(depth.valid, dtype=bool)[::row_step, ::col_step]
        return _backproject_kernel(z, valid, *cls._pixel_geometry(depth.K, cam2shelf, z.shape, col_step, row_step))

    def surface_points(self, depth: DepthImage, cam2shelf: np.ndarray) -> np.ndarray:
        """Per image column, the nearest slab surface: Mx2 float64 shelf x-y, metres.

        depth: metric depth registered to ``depth.K``. cam2shelf: 4x4 float64.
        """
        z, valid, geometry, blob_z = self._blob_depth(depth, cam2shelf)
        xy, keep = _nearest_slab_surfaces(z, valid, blob_z, *geometry, self.slab_z_m[0], self.slab_z_m[1],
                                          self.nearest_quantile, self.min_points_per_column,
                                          self._work_array("range", z.shape))
        return xy[keep]

    def invalid_blob_points(self, depth: DepthImage, cam2shelf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimated shelf points of the invalid-depth blobs in the slab (see the module docstring).

        Returns, at every ``column_step``-th column, (h, w, 3) float64
        estimated shelf points, metres (NaN outside the mask), and the (h, w)
        bool mask of invalid pixels that count as slab surface.
        """
        _, _, (ray_x, ray_y, _), blob_z = self._blob_depth(depth, cam2shelf)
        cam2shelf = np.asarray(cam2shelf, dtype=np.float64)
        ray_cam = np.stack(np.broadcast_arrays(ray_x[None, :], ray_y[:, None], 1.0), axis=-1)
        return cam2shelf[:3, 3] + (ray_cam @ cam2shelf[:3, :3].T) * blob_z[..., None], np.isfinite(blob_z)

    def _work_array(self, name: str, shape: tuple[int, int]) -> np.ndarray:
        """An (h, w) float64 work array of the kernels, kept between frames: a fresh one each
        frame costs more in page faults than the kernels that fill it."""
        work = self._work.get(name)
        if work is None or work.shape != shape:
            work = self._work[name] = np.empty(shape)
        return work

    def _blob_depth(
        self, depth: DepthImage, cam2shelf: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, tuple[float, ...]], np.ndarray]:
        """Every ``column_step``-th column's z and ``depth.valid`` (views), its pixel geometry, and
        the (h, w) float64 camera z of its invalid-depth blob pixels (NaN elsewhere, or all when off)."""
        z = np.asarray(depth.z_m)[:, :: self.column_step]
        valid = np.asarray(depth.valid, dtype=bool)[:, :: self.column_step]
        geometry = self._pixel_geometry(depth.K, cam2shelf, z.shape, self.column_step, 1)
        if self.invalid_min_height_m is None:
            return z, valid, geometry, np.full(z.shape, np.nan)
        shelf = self.shelf
        blob_z = self._work_array("blob_z", z.shape)
        _invalid_blob_depth(
            z, valid, *geometry, float(depth.K[1, 1]), shelf.width_m, shelf.depth_m, shelf.height_m,
            self.slab_z_m[0], self.slab_z_m[1], self.wall_margin_m, self.invalid_min_height_m, blob_z,
        )
        return z, valid, geometry, blob_z

    def floor_corrected_pose(self, depth: DepthImage, cam2shelf: np.ndarray, step: int = 4) -> np.ndarray:
        """cam2shelf corrected so that the RANSAC floor plane (see ``fit_floor_plane``) is z = 0.

        Uses every ``step``-th pixel of points within ``floor_search_m`` of the
        nominal floor inside the compartment. Sets ``floor_plane`` (in the
        nominal shelf frame; None when no plane fits, and then returns the
        pose unchanged).
        """
        pts, valid = self._backproject(depth, cam2shelf, step, step)
        near = (
            valid
            & (np.abs(pts[..., 2]) < self.floor_search_m)
            & (pts[..., 0] >= 0) & (pts[..., 0] <= self.shelf.width_m)
            & (pts[..., 1] >= 0) & (pts[..., 1] <= self.shelf.depth_m)
        )
        self.floor_plane = fit_floor_plane(pts[near], seed=self.frames)
        if self.floor_plane is None:
            logger.warning("no floor plane among %d points: using the nominal floor", int(near.sum()))
            return np.asarray(cam2shelf, dtype=np.float64)
        return floor_correction(self.floor_plane) @ np.asarray(cam2shelf, dtype=np.float64)

    def update(self, depth: DepthImage, cam2shelf: np.ndarray) -> None:
        """Add one frame's evidence (see the module docstring).

        depth: metric depth in the rectified left camera. cam2shelf: 4x4
        float64 pose of that camera in the shelf frame.
        """
        cam2shelf = np.asarray(cam2shelf, dtype=np.float64)
        if cam2shelf.shape != (4, 4):
            raise ValueError(f"cam2shelf must be 4x4, got {cam2shelf.shape}")
        if self.floor == "ransac":
            cam2shelf = self.floor_corrected_pose(depth, cam2shelf)
        self.camera_xy = cam2shelf[:2, 3].copy()
        surfaces = self.surface_points(depth, cam2shelf)
        self.add_surfaces(surfaces)

    def add_surfaces(self, surfaces_xy: np.ndarray) -> None:
        """Cast one ray per surface point from the current camera cell and add the evidence.

        surfaces_xy: Mx2 float64 shelf x-y of the nearest surface per column, metres.
        """
        start = self._camera_cell()
        surfaces_xy = np.asarray(surfaces_xy, dtype=np.float64).reshape(-1, 2)
        ends = self.cell_of(surfaces_xy)
        moved = (ends[:, 0] != start[0]) | (ends[:, 1] != start[1])
        surfaces_xy, ends = surfaces_xy[moved], ends[moved]
        self.frames += 1
        if len(ends) == 0:
            return
        wall = (
            (surfaces_xy[:, 0] < self.wall_margin_m)
            | (surfaces_xy[:, 0] > self.shelf.width_m - self.wall_margin_m)
            | (surfaces_xy[:, 1] > self.shelf.depth_m - self.wall_margin_m)
        )
        # Aim each ray at a far point along its true direction: rays ending in the same
        # cell would otherwise share one quantised continuation and leave gaps behind.
        reach_m = (self._steps_to_leave(start) + 2) * self.cell_m * 1.5
        away = surfaces_xy - self.camera_xy
        away /= np.linalg.norm(away, axis=1, keepdims=True)
        far = self.cell_of(self.camera_xy + away * reach_m)
        n_steps = int(np.abs(far - np.array(start)).max()) + 1
        steep = np.abs(far[:, 0] - start[0]) > np.abs(far[:, 1] - start[1])
        end_step = np.where(steep, np.abs(ends[:, 0] - start[0]), np.abs(ends[:, 1] - start[1]))
        # Observed before the surface, obstacle at it (observed at a wall), hidden behind it (not behind a wall).
        _cast_rays(self.evidence, start[0], start[1], far, end_step, wall, n_steps)

    # ------------------------------------------------------------------
    # states and statistics
    # ------------------------------------------------------------------

    def states(self) -> np.ndarray:
        """(rows, cols) uint8 CellState of every cell, by the thesis's strongest-channel rule."""
        e = self.evidence
        # argmax takes the first maximum: the order sets the tie priority.
        ranked = np.stack([e[..., OBSTACLE], e[..., HIDDEN], e[..., OBSERVED]], axis=-1)
        lut = np.array([CellState.OBSTACLE, CellState.HIDDEN, CellState.OBSERVED], dtype=np.uint8)
        out = lut[np.argmax(ranked, axis=-1)]
        out[e.sum(axis=-1) == 0] = CellState.UNOBSERVED
        return out

    def stats(self) -> dict[str, float | int]:
        """Cell counts and areas (m2) per state, plus frames and cell size."""
        st = self.states()
        out: dict[str, float | int] = {"frames": self.frames, "cell_m": self.cell_m, "cells": int(st.size)}
        for state in CellState:
            n = int(np.count_nonzero(st == state))
            name = state.name.lower()
            out[f"{name}_cells"] = n
            out[f"{name}_m2"] = n * self.cell_area_m2
        return out

    def to_image(self, scale: int = 1) -> np.ndarray:
        """HxWx3 uint8 BGR picture in the thesis's colours, open front at the bottom."""
        st = self.states()
        lut = np.zeros((4, 3), dtype=np.uint8)
        for state, colour in STATE_COLOURS_BGR.items():
            lut[state] = colour
        image = lut[st][::-1]
        if scale > 1:
            image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
        return np.ascontiguousarray(image)

    def to_png(self, path: str | Path, scale: int = 2) -> Path:
        """Write :meth:`to_image` as a PNG; returns the path."""
        path = Path(path)
        if not cv2.imwrite(str(path), self.to_image(scale)):
            raise OSError(f"could not write the grid map image {path}")
        return path

    # ------------------------------------------------------------------
    # known objects and what-if questions
    # ------------------------------------------------------------------

    def footprint_cells(
        self,
        location: ObjectLocation | np.ndarray,
        size_m: tuple[float, float] | tuple[float, float, float],
        yaw_rad: float = 0.0,
    ) -> np.ndarray:
        """Cells under a located object's base rectangle: Nx2 int64 (row, col), on the map.

        location: an ObjectLocation (its point_shelf) or a (3,) / (2,) shelf
        point, metres: the centre of the object's front face. size_m: (width,
        depth[, height]) of the base, metres: width along the object's own x,
        depth along its own y. yaw_rad: rotation about z in the shelf frame,
        counter-clockwise from above; at 0 the front faces the open front
        (-y), as ``sim.scenes.ObjectPlacement.yaw_deg``. The centre is the
        point moved half the depth back along the object's own y. A cell is
        in when its centre is.
        """
        point = location.point_shelf if isinstance(location, ObjectLocation) else location
        p = np.asarray(point, dtype=np.float64)[:2]
        half = np.array([size_m[0], size_m[1]], dtype=np.float64) / 2.0
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        rot = np.array([[c, -s], [s, c]])  # object -> shelf
        centre = p + rot @ np.array([0.0, half[1]])
        radius = float(np.hypot(*half))
        lo = np.maximum(self.cell_of(centre - radius), 0)
        hi = np.minimum(self.cell_of(centre + radius), np.array(self.shape) - 1)
        if np.any(hi < lo):  # entirely off the map
            return np.zeros((0, 2), dtype=np.int64)
        rr, cc = np.mgrid[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1]
        cells = np.stack([rr.ravel(), cc.ravel()], axis=1)
        local = (self.xy_of(cells) - centre) @ rot  # each row is rot.T @ (cell - centre)
        inside = (np.abs(local[:, 0]) <= half[0] + 1e-9) & (np.abs(local[:, 1]) <= half[1] + 1e-9)
        return cells[inside].astype(np.int64)

    def explained_masks(
        self, footprints: Mapping[str, np.ndarray], margin_cells: int = 1
    ) -> dict[str, np.ndarray]:
        """key -> (rows, cols) bool: the cells whose evidence each known object explains.

        Its footprint dilated by ``margin_cells``, plus, since stereo depth errs
        mostly along the viewing ray, the cells seen in the footprint's bearing
        interval from the camera (widened by one cell) whose range lies from
        ``explain_range_m`` before the footprint's nearest cell to its farthest.
        """
        start = self._camera_cell()
        cam = self.xy_of(np.array(start))
        rows, cols = np.mgrid[0 : self.shape[0], 0 : self.shape[1]]
        d = self.xy_of(np.stack([rows, cols], axis=-1)) - cam
        bearing = np.arctan2(d[..., 0], d[..., 1])
        distance = np.hypot(d[..., 0], d[..., 1])
        kernel = np.ones((2 * margin_cells + 1,) * 2, np.uint8)
        out = {}
        for key, cells in footprints.items():
            mask = self.mask_of(cells)
            if margin_cells:
                mask = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
            if mask.any():
                b, r = bearing[mask], distance[mask]
                widen = self.cell_m / max(float(r.min()), self.cell_m)
                mask |= (
                    (bearing >= b.min() - widen) & (bearing <= b.max() + widen)
                    & (distance >= r.min() - self.explain_range_m) & (distance <= r.max())
                )
            out[key] = mask
        return out

    def occluder_sets(
        self, footprints: Mapping[str, np.ndarray], margin_cells: int = 1
    ) -> tuple[np.ndarray, dict[int, frozenset[str]], np.ndarray]:
        """Which known objects stand between the camera and each hidden free cell.

        footprints: key -> Nx2 int (row, col) cells of each known object.
        A cell's occluders are the objects whose explained cells
        (:meth:`explained_masks`: the footprint with a margin for the
        discretisation and the depth noise) the straight line from the
        camera's cell to it crosses. A line that crosses an obstacle cell no
        object explains is hidden by something unknown: empty occluders, as
        is a hidden cell with no obstacle in front of it at all.

        Returns
        -------
        cells: Nx2 int64 (row, col) hidden cells outside every footprint.
        sets: code -> occluder keys; codes: (N,) int64 code of each cell.
        """
        keys = sorted(footprints)
        if len(keys) > _MAX_KNOWN_OCCLUDERS:
            raise ValueError(f"at most {_MAX_KNOWN_OCCLUDERS} known objects per map, got {len(keys)}")
        st = self.states()
        occupied = np.zeros(self.shape, dtype=bool)
        for k in keys:
            occupied |= self.mask_of(footprints[k])
        bits = np.zeros(self.shape, dtype=np.int64)
        explained = np.zeros(self.shape, dtype=bool)
        for i, (k, grown) in enumerate(sorted(self.explained_masks(footprints, margin_cells).items())):
            bits[grown] |= np.int64(1) << i
            explained |= grown
        unknown_bit = np.int64(1) << _MAX_KNOWN_OCCLUDERS
        bits[(st == CellState.OBSTACLE) & ~explained] |= unknown_bit

        hidden = (st == CellState.HIDDEN) & ~occupied
        cells = np.argwhere(hidden).astype(np.int64)
        if len(cells) == 0:
            return cells, {}, np.zeros(0, dtype=np.int64)
        start = self._camera_cell()
        at_start = (cells[:, 0] == start[0]) & (cells[:, 1] == start[1])
        cells = cells[~at_start]
        codes = _crossed_bits(bits, start[0], start[1], cells, unknown_bit)
        codes = np.where(codes & unknown_bit, 0, codes)
        sets = {
            int(code): frozenset(k for i, k in enumerate(keys) if int(code) >> i & 1)
            for code in np.unique(codes)
        }
        return cells, sets, codes

    def hidden_regions(
        self,
        footprints: Mapping[str, np.ndarray],
        target_size_m: tuple[float, float] | None = None,
        margin_cells: int = 1,
    ) -> tuple[HiddenRegion, ...]:
        """The hidden free area grouped by the set of known objects hiding it.

        footprints: key -> Nx2 int (row, col) cells of each known object;
        their own cells are occupied, not hidden area. A region with occluders
        S becomes visible once every object in S is gone; empty S: hidden by
        something unknown (or nothing identifiable), no known removal reveals it.
        target_size_m: (width, depth) of the target's base: a cell counts
        towards ``target_capacity_m2`` when a square of the base's smaller
        side centred on it fits in the hidden free area (a cv2 erosion); None:
        capacity equals area. Regions are sorted by occluder keys.
        """
        self._camera_cell()  # fail early without a camera
        cells, sets, codes = self.occluder_sets(footprints, margin_cells)
        if len(cells) == 0:
            return ()
        if target_size_m is not None:
            free = np.zeros(self.shape, dtype=np.uint8)
            free[cells[:, 0], cells[:, 1]] = 1
            side = max(1, int(round(min(target_size_m[0], target_size_m[1]) / self.cell_m)))
            fits = cv2.erode(free, np.ones((side, side), np.uint8), borderValue=0).astype(bool)
            holds = fits[cells[:, 0], cells[:, 1]]
        else:
            holds = np.ones(len(cells), dtype=bool)
        regions = []
        for code, occluders in sets.items():
            sel = codes == code
            area = float(np.count_nonzero(sel)) * self.cell_area_m2
            capacity = float(np.count_nonzero(sel & holds)) * self.cell_area_m2
            regions.append(HiddenRegion(area, occluders, capacity))
        # Several codes can map to the same set (unknown bit): merge them.
        merged: dict[frozenset[str], list[float]] = {}
        for r in regions:
            acc = merged.setdefault(r.occluders, [0.0, 0.0])
            acc[0] += r.area_m2
            acc[1] += r.target_capacity_m2 or 0.0
        return tuple(
            HiddenRegion(a, occ, c) for occ, (a, c) in sorted(merged.items(), key=lambda kv: sorted(kv[0]))
        )

    def revealed_area(self, footprints: Mapping[str, np.ndarray], key: str) -> float:
        """V_A in m2: the hidden free area that comes into view if only ``key`` is removed."""
        if key not in footprints:
            raise KeyError(f"no footprint for {key!r}; known: {sorted(footprints)}")
        only = frozenset((key,))
        return sum(r.area_m2 for r in self.hidden_regions(footprints) if r.occluders == only)
