"""Grid map on synthetic depth images of a shelf with boxes: rays, states, what-if areas."""

import numpy as np
import pytest

from clutter_search.gridmap import CellState, GridMap
from clutter_search.gridmap_kernels import bresenham_rays
from clutter_search.gridmap_occlusion import (
    area_behind_segments,
    explained_masks,
    footprint_cells,
    hidden_regions,
    occluder_sets,
    revealed_area,
)
from clutter_search.interfaces import ShelfGeometry
from shelf_scene import BOX, SHELF, camera_pose, render_depth


def shadow_of(gmap, box, camera_xy):
    """Cells whose centre the top-view line from the camera reaches through the box (box excluded)."""
    rows, cols = np.mgrid[0 : gmap.shape[0], 0 : gmap.shape[1]]
    xy = gmap.xy_of(np.stack([rows, cols], axis=-1))
    (x0, x1), (y0, y1), _ = box
    inside = (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
    # Entering the box's front face y = y0 between x0 and x1 (the camera is in front of it).
    t = (y0 - camera_xy[1]) / (xy[..., 1] - camera_xy[1])
    x_at = camera_xy[0] + t * (xy[..., 0] - camera_xy[0])
    crosses = (xy[..., 1] > y0) & (x_at >= x0) & (x_at <= x1)
    return crosses & ~inside, inside


def scalar_bresenham(r0, c0, r1, c1, n_steps):
    """The thesis's 4.0.4 loop, stepping towards the end cell (no endpoint swap)."""
    steep = abs(r1 - r0) > abs(c1 - c0)
    x0, y0, x1, y1 = (r0, c0, r1, c1) if steep else (c0, r0, c1, r1)
    dx, dy = abs(x1 - x0), abs(y1 - y0)
    xs, ys = (1 if x1 >= x0 else -1), (1 if y1 >= y0 else -1)
    error, x, y, out = dx // 2, x0, y0, []
    for _ in range(n_steps):
        out.append((x, y) if steep else (y, x))
        error -= dy
        if error < 0:
            y += ys
            error += dx
        x += xs
    return out


def test_vectorised_bresenham_matches_the_scalar_loop():
    rng = np.random.default_rng(0)
    start = (-7, 13)
    ends = rng.integers(-40, 40, size=(300, 2))
    ends = ends[(ends[:, 0] != start[0]) | (ends[:, 1] != start[1])]
    rows, cols, end_step = bresenham_rays(start, ends, 90)
    for i, (r1, c1) in enumerate(ends):
        ref = scalar_bresenham(start[0], start[1], int(r1), int(c1), 90)
        assert list(zip(rows[i].tolist(), cols[i].tolist())) == ref
        assert (rows[i, end_step[i]], cols[i, end_step[i]]) == (r1, c1)


def reference_add_surfaces(gmap, surfaces_xy):
    """add_surfaces' evidence from the vectorised rays of bresenham_rays (the numpy version)."""
    from clutter_search.gridmap_kernels import HIDDEN, OBSERVED, OBSTACLE

    start = tuple(int(v) for v in gmap.cell_of(gmap.camera_xy))
    ends = gmap.cell_of(surfaces_xy)
    moved = (ends[:, 0] != start[0]) | (ends[:, 1] != start[1])
    surfaces_xy, ends = surfaces_xy[moved], ends[moved]
    m = gmap.wall_margin_m
    x, y = surfaces_xy[:, 0], surfaces_xy[:, 1]
    wall = (x < m) | (x > gmap.shelf.width_m - m) | (y > gmap.shelf.depth_m - m)
    away = surfaces_xy - gmap.camera_xy
    away /= np.linalg.norm(away, axis=1, keepdims=True)
    far = gmap.cell_of(gmap.camera_xy + away * (gmap._steps_to_leave(start) + 2) * gmap.cell_m * 1.5)
    rows, cols, _ = bresenham_rays(start, far, int(np.abs(far - np.array(start)).max()) + 1)
    steep = np.abs(far[:, 0] - start[0]) > np.abs(far[:, 1] - start[1])
    end = np.where(steep, np.abs(ends[:, 0] - start[0]), np.abs(ends[:, 1] - start[1]))[:, None]
    k, wall = np.arange(rows.shape[1])[None, :], wall[:, None]
    channel = np.full(rows.shape, -1)
    channel[(k < end) | ((k == end) & wall)] = OBSERVED
    channel[(k == end) & ~wall] = OBSTACLE
    channel[(k > end) & ~wall] = HIDDEN
    keep = (channel >= 0) & gmap.inside(rows, cols)
    flat = (rows[keep] * gmap.shape[1] + cols[keep]) * 3 + channel[keep]
    return np.bincount(flat, minlength=gmap.evidence.size).reshape(gmap.evidence.shape).astype(np.float32)


@pytest.mark.parametrize("camera_xy", [(0.30, -0.62), (-0.20, -0.10), (0.31, 0.12), (0.75, 0.45)])
def test_ray_kernels_match_bresenham_rays(camera_xy):
    """add_surfaces and occluder_sets walk the rays of bresenham_rays, in front of, beside and inside the map."""
    from clutter_search.gridmap_occlusion import _MAX_KNOWN_OCCLUDERS

    rng = np.random.default_rng(3)
    gmap = GridMap(SHELF)
    gmap.camera_xy = np.array(camera_xy)
    surfaces = rng.uniform([0.0, 0.0], [SHELF.width_m, SHELF.depth_m], size=(400, 2))
    surfaces[:40, 1] = SHELF.depth_m - 0.01  # back wall
    surfaces[40:50] = gmap.camera_xy + 1e-4  # the camera's own cell: no ray
    gmap.add_surfaces(surfaces)
    np.testing.assert_array_equal(gmap.evidence, reference_add_surfaces(gmap, surfaces))

    # Occluders: the OR of the cells' bits before each hidden cell on its ray.
    gmap.evidence[:] = rng.integers(0, 3, size=gmap.evidence.shape)
    footprints = {f"box#{i}": footprint_cells(gmap, rng.uniform([0.05, 0.05], [0.55, 0.35]), (0.05, 0.04), 0.3 * i)
                  for i in range(4)}
    cells, sets, codes = occluder_sets(gmap, footprints, margin_cells=1)
    states = gmap.states()
    bits = np.zeros(gmap.shape, dtype=np.int64)
    explained = np.zeros(gmap.shape, dtype=bool)
    for i, (_, mask) in enumerate(sorted(explained_masks(gmap, footprints, 1).items())):
        bits[mask] |= 1 << i
        explained |= mask
    unknown = np.int64(1) << _MAX_KNOWN_OCCLUDERS
    bits[(states == CellState.OBSTACLE) & ~explained] |= unknown
    start = tuple(int(v) for v in gmap.cell_of(gmap.camera_xy))
    assert len(cells) > 100
    rows, cols, end_step = bresenham_rays(start, cells, int(np.abs(cells - np.array(start)).max()) + 1)
    on = gmap.inside(rows, cols) & (np.arange(rows.shape[1])[None, :] < end_step[:, None])
    crossed = np.where(on, bits[np.clip(rows, 0, gmap.shape[0] - 1), np.clip(cols, 0, gmap.shape[1] - 1)], 0)
    expected = np.bitwise_or.reduce(crossed, axis=1)
    expected[expected & unknown != 0] = 0
    np.testing.assert_array_equal(codes, expected)
    assert set(sets) == set(np.unique(expected).tolist())


def test_box_hides_its_shadow_wedge_and_reveals_it_as_v_a():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF, 0.005)
    gmap.update(render_depth(cam2shelf, [BOX]), cam2shelf)
    wedge, inside = shadow_of(gmap, BOX, cam2shelf[:2, 3])
    states = gmap.states()
    hidden = (states == CellState.HIDDEN) & ~inside
    iou = np.count_nonzero(hidden & wedge) / np.count_nonzero(hidden | wedge)
    assert iou > 0.95
    # The box's front face is obstacle; the floor in front of it observed.
    front_row = int(BOX[1][0] / 0.005)
    assert np.all(states[front_row, 52:64] == CellState.OBSTACLE)
    assert np.all(states[5:front_row - 2, 55:65] == CellState.OBSERVED)

    footprint = footprint_cells(gmap, np.array([0.29, 0.12, 0.07]), (0.08, 0.06), 0.0)
    fp_mask = gmap.mask_of(footprint)
    assert np.count_nonzero(fp_mask & inside) / np.count_nonzero(fp_mask | inside) > 0.85
    v_a = revealed_area(gmap, {"box#0": footprint}, "box#0")
    assert v_a == pytest.approx(np.count_nonzero(wedge) * gmap.cell_area_m2, rel=0.05)
    regions = hidden_regions(gmap, {"box#0": footprint})
    assert {r.occluders for r in regions} <= {frozenset({"box#0"}), frozenset()}


