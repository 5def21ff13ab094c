"""How far into the shelf the top-view map knows an approach line free: where the arm may still move fast.

Both arms move at move speed only through space the map has seen free and
cover the rest of the way to the pre-touch pose under contact detection at
touch speed (``approach_plan.guard_distance_m``). The loop computes the free
distance here from the step's map and hands it to the arm with the action
(``Arm.remove`` / ``Arm.push``, keyword ``free_to_m``).

Frames and units: shelf frame, metres; grid cells (row, col) as
``clutter_search.gridmap`` (row along shelf y, col along shelf x, row 0 at
the open front). The distance is measured along the approach line's top-view
projection from where the line crosses the opening (y = 0).
"""

from __future__ import annotations

import math

import numpy as np

from clutter_search.gridmap import CellState


def free_to_m(
    states: np.ndarray, cell_m: float, point_shelf: np.ndarray, direction_shelf: np.ndarray, margin_m: float
) -> float:
    """Metres along the approach to point_shelf from the opening that the map knows free for the tool.

    states: (rows, cols) uint8 ``CellState`` of the map, cells cell_m
    metres. point_shelf: (3,) m, the point the approach ends at (a face, a
    push's contact). direction_shelf: (3,), the way the tool comes in; only
    its top-view heading counts (the map is a top view of the height slab).
    margin_m: the tool's radius and slack.

    Only OBSERVED cells are free: obstacle, hidden and unobserved ones are
    not. The way is free up to the first cell that is not free whose square
    comes within margin_m of the line (its centre within margin_m plus half
    a cell diagonal), less margin_m, and never past the map's edge (the
    back or a side wall), less margin_m; at a side wall the tool's corridor
    (margin_m either side of the line) ends it, so a line that enters the
    shelf within margin_m of a side wall, or outside it, is free for 0 m.
    The target's own face ends it too, so the free distance stops margin_m
    and about a cell before the face. Space in front of the opening (y < 0)
    is not on the map and counts as free (the arms check their routes there
    against the cabinet). Returns >= 0; 0 when the map knows nothing free
    past the opening, and for a direction that does not point into the shelf
    (the arm refuses such an approach itself).
    """
    point = np.asarray(point_shelf, dtype=np.float64).reshape(3)
    d = np.asarray(direction_shelf, dtype=np.float64).reshape(3)
    heading = d[:2]
    norm = float(np.linalg.norm(heading))
    if not (math.isfinite(norm) and norm > 1e-9 and heading[1] / norm > 1e-6):
        return 0.0
    u = heading / norm
    opening = point[:2] - u * (point[1] / u[1])
    rows, cols = states.shape
    width = cols * cell_m
    if not margin_m <= opening[0] <= width - margin_m:
        return 0.0  # the tool's corridor starts beside the map: nothing known about it
    # where the line leaves the map: through the back wall (y = rows * cell_m), or where the corridor
    # reaches a side wall
    ends = [(rows * cell_m - opening[1]) / u[1]]
    if u[0] > 1e-12:
        ends.append((width - margin_m - opening[0]) / u[0])
    elif u[0] < -1e-12:
        ends.append((opening[0] - margin_m) / -u[0])
    free = min(ends)
    r, c = np.nonzero(states != CellState.OBSERVED)
    if len(r):
        rel = np.stack([(c + 0.5) * cell_m, (r + 0.5) * cell_m], axis=1) - opening
        along = rel @ u
        across = np.abs(rel @ np.array([-u[1], u[0]]))
        half_diagonal = cell_m * math.sqrt(0.5)
        near = across <= margin_m + half_diagonal
        if np.any(near):
            free = min(free, float(np.min(along[near])) - half_diagonal)
    return max(0.0, free - margin_m)
