"""How far the map knows an approach free (approach_free.free_to_m) and where each arm's fast stretch ends
(approach_plan.guard_distance_m), on hand-built top-view maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutter_search.approach_free import free_to_m
from clutter_search.approach_plan import guard_distance_m, turned
from clutter_search.gridmap import CellState
from clutter_search.interfaces import ShelfGeometry
from clutter_search.search_state import GridMapper

CELL_M = 0.005
MARGIN_M = 0.02
HALF_DIAGONAL_M = CELL_M * math.sqrt(0.5)
INTO = np.array([0.0, 1.0, 0.0])


def free_map(rows: int = 80, cols: int = 120) -> np.ndarray:
    """A 0.40 m deep, 0.60 m wide map seen free everywhere."""
    return np.full((rows, cols), CellState.OBSERVED, dtype=np.uint8)


def cell_at(x_m: float, y_m: float) -> tuple[int, int]:
    return int(y_m // CELL_M), int(x_m // CELL_M)


def test_a_map_seen_free_everywhere_is_free_to_the_back_wall_less_the_margin():
    assert free_to_m(free_map(), CELL_M, np.array([0.30, 0.25, 0.08]), INTO, MARGIN_M) == pytest.approx(0.40 - MARGIN_M)


@pytest.mark.parametrize("state", [CellState.OBSTACLE, CellState.HIDDEN, CellState.UNOBSERVED])
def test_the_way_ends_a_margin_before_the_first_cell_that_is_not_free(state):
    states = free_map()
    r, c = cell_at(0.3025, 0.2025)
    states[r, c] = state
    states[r + 10, c] = state  # a farther one changes nothing
    point = np.array([0.3025, 0.30, 0.08])
    expected = (r + 0.5) * CELL_M - HALF_DIAGONAL_M - MARGIN_M
    assert free_to_m(states, CELL_M, point, INTO, MARGIN_M) == pytest.approx(expected)


def test_the_targets_own_face_ends_the_way_just_before_it():
    states = free_map()
    face_y = 0.20
    states[int(face_y / CELL_M):, 50:70] = CellState.OBSTACLE  # the object, and what it hides behind
    free = free_to_m(states, CELL_M, np.array([0.30, face_y, 0.08]), INTO, MARGIN_M)
    assert face_y - MARGIN_M - CELL_M < free < face_y - MARGIN_M


@pytest.mark.parametrize(("offset_m", "counts"), [(0.0, True), (MARGIN_M, True), (MARGIN_M + 0.006, False)])
def test_a_cell_beside_the_line_counts_within_the_tools_margin_only(offset_m, counts):
    states = free_map()
    states[cell_at(0.3025 + offset_m, 0.1025)] = CellState.OBSTACLE
    free = free_to_m(states, CELL_M, np.array([0.3025, 0.30, 0.08]), INTO, MARGIN_M)
    assert (free < 0.10) == counts, free


def test_nothing_known_past_the_opening_is_zero_free():
    states = np.zeros((80, 120), dtype=np.uint8)  # unobserved: no ray has touched the map
    assert free_to_m(states, CELL_M, np.array([0.30, 0.25, 0.08]), INTO, MARGIN_M) == 0.0


def test_an_oblique_approach_is_measured_along_its_top_view_from_where_it_crosses_the_opening():
    states = free_map()
    direction = np.array([0.5, 1.0, 0.3])  # the z component is no part of a top view
    u = direction[:2] / np.linalg.norm(direction[:2])
    point = np.array([0.25, 0.30, 0.08])
    opening = point[:2] - u * point[1] / u[1]
    blocked_xy = opening + u * 0.15
    r, c = cell_at(*blocked_xy)
    states[r, c] = CellState.HIDDEN
    centre = np.array([(c + 0.5) * CELL_M, (r + 0.5) * CELL_M])
    expected = float((centre - opening) @ u) - HALF_DIAGONAL_M - MARGIN_M
    assert free_to_m(states, CELL_M, point, direction, MARGIN_M) == pytest.approx(expected)
    # no obstacle: free until the line leaves the map, through the back wall here (y = 0.40 m) ...
    assert free_to_m(free_map(), CELL_M, point, direction, MARGIN_M) == pytest.approx(0.40 / u[1] - MARGIN_M)
    # ... or where the tool's corridor reaches the right wall (x = 0.60 m) for a line turned further
    assert free_to_m(free_map(), CELL_M, np.array([0.55, 0.30, 0.08]), np.array([1.0, 1.0, 0.0]),
                     MARGIN_M) == pytest.approx((0.35 - MARGIN_M) * math.sqrt(2.0) - MARGIN_M)


@pytest.mark.parametrize("x_m", [-0.03, 0.01, 0.59, 0.63])
def test_a_way_in_beside_or_outside_a_side_wall_is_not_known_free(x_m):
    # the map knows nothing of the tool's corridor there (detections may lie up to 5 cm outside the compartment)
    assert free_to_m(free_map(), CELL_M, np.array([x_m, 0.30, 0.08]), INTO, MARGIN_M) == 0.0
    assert free_to_m(free_map(), CELL_M, np.array([0.30, 0.30, 0.08]), INTO, MARGIN_M) > 0.3


def test_a_direction_out_of_the_shelf_is_not_free():
    for direction in ([1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]):
        assert free_to_m(free_map(), CELL_M, np.array([0.3, 0.2, 0.1]), np.array(direction), MARGIN_M) == 0.0


def test_the_mapper_knows_nothing_before_its_first_frame():
    mapper = GridMapper(ShelfGeometry(), {})
    assert mapper.free_to_m(np.array([0.3, 0.2, 0.1]), INTO) is None


# ---------------------------------------------------------------- where the fast stretch ends


def test_the_fast_stretch_ends_at_the_pre_touch_pose_when_the_way_is_known_free_that_far():
    point = np.array([0.30, 0.20, 0.08])
    assert guard_distance_m(point, INTO, INTO, 0.07, 0.18) == pytest.approx(0.07)
    assert guard_distance_m(point, INTO, INTO, 0.07, 0.13) == pytest.approx(0.07)  # exactly there


def test_the_fast_stretch_ends_where_the_known_free_way_ends_or_at_the_opening():
    point = np.array([0.30, 0.20, 0.08])
    assert guard_distance_m(point, INTO, INTO, 0.07, 0.05) == pytest.approx(0.15)
    assert guard_distance_m(point, INTO, INTO, 0.07, 0.0) == pytest.approx(0.20)
    assert guard_distance_m(point, INTO, INTO, 0.07, None) == pytest.approx(0.20)  # no map: guarded from the opening


def test_a_point_nearer_the_front_than_the_gap_has_its_pre_touch_pose_outside_the_shelf():
    assert guard_distance_m(np.array([0.30, 0.03, 0.08]), INTO, INTO, 0.07, None) == pytest.approx(0.07)


def test_a_turned_candidate_does_not_use_the_free_way_measured_on_the_commanded_line():
    point = np.array([0.30, 0.20, 0.08])
    d = turned(INTO, 15.0, 0.0)
    assert guard_distance_m(point, d, INTO, 0.07, 0.18) == pytest.approx(0.20 / d[1])
    # everything known free (the real arm's path checks follow the line so): fast to the pre-touch pose
    assert guard_distance_m(point, d, INTO, 0.07, math.inf) == pytest.approx(0.07)


def test_a_tilted_candidate_on_the_commanded_heading_uses_it_along_its_longer_line():
    point = np.array([0.30, 0.20, 0.04])
    d = turned(INTO, 0.0, -15.0)
    along_point = 0.20 / d[1]
    free_top_view = 0.10
    assert guard_distance_m(point, d, INTO, 0.04, free_top_view) == pytest.approx(
        along_point - free_top_view / math.cos(math.radians(15.0)))