def test_the_area_behind_an_unknown_thing_is_its_shadow_wedge():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF, 0.005)
    gmap.update(render_depth(cam2shelf, [BOX]), cam2shelf)
    wedge, inside = shadow_of(gmap, BOX, cam2shelf[:2, 3])
    thing = np.argwhere(gmap.states() == CellState.OBSTACLE)  # nothing known explains the box: one segment
    behind = area_behind_segments(gmap, {}, {7: thing, 9: thing[:0]})
    # Its shadow, and its own inside (no known footprint says it is occupied).
    shadow = (wedge | inside) & (gmap.states() == CellState.HIDDEN)
    assert behind[7] == pytest.approx(np.count_nonzero(shadow) * gmap.cell_area_m2, rel=0.05)
    assert behind[9] == 0.0
    # What a known object's footprint covers is not hidden area.
    footprint = footprint_cells(gmap, np.array([0.29, 0.24]), (0.08, 0.06), 0.0)
    assert area_behind_segments(gmap, {"tea#0": footprint}, {7: thing})[7] < behind[7] - 0.003


def test_empty_shelf_is_observed_up_to_the_walls():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF, 0.005)
    gmap.update(render_depth(cam2shelf, []), cam2shelf)
    s = gmap.stats()
    assert s["hidden_cells"] == 0 and s["obstacle_cells"] == 0
    assert s["observed_m2"] > 0.8 * SHELF.width_m * SHELF.depth_m
    assert s["observed_cells"] + s["unobserved_cells"] == s["cells"] == 80 * 120


