"""Unknown segments on synthetic depth: found, explained by footprints, filtered by size."""

import numpy as np
import pytest

from clutter_search.gridmap import GridMap
from clutter_search.gridmap_occlusion import footprint_cells, hidden_regions
from clutter_search.segments import find_segments
from shelf_scene import SHELF, camera_pose, render_depth

KNOWN = ((0.12, 0.20), (0.10, 0.16), (0.0, 0.15))
UNKNOWN = ((0.38, 0.44), (0.20, 0.25), (0.0, 0.12))


@pytest.fixture(scope="module")
def scene():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [KNOWN, UNKNOWN]), cam2shelf)
    known = {"box#0": footprint_cells(gmap, np.array([0.16, 0.10]), (0.08, 0.06))}
    return gmap, known


def test_unexplained_box_is_one_segment_pushed_from_its_front(scene):
    gmap, known = scene
    (seg,) = find_segments(gmap, known)
    (x0, x1), (y0, _), _ = UNKNOWN
    assert seg.segment_id == 0
    assert x0 <= seg.contact_shelf[0] <= x1
    assert seg.contact_shelf[1] == pytest.approx(y0, abs=0.006)
    assert seg.contact_shelf[2] == pytest.approx(0.05)
    assert np.linalg.norm(seg.push_dir_shelf) == pytest.approx(1.0)
    assert seg.push_dir_shelf[1] > 0.9 and seg.push_dir_shelf[2] == 0.0
    xy = gmap.xy_of(seg.cells)
    assert np.all((xy[:, 0] > x0 - 0.01) & (xy[:, 0] < x1 + 0.01))
    assert seg.area_m2 == pytest.approx(len(seg.cells) * gmap.cell_area_m2)


def test_without_footprints_both_boxes_are_segments_front_most_first(scene):
    gmap, _ = scene
    segs = find_segments(gmap, {})
    assert [s.segment_id for s in segs] == [0, 1]
    assert segs[0].contact_shelf[1] < segs[1].contact_shelf[1]
    assert KNOWN[0][0] <= segs[0].contact_shelf[0] <= KNOWN[0][1]


def test_footprints_explain_everything_and_size_filter(scene):
    gmap, known = scene
    both = dict(known, unknown=footprint_cells(gmap, np.array([0.41, 0.20]), (0.06, 0.05)))
    assert find_segments(gmap, both) == ()
    (seg,) = find_segments(gmap, known)
    assert find_segments(gmap, known, min_cells=len(seg.cells) + 1) == ()
    assert len(find_segments(gmap, known, min_cells=len(seg.cells))) == 1


def test_segments_need_a_camera():
    with pytest.raises(ValueError, match="update"):
        find_segments(GridMap(SHELF), {})


def test_surface_just_in_front_of_a_footprint_is_explained_by_it():
    # Localisation put the box 2 cm too deep: its face lies in front of the footprint.
    cam2shelf = camera_pose()
    depth = render_depth(cam2shelf, [KNOWN])
    deep = {"box#0": None}
    for explain_range_m, expected in ((0.03, 0), (0.0, 1)):
        gmap = GridMap(SHELF, explain_range_m=explain_range_m)
        gmap.update(depth, cam2shelf)
        deep["box#0"] = footprint_cells(gmap, np.array([0.16, 0.12]), (0.08, 0.06))
        assert len(find_segments(gmap, deep)) == expected
        regions = hidden_regions(gmap, deep)
        if expected == 0:
            assert [r.occluders for r in regions] == [frozenset({"box#0"})]


def test_washed_out_box_is_a_segment_unless_a_footprint_explains_it():
    # The glossy box gives no depth at all; the known box beside it is textured.
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [KNOWN, UNKNOWN], washed_out=(1,)), cam2shelf)
    known = {"box#0": footprint_cells(gmap, np.array([0.16, 0.10]), (0.08, 0.06))}
    (seg,) = find_segments(gmap, known)
    (x0, x1), (y0, _), _ = UNKNOWN
    assert x0 <= seg.contact_shelf[0] <= x1
    assert seg.contact_shelf[1] == pytest.approx(y0, abs=0.011)  # the floor in front of its base
    assert seg.push_dir_shelf[1] > 0.9
    explained = dict(known, glossy=footprint_cells(gmap, np.array([0.41, 0.20]), (0.06, 0.05)))
    assert find_segments(gmap, explained) == ()
    # The thesis's map (invalid depth ignored) sees no obstacle there at all.
    thesis = GridMap(SHELF, invalid_min_height_m=None)
    thesis.update(render_depth(cam2shelf, [KNOWN, UNKNOWN], washed_out=(1,)), cam2shelf)
    assert find_segments(thesis, known) == ()


def test_washed_out_known_box_makes_no_segment():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [KNOWN], washed_out=(0,)), cam2shelf)
    assert len(find_segments(gmap, {})) == 1
    assert find_segments(gmap, {"box#0": footprint_cells(gmap, np.array([0.16, 0.10]), (0.08, 0.06))}) == ()


def test_contact_is_off_centre_so_the_push_turns_the_object(scene):
    gmap, known = scene
    (x0, x1), (y0, _), _ = UNKNOWN
    middle = (x0 + x1) / 2
    (centred,) = find_segments(gmap, known, push_offset=0.0)
    (turning,) = find_segments(gmap, known, push_offset=0.5)  # half-way to the right edge, seen from the camera
    assert centred.contact_shelf[0] == pytest.approx(middle, abs=0.005)
    assert turning.contact_shelf[0] == pytest.approx(middle + (x1 - x0) / 4, abs=0.006)
    assert turning.contact_shelf[1] == pytest.approx(y0, abs=0.006)


def test_contact_depth_moves_the_contact_along_the_push(scene):
    gmap, known = scene
    (edge,) = find_segments(gmap, known)
    (deep,) = find_segments(gmap, known, push_depth_m=0.03)
    np.testing.assert_allclose(deep.contact_shelf - edge.contact_shelf, 0.03 * edge.push_dir_shelf, atol=1e-12)
