"""Known objects on the grid map: their footprints, the evidence they explain, the area they hide.

A hidden free cell is hidden by the known objects whose cells the straight
line from the camera's cell to it crosses; a line through an obstacle no
known object explains is hidden by something unknown. The hidden area
grouped by those occluder sets gives the planners' regions and V_A
(:func:`revealed_area`). Every function takes the map of this step first
(a :class:`~clutter_search.gridmap.GridMap`; all but :func:`footprint_cells`
need its camera cell, so one update); footprints are Nx2 int64 (row, col)
cells of it, keyed by ``name#instance``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import cv2
import numpy as np

from clutter_search.gridmap import CellState, GridMap
from clutter_search.gridmap_kernels import crossed_bits
from clutter_search.interfaces import HiddenRegion, ObjectLocation

logger = logging.getLogger(__name__)

_MAX_KNOWN_OCCLUDERS = 62  # one bit each in an int64, plus one for "unknown"


def footprint_centre(point_shelf: np.ndarray, size_m: tuple[float, ...], yaw_rad: float = 0.0) -> np.ndarray:
    """(2,) shelf x-y, metres: the centre of an object's base whose front face's centre is point_shelf.

    point_shelf: (3,) or (2,) metres, the front face's centre; size_m:
    (width, depth[, height]) metres; yaw_rad as in :func:`footprint_cells`.
    The centre lies half the depth back along the object's own y.
    """
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.asarray(point_shelf, dtype=np.float64)[:2] + np.array([-s, c]) * (float(size_m[1]) / 2.0)


def footprint_cells(
    gmap: GridMap,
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
    half = np.array([size_m[0], size_m[1]], dtype=np.float64) / 2.0
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rot = np.array([[c, -s], [s, c]])  # object -> shelf
    centre = footprint_centre(point, size_m, yaw_rad)
    radius = float(np.hypot(*half))
    lo = np.maximum(gmap.cell_of(centre - radius), 0)
    hi = np.minimum(gmap.cell_of(centre + radius), np.array(gmap.shape) - 1)
    if np.any(hi < lo):  # entirely off the map
        return np.zeros((0, 2), dtype=np.int64)
    rr, cc = np.mgrid[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1]
    cells = np.stack([rr.ravel(), cc.ravel()], axis=1)
    local = (gmap.xy_of(cells) - centre) @ rot  # each row is rot.T @ (cell - centre)
    inside = (np.abs(local[:, 0]) <= half[0] + 1e-9) & (np.abs(local[:, 1]) <= half[1] + 1e-9)
    return cells[inside].astype(np.int64)


def explained_masks(
    gmap: GridMap, footprints: Mapping[str, np.ndarray], margin_cells: int = 1
) -> dict[str, np.ndarray]:
    """key -> (rows, cols) bool: the cells whose evidence each known object explains.

    Its footprint dilated by ``margin_cells``, plus, since stereo depth errs
    mostly along the viewing ray, the cells seen in the footprint's bearing
    interval from the camera (widened by one cell) whose range lies from
    ``explain_range_m`` before the footprint's nearest cell to its farthest.
    """
    start = gmap.camera_cell()
    cam = gmap.xy_of(np.array(start))
    rows, cols = np.mgrid[0 : gmap.shape[0], 0 : gmap.shape[1]]
    d = gmap.xy_of(np.stack([rows, cols], axis=-1)) - cam
    bearing = np.arctan2(d[..., 0], d[..., 1])
    distance = np.hypot(d[..., 0], d[..., 1])
    kernel = np.ones((2 * margin_cells + 1,) * 2, np.uint8)
    out = {}
    for key, cells in footprints.items():
        mask = gmap.mask_of(cells)
        if margin_cells:
            mask = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
        if mask.any():
            b, r = bearing[mask], distance[mask]
            widen = gmap.cell_m / max(float(r.min()), gmap.cell_m)
            mask |= (
                (bearing >= b.min() - widen) & (bearing <= b.max() + widen)
                & (distance >= r.min() - gmap.explain_range_m) & (distance <= r.max())
            )
        out[key] = mask
    return out


def occluder_sets(
    gmap: GridMap, footprints: Mapping[str, np.ndarray], margin_cells: int = 1
) -> tuple[np.ndarray, dict[int, frozenset[str]], np.ndarray]:
    """Which known objects stand between the camera and each hidden free cell.

    footprints: key -> Nx2 int (row, col) cells of each known object.
    A cell's occluders are the objects whose explained cells
    (:func:`explained_masks`: the footprint with a margin for the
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
    st = gmap.states()
    occupied = np.zeros(gmap.shape, dtype=bool)
    for k in keys:
        occupied |= gmap.mask_of(footprints[k])
    bits = np.zeros(gmap.shape, dtype=np.int64)
    explained = np.zeros(gmap.shape, dtype=bool)
    for i, (k, grown) in enumerate(sorted(explained_masks(gmap, footprints, margin_cells).items())):
        bits[grown] |= np.int64(1) << i
        explained |= grown
    unknown_bit = np.int64(1) << _MAX_KNOWN_OCCLUDERS
    bits[(st == CellState.OBSTACLE) & ~explained] |= unknown_bit

    hidden = (st == CellState.HIDDEN) & ~occupied
    cells = np.argwhere(hidden).astype(np.int64)
    if len(cells) == 0:
        return cells, {}, np.zeros(0, dtype=np.int64)
    start = gmap.camera_cell()
    at_start = (cells[:, 0] == start[0]) & (cells[:, 1] == start[1])
    cells = cells[~at_start]
    codes = crossed_bits(bits, start[0], start[1], cells, unknown_bit)
    codes = np.where(codes & unknown_bit, 0, codes)
    sets = {
        int(code): frozenset(k for i, k in enumerate(keys) if int(code) >> i & 1)
        for code in np.unique(codes)
    }
    return cells, sets, codes


def hidden_regions(
    gmap: GridMap,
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
    gmap.camera_cell()  # fail early without a camera
    cells, sets, codes = occluder_sets(gmap, footprints, margin_cells)
    if len(cells) == 0:
        return ()
    if target_size_m is not None:
        free = np.zeros(gmap.shape, dtype=np.uint8)
        free[cells[:, 0], cells[:, 1]] = 1
        side = max(1, int(round(min(target_size_m[0], target_size_m[1]) / gmap.cell_m)))
        fits = cv2.erode(free, np.ones((side, side), np.uint8), borderValue=0).astype(bool)
        holds = fits[cells[:, 0], cells[:, 1]]
    else:
        holds = np.ones(len(cells), dtype=bool)
    regions = []
    for code, occluders in sets.items():
        sel = codes == code
        area = float(np.count_nonzero(sel)) * gmap.cell_area_m2
        capacity = float(np.count_nonzero(sel & holds)) * gmap.cell_area_m2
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


def area_behind_segments(gmap: GridMap, footprints: Mapping[str, np.ndarray],
                         segments: Mapping[int, np.ndarray]) -> dict[int, float]:
    """Hidden free area (m^2) behind each unknown segment: where the line from the camera's cell crosses it.

    footprints: key -> Nx2 int (row, col) cells of each known object (their cells are not hidden area);
    segments: id -> Nx2 int (row, col) cells of each unknown segment. A cell behind two segments counts for
    both (either may be what hides it). At most 63 segments are told apart; the rest count 0.
    """
    ids = sorted(segments)[:63]
    if not ids:
        return {}
    if len(segments) > len(ids):
        logger.debug("area behind segments: %d segments, the %d past the first 63 count 0", len(segments),
                     len(segments) - len(ids))
    occupied = np.zeros(gmap.shape, dtype=bool)
    for cells in footprints.values():
        occupied |= gmap.mask_of(cells)
    hidden = np.argwhere((gmap.states() == CellState.HIDDEN) & ~occupied).astype(np.int64)
    out = dict.fromkeys(segments, 0.0)
    if len(hidden) == 0:
        return out
    bits = np.zeros(gmap.shape, dtype=np.int64)
    for i, sid in enumerate(ids):
        bits[gmap.mask_of(segments[sid])] |= np.int64(1) << i
    start = gmap.camera_cell()
    codes = crossed_bits(bits, start[0], start[1], hidden, np.int64(0))  # no stop: every crossing counts
    for i, sid in enumerate(ids):
        out[sid] = float(np.count_nonzero(codes & (np.int64(1) << i))) * gmap.cell_area_m2
    return out


def revealed_area(gmap: GridMap, footprints: Mapping[str, np.ndarray], key: str) -> float:
    """V_A in m2: the hidden free area that comes into view if only ``key`` is removed."""
    if key not in footprints:
        raise KeyError(f"no footprint for {key!r}; known: {sorted(footprints)}")
    only = frozenset((key,))
    return sum(r.area_m2 for r in hidden_regions(gmap, footprints) if r.occluders == only)