def test_evidence_accumulates_over_frames():
    first, second = camera_pose(), camera_pose(x=0.42)
    depth1, depth2 = render_depth(first, [BOX]), render_depth(second, [BOX])
    one = GridMap(SHELF)
    one.update(depth1, first)
    two = GridMap(SHELF)
    two.update(depth1, first)
    two.update(depth1, first)
    np.testing.assert_array_equal(two.evidence, 2 * one.evidence)
    np.testing.assert_array_equal(two.states(), one.states())
    other = GridMap(SHELF)
    other.update(depth2, second)
    both = GridMap(SHELF)
    both.update(depth1, first)
    both.update(depth2, second)
    np.testing.assert_array_equal(both.evidence, one.evidence + other.evidence)
    assert both.stats()["frames"] == 2
    # Hidden in both views stays hidden; hidden in neither never becomes hidden.
    h1, h2, h12 = (m.states() == CellState.HIDDEN for m in (one, other, both))
    assert np.all(h12[h1 & h2]) and not np.any(h12 & ~(h1 | h2))
    assert np.count_nonzero(h1 & h2) > 100


def test_strongest_channel_rule_and_ties():
    gmap = GridMap(ShelfGeometry(0.02, 0.01, 0.1), 0.005)  # 2 x 4 cells
    gmap.evidence[0, 0] = (3, 1, 2)  # R G B
    gmap.evidence[0, 1] = (0, 5, 1)
    gmap.evidence[0, 2] = (1, 1, 4)
    gmap.evidence[0, 3] = (2, 2, 2)  # tie: obstacle wins
    gmap.evidence[1, 0] = (0, 3, 3)  # tie: hidden before observed
    states = gmap.states()
    assert states.tolist() == [
        [CellState.OBSTACLE, CellState.OBSERVED, CellState.HIDDEN, CellState.OBSTACLE],
        [CellState.HIDDEN, CellState.UNOBSERVED, CellState.UNOBSERVED, CellState.UNOBSERVED],
    ]


def test_image_colours_and_png(tmp_path):
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [BOX]), cam2shelf)
    image = gmap.to_image()
    assert image.shape == (80, 120, 3) and image.dtype == np.uint8
    states = gmap.states()[::-1]
    assert np.all(image[states == CellState.HIDDEN] == (230, 0, 0))
    assert np.all(image[states == CellState.OBSERVED] == (0, 200, 0))
    assert np.all(image[states == CellState.UNOBSERVED] == 0)
    path = gmap.to_png(tmp_path / "grid.png", scale=3)
    import cv2

    assert cv2.imread(str(path)).shape == (240, 360, 3)


