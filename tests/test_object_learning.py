"""Learning views from stereo depth (object_segmentation, object_learning) on real pybullet renders."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutter_search.contour_recognition import width_across_m
from clutter_search.object_learning import LearnConfig, LearnedView, ViewLearner, learned_entry_fields
from clutter_search.object_segmentation import ViewRefused
from clutter_search.sim.objects import object_type
from clutter_search.sim.scenes import ObjectPlacement
from clutter_search.sim.turntable import STAND_XY_M, SimTurntable
from clutter_search.stereo import StereoRectifier


def _learner(rig: SimTurntable) -> ViewLearner:
    return ViewLearner(StereoRectifier(rig.camera.calibration, source="sim"))


@pytest.mark.parametrize("type_name, angle", [("tea_box", 30.0), ("soda_can", 0.0), ("plain_yogurt_tub", 90.0)])
def test_a_view_finds_the_object_its_height_and_width_on_a_real_render(type_name, angle):
    truth = object_type(type_name)
    with SimTurntable(type_name) as rig:
        rig.turn(angle)
        view = _learner(rig).learn(rig.camera.capture(), angle)
        seg = rig.world.segmentation() == rig.world.body_id(rig.key)
    ys, xs = np.nonzero(seg)
    h, w = view.image_bgra.shape[:2]
    # the crop holds the object's whole silhouette plus the margin, and no more than a few pixels beyond
    assert abs(w - (xs.max() - xs.min() + 1 + 2 * LearnConfig().margin_px)) <= 8
    assert abs(h - (ys.max() - ys.min() + 1 + 2 * LearnConfig().margin_px)) <= 10
    alpha = view.image_bgra[:, :, 3]
    assert set(np.unique(alpha)) == {0, 255}
    assert abs(view.height_m - truth.size_m[2]) < 0.01
    assert abs(view.width_m - width_across_m(truth.shape, truth.size_m, angle)) < 0.01


def test_the_mask_follows_the_objects_silhouette():
    with SimTurntable("milk_carton") as rig:
        rig.turn(30.0)
        learner = _learner(rig)
        frame = rig.camera.capture()
        view = learner.learn(frame, 30.0)
        seg = rig.world.segmentation() == rig.world.body_id(rig.key)
    ys, xs = np.nonzero(seg)
    # place the crop's mask back into the image at the silhouette's corner (less the margin) and compare
    m = LearnConfig().margin_px
    mask = np.zeros_like(seg)
    ch, cw = view.mask.shape
    y0, x0 = ys.min() - m, xs.min() - m
    mask[y0:y0 + ch, x0:x0 + cw] = view.mask[: seg.shape[0] - y0, : seg.shape[1] - x0] > 0
    iou = (mask & seg).sum() / (mask | seg).sum()
    assert iou > 0.85


def test_a_view_without_the_object_is_refused():
    with SimTurntable("tea_box") as rig:
        rig.world.remove(rig.key)
        with pytest.raises(ViewRefused, match="no (whole )?object in view"):
            _learner(rig).learn(rig.camera.capture(), 0.0)


def test_a_view_with_two_things_is_refused():
    x, y = STAND_XY_M
    with SimTurntable("tea_box", others=(ObjectPlacement("soda_can", 0, x + 0.13, y, 0.0),)) as rig:
        with pytest.raises(ViewRefused, match="2 things in view"):
            _learner(rig).learn(rig.camera.capture(), 0.0)


def test_an_object_cut_by_the_image_border_is_refused():
    with SimTurntable("tea_box", distance_m=0.35, offset_m=0.2) as rig:
        with pytest.raises(ViewRefused, match="touching the image border|touches the image border"):
            _learner(rig).learn(rig.camera.capture(), 0.0)


def _views(widths, angles, height=0.1, texture=0.3) -> list[LearnedView]:
    image = np.zeros((20, 20, 4), np.uint8)
    image[5:15, 5:15] = (10, 20, 30, 255)
    return [LearnedView(a, image, height, w, 0.5, texture) for w, a in zip(widths, angles)]


def test_a_box_is_told_from_a_cylinder_by_its_widths_and_its_sides_are_fitted():
    angles = [30.0 * k for k in range(12)]
    box = [0.12 * abs(math.cos(math.radians(a))) + 0.06 * abs(math.sin(math.radians(a))) for a in angles]
    fields = learned_entry_fields(_views(box, angles))
    assert fields.shape == "box"
    assert fields.size_m == pytest.approx((0.12, 0.06, 0.1), abs=1e-6)
    assert fields.color_bgr == (10, 20, 30) and not fields.textureless
    rng = np.random.default_rng(0)
    can = 0.07 + rng.normal(0, 0.002, len(angles))
    fields = learned_entry_fields(_views(can, angles, texture=0.001))
    assert fields.shape == "cylinder" and fields.textureless
    assert fields.size_m[0] == fields.size_m[1] == pytest.approx(0.07, abs=0.003)
    # a given shape is kept whatever the widths say
    assert learned_entry_fields(_views(box, angles), "cylinder").shape == "cylinder"


def test_a_box_view_that_lost_a_plain_face_does_not_shrink_the_box():
    angles = [30.0 * k for k in range(12)]
    widths = [0.155 * abs(math.cos(math.radians(a))) + 0.105 * abs(math.sin(math.radians(a))) for a in angles]
    for k in (1, 4, 7, 10):  # the face stereo missed: only the other one is measured
        widths[k] = 0.155 * abs(math.cos(math.radians(angles[k])))
    fields = learned_entry_fields(_views(widths, angles))
    assert fields.shape == "box"
    assert fields.size_m[:2] == pytest.approx((0.155, 0.105), abs=0.003)
