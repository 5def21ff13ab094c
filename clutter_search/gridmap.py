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
(``floor="nominal"``) or from the shelf floor plane fitted by RANSAC to the
depth points near the nominal floor (``floor="ransac"``), which absorbs
errors in the camera's height and tilt.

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

The per-pixel work and the rays are numba kernels
(:mod:`clutter_search.gridmap_kernels`); what the map knows of known objects
(footprints, occluders, hidden regions) is :mod:`clutter_search.gridmap_occlusion`.
"""

from __future__ import annotations

import logging
from enum import IntEnum
from pathlib import Path

import cv2
import numpy as np

from clutter_search.gridmap_kernels import (
    HIDDEN,
    OBSERVED,
    OBSTACLE,
    backproject,
    cast_rays,
    invalid_blob_depth,
    nearest_slab_surfaces,
    pixel_geometry,
)
from clutter_search.interfaces import DepthImage, ShelfGeometry

logger = logging.getLogger(__name__)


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


def _view_edges_xy(depth: DepthImage, cam2shelf: np.ndarray) -> np.ndarray:
    """(2, 2) unit x-y directions, shelf frame, of the rays through the image's left and right edges."""
    K, width = depth.K, depth.z_m.shape[1]
    rays = np.linalg.inv(K) @ np.array([[0.0, width - 1.0], [K[1, 2], K[1, 2]], [1.0, 1.0]])
    xy = (cam2shelf[:3, :3] @ rays)[:2].T
    return xy / np.linalg.norm(xy, axis=1, keepdims=True)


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
        :func:`clutter_search.gridmap_occlusion.explained_masks`.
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
        #: (2, 2) unit shelf x-y directions of the left and right image edges from the camera (pictures)
        self.camera_view_xy: np.ndarray | None = None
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

    def camera_cell(self) -> tuple[int, int]:
        """(row, col) of the camera's position (possibly off the map); ValueError before the first update."""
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
    def _backproject(
        depth: DepthImage, cam2shelf: np.ndarray, col_step: int, row_step: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Shelf-frame points of the depth pixels: (h, w, 3) float64 metres and (h, w) validity.

        Every ``row_step``-th row and ``col_step``-th column; invalid pixels
        (not ``depth.valid``, not finite or z <= 0) get the camera's position.
        """
        z = np.asarray(depth.z_m)[::row_step, ::col_step]
        valid = np.asarray(depth.valid, dtype=bool)[::row_step, ::col_step]
        return backproject(z, valid, *pixel_geometry(depth.K, cam2shelf, z.shape, col_step, row_step))

    def surface_points(self, depth: DepthImage, cam2shelf: np.ndarray) -> np.ndarray:
        """Per image column, the nearest slab surface: Mx2 float64 shelf x-y, metres.

        depth: metric depth registered to ``depth.K``. cam2shelf: 4x4 float64.
        """
        z, valid, geometry, blob_z = self._blob_depth(depth, cam2shelf)
        xy, keep = nearest_slab_surfaces(z, valid, blob_z, *geometry, self.slab_z_m[0], self.slab_z_m[1],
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
        geometry = pixel_geometry(depth.K, cam2shelf, z.shape, self.column_step, 1)
        if self.invalid_min_height_m is None:
            return z, valid, geometry, np.full(z.shape, np.nan)
        shelf = self.shelf
        blob_z = self._work_array("blob_z", z.shape)
        invalid_blob_depth(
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
        self.camera_view_xy = _view_edges_xy(depth, cam2shelf)
        surfaces = self.surface_points(depth, cam2shelf)
        self.add_surfaces(surfaces)

    def add_surfaces(self, surfaces_xy: np.ndarray) -> None:
        """Cast one ray per surface point from the current camera cell and add the evidence.

        surfaces_xy: Mx2 float64 shelf x-y of the nearest surface per column, metres.
        """
        start = self.camera_cell()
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
        cast_rays(self.evidence, start[0], start[1], far, end_step, wall, n_steps)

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
