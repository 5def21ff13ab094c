"""Appearance verification of weak detections, on the shipped database's rendered model views.

The scenes are composites: a model view rendered by the simulator (models/), or a variant of it whose
right half is another pack's artwork, warped onto smooth clutter with sensor-like noise.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.appearance_check import AppearanceConfig, face_agreement
from clutter_search.model_features import ModelFeatureCache, ModelImage
from clutter_search.recognition import RecognitionConfig, Recognizer

MODELS = Path(__file__).resolve().parents[1] / "models"
SCENE_W, SCENE_H = 1024, 768
#: Where the packs are placed (scene px of the view's top-left corner); at half the model views' size,
#: the size a pack has 1 m away in the 1024x768 camera (the views are rendered at twice its resolution).
PLACES = ((400, 300), (150, 500), (700, 200))
SCALE = 0.5


def view(name: str, angle_deg: int) -> np.ndarray:
    return cv2.imread(str(MODELS / name / f"view_{angle_deg:03d}.png"))


@pytest.fixture(scope="module")
def cheese() -> np.ndarray:
    return view("cheese_pack", 0)


@pytest.fixture(scope="module")
def variant(cheese) -> np.ndarray:
    """The cheese pack with the right half of its face printed as the cookie box's: same line, other product."""
    h, w = cheese.shape[:2]
    out = cheese.copy()
    out[:, w // 2:] = cv2.resize(view("cookie_box", 0), (w, h), interpolation=cv2.INTER_AREA)[:, w // 2:]
    return out


@pytest.fixture(scope="module")
def models() -> list[ModelImage]:
    return [ModelImage(name, float(a), view(name, a), f"{name}@{a}")
            for name in ("cheese_pack", "tea_box") for a in range(0, 360, 30)]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> ModelFeatureCache:
    return ModelFeatureCache(tmp_path_factory.mktemp("features"))


def scene_with(pack: np.ndarray, place: tuple[int, int], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(1024x768x3 uint8 scene, 3x3 model -> scene homography): pack at SCALE, top-left corner at place."""
    rng = np.random.default_rng(seed)
    noise = rng.integers(90, 160, size=(SCENE_H // 40, SCENE_W // 40, 3)).astype(np.uint8)
    scene = cv2.resize(noise, (SCENE_W, SCENE_H), interpolation=cv2.INTER_CUBIC)
    H = np.array([[SCALE, 0.0, place[0]], [0.0, SCALE, place[1]], [0.0, 0.0, 1.0]])
    h, w = pack.shape[:2]
    warped = cv2.warpPerspective(pack, H, (SCENE_W, SCENE_H), flags=cv2.INTER_AREA)
    on = cv2.warpPerspective(np.full((h, w), 255, np.uint8), H, (SCENE_W, SCENE_H)) > 0
    scene[on] = warped[on]
    return np.clip(scene + rng.normal(0.0, 2.0, scene.shape), 0, 255).astype(np.uint8), H


def cheese_inliers(recognizer: Recognizer, scene: np.ndarray) -> list[int]:
    return [d.inliers for d in recognizer.detect(scene) if d.object_name == "cheese_pack"]


@pytest.mark.parametrize("place", PLACES)
def test_a_variant_differing_in_half_its_face_is_not_the_original(models, cache, cheese, variant, place):
    unverified = Recognizer(models, RecognitionConfig(verify_below_inliers=0), cache)
    verified = Recognizer(models, RecognitionConfig(), cache)
    scene, _ = scene_with(variant, place, seed=place[0])
    taken = cheese_inliers(unverified, scene)
    # Without the check the variant's cheese half is taken for the cheese pack, on few inliers.
    assert len(taken) == 1 and taken[0] < RecognitionConfig().verify_below_inliers
    assert cheese_inliers(verified, scene) == []


@pytest.mark.parametrize("place", PLACES)
def test_the_genuine_pack_in_the_same_place_is_still_found_even_when_every_detection_is_checked(
        models, cache, cheese, place):
    scene, _ = scene_with(cheese, place, seed=place[0])
    for config in (RecognitionConfig(), RecognitionConfig(verify_below_inliers=10_000)):
        assert len(cheese_inliers(Recognizer(models, config, cache), scene)) == 1


def half_hidden(pack: np.ndarray, place: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(scene, HxW float32 depth, metres): pack 1 m away, its right half behind the cookie box 0.85 m away."""
    scene, _ = scene_with(pack, place, seed=place[0])
    h, w = pack.shape[:2]
    x0, y0 = int(place[0] + SCALE * w / 2), place[1] - 20
    x1, y1 = int(place[0] + SCALE * w) + 30, int(place[1] + SCALE * h) + 20
    scene[y0:y1, x0:x1] = cv2.resize(view("cookie_box", 0), (x1 - x0, y1 - y0))
    depth = np.full(scene.shape[:2], 1.5, np.float32)
    depth[place[1]:int(place[1] + SCALE * h), place[0]:int(place[0] + SCALE * w)] = 1.0
    depth[y0:y1, x0:x1] = 0.85
    return scene, depth


@pytest.mark.parametrize("place", PLACES)
def test_a_pack_half_hidden_by_a_nearer_one_is_kept_given_the_depth(models, cache, cheese, place):
    recognizer = Recognizer(models, RecognitionConfig(), cache)
    scene, depth = half_hidden(cheese, place)
    matched = [m for m in recognizer.detect_matched(scene, verify=False) if m.detection.object_name == "cheese_pack"]
    assert len(matched) == 1 and matched[0].detection.inliers < RecognitionConfig().verify_below_inliers
    assert len(recognizer.verify(matched, scene, depth)) == 1
    # Without depth the occluder is taken for a face that differs: the check cannot tell the two apart.
    assert recognizer.verify(matched, scene, None) == []


@pytest.mark.parametrize("place", PLACES)
def test_the_variant_is_rejected_given_the_depth(models, cache, variant, place):
    """Its other half stands at the same depth as the matched one: nothing hides it."""
    recognizer = Recognizer(models, RecognitionConfig(), cache)
    scene, _ = scene_with(variant, place, seed=place[0])
    depth = np.full(scene.shape[:2], 1.0, np.float32)
    matched = [m for m in recognizer.detect_matched(scene, verify=False) if m.detection.object_name == "cheese_pack"]
    assert len(matched) == 1
    assert recognizer.verify(matched, scene, depth) == []


def test_a_rejection_is_logged_with_its_score(models, cache, variant, caplog):
    scene, _ = scene_with(variant, PLACES[0], seed=PLACES[0][0])
    with caplog.at_level(logging.DEBUG, logger="clutter_search.appearance_check"):
        Recognizer(models, RecognitionConfig(), cache).detect(scene)
    assert "rejected cheese_pack@0 deg" in caplog.text and "face agreement" in caplog.text


def test_face_agreement_is_high_on_the_pack_and_low_on_the_half_that_differs(cheese, variant):
    _, H = scene_with(cheese, PLACES[0], seed=1)
    genuine = face_agreement(cheese, cv2.cvtColor(scene_with(cheese, PLACES[0], seed=1)[0], cv2.COLOR_BGR2GRAY), H)
    other = face_agreement(cheese, cv2.cvtColor(scene_with(variant, PLACES[0], seed=1)[0], cv2.COLOR_BGR2GRAY), H)
    assert genuine.score > 0.8 and genuine.worst_cell > 0.6 and genuine.visible == 1.0
    assert other.cells.shape == (2, 2)
    # Left half (the cheese print) agrees; the right half (the cookie print) does not.
    # (The frame of bands both share keeps the right half above 0: the cookie print is what differs.)
    assert other.cells[:, 0].min() > 0.8 and other.cells[:, 1].max() < 0.6


def test_face_agreement_counts_only_the_part_inside_the_image(cheese):
    h, w = cheese.shape[:2]
    place = (SCENE_W - int(SCALE * w / 2), 300)  # the right half falls outside the image
    scene, H = scene_with(cheese, place, seed=2)
    agreement = face_agreement(cheese, cv2.cvtColor(scene, cv2.COLOR_BGR2GRAY), H)
    assert 0.3 < agreement.visible < 0.7
    assert agreement.score > 0.8 and np.isnan(agreement.cells[:, 1]).all()


def test_bad_verification_values_are_rejected():
    with pytest.raises(ValueError, match="min_score"):
        AppearanceConfig(min_score=1.5)
    with pytest.raises(ValueError, match="verify_below_inliers"):
        RecognitionConfig(verify_below_inliers=-1)
    with pytest.raises(ValueError, match="edge_quantile"):
        AppearanceConfig(edge_quantile=1.0)
