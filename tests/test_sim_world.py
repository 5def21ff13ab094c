"""Simulated shelf world: objects, scenes, ground truth, glossy washout, model views."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pybullet as p
import pytest

from clutter_search.sim import OBJECT_TYPES, SCENES, random_scene, render_model_views, scene_by_name
from clutter_search.sim.camera import Bumblebee2Config, LightConfig
from clutter_search.sim.glossy import GlossyBody, apply_washout, lobe_weight
from clutter_search.sim.objects import atlas_layout, make_atlas, stored_atlas, texture_path
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.sim.world import SimWorld, pose_from_xyz_yaw

SMALL = Bumblebee2Config().at_resolution(512, 384)

#: (objects, fully hidden) per named scene, as issue 2 asks
_COUNTS = {"fridge-default": (6, 2), "thesis-a": (5, 0), "thesis-b": (6, 3), "thesis-c": (6, 3)}


def test_object_set_has_real_sizes_and_both_shapes():
    assert len(OBJECT_TYPES) >= 12
    shapes = {t.shape for t in OBJECT_TYPES.values()}
    assert shapes == {"box", "cylinder"}
    assert any(t.glossy for t in OBJECT_TYPES.values())
    for t in OBJECT_TYPES.values():
        assert all(0.03 <= s <= 0.30 for s in t.size_m), t.name
        if t.shape == "cylinder":
            assert t.size_m[0] == t.size_m[1]


def test_textures_are_deterministic_and_cached():
    obj = OBJECT_TYPES["tea_box"]
    assert np.array_equal(make_atlas(obj), make_atlas(obj))
    path = texture_path(obj)
    assert path.exists() and np.array_equal(cv2.imread(str(path)), stored_atlas(obj))


@pytest.mark.parametrize("name", sorted(OBJECT_TYPES))
def test_every_face_is_rich_in_features(name):
    obj = OBJECT_TYPES[name]
    atlas = cv2.cvtColor(make_atlas(obj), cv2.COLOR_BGR2GRAY)
    sift = cv2.SIFT_create()
    for face, (x, y, w, h) in atlas_layout(obj).items():
        if face in ("top", "bottom"):
            continue
        # as seen at ~1 m: about 0.8 px per texel... rendered size of the face
        size = (max(8, int(w * 0.41)), max(8, int(h * 0.41)))
        tile = cv2.resize(atlas[y : y + h, x : x + w], size, interpolation=cv2.INTER_AREA)
        assert len(sift.detect(tile, None)) >= 15, (name, face)


def test_scene_by_name_lists_valid_names():
    with pytest.raises(ValueError, match="fridge-default.*thesis-a"):
        scene_by_name("nope")
    assert set(SCENES) == set(_COUNTS)


@pytest.mark.parametrize("name", sorted(_COUNTS))
def test_named_scene_counts(name):
    n_objects, n_hidden = _COUNTS[name]
    with SimWorld(scene_by_name(name)) as world:
        truth = world.ground_truth()
    assert len(truth) == n_objects
    hidden = [t.key for t in truth if t.visible_fraction == 0]
    assert len(hidden) == n_hidden, hidden
    for t in truth:
        assert (t.bbox_px is None) == (t.visible_fraction == 0)
    if name == "thesis-a":
        assert len({t.name for t in truth}) == 5


def test_random_scene_is_deterministic_and_seed_dependent():
    assert random_scene(7, 8) == random_scene(7, 8)
    assert random_scene(7, 8) != random_scene(8, 8)
    assert len(random_scene(7, 8).placements) == 8
    with pytest.raises(ValueError, match="cannot fit"):
        random_scene(0, 40)


@pytest.mark.parametrize("seed", range(20))
def test_random_footprints_are_disjoint_and_inside(seed):
    from clutter_search.sim.scenes import _footprint, _overlap

    scene = random_scene(seed, 10)
    fps = [_footprint(pl.type_name, pl.x_m, pl.y_m, pl.yaw_deg, 0.0) for pl in scene.placements]
    for i, a in enumerate(fps):
        assert np.all(a > 0) and np.all(a[:, 0] < 0.6) and np.all(a[:, 1] < 0.4)
        for b in fps[i + 1 :]:
            assert not _overlap(a, b)


def test_same_seed_same_poses_and_images():
    runs = []
    for _ in range(2):
        with SimWorld(random_scene(11, 7), camera_config=SMALL, noise=True) as world:
            frame = world.camera.capture()
            runs.append(([world.pose_shelf(k) for k in world.instance_keys()], frame.left, frame.right))
    (poses_a, left_a, right_a), (poses_b, left_b, right_b) = runs
    assert all(np.array_equal(a, b) for a, b in zip(poses_a, poses_b))
    assert np.array_equal(left_a, left_b) and np.array_equal(right_a, right_b)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_scene_settles_without_interpenetration(seed):
    scene = random_scene(seed, 9)
    with SimWorld(scene, camera_config=SMALL) as world:
        ids = [world.body_id(k) for k in world.instance_keys()]
        for i, a in enumerate(ids):
            for b in ids[i + 1 :]:
                for c in p.getClosestPoints(a, b, 0.0, physicsClientId=world.client):
                    assert c[8] > -2e-3, (seed, world.key_of_body(a), world.key_of_body(b), c[8])
        truth = world.ground_truth()
        for pl, t in zip(scene.placements, truth):
            pose = t.pose_shelf
            assert pose[2, 2] > 0.999, t.key  # still upright
            assert math.hypot(pose[0, 3] - pl.x_m, pose[1, 3] - pl.y_m) < 0.01, t.key
            assert 0 < pose[0, 3] < world.shelf.width_m and 0 < pose[1, 3] < world.shelf.depth_m
        assert any(t.visible_fraction < 1.0 for t in truth)  # rows occlude


def test_remove_reveals_the_hidden_object():
    with SimWorld(scene_by_name("fridge-default"), camera_config=SMALL) as world:
        before = {t.key: t.visible_fraction for t in world.ground_truth()}
        assert before["tea_box#0"] == 0
        world.remove("cereal_box#0")
        after = {t.key: t for t in world.ground_truth()}
        assert after["cereal_box#0"].visible_fraction == 0 and after["cereal_box#0"].bbox_px is None
        assert not world.in_shelf("cereal_box#0")
        assert after["tea_box#0"].visible_fraction > 0.9
        seg = world.segmentation()
        x0, y0, x1, y1 = after["tea_box#0"].bbox_px
        box = seg[y0 : y1 + 1, x0 : x1 + 1]
        assert np.all(box[box >= 0] != world.body_id("cereal_box#0"))


def test_visible_fraction_of_a_half_covered_object():
    # a can behind the right half of a cereal box, as seen from the left camera
    cam_x = Bumblebee2Config().left2shelf()[0, 3]
    scene = SceneSpec(
        "half", (ObjectPlacement("cereal_box", 0, 0.28, 0.08), ObjectPlacement("coffee_can", 0, 0.55, 0.3))
    )
    with SimWorld(scene, camera_config=SMALL) as world:
        box = world.pose_shelf("cereal_box#0")
        # put the can's centre on the ray past the box's left edge
        edge_x = box[0, 3] - 0.095
        t = (0.30 - world.cam2shelf[1, 3]) / (box[1, 3] - 0.035 - world.cam2shelf[1, 3])
        can_x = cam_x + (edge_x - cam_x) * t
        world.set_pose_shelf("coffee_can#0", pose_from_xyz_yaw(can_x, 0.30, 0.07 + 1e-3, 0.0))
        world.settle(30)
        frac = {t.key: t.visible_fraction for t in world.ground_truth()}
    assert 0.3 < frac["coffee_can#0"] < 0.7
    assert frac["cereal_box#0"] == 1.0


def _face_pixels(world, key):
    return world.segmentation() == world.body_id(key)


def test_glossy_face_washes_out_at_the_mirror_angle_and_recovers_after_2_5_degrees():
    with SimWorld(scene_by_name("thesis-a")) as world:
        key = "cookie_box#0"
        mask = _face_pixels(world, key)
        washed = world.camera.render("left").bgr[mask].astype(float)
        assert np.mean(washed.min(axis=1) > 240) > 0.8  # mostly near-white
        for turn_deg in (-2.5, 2.5):
            pose = world.pose_shelf(key).copy()
            world.set_pose_shelf(key, pose @ pose_from_xyz_yaw(0, 0, 0, math.radians(turn_deg)))
            render = world.camera.render("left")
            mask = render.seg == world.body_id(key)
            back = render.bgr[mask].astype(float)
            assert np.mean(back.min(axis=1) > 240) < 0.15, turn_deg
            assert back.std() > 30  # texture is back
            world.set_pose_shelf(key, pose)


def test_washout_is_identity_beyond_the_lobe():
    light = LightConfig()
    assert lobe_weight(light.glossy_zero_deg + 0.01, light) == 0.0
    assert lobe_weight(light.glossy_full_deg, light) == 1.0
    with SimWorld(scene_by_name("thesis-a"), camera_config=SMALL) as world:
        key = "cookie_box#0"
        pose = world.pose_shelf(key) @ pose_from_xyz_yaw(0, 0, 0, math.radians(light.glossy_zero_deg + 0.5))
        world.set_pose_shelf(key, pose)
        cam_world = world.shelf2world @ world.cam2shelf
        from clutter_search.sim.camera import render_view

        c = world.camera.config
        raw = render_view(world.client, c.K, c.image_size, cam_world, light, world.shelf2world, c.near_m, c.far_m)
        body = GlossyBody(world.body_id(key), world.object_type(key), pose)
        assert np.array_equal(apply_washout(raw, c.K, world.cam2shelf, [body], light), raw.bgr)


def test_thesis_c_glossy_object_is_hidden_then_washed_out():
    with SimWorld(scene_by_name("thesis-c"), camera_config=SMALL) as world:
        assert {t.key: t.visible_fraction for t in world.ground_truth()}["cookie_box#0"] == 0
        world.remove("cereal_box#0")
        render = world.camera.render("left")
        px = render.bgr[render.seg == world.body_id("cookie_box#0")].astype(float)
        assert len(px) > 500 and np.mean(px.min(axis=1) > 240) > 0.6


def test_model_views_are_cropped_object_images():
    views = render_model_views("juice_carton", range(0, 360, 90), camera_config=SMALL)
    assert len(views) == 4
    for v in views:
        assert v.dtype == np.uint8 and v.ndim == 3 and v.shape[2] == 3
        # the margin is background: the border rows/cols are uniform
        assert v[0].std() < 1.0 and v[:, 0].std() < 1.0
    # juice carton at 1 m: about 0.195 m tall -> ~80 px at f = 409.75 (+ margins)
    assert 80 <= views[0].shape[0] <= 110
    assert views[1].shape[1] < views[0].shape[1]  # side view is narrower
    assert not np.array_equal(views[0], views[2][:, ::-1][: views[0].shape[0], : views[0].shape[1]])


def test_placements_outside_the_compartment_are_refused():
    bad = SceneSpec("bad", (ObjectPlacement("tea_box", 0, 0.7, 0.1),))
    with pytest.raises(ValueError, match=r"tea_box#0 at \(0.7, 0.1\) m is outside"):
        SimWorld(bad, camera_config=SMALL)
    with pytest.raises(ValueError, match="level"):
        SimWorld(SceneSpec("lv", (ObjectPlacement("tea_box", 0, 0.3, 0.1, level=2),)), camera_config=SMALL)


def test_truth_follows_bodies_the_world_does_not_own():
    # e.g. the simulated arm: a render cached for ground truth must not outlive its motion
    with SimWorld(scene_by_name("fridge-default"), camera_config=SMALL) as world:
        world.camera.capture()
        assert world.ground_truth()[0].visible_fraction == 1.0  # cereal box
        c = world.client
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.05, 0.01, 0.05], physicsClientId=c)
        blocker = p.createMultiBody(0, -1, vis, basePosition=[10, 10, 10], physicsClientId=c)
        assert world.ground_truth()[0].visible_fraction == 1.0
        cereal = world.pose_shelf("cereal_box#0")[:3, 3]
        front = world.shelf2world @ np.array([cereal[0], -0.05, cereal[2], 1.0])
        p.resetBasePositionAndOrientation(blocker, front[:3].tolist(), [0, 0, 0, 1], physicsClientId=c)
        assert world.ground_truth()[0].visible_fraction < 0.8


def test_in_shelf_follows_the_pose():
    with SimWorld(scene_by_name("fridge-default"), camera_config=SMALL) as world:
        assert all(world.in_shelf(k) for k in world.instance_keys())
        world.remove("milk_carton#0")
        world.remove("tea_box#0")
        world.remove("milk_carton#0")  # again: same parking slot, no pile-up
        assert not world.in_shelf("milk_carton#0") and not world.in_shelf("tea_box#0")
        world.settle(60)
        a, b = world.pose_shelf("milk_carton#0")[:3, 3], world.pose_shelf("tea_box#0")[:3, 3]
        assert np.linalg.norm(a[:2] - b[:2]) > 0.2
        world.set_pose_shelf("tea_box#0", pose_from_xyz_yaw(0.3, 0.3, 0.04, 0.0))
        assert world.in_shelf("tea_box#0")