def test_joint_occlusion_groups_cells_behind_both_objects():
    cam2shelf = camera_pose()
    near = ((0.26, 0.30), (0.08, 0.12), (0.0, 0.15))
    far = ((0.29, 0.35), (0.20, 0.24), (0.0, 0.15))
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [near, far]), cam2shelf)
    footprints = {
        "near#0": footprint_cells(gmap, np.array([0.28, 0.08]), (0.04, 0.04)),
        "far#0": footprint_cells(gmap, np.array([0.32, 0.20]), (0.06, 0.04)),
    }
    regions = {r.occluders: r for r in hidden_regions(gmap, footprints)}
    assert regions[frozenset({"near#0", "far#0"})].area_m2 > 0.002
    assert regions[frozenset({"near#0"})].area_m2 > 0.001
    assert regions[frozenset({"far#0"})].area_m2 > 0.001
    # Only the area behind one object alone is its V_A.
    assert revealed_area(gmap, footprints, "far#0") == pytest.approx(regions[frozenset({"far#0"})].area_m2)


def test_unknown_obstacle_hides_area_no_removal_reveals():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [BOX]), cam2shelf)
    regions = hidden_regions(gmap, {})
    assert len(regions) == 1 and regions[0].occluders == frozenset()
    assert regions[0].area_m2 > 0.01


def test_target_capacity_counts_only_where_the_target_fits():
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [BOX]), cam2shelf)
    footprints = {"box#0": footprint_cells(gmap, np.array([0.29, 0.12]), (0.08, 0.06))}
    (region,) = [r for r in hidden_regions(gmap, footprints) if r.occluders]
    small = hidden_regions(gmap, footprints, target_size_m=(0.02, 0.02))
    big = hidden_regions(gmap, footprints, target_size_m=(0.5, 0.5))
    assert region.target_capacity_m2 == region.area_m2
    (small_r,) = [r for r in small if r.occluders]
    (big_r,) = [r for r in big if r.occluders]
    assert 0 < small_r.target_capacity_m2 < small_r.area_m2
    assert big_r.target_capacity_m2 == 0.0


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="cell_m"):
        GridMap(SHELF, 0.0)
    with pytest.raises(ValueError, match="slab_z_m"):
        GridMap(SHELF, slab_z_m=(0.2, 0.1))
    with pytest.raises(ValueError, match="update"):
        hidden_regions(GridMap(SHELF), {})
    gmap = GridMap(SHELF)
    with pytest.raises(ValueError, match="4x4"):
        gmap.update(render_depth(camera_pose(), []), np.eye(3))


def _rot_x(angle_rad):
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = np.eye(4)
    out[1:3, 1:3] = [[c, -s], [s, c]]
    return out


@pytest.mark.parametrize("error", ["height", "pitch"])
def test_ransac_floor_absorbs_a_wrong_camera_pose(error):
    true_pose = camera_pose()
    depth = render_depth(true_pose, [BOX])
    wrong = true_pose.copy()
    if error == "height":
        wrong[2, 3] += 0.03  # every point looks 3 cm higher: the floor enters the slab
    else:
        wrong = _rot_x(np.deg2rad(5.0)) @ wrong  # shelf tilted 5 deg about x
    reference = GridMap(SHELF)
    reference.update(depth, true_pose)
    nominal = GridMap(SHELF)
    nominal.update(depth, wrong)
    fitted = GridMap(SHELF, floor="ransac")
    fitted.update(depth, wrong)
    ref_states = reference.states()
    assert np.mean(nominal.states() == ref_states) < 0.9
    assert np.mean(fitted.states() == ref_states) > 0.97
    normal, offset = fitted.floor_plane[:3], fitted.floor_plane[3]
    assert normal[2] > 0.99
    if error == "height":
        assert offset == pytest.approx(-0.03, abs=0.002)


def test_fit_floor_plane_rejects_walls_and_too_few_points():
    from clutter_search.gridmap import fit_floor_plane

    rng = np.random.default_rng(1)
    wall = np.column_stack([rng.uniform(0, 0.6, 500), np.full(500, 0.4), rng.uniform(0, 0.05, 500)])
    assert fit_floor_plane(wall) is None
    floor = np.column_stack([rng.uniform(0, 0.6, 500), rng.uniform(0, 0.4, 500), rng.normal(0.01, 0.001, 500)])
    plane = fit_floor_plane(np.vstack([floor, wall]))
    assert plane[2] > 0.999 and plane[3] == pytest.approx(-0.01, abs=0.001)
    assert fit_floor_plane(floor[:50]) is None


