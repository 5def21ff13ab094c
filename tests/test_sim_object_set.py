"""The object set's texture-less and distractor types, and random scenes with them (issue 14, the world)."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from clutter_search.features import create_feature
from clutter_search.sim import DISTRACTOR_TYPES, OBJECT_TYPES, TEXTURELESS_TYPES, SimWorld, random_scene
from clutter_search.sim.camera import Bumblebee2Config
from clutter_search.sim.models import render_model_silhouettes
from clutter_search.sim.objects import atlas_layout, make_atlas, object_type, stored_atlas, texture_path
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec, _footprint, _overlap

SMALL = Bumblebee2Config().at_resolution(512, 384)
NEW_TYPES = sorted([*TEXTURELESS_TYPES, *DISTRACTOR_TYPES])


def _scene_digest(seeds) -> str:
    h = hashlib.sha256()
    for seed in seeds:
        scene = random_scene(seed, 4 + seed % 9)
        h.update(repr([(p.type_name, p.instance, p.x_m, p.y_m, p.yaw_deg, p.level) for p in scene.placements]).encode())
    return h.hexdigest()[:16]


def test_default_random_scenes_are_those_of_before_the_new_types():
    """Computed on main 3c77090, before the object set grew: sweeps, benchmarks and tests name scenes by seed."""
    assert _scene_digest(range(40)) == "51d58ae357cef00b"
    assert [(p.type_name, p.instance, p.x_m, p.y_m, p.yaw_deg) for p in random_scene(7, 8).placements] == [
        ("yogurt_cup", 0, 0.4654, 0.2059, -13.74), ("butter_box", 0, 0.1818, 0.0787, -11.08),
        ("tea_box", 0, 0.3027, 0.3078, 2.67), ("coffee_can", 0, 0.0961, 0.2986, 5.63),
        ("cereal_box", 0, 0.2326, 0.1724, -8.85), ("yogurt_cup", 1, 0.4891, 0.3206, 11.5),
        ("cream_carton", 0, 0.4067, 0.0666, -23.95), ("ketchup_bottle", 0, 0.5177, 0.0725, 14.86)]
    assert random_scene(10047, 9).placements[3] == ObjectPlacement("cheese_pack", 0, 0.5037, 0.2986, -20.93)
    assert random_scene(7, 8).name == "random-7-8"


def test_the_object_set_groups():
    assert len(TEXTURELESS_TYPES) >= 4 and len(DISTRACTOR_TYPES) >= 6
    assert all(t.textureless for t in TEXTURELESS_TYPES.values())
    assert not any(t.textureless for t in (*OBJECT_TYPES.values(), *DISTRACTOR_TYPES.values()))
    assert not set(OBJECT_TYPES) & set(TEXTURELESS_TYPES) | set(OBJECT_TYPES) & set(DISTRACTOR_TYPES)
    for t in (*TEXTURELESS_TYPES.values(), *DISTRACTOR_TYPES.values()):
        assert all(0.03 <= s <= 0.30 for s in t.size_m), t.name
        assert object_type(t.name) is t
    # look-alikes of known packs: a known pack's colour bands, its size, its artwork
    known = list(OBJECT_TYPES.values())
    assert any(d.color_bgr == k.color_bgr and d.name != k.name for d in DISTRACTOR_TYPES.values() for k in known)
    assert any(d.shape == "cylinder" and d.size_m == OBJECT_TYPES["soda_can"].size_m for d in DISTRACTOR_TYPES.values())
    assert {d.shares.source for d in DISTRACTOR_TYPES.values() if d.shares} >= {"cheese_pack", "cereal_box"}
    with pytest.raises(ValueError, match="plain_jar.*yogurt_cup"):
        object_type("nope")


@pytest.mark.parametrize("name", sorted(d for d in DISTRACTOR_TYPES if DISTRACTOR_TYPES[d].shares))
def test_shared_artwork_is_the_known_packs_own(name):
    obj = DISTRACTOR_TYPES[name]
    source = object_type(obj.shares.source)
    atlas, source_atlas = make_atlas(obj), make_atlas(source)
    x0, y0, x1, y1 = obj.shares.region
    for face in obj.shares.faces:
        sx, sy, sw, sh = atlas_layout(source)[face]
        x, y, w, h = atlas_layout(obj)[face]
        ours = atlas[y + round(y0 * h): y + round(y1 * h), x + round(x0 * w): x + round(x1 * w)]
        theirs = source_atlas[sy + round(y0 * sh): sy + round(y1 * sh), sx + round(x0 * sw): sx + round(x1 * sw)]
        theirs = cv2.resize(theirs, ours.shape[1::-1], interpolation=cv2.INTER_AREA)
        assert np.abs(ours.astype(int) - theirs).mean() < 1.0, face
        # outside the region the face is the distractor's own artwork
        rest = atlas[y: y + h, x + round(x1 * w): x + w] if x1 < 1 else atlas[y + round(y1 * h): y + h, x: x + w]
        rest_theirs = (source_atlas[sy: sy + sh, sx + round(x1 * sw): sx + sw] if x1 < 1
                       else source_atlas[sy + round(y1 * sh): sy + sh, sx: sx + sw])
        rest_theirs = cv2.resize(rest_theirs, rest.shape[1::-1], interpolation=cv2.INTER_AREA)
        assert np.abs(rest.astype(int) - rest_theirs).mean() > 20, face


@pytest.mark.parametrize("name", NEW_TYPES)
def test_new_types_are_deterministic_and_cached(name):
    obj = object_type(name)
    assert np.array_equal(make_atlas(obj), make_atlas(obj))
    path = texture_path(obj)
    assert path.exists() and np.array_equal(cv2.imread(str(path)), stored_atlas(obj))


def test_known_types_keep_their_texture_keys():
    # the cache keys of the printed groceries did not change with the new fields (computed on main 3c77090)
    assert texture_path(OBJECT_TYPES["tea_box"]).name == "tea_box-8771701940b97e33.png"


@pytest.mark.parametrize("name", NEW_TYPES)
def test_new_types_stand_on_the_shelf_at_their_size(name):
    """Real pybullet: the object alone, front to the camera; its pixels back-projected through the true depth
    span its width, and it stands its height on the floor (collision and visual shape both of its size)."""
    obj = object_type(name)
    scene = SceneSpec(f"one-{name}", (ObjectPlacement(name, 0, 0.30, 0.12, 0.0),))
    with SimWorld(scene, camera_config=SMALL) as world:
        truth = world.ground_truth()[0]
        assert truth.pose_shelf[2, 3] == pytest.approx(0.5 * obj.size_m[2], abs=2e-3)
        assert truth.visible_fraction > 0.99
        seg = world.segmentation() == world.body_id(truth.key)
        depth = world.depth_truth()
        K = world.camera.calibration.K1
        v, u = np.nonzero(seg)
        z = depth[v, u]
        points_cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z, np.ones_like(z)])
        points_shelf = (world.cam2shelf @ points_cam)[:3]
    width = np.percentile(points_shelf[0], 99.5) - np.percentile(points_shelf[0], 0.5)
    assert width == pytest.approx(obj.size_m[0], abs=0.006), name
    assert np.percentile(points_shelf[2], 99.5) == pytest.approx(obj.size_m[2], abs=0.006), name


def _face_keypoints(name: str, feature) -> int:
    """Keypoints the feature finds on the object's front view (1 m, camera resolution), inside its silhouette
    eroded by 6 px (the outline against the background is not the face's texture)."""
    image, mask = render_model_silhouettes(name, [0.0], 1.0)[0]
    inner = cv2.erode(mask, np.ones((13, 13), np.uint8))
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    keypoints = feature.extractor.detect(grey, None)
    return sum(inner[round(k.pt[1]), round(k.pt[0])] > 0 for k in keypoints)


@pytest.mark.parametrize("feature_name", ["surf", "sift"])
def test_textureless_faces_have_little_texture(feature_name):
    feature = create_feature(feature_name)
    textured = _face_keypoints("yogurt_cup", feature)  # a printed cup of the tub's size
    assert textured >= 40
    for name in TEXTURELESS_TYPES:
        assert _face_keypoints(name, feature) <= textured // 10, name  # measured: 0-4 against 45-62


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_random_scene_with_unknown_and_textureless_objects(seed):
    scene = random_scene(seed, 10, unknown=2, textureless=2)
    assert scene == random_scene(seed, 10, unknown=2, textureless=2)
    assert scene.name == f"random-{seed}-10-u2-t2" and scene.seed == seed
    names = [p.type_name for p in scene.placements]
    assert len(names) == 10
    unknown = [n for n in names if n in DISTRACTOR_TYPES]
    plain = [n for n in names if n in TEXTURELESS_TYPES]
    assert len(unknown) == len(set(unknown)) == 2 and len(plain) == len(set(plain)) == 2
    assert sum(n in OBJECT_TYPES for n in names) == 6
    fps = [_footprint(p.type_name, p.x_m, p.y_m, p.yaw_deg, 0.0) for p in scene.placements]
    for i, a in enumerate(fps):
        assert np.all(a > 0) and np.all(a[:, 0] < 0.6) and np.all(a[:, 1] < 0.4)
        assert not any(_overlap(a, b) for b in fps[i + 1:])


def test_hard_scenes_differ_by_seed_and_count():
    a = random_scene(1, 10, unknown=2, textureless=2)
    assert a != random_scene(2, 10, unknown=2, textureless=2)
    only_unknown = random_scene(1, 10, unknown=3)
    assert sum(p.type_name in DISTRACTOR_TYPES for p in only_unknown.placements) == 3
    assert not any(p.type_name in TEXTURELESS_TYPES for p in only_unknown.placements)
    assert only_unknown.name == "random-1-10-u3"
    assert random_scene(1, 4, textureless=4).name == "random-1-4-t4"


def test_asking_for_more_than_the_set_has_lists_what_exists():
    with pytest.raises(ValueError, match=r"unknown=7: the object set has 6 .*cereal_honey, cheddar_slices"):
        random_scene(0, 10, unknown=7)
    with pytest.raises(ValueError, match=r"textureless=5: the object set has 4 .*egg_carton, paper_bag"):
        random_scene(0, 10, textureless=5)
    with pytest.raises(ValueError, match="do not fit among 3"):
        random_scene(0, 3, unknown=2, textureless=2)
    with pytest.raises(ValueError, match="unknown=-1"):
        random_scene(0, 3, unknown=-1)


def test_a_hard_scene_settles_upright_with_its_truth():
    scene = random_scene(3, 12, unknown=2, textureless=2)
    with SimWorld(scene, camera_config=SMALL) as world:
        truth = world.ground_truth()
    assert [t.name for t in truth] == [p.type_name for p in scene.placements]
    for t in truth:
        assert t.pose_shelf[2, 2] > 0.999, t.key
        assert t.pose_shelf[2, 3] == pytest.approx(0.5 * object_type(t.name).size_m[2], abs=3e-3), t.key


def test_a_hard_seed_whose_first_draw_cannot_be_placed_takes_its_next_draw():
    # seed 10000's first draw of 14 hard objects jams the shelf (checked on the code before streams)
    first = random_scene(10000, 14, unknown=2, textureless=2)
    assert len(first.placements) == 14 and first.name == "random-10000-14-u2-t2"
    assert random_scene(10000, 14, unknown=2, textureless=2) == first
