"""The pictures a person reads: the step's top view and the labels on the left image."""

from __future__ import annotations

import numpy as np

from clutter_search.drawing import draw_labels
from clutter_search.gridmap import STATE_COLOURS_BGR, CellState
from clutter_search.interfaces import Detection, Done, ObjectLocation, Push, Remove, Segment
from clutter_search.top_view import LEGEND, MOTION_BGR, annotate_top_view, describe, motion_path

PX_PER_M = 400.0  # 2.5 mm per pixel: a 0.6 x 0.4 m shelf is 240 x 160 px


def _loc(name: str, x: float, y: float) -> ObjectLocation:
    det = Detection(name, 0, 0.0, 20, np.zeros((4, 2)), (0.0, 0.0))
    return ObjectLocation(det, np.zeros(3), np.array([x, y, 0.1]), False)


def _px(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, dtype=float)
    return np.stack([xy[..., 0] * PX_PER_M, 160 - xy[..., 1] * PX_PER_M], axis=-1)


def _map() -> np.ndarray:
    image = np.zeros((160, 240, 3), np.uint8)
    image[:] = STATE_COLOURS_BGR[CellState.OBSERVED]
    image[:80] = STATE_COLOURS_BGR[CellState.HIDDEN]
    return image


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


def test_the_top_view_has_the_legend_the_scale_the_motion_and_keeps_the_map():
    locs = [_loc("tea_box", 0.2, 0.1), _loc("milk_carton", 0.22, 0.1)]  # 2 cm apart: labels would collide
    path = motion_path(Remove("tea_box#0"), locs, (), push_distance_m=0.02, clear_point=None)
    out = annotate_top_view(_map(), _px, title="step 1: next: remove tea_box#0", locations=locs,
                            motion_shelf=path, px_per_m=PX_PER_M, camera_x_m=0.3)
    top = 30
    grid = out[top:top + 320, :480]  # the map, drawn 2x
    # the map's colours are kept where nothing is drawn over them
    assert np.all(grid[10, 200] == STATE_COLOURS_BGR[CellState.HIDDEN])
    assert np.all(grid[300, 40] == STATE_COLOURS_BGR[CellState.OBSERVED])
    # the motion: magenta from the front edge up to the face, at the face's x (0.2 m -> 160 px drawn 2x)
    magenta = np.argwhere(np.all(np.abs(grid.astype(int) - MOTION_BGR) < 30, axis=2))
    assert abs(np.median(magenta[:, 1]) - 0.2 * PX_PER_M * 2) < 3
    assert magenta[:, 0].max() >= 317 and abs(magenta[:, 0].min() - (320 - 0.1 * PX_PER_M * 2)) < 12
    # the legend on the right shows every cell colour, and the 10 cm scale bar is 80 px long
    panel = out[:, 480:]
    for state, _ in LEGEND:
        colour = STATE_COLOURS_BGR[state]
        assert np.any(np.all(panel == colour, axis=2)), state
    dark_rows = [r for r in range(panel.shape[0]) if np.count_nonzero(np.all(panel[r] < 60, axis=1)) >= 80]
    assert dark_rows  # the scale bar (10 cm at 800 px/m drawn)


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