def test_washed_out_face_is_an_obstacle_hiding_its_wedge_not_free_space():
    cam2shelf = camera_pose()
    glossy = render_depth(cam2shelf, [BOX], washed_out=(0,))
    wedge, inside = shadow_of(GridMap(SHELF), BOX, cam2shelf[:2, 3])
    front_row = int(BOX[1][0] / 0.005)
    thesis = GridMap(SHELF, invalid_min_height_m=None)  # invalid depth ignored: the wall shows through
    thesis.update(glossy, cam2shelf)
    assert np.all(thesis.states()[front_row, 52:64] == CellState.OBSERVED)
    gmap = GridMap(SHELF)
    gmap.update(glossy, cam2shelf)
    states = gmap.states()
    # Its range comes from the first floor pixel in front of its base: at most a cell short.
    assert np.all(states[front_row - 1, 52:64] == CellState.OBSTACLE)
    assert np.all(states[5:front_row - 2, 55:65] == CellState.OBSERVED)
    hidden = (states == CellState.HIDDEN) & ~inside
    assert np.count_nonzero(hidden & wedge) / np.count_nonzero(hidden | wedge) > 0.9


def test_washed_out_face_without_floor_below_takes_the_nearer_side_neighbour():
    # A low box covers the glossy box's base; beside the glossy box, a nearer box on the left.
    glossy = ((0.25, 0.33), (0.20, 0.26), (0.0, 0.15))
    low = ((0.22, 0.36), (0.08, 0.12), (0.0, 0.04))
    left = ((0.17, 0.25), (0.14, 0.18), (0.0, 0.15))
    cam2shelf = camera_pose()
    gmap = GridMap(SHELF)
    gmap.update(render_depth(cam2shelf, [glossy, low, left], washed_out=(0,)), cam2shelf)
    states = gmap.states()
    # Columns through the glossy face right of the low box's view: nothing observed inside the glossy box.
    cells = footprint_cells(gmap, np.array([0.29, 0.20]), (0.08, 0.06))
    assert not np.any(states[cells[:, 0], cells[:, 1]] == CellState.OBSERVED)
    # The face is placed no farther than the left box's range (the nearer neighbour).
    obstacle_xy = gmap.xy_of(np.argwhere(states == CellState.OBSTACLE))
    in_face = (obstacle_xy[:, 0] > 0.27) & (obstacle_xy[:, 0] < 0.31)
    assert in_face.any() and np.all(obstacle_xy[in_face, 1] <= 0.205)


def test_texture_hole_in_the_back_wall_changes_nothing():
    cam2shelf = camera_pose()
    depth = render_depth(cam2shelf, [BOX])
    plain = GridMap(SHELF)
    plain.update(depth, cam2shelf)
    z, valid = depth.z_m.copy(), depth.valid.copy()
    hole = (slice(90, 125), slice(80, 120))  # back wall, left of the box, at slab height
    assert np.all(z[hole] > 0.6)
    z[hole], valid[hole] = np.nan, False
    holed = GridMap(SHELF)
    holed.update(type(depth)(z_m=z, valid=valid, K=depth.K), cam2shelf)
    assert holed.stats()["obstacle_cells"] == plain.stats()["obstacle_cells"]
    assert np.count_nonzero(holed.states() != plain.states()) < 0.005 * plain.states().size


def test_footprint_entirely_off_the_map_is_empty():
    gmap = GridMap(SHELF)
    for point in ([-0.5, 0.1], [0.3, -0.4], [0.9, 0.2], [0.3, 0.9]):
        cells = footprint_cells(gmap, np.array(point), (0.06, 0.05), 0.3)
        assert cells.shape == (0, 2) and cells.dtype == np.int64
    assert len(footprint_cells(gmap, np.array([-0.02, 0.1]), (0.06, 0.05))) > 0  # partly on


