"""The simulated Bumblebee2's real-camera effects (sim/camera_effects.py), each against the ideal camera."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from clutter_search.bayer import demosaic, mosaic_from_bgr
from clutter_search.sim.camera import Bumblebee2Config
from clutter_search.sim.camera_effects import EFFECT_NAMES, CameraEffects
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.sim.world import SimWorld

SMALL = Bumblebee2Config().at_resolution(512, 384)

_SCENE = SceneSpec(
    "effects-boxes",
    (
        ObjectPlacement("cereal_box", 0, 0.16, 0.10, 0.0),
        ObjectPlacement("tea_box", 0, 0.40, 0.12, -5.0),
        ObjectPlacement("soda_can", 0, 0.52, 0.25, 0.0),
    ),
)


def _world(effects: CameraEffects, *, noise: bool = False, scene: SceneSpec = _SCENE) -> SimWorld:
    return SimWorld(scene, camera_config=replace(SMALL, effects=effects), noise=noise)


@pytest.fixture(scope="module")
def ideal_left() -> np.ndarray:
    with _world(CameraEffects()) as world:
        return world.camera.capture().left


def test_parse_names_all_none_and_refuses_unknown_names():
    assert CameraEffects.parse("none") == CameraEffects()
    assert CameraEffects.parse("all").names == EFFECT_NAMES
    assert CameraEffects.parse("bayer, exposure").names == ("exposure", "bayer")
    assert CameraEffects.parse("bayer").exposure_drift == 0.0
    with pytest.raises(ValueError, match="lamp, defocus, vignetting, exposure, bayer"):
        CameraEffects.parse("bayer,fog")
    with pytest.raises(ValueError, match="exposure_drift"):
        CameraEffects(exposure_drift=1.5)


def test_every_effect_off_is_the_ideal_camera(ideal_left):
    assert Bumblebee2Config().effects.names == ()
    with _world(CameraEffects()) as world:
        assert np.array_equal(world.camera.capture().left, ideal_left)


def test_bayer_records_one_colour_per_photosite_and_demosaics_with_the_hardware_code(ideal_left):
    with _world(CameraEffects(bayer=True)) as world:
        left = world.camera.capture().left
    expected = demosaic(mosaic_from_bgr(ideal_left, "RGGB"), "RGGB")
    assert np.array_equal(left, expected)
    # demosaicing cannot give back what the filter dropped: edges change, flat regions stay
    changed = np.any(left != ideal_left, axis=2)
    assert 0.05 < changed.mean() < 0.95


def test_exposure_drifts_per_frame_within_its_range_and_resumes_from_its_state(ideal_left):
    effects = CameraEffects(exposure_drift=0.2, seed=3)
    with _world(effects) as world:
        camera = world.camera
        means = [camera.capture().left.astype(float).mean() for _ in range(6)]
        state = camera.noise_state
        following = camera.capture().left
        assert "camera_exposure" in state
        camera.noise_state = state
        assert np.array_equal(camera.capture().left, following)
    ratios = np.array(means) / ideal_left.astype(float).mean()
    assert np.all((ratios > 0.78) & (ratios < 1.22)), ratios  # +-20%, a little more where levels saturate
    assert ratios.std() > 0.02  # frames differ from each other
    with _world(effects) as again:
        assert again.camera.capture().left.astype(float).mean() == pytest.approx(means[0])


def test_lamp_brightness_is_drawn_per_scene_and_kept_for_the_scene():
    effects = CameraEffects(lamp_spread=0.25)
    factors = {name: effects.lamp_factor(name) for name in ("fridge-default", "thesis-a", "random-3-5", "x")}
    assert all(0.75 <= f <= 1.25 for f in factors.values())
    assert len(set(factors.values())) == len(factors)
    assert effects.lamp_factor("thesis-a") == factors["thesis-a"]
    with _world(effects) as world, _world(CameraEffects()) as ideal:
        assert world.light.diffuse == pytest.approx(ideal.light.diffuse * effects.lamp_factor(_SCENE.name))
        lit = world.camera.render("left")
        plain = ideal.camera.render("left")
        on_objects = lit.seg > max(world.shelf_body_ids)
        ratio = lit.bgr[on_objects].astype(float).mean() / plain.bgr[on_objects].astype(float).mean()
    assert ratio != pytest.approx(1.0, abs=0.01)
    assert (ratio - 1.0) * (effects.lamp_factor(_SCENE.name) - 1.0) > 0  # brighter lamp, brighter objects


def test_defocus_blurs_and_vignetting_darkens_the_corners(ideal_left):
    def sharpness(img: np.ndarray) -> float:
        return float(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var())

    with _world(CameraEffects(defocus_sigma_px=1.4)) as world:
        blurred = world.camera.capture().left
    # sigma given at 1024 px: 0.7 px at this 512 px width
    assert np.array_equal(blurred, cv2.GaussianBlur(ideal_left, (0, 0), 0.7, borderType=cv2.BORDER_REPLICATE))
    assert sharpness(blurred) < 0.8 * sharpness(ideal_left)
    with _world(CameraEffects(vignetting=0.25)) as world:
        vignetted = world.camera.capture().left.astype(float)
    ideal = ideal_left.astype(float)
    h, w = ideal.shape[:2]
    centre = (slice(h // 2 - 10, h // 2 + 10), slice(w // 2 - 10, w // 2 + 10))
    corner = (slice(0, 12), slice(0, 12))
    assert vignetted[centre].mean() == pytest.approx(ideal[centre].mean(), rel=0.01)
    assert vignetted[corner].mean() / ideal[corner].mean() == pytest.approx(0.75, abs=0.04)


def test_all_effects_with_noise_give_a_usable_stereo_pair(ideal_left):
    with _world(CameraEffects.parse("all"), noise=True) as world:
        frame = world.camera.capture()
        second = world.camera.capture()
    assert frame.left.shape == ideal_left.shape and frame.left.dtype == np.uint8
    assert not np.array_equal(frame.left, second.left)
    # the right view still lines up with the left one: the same rows (rectified), the same exposure
    gl, gr = (cv2.cvtColor(v, cv2.COLOR_BGR2GRAY).astype(float) for v in (frame.left, frame.right))
    assert abs(gl.mean() - gr.mean()) < 0.05 * gl.mean()


def test_cli_options_reach_the_camera_and_the_episode_record(tmp_path, capsys):
    from clutter_search.cli import main
    from clutter_search.episode_log import read_episode

    plain, dark = tmp_path / "plain", tmp_path / "dark"
    for out, effects in ((plain, "none"), (dark, "vignetting")):
        assert main(["sim", "snapshot", "--scene", "thesis-a", "--no-noise", "--size", "256x192",
                     "--camera-effects", effects, "--out", str(out)]) == 0
    corner = [cv2.imread(str(d / "left.png")).astype(float)[:10, :10].mean() for d in (plain, dark)]
    assert corner[1] / corner[0] == pytest.approx(0.75, abs=0.05)
    with pytest.raises(SystemExit) as exit_info:
        main(["sim", "snapshot", "--camera-effects", "fog", "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    assert "camera effects ['fog']: expected some of lamp, defocus" in capsys.readouterr().err
    runs = tmp_path / "runs"
    main(["simulate", "--scene", "thesis-a", "--teleport", "--resolution", "half", "--frames", "1",
          "--max-steps", "1", "--no-images", "--camera-effects", "bayer,exposure", "--out", str(runs)])
    (log,) = runs.glob("*/episode.jsonl")
    assert read_episode(log).start["camera_effects"] == "bayer,exposure"


def test_evaluate_sweeps_carry_the_effects_in_their_configuration():
    from clutter_search.evaluation.plan import EvaluationConfig

    plain, real = EvaluationConfig(), EvaluationConfig(camera_effects="all")
    assert "camera_effects" not in plain.as_dict()  # the digests of sweeps from before the field stay
    assert real.as_dict()["camera_effects"] == "all" and real.digest() != plain.digest()
    assert "camera effects: all" in real.describe()
