"""The pictures a person reads: the step's top view and the labels on the left image."""

from __future__ import annotations

import numpy as np

from clutter_search.drawing import draw_labels
from clutter_search.gridmap import STATE_COLOURS_BGR, CellState
from clutter_search.interfaces import Detection, Done, ObjectLocation, Push, Remove, Segment
from clutter_search.top_view import LEGEND, describe, motion_path

def _loc(name: str, x: float, y: float) -> ObjectLocation:
    det = Detection(name, 0, 0.0, 20, np.zeros((4, 2)), (0.0, 0.0))
    return ObjectLocation(det, np.zeros(3), np.array([x, y, 0.1]), False)


def test_the_next_removal_runs_from_the_open_front_to_the_face_and_pushes_go_on_along_their_direction():
    locs = [_loc("tea_box", 0.2, 0.1)]
    assert np.allclose(motion_path(Remove("tea_box#0"), locs, (), push_distance_m=0.02, clear_point=None),
                       [[0.2, 0.0, 0.1], [0.2, 0.1, 0.1]])
    seg = Segment(3, np.zeros((0, 2)), np.array([0.3, 0.15, 0.04]), np.array([0.0, 1.0, 0.0]), 0.002)
    path = motion_path(Push(3), [], [seg], push_distance_m=0.05, clear_point=None)
    assert np.allclose(path, [[0.3, 0.0, 0.04], [0.3, 0.15, 0.04], [0.3, 0.20, 0.04]])
    assert motion_path(Done(), locs, [seg], push_distance_m=0.02, clear_point=None) is None
    assert motion_path(Remove("gone#0"), locs, (), push_distance_m=0.02, clear_point=None) is None
    assert describe(Remove("tea_box#0")) == "next: remove tea_box#0" and describe(Done()).startswith("done:")


def _count(image: np.ndarray, rgb: tuple[float, float, float], tol: int = 30) -> int:
    bgr = np.array([rgb[2], rgb[1], rgb[0]]) * 255
    return int(np.count_nonzero(np.all(np.abs(image.astype(float) - bgr) < tol, axis=2)))


def test_the_top_view_shows_the_cells_footprints_segments_and_the_next_motion():
    from matplotlib.colors import to_rgb

    from clutter_search.top_view import FOOTPRINT_COLOUR, MOTION_COLOUR, MapPicture, draw_top_view

    states = np.full((80, 120), CellState.OBSERVED, np.uint8)
    states[40:] = CellState.HIDDEN
    states[38:40, 30:60] = CellState.OBSTACLE
    scene = MapPicture(states, 0.005, 0.6, 0.4, np.array([0.3, -0.62]), np.array([[-0.5, 0.866], [0.5, 0.866]]))
    locs = [_loc("tea_box", 0.2, 0.19)]
    seg_cells = np.array([[r, c] for r in range(50, 60) for c in range(90, 100)])
    seg = Segment(1, seg_cells, np.array([0.475, 0.25, 0.04]), np.array([0.0, 1.0, 0.0]), 0.0025)
    path = motion_path(Remove("tea_box#0"), locs, (), push_distance_m=0.02, clear_point=None)
    bare = draw_top_view(scene, title="step 1")
    full = draw_top_view(scene, title="step 1: next: remove tea_box#0", locations=locs,
                         sizes={"tea_box": (0.125, 0.065, 0.078)}, yaw_of=lambda loc: 0.3, segments=[seg],
                         motion_shelf=path, order=["tea_box#0"])
    assert full.shape == bare.shape and full.dtype == np.uint8 and full.shape[2] == 3
    for state, _ in LEGEND:  # every cell colour in the map or its legend
        b, g, r = STATE_COLOURS_BGR[state]
        assert _count(full, (r / 255, g / 255, b / 255), tol=8) > 20, state
    # what the overlays add: the footprint, the segment's outline, the motion's arrow
    assert _count(full, to_rgb(FOOTPRINT_COLOUR)) > _count(bare, to_rgb(FOOTPRINT_COLOUR)) + 100
    assert _count(full, to_rgb("orange")) > _count(bare, to_rgb("orange")) + 50
    assert _count(full, to_rgb(MOTION_COLOUR)) > _count(bare, to_rgb(MOTION_COLOUR)) + 50


def test_a_footprint_lies_behind_the_face_turned_by_its_yaw():
    from clutter_search.top_view import footprint_corners

    corners = footprint_corners(np.array([0.2, 0.1, 0.05]), (0.12, 0.06, 0.08), 0.0)
    assert np.allclose(sorted(corners[:, 0]), [0.14, 0.14, 0.26, 0.26])
    assert np.allclose(sorted(corners[:, 1]), [0.1, 0.1, 0.16, 0.16])  # the face is the front edge
    turned = footprint_corners(np.array([0.2, 0.1, 0.05]), (0.12, 0.06, 0.08), np.pi / 2)
    assert np.allclose(turned.mean(axis=0), [0.2 - 0.03, 0.1])  # the centre half the depth behind the face


def test_labels_placed_near_each_other_do_not_overlap():
    canvas = np.full((200, 300, 3), 255, np.uint8)
    boxes = draw_labels(canvas, [("milk_carton#0 15deg", (150.0, 120.0), (0, 200, 0)),
                                 ("juice_carton#0 12deg", (160.0, 122.0), (0, 200, 0)),
                                 ("tea_box#0 3deg", (140.0, 118.0), (0, 0, 230))])
    assert len(boxes) == 3
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1], (a, b)
        assert 0 <= a[0] and a[2] <= 300 and 0 <= a[1]