# ----------------------------------------------------------------------
# A real simulated frame: the search loop's stereo depth at full resolution
# ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_frame():
    """fridge-default as the loop sees it: noisy stereo depth, the rendered depth, ground truth."""
    from clutter_search.interfaces import DepthImage
    from clutter_search.perception_cycle import loop_depth
    from clutter_search.sim import OBJECT_TYPES, SimWorld, scene_by_name
    from clutter_search.stereo import StereoRectifier

    with SimWorld(scene_by_name("fridge-default"), noise=True) as world:
        frame = world.camera.capture()
        calibration, cam2shelf, shelf = world.camera.calibration, world.cam2shelf, world.shelf
        z_truth = world.depth_truth()
        truth = world.ground_truth()
    depth = loop_depth(StereoRectifier(calibration, source="sim"), frame)
    rendered = DepthImage(z_m=z_truth, valid=z_truth < 0.99 * float(np.max(z_truth)), K=depth.K)
    gmap = GridMap(shelf)
    footprints = {}
    for t in truth:
        size = OBJECT_TYPES[t.name].size_m
        pose = t.pose_shelf
        front = pose[:2, 3] + pose[:2, :2] @ np.array([0.0, -size[1] / 2.0])
        footprints[t.key] = footprint_cells(gmap, front, size[:2], float(np.arctan2(pose[1, 0], pose[0, 0])))
    return depth, rendered, cam2shelf, shelf, truth, footprints


def test_sim_frame_map_agrees_with_ground_truth(sim_frame):
    import cv2

    depth, rendered, cam2shelf, shelf, truth, footprints = sim_frame
    gmap = GridMap(shelf)
    gmap.update(depth, cam2shelf)
    states = gmap.states()
    visible = {t.key for t in truth if t.visible_fraction > 0.9}
    hidden_keys = {t.key for t in truth if t.visible_fraction == 0.0}
    assert hidden_keys == {"tea_box#0", "soda_can#0"}
    inside = np.zeros(gmap.shape, dtype=bool)
    for cells in footprints.values():
        inside |= gmap.mask_of(cells)
    # Free space is never declared inside an object (a few cells of stereo bleed at the edges).
    observed = states == CellState.OBSERVED
    assert np.count_nonzero(observed) > 0.15 * states.size
    assert np.count_nonzero(observed & inside) <= 0.02 * np.count_nonzero(observed)
    # The fully hidden objects stand in hidden cells, the visible ones in front have faces.
    for key in hidden_keys:
        s = states[gmap.mask_of(footprints[key])]
        assert np.mean(s == CellState.HIDDEN) > 0.9 and not np.any(s == CellState.OBSERVED)
    for key in ("cereal_box#0", "milk_carton#0", "juice_carton#0"):
        assert key in visible
        near = cv2.dilate(gmap.mask_of(footprints[key]).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        assert np.count_nonzero(near & (states == CellState.OBSTACLE)) >= 10
    # The stereo map agrees with the map of the rendered (true) depth on most cells.
    exact = GridMap(shelf)
    exact.update(rendered, cam2shelf)
    assert np.mean(exact.states() == states) > 0.8


def test_sim_frame_hidden_objects_are_behind_their_occluders(sim_frame):
    depth, _, cam2shelf, shelf, _, footprints = sim_frame
    gmap = GridMap(shelf)
    gmap.update(depth, cam2shelf)
    known = {k: footprints[k] for k in ("cereal_box#0", "milk_carton#0", "juice_carton#0")}
    cells, sets, codes = occluder_sets(gmap, known)
    where = {(int(r), int(c)): sets[int(code)] for (r, c), code in zip(cells, codes)}
    for hidden_key, occluder in (("tea_box#0", "cereal_box#0"), ("soda_can#0", "milk_carton#0")):
        behind = [where.get((int(r), int(c))) for r, c in footprints[hidden_key]]
        assert np.mean([s is not None and occluder in s for s in behind]) > 0.8
    regions = {r.occluders: r for r in hidden_regions(gmap, known, target_size_m=(0.06, 0.06))}
    tea_m2 = len(footprints["tea_box#0"]) * gmap.cell_area_m2
    assert regions[frozenset({"cereal_box#0"})].target_capacity_m2 > tea_m2
    assert revealed_area(gmap, known, "cereal_box#0") == pytest.approx(regions[frozenset({"cereal_box#0"})].area_m2)
    # Segments see nothing unknown on the front objects' faces.
    explained = np.zeros(gmap.shape, dtype=bool)
    for mask in explained_masks(gmap, known, 2).values():
        explained |= mask
    front_faces = gmap.states() == CellState.OBSTACLE
    assert np.count_nonzero(front_faces & explained) > 0.5 * np.count_nonzero(front_faces)
