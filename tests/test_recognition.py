"""Recognition on synthetic scenes: photos (bundled with scikit-image) warped onto a background."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data

from clutter_search.drawing import draw_detections
from clutter_search.model_features import ModelFeatureCache, ModelImage, RecognitionError
from clutter_search.recognition import RecognitionConfig, Recognizer

SCENE_W, SCENE_H = 800, 600
#: The synthetic scenes use OpenCV's SIFT (fast, no JIT); the simulator snapshot uses the default (native SURF).
SIFT = RecognitionConfig(feature="sift")


def _bgr(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)


@pytest.fixture(scope="module")
def textures() -> dict[str, np.ndarray]:
    return {
        "astronaut": cv2.resize(_bgr(skimage.data.astronaut()), (150, 180)),
        "coffee": cv2.resize(_bgr(skimage.data.coffee()), (180, 130)),
        "chelsea": cv2.resize(_bgr(skimage.data.chelsea()), (170, 120)),
        "rocket": cv2.resize(_bgr(skimage.data.rocket()), (120, 170)),
        "camera": cv2.resize(_bgr(skimage.data.camera()), (160, 160)),
    }


@pytest.fixture(scope="module")
def background() -> np.ndarray:
    rng = np.random.default_rng(7)
    # Smooth, low-texture clutter: features here must not become detections.
    noise = rng.integers(90, 160, size=(SCENE_H // 40, SCENE_W // 40, 3)).astype(np.uint8)
    return cv2.resize(noise, (SCENE_W, SCENE_H), interpolation=cv2.INTER_CUBIC)


@pytest.fixture(scope="module")
def recognizer(textures, tmp_path_factory) -> Recognizer:
    models = [
        ModelImage("astronaut", 0.0, textures["astronaut"]),
        ModelImage("coffee", 0.0, textures["coffee"]),
        # Two faces of one object: the best view decides the angle.
        ModelImage("cat", 0.0, textures["chelsea"]),
        ModelImage("cat", 90.0, textures["rocket"]),
    ]
    return Recognizer(models, SIFT, cache=ModelFeatureCache(tmp_path_factory.mktemp("cache")))


def similarity(scale: float, tx: float, ty: float, rot_rad: float = 0.0) -> np.ndarray:
    c, s = np.cos(rot_rad) * scale, np.sin(rot_rad) * scale
    return np.array([[c, -s, tx], [s, c, ty], [0, 0, 1.0]])


def paste(scene: np.ndarray, model: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Warp model into scene by H (model px -> scene px); returns the true 4x2 quad."""
    h, w = model.shape[:2]
    size = (scene.shape[1], scene.shape[0])
    warped = cv2.warpPerspective(model, H, size)
    mask = cv2.warpPerspective(np.full((h, w), 255, np.uint8), H, size) > 0
    scene[mask] = warped[mask]
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(corners, H).reshape(4, 2)


def by_key(dets):
    return {f"{d.object_name}#{d.instance}": d for d in dets}


def test_finds_different_objects_with_accurate_quads(recognizer, textures, background):
    scene = background.copy()
    q_astro = paste(scene, textures["astronaut"], similarity(1.3, 60, 80, 0.1))
    persp = similarity(0.9, 450, 250) @ np.array([[1, 0.05, 0], [0.02, 1, 0], [0.0004, 0, 1]])
    q_coffee = paste(scene, textures["coffee"], persp)
    dets = by_key(recognizer.detect(scene))
    assert set(dets) == {"astronaut#0", "coffee#0"}
    assert np.abs(dets["astronaut#0"].quad_px - q_astro).max() < 6
    assert np.abs(dets["coffee#0"].quad_px - q_coffee).max() < 6
    assert dets["astronaut#0"].inliers >= 20
    u, v = dets["coffee#0"].centroid_px
    assert cv2.pointPolygonTest(q_coffee.astype(np.float32), (u, v), False) > 0


def test_two_of_the_same_object_are_two_instances_left_to_right(recognizer, textures, background):
    scene = background.copy()
    q_right = paste(scene, textures["coffee"], similarity(1.1, 480, 300, -0.15))
    q_left = paste(scene, textures["coffee"], similarity(0.8, 120, 120, 0.2))
    dets = by_key(recognizer.detect(scene))
    assert set(dets) == {"coffee#0", "coffee#1"}
    assert np.abs(dets["coffee#0"].quad_px - q_left).max() < 6
    assert np.abs(dets["coffee#1"].quad_px - q_right).max() < 6


