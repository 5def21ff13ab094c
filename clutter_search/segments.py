"""Unknown segments: obstacle regions of the grid map that no known object explains.

Thesis 5.3: the grid map is segmented, segments where an object was already
recognised are ignored, and the rest are pushed gently so that a known but
unrecognised object turns and may be recognised in the next frames. The
thesis kept segments of more than 30 pixels on its 1024-wide map; on the
default 5 mm grid a segment is mostly the one-cell-thick front face of the
thing, so the default minimum here is 6 cells (3 cm of face).

Obstacle cells within ``explain_margin_cells`` of a known object's footprint,
or just in front of it along the viewing ray (depth noise), are explained by
it (``gridmap_occlusion.explained_masks``). The rest are grouped 8-connected
with ``cv2.connectedComponentsWithStats``. Each segment's contact point is on
the camera-facing edge of its cell nearest the point ``push_offset`` of the
way from the middle of its width (across the viewing direction) to its right
edge as seen from the camera (0, the default: the centre of its visible
face; off centre, the push turns the object rather than sliding it), moved
``push_depth_m`` further along the push, at ``push_height_m`` above the
floor. The push goes horizontally away from the camera through that point.
``face_shelf`` is the same point before ``push_depth_m``: where the cup of a
removal (``Clear``) meets the thing.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from clutter_search.gridmap import CellState, GridMap
from clutter_search.gridmap_occlusion import explained_masks
from clutter_search.interfaces import Segment


def unexplained_obstacles(
    gmap: GridMap, footprints: Mapping[str, np.ndarray], explain_margin_cells: int = 2
) -> np.ndarray:
    """(rows, cols) bool: obstacle cells no known object explains (``gridmap_occlusion.explained_masks``)."""
    explained = np.zeros(gmap.shape, dtype=bool)
    for mask in explained_masks(gmap, footprints, explain_margin_cells).values():
        explained |= mask
    return (gmap.states() == CellState.OBSTACLE) & ~explained


def find_segments(
    gmap: GridMap,
    footprints: Mapping[str, np.ndarray],
    *,
    min_cells: int = 6,
    explain_margin_cells: int = 2,
    push_height_m: float = 0.05,
    push_offset: float = 0.0,
    push_depth_m: float = 0.0,
) -> tuple[Segment, ...]:
    """Unknown segments of ``gmap``, front-most first, ids 0, 1, ... in that order.

    footprints: key -> Nx2 int (row, col) cells of the recognised objects.
    min_cells: smallest segment kept, in cells. push_height_m: contact height
    above the shelf floor, metres. push_offset: 0 pushes the middle of the
    segment's width, 1 its edge (see the module docstring). push_depth_m:
    how far past the segment's near edge the contact point lies, metres (a
    segment from invalid depth starts at a near bound of the face, and a
    guarded push stops at the first touch anyway).
    """
    if gmap.camera_xy is None:
        raise ValueError("the grid map has no camera position yet: call update() first")
    unknown = unexplained_obstacles(gmap, footprints, explain_margin_cells).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(unknown, connectivity=8)
    found = []
    for label in range(1, n):
        if stats[label, cv2.CC_STAT_AREA] < min_cells:
            continue
        cells = np.argwhere(labels == label).astype(np.int64)
        xy = gmap.xy_of(cells)
        mean = xy.mean(axis=0)
        ahead = mean - gmap.camera_xy
        ahead /= max(float(np.linalg.norm(ahead)), 1e-12)
        right = np.array([ahead[1], -ahead[0]])  # the camera's right in the top view
        lateral = (xy - mean) @ right
        aim = push_offset * float(lateral.max())
        near_aim = np.abs(lateral - aim) <= np.abs(lateral - aim).min() + gmap.cell_m / 2.0
        dist = np.where(near_aim, np.linalg.norm(xy - gmap.camera_xy, axis=1), np.inf)
        hit = xy[int(np.argmin(dist))]
        away = hit - gmap.camera_xy
        away /= max(float(np.linalg.norm(away)), 1e-12)
        face = hit - away * (gmap.cell_m / 2.0)
        contact = face + away * push_depth_m
        found.append(
            (
                float(contact[1]),
                cells,
                np.array([contact[0], contact[1], push_height_m]),
                np.array([away[0], away[1], 0.0]),
                len(cells) * gmap.cell_area_m2,
                np.array([face[0], face[1], push_height_m]),
            )
        )
    found.sort(key=lambda f: f[0])
    return tuple(
        Segment(segment_id=i, cells=cells, contact_shelf=contact, push_dir_shelf=direction, area_m2=area,
                face_shelf=face)
        for i, (_, cells, contact, direction, area, face) in enumerate(found)
    )


def clear_point(seg: Segment, height_m: float) -> np.ndarray:
    """(3,) metres, shelf frame: where the arm takes an unknown thing it clears.

    The segment's camera-facing face (its contact point if the face is
    unknown) at ``height_m`` above the floor.
    """
    face = np.asarray(seg.face_shelf if seg.face_shelf is not None else seg.contact_shelf, dtype=np.float64)
    return np.array([face[0], face[1], height_m])
