"""The contour recogniser (contour_recognition.py): texture-less packs found by outline, size and colour.

Real pybullet renders with sensor noise, real OpenCV stereo, the shipped database's texture-less entries;
checked against the simulator's ground truth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from clutter_search.contour_recognition import ContourModel, ContourRecognizer, contour_models, width_across_m
from clutter_search.interfaces import StereoFrame
from clutter_search.localization import localise, point_from_pixel
from clutter_search.objectdb import load_db
from clutter_search.perception_cycle import PerceptionCycle, depth_in_range
from clutter_search.sim.camera import Bumblebee2Config
from clutter_search.sim.camera_effects import CameraEffects
from clutter_search.sim.object_set import TEXTURELESS_TYPES
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.sim.world import SimWorld
from clutter_search.stereo import StereoRectifier, compute_disparity
from clutter_search.wiring import default_db_path

# every texture-less type, two of them partly behind a textured pack, beside textured packs with plain bands
_SCENE = SceneSpec("plain-packs", (
    ObjectPlacement("plain_yogurt_tub", 0, 0.12, 0.10),
    ObjectPlacement("egg_carton", 0, 0.33, 0.10, 15.0),
    ObjectPlacement("paper_bag", 0, 0.50, 0.22, -10.0),
    ObjectPlacement("plain_jar", 0, 0.26, 0.28),
    ObjectPlacement("tea_box", 0, 0.45, 0.04),
    ObjectPlacement("cream_carton", 0, 0.04 + 0.03, 0.30),
    ObjectPlacement("cereal_box", 0, 0.12, 0.33),
))


@pytest.fixture(scope="module")
def models() -> tuple[ContourModel, ...]:
    return contour_models(load_db(default_db_path()))


def _depth(world: SimWorld, frame: StereoFrame):
    rect = StereoRectifier(world.camera.calibration, source="sim")
    disparity = compute_disparity(frame.left, frame.right, rect.config_for_depth_range(0.4, 2.0, downscale=2))
    return depth_in_range(disparity, rect, 0.4, 2.0)


def _score(world: SimWorld, detections, depth) -> tuple[set[str], list[str], list[float]]:
    """(found truth keys, false detections, surface position errors in metres)."""
    seg, z_true, K = world.segmentation(), world.depth_truth(), world.camera.config.K
    found, false, errors = set(), [], []
    for det in detections:
        u, v = det.centroid_px
        key = world.key_of_body(int(seg[int(round(v)), int(round(u))]))
        if key is None or not key.startswith(det.object_name + "#") or key in found:
            false.append(f"{det.object_name} at ({u:.0f}, {v:.0f}) on {key}")
            continue
        found.add(key)
        loc = localise(det, depth, world.cam2shelf)
        truth_point = point_from_pixel(K, u, v, float(z_true[int(round(v)), int(round(u))]))
        errors.append(float(np.linalg.norm(loc.point_cam - truth_point)))
    return found, false, errors


def test_shipped_database_gives_a_model_per_textureless_type(models):
    assert sorted(m.name for m in models) == sorted(TEXTURELESS_TYPES)
    for m in models:
        assert len(m.views) == 12 and all(v.mask.any() for v in m.views)
        # the colour the views show is the pack's plain colour, shaded by the database's light
        assert np.abs(m.chroma - np.array(TEXTURELESS_TYPES[m.name].color_bgr) /
                      sum(TEXTURELESS_TYPES[m.name].color_bgr)).sum() < 0.05


@pytest.mark.parametrize("effects", ["none", "all"])
def test_every_plain_pack_at_least_half_visible_is_found_and_nothing_else(models, effects):
    camera = Bumblebee2Config(effects=CameraEffects.parse(effects))
    with SimWorld(_SCENE, camera_config=camera, noise=True) as world:
        frame = world.camera.capture()
        depth = _depth(world, frame)
        detections = ContourRecognizer(models, world.shelf, world.cam2shelf).detect(frame.left, depth)
        found, false, errors = _score(world, detections, depth)
        wanted = {t.key for t in world.ground_truth() if t.name in TEXTURELESS_TYPES and t.visible_fraction >= 0.5}
    assert wanted <= found, f"missed {wanted - found}"
    assert not false
    assert all(d.source == "contour" and d.inliers == 0 for d in detections)
    assert max(errors) < 0.02


def test_a_textured_scene_gives_no_contour_detections(models):
    scene = SceneSpec("textured", tuple(p for p in _SCENE.placements if p.type_name not in TEXTURELESS_TYPES))
    with SimWorld(scene, noise=True) as world:
        frame = world.camera.capture()
        assert ContourRecognizer(models, world.shelf, world.cam2shelf).detect(frame.left, _depth(world, frame)) == []


def test_perception_cycle_appends_contour_detections_after_surf_ones(models):
    from clutter_search.perception_cycle import build_recognizer

    db = load_db(default_db_path())
    with SimWorld(_SCENE, noise=True) as world:
        contour = ContourRecognizer(models, world.shelf, world.cam2shelf)
        rect = StereoRectifier(world.camera.calibration, source="sim")
        with PerceptionCycle(rect, build_recognizer(db), world.cam2shelf, shelf=world.shelf,
                             contour=contour) as perceive:
            observation = perceive(world.camera.capture())
    sources = [d.source for d in observation.detections]
    assert "surf" in sources and "contour" in sources
    assert sources == sorted(sources, key=lambda s: s != "surf")  # SURF first
    located = {loc.detection.object_name for loc in observation.locations if loc.detection.source == "contour"}
    assert located >= {"plain_yogurt_tub", "egg_carton"}
    assert "contour_s" in observation.timings_s


def test_width_across_the_line_of_sight():
    assert width_across_m("box", (0.2, 0.1, 0.3), 0.0) == pytest.approx(0.2)
    assert width_across_m("box", (0.2, 0.1, 0.3), 90.0) == pytest.approx(0.1)
    assert width_across_m("box", (0.2, 0.1, 0.3), 45.0) == pytest.approx(0.3 / np.sqrt(2))
    assert width_across_m("cylinder", (0.08, 0.08, 0.12), 30.0) == pytest.approx(0.08)


def test_a_view_without_a_usable_silhouette_is_refused_naming_it():
    image = np.zeros((40, 30, 3), np.uint8)
    with pytest.raises(ValueError, match="plain_jar view 30 deg: silhouette"):
        ContourModel.from_views("plain_jar", "cylinder", (0.08, 0.08, 0.12), [(30.0, image, np.zeros((40, 30), bool))])
    with pytest.raises(ValueError, match="expected a non-empty mask of the image's size"):
        ContourModel.from_views("plain_jar", "cylinder", (0.08, 0.08, 0.12), [(0.0, image, np.ones((4, 3), bool))])


def test_grey_frames_skip_the_contour_recogniser(models):
    with SimWorld(_SCENE, noise=True) as world:
        frame = world.camera.capture()
        grey = replace(frame, left=frame.left[:, :, 1].copy(), right=frame.right[:, :, 1].copy())
        rect = StereoRectifier(world.camera.calibration, source="sim")
        from clutter_search.perception_cycle import build_recognizer

        contour = ContourRecognizer(models, world.shelf, world.cam2shelf)
        with PerceptionCycle(rect, build_recognizer(load_db(default_db_path())), world.cam2shelf,
                             contour=contour) as perceive:
            observation = perceive(grey)
    assert all(d.source == "surf" for d in observation.detections)


def test_an_unreadable_silhouette_is_refused_naming_the_file_and_field(tmp_path):
    import shutil

    from clutter_search.objectdb import ObjectDBError

    shipped = load_db(default_db_path())
    copy = tmp_path / "db"
    shutil.copytree(shipped.folder / "models" / "plain_jar", copy / "models" / "plain_jar")
    shutil.copy(shipped.path, copy / "object_db.xml")
    for other in shipped:
        if other.name != "plain_jar":
            shutil.copytree(shipped.folder / "models" / other.name, copy / "models" / other.name)
    db = load_db(copy / "object_db.xml")
    (copy / "models" / "plain_jar" / "mask_030.png").write_bytes(b"not a png")
    with pytest.raises(ObjectDBError, match=r"plain_jar\.views\[1\]\.mask: expected a file OpenCV can read"):
        contour_models(db)