def test_adjacent_instances_touching_each_other_are_separated(recognizer, textures, background):
    scene = background.copy()
    paste(scene, textures["astronaut"], similarity(1.0, 200, 150))
    paste(scene, textures["astronaut"], similarity(1.0, 352, 150))
    dets = recognizer.detect(scene)
    assert [(d.object_name, d.instance) for d in dets] == [("astronaut", 0), ("astronaut", 1)]


def test_best_view_gives_the_angle(recognizer, textures, background):
    scene = background.copy()
    paste(scene, textures["rocket"], similarity(1.2, 300, 150, 0.05))
    dets = recognizer.detect(scene)
    assert len(dets) == 1
    assert dets[0].object_name == "cat" and dets[0].view_angle_deg == 90.0


def test_unknown_object_is_rejected(recognizer, textures, background):
    scene = background.copy()
    paste(scene, textures["camera"], similarity(1.5, 250, 150))
    assert recognizer.detect(scene) == []


def test_partly_occluded_object_is_still_found(recognizer, textures, background):
    scene = background.copy()
    paste(scene, textures["astronaut"], similarity(1.2, 200, 150))
    paste(scene, textures["camera"], similarity(0.6, 200, 260))  # covers the lower part
    dets = recognizer.detect(scene)
    assert [d.object_name for d in dets] == ["astronaut"]


def test_thesis_box_grouping_separates_two_instances(textures, background, tmp_path):
    rec = Recognizer([ModelImage("coffee", 0.0, textures["coffee"])],
                     RecognitionConfig(feature="sift", grouping="boxes"),
                     ModelFeatureCache(tmp_path))
    scene = background.copy()
    paste(scene, textures["coffee"], similarity(1.0, 100, 100))
    paste(scene, textures["coffee"], similarity(1.0, 450, 320))
    dets = rec.detect(scene)
    assert [(d.object_name, d.instance) for d in dets] == [("coffee", 0), ("coffee", 1)]


