"""The coverage test of the appearance check, on real pybullet renders: a variant sharing half of a known pack's
face gives many matches, all on the shared half, and must not be taken for the pack; the pack itself, whole or
half hidden behind a nearer one, still is.

Scenes: the cereal box (in the database) and ``cereal_honey`` (a distractor: the left half of the cereal box's
front, its own right half), 1 m in front of the simulated Bumblebee2, with the shipped model views (models/).
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.appearance_check import AppearanceConfig, inliers_cover_face
from clutter_search.model_features import ModelFeatureCache, ModelImage
from clutter_search.model_geometry import ModelGeometry
from clutter_search.perception_cycle import PerceptionCycle
from clutter_search.recognition import RecognitionConfig, Recognizer
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.sim.world import SimWorld
from clutter_search.stereo import StereoRectifier

MODELS = Path(__file__).resolve().parents[1] / "models"
NAMES = ("cereal_box", "milk_carton", "tea_box")


@pytest.fixture(scope="module")
def models() -> list[ModelImage]:
    return [ModelImage(name, float(a), cv2.imread(str(MODELS / name / f"view_{a:03d}.png")), f"{name}@{a}")
            for name in NAMES for a in range(0, 360, 30)]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> ModelFeatureCache:
    return ModelFeatureCache(tmp_path_factory.mktemp("features"))


def recognizer(models, cache, **appearance) -> Recognizer:
    return Recognizer(models, RecognitionConfig(appearance=AppearanceConfig(**appearance)), cache)


def perceive(scene: SceneSpec, recognizer: Recognizer) -> list[tuple[str, int]]:
    """(name, inliers) of every detection of one perception cycle (stereo depth, then the checks)."""
    with SimWorld(scene, noise=True) as world:
        frame = world.camera.capture()
        rect = StereoRectifier(world.camera.calibration, source="sim")
        with PerceptionCycle(rect, recognizer, world.cam2shelf) as cycle:
            result = cycle(frame)
    return [(d.object_name, d.inliers) for d in result.detections]


ALONE = {name: SceneSpec(f"{name}-alone", (ObjectPlacement(name, 0, 0.30, 0.25, 0.0),))
         for name in ("cereal_box", "cereal_honey")}
#: The cereal box with two milk cartons 22 cm nearer the camera in front of its right half.
HALF_HIDDEN = SceneSpec("cereal-box-half-hidden", (ObjectPlacement("cereal_box", 0, 0.30, 0.32, 0.0),
                                                   ObjectPlacement("milk_carton", 0, 0.335, 0.10, 0.0),
                                                   ObjectPlacement("milk_carton", 1, 0.405, 0.10, 0.0)))


def test_the_variant_is_taken_for_the_pack_on_many_inliers_without_the_coverage_test(models, cache):
    found = perceive(ALONE["cereal_honey"], recognizer(models, cache, cover_strips=0))
    assert [n for n, _ in found] == ["cereal_box"]
    assert found[0][1] >= 12  # strong: above the face comparison's bound, only coverage can tell


def test_the_variant_is_not_the_pack(models, cache):
    assert perceive(ALONE["cereal_honey"], recognizer(models, cache)) == []


def test_the_pack_alone_and_half_hidden_is_still_found(models, cache):
    rec = recognizer(models, cache)
    assert [n for n, _ in perceive(ALONE["cereal_box"], rec)] == ["cereal_box"]
    assert "cereal_box" in [n for n, _ in perceive(HALF_HIDDEN, rec)]


def test_keypoints_next_to_a_nearer_pack_count_as_hidden(models, cache):
    # The box's keypoints just left of the cartons' edge are in the image, but their descriptors' support
    # overlaps the cartons: they find no match. Counted in view, they make the box's half look uncovered.
    assert "cereal_box" not in [n for n, _ in perceive(HALF_HIDDEN, recognizer(models, cache, cover_window_px=1))]


def test_a_rejection_is_logged_with_the_inliers_per_strip(models, cache, caplog):
    with caplog.at_level(logging.DEBUG, logger="clutter_search.appearance_check"):
        perceive(ALONE["cereal_honey"], recognizer(models, cache))
    messages = [r.getMessage() for r in caplog.records]
    assert any("inliers per strip of its face" in m and "cereal_box" in m for m in messages)


def geometry(angle_deg: float = 0.0, shape: str | None = None) -> ModelGeometry:
    """A 200x100 px view of a 20x10x10 cm pack (its alpha all object), the shape known or not."""
    image = np.zeros((100, 200, 4), np.uint8)
    image[:, :, 3] = 255
    known = {"pack": shape} if shape else None
    return ModelGeometry([ModelImage("pack", angle_deg, image, "pack")], {"pack": (0.2, 0.1, 0.1)}, known)


KEYPOINTS = np.array([[x, y] for x in range(5, 200, 10) for y in range(5, 100, 10)], np.float64)  # even grid


def covers(geo: ModelGeometry, inliers: np.ndarray, image_shape=(100, 200), hidden=None) -> bool:
    return inliers_cover_face(geo, 0, KEYPOINTS, inliers, np.eye(3), image_shape, AppearanceConfig(), hidden)


def between(lo: float, hi: float) -> np.ndarray:
    return KEYPOINTS[(KEYPOINTS[:, 0] >= lo) & (KEYPOINTS[:, 0] <= hi)]


@pytest.mark.parametrize("shape", [None, "box"])
@pytest.mark.parametrize("inliers_x, covered", [((5, 195), True), ((5, 95), False), ((105, 195), False)])
def test_inliers_on_one_half_of_an_evenly_printed_face_do_not_cover_it(shape, inliers_x, covered):
    assert covers(geometry(0.0, shape), between(*inliers_x)) is covered


def test_a_half_outside_the_image_or_hidden_is_not_asked_for():
    left = between(0, 100)
    assert covers(geometry(), left, image_shape=(100, 100))
    hidden = np.zeros((100, 200), bool)
    hidden[:, 100:] = True
    assert covers(geometry(), left, hidden=hidden)


def test_too_few_inliers_prove_nothing():
    assert covers(geometry(), between(0, 100)[:12])  # 6 expected on the other half, below cover_min_expected


def test_only_the_face_the_inliers_lie_on_is_asked_for():
    # Turned 30 degrees, the view shows the pack's left side (about columns 20-55) and its front (55-200).
    geo = geometry(30.0, "box")
    assert covers(geo, between(60, 195))  # the whole front: the side, without inliers, is not asked for
    assert not covers(geo, between(60, 115))  # the left half of the front (columns 55-122)


def test_a_cylinders_edges_turned_away_are_not_asked_for():
    centre = between(40, 160)
    assert covers(geometry(0.0, "cylinder"), centre)
    assert not covers(geometry(0.0), centre[centre[:, 0] < 100])
    assert not covers(geometry(0.0, "cylinder"), centre[centre[:, 0] < 100])  # half the part turned to it


@pytest.mark.parametrize("bad", [dict(cover_strips=1), dict(cover_strips=-1), dict(cover_min_share=1.5),
                                 dict(cover_min_expected=0), dict(cover_window_px=0), dict(cover_window_px=30)])
def test_bad_coverage_settings_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        AppearanceConfig(**bad)