def test_model_features_are_cached_on_disk_by_content_and_params(textures, tmp_path):
    models = [ModelImage("coffee", 0.0, textures["coffee"])]
    first = ModelFeatureCache(tmp_path)
    Recognizer(models, SIFT, cache=first)
    assert (first.hits, first.misses) == (0, 1)
    files = sorted(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"
    second = ModelFeatureCache(tmp_path)
    Recognizer(models, SIFT, cache=second)
    assert (second.hits, second.misses) == (1, 0)
    other = ModelFeatureCache(tmp_path)
    Recognizer(models, RecognitionConfig(feature="sift", feature_params=(("nfeatures", 100),)), cache=other)
    assert other.misses == 1
    assert len(list(tmp_path.glob("*.npz"))) == 2 and not list(tmp_path.glob("*.tmp"))


def test_alpha_mask_limits_model_features_to_the_object(textures, tmp_path):
    img = np.zeros((200, 200, 4), np.uint8)
    img[:, :, :3] = cv2.resize(textures["astronaut"], (200, 200))
    img[:, 100:, 3] = 255
    rec = Recognizer([ModelImage("half", 0.0, img)], SIFT, cache=ModelFeatureCache(tmp_path))
    assert rec._model_points[:, 0].min() >= 100


def test_empty_database_is_a_clear_error(tmp_path):
    with pytest.raises(RecognitionError, match="no model images"):
        Recognizer([], SIFT, cache=ModelFeatureCache(tmp_path))


def test_featureless_models_are_a_clear_error(tmp_path):
    flat = np.full((100, 100, 3), 128, np.uint8)
    with pytest.raises(RecognitionError, match="no model image yields any features"):
        Recognizer([ModelImage("flat", 0.0, flat)], SIFT, cache=ModelFeatureCache(tmp_path))


def test_bad_config_values_are_rejected():
    with pytest.raises(ValueError, match="grouping"):
        RecognitionConfig(grouping="kmeans")
    with pytest.raises(ValueError, match="min_inliers"):
        RecognitionConfig(min_inliers=3)


def test_orb_descriptors_work_through_the_same_path(textures, background, tmp_path):
    rec = Recognizer([ModelImage("astronaut", 0.0, textures["astronaut"])],
                     RecognitionConfig(feature="orb", feature_params=(("nfeatures", 1500),)),
                     ModelFeatureCache(tmp_path))
    scene = background.copy()
    paste(scene, textures["astronaut"], similarity(1.2, 200, 150))
    dets = rec.detect(scene)
    assert [d.object_name for d in dets] == ["astronaut"]


def test_draw_detections_marks_the_image(recognizer, textures, background):
    scene = background.copy()
    paste(scene, textures["coffee"], similarity(1.0, 100, 100))
    dets = recognizer.detect(scene)
    drawn = draw_detections(scene, dets)
    assert drawn.shape == scene.shape and np.any(drawn != scene)


# --------------------------------------------------------------------------
# On the simulator snapshot in tests/data/perception (see make_fixture.py)
# --------------------------------------------------------------------------

FIXTURE = Path(__file__).parent / "data" / "perception"


@pytest.fixture(scope="module")
def sim_truth() -> dict:
    import json

    return json.loads((FIXTURE / "truth.json").read_text())


@pytest.fixture(scope="module")
def sim_recognizer(tmp_path_factory) -> Recognizer:
    from clutter_search.objectdb import load_db

    return Recognizer.from_db(load_db(FIXTURE / "object_db.xml"), cache=ModelFeatureCache(tmp_path_factory.mktemp("c")))


def test_sim_snapshot_two_of_the_same_and_no_unknown_objects(sim_recognizer, sim_truth):
    left = cv2.imread(str(FIXTURE / "left.png"))
    dets = sim_recognizer.detect(left)
    truth = {t["key"]: t for t in sim_truth["instances"]}
    assert sorted(f"{d.object_name}#{d.instance}" for d in dets) == ["juice_carton#0", "milk_carton#0", "milk_carton#1"]
    for d in dets:
        x0, y0, x1, y1 = truth[f"{d.object_name}#{d.instance}"]["bbox_px"]
        u, v = d.centroid_px
        assert x0 <= u <= x1 and y0 <= v <= y1
        assert d.inliers >= RecognitionConfig().min_inliers


def test_a_small_image_is_matched_doubled_and_reported_in_its_own_pixels(sim_recognizer, sim_truth, tmp_path):
    """The fixture is 512x384: doubled before SURF, it gives several times the inliers of the image as it is."""
    from clutter_search.objectdb import load_db

    left = cv2.imread(str(FIXTURE / "left.png"))
    assert left.shape[1] < RecognitionConfig().upsample_below_width_px
    as_is = Recognizer.from_db(load_db(FIXTURE / "object_db.xml"), RecognitionConfig(upsample_below_width_px=0),
                               cache=ModelFeatureCache(tmp_path)).detect_matched(left)
    doubled = sim_recognizer.detect_matched(left)
    inliers = {f"{m.detection.object_name}#{m.detection.instance}": m.detection.inliers for m in as_is}
    assert sum(m.detection.inliers for m in doubled) > 2 * sum(inliers.values())
    truth = {t["key"]: t for t in sim_truth["instances"]}
    for m in doubled:
        x0, y0, x1, y1 = truth[f"{m.detection.object_name}#{m.detection.instance}"]["bbox_px"]
        quad = np.asarray(m.detection.quad_px)
        # the quad and the matched keypoints lie on the object in the image's own pixels, not the doubled ones
        assert np.all((m.scene_px[:, 0] >= x0 - 2) & (m.scene_px[:, 0] <= x1 + 2))
        assert np.all((m.scene_px[:, 1] >= y0 - 2) & (m.scene_px[:, 1] <= y1 + 2))
        assert x0 - 20 <= quad[:, 0].min() and quad[:, 0].max() <= x1 + 20  # doubled, it would lie ~x0 to the right


def test_boxes_grouping_on_the_sim_snapshot(sim_truth, tmp_path):
    from clutter_search.objectdb import load_db

    rec = Recognizer.from_db(load_db(FIXTURE / "object_db.xml"), RecognitionConfig(feature="sift", grouping="boxes"),
                             ModelFeatureCache(tmp_path))
    dets = rec.detect(cv2.imread(str(FIXTURE / "left.png")))
    assert sorted(f"{d.object_name}#{d.instance}" for d in dets) == ["juice_carton#0", "milk_carton#0", "milk_carton#1"]


def test_preparing_the_recogniser_says_what_it_does(textures, tmp_path, caplog):
    import logging

    models = [ModelImage("astronaut", 0.0, textures["astronaut"]), ModelImage("coffee", 0.0, textures["coffee"])]
    with caplog.at_level(logging.INFO, logger="clutter_search.recognition"):
        Recognizer(models, SIFT, cache=ModelFeatureCache(tmp_path))
    said = caplog.text
    assert "preparing the recogniser: 2 objects, 2 model views (sift features, cached in" in said
    assert "model features: computing view 1 of 2 (astronaut at 0 deg)" in said
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="clutter_search.recognition"):
        Recognizer(models, SIFT, cache=ModelFeatureCache(tmp_path))  # all cached now: nothing to compute
    assert "computing view" not in caplog.text and "cache 2 hits, 0 computed" in caplog.text
