"""Simulated Bumblebee2: projection, stereo geometry, calibration files."""

from __future__ import annotations


import cv2
import numpy as np
import pytest

from clutter_search.calibration import calibration_from_yaml, calibration_to_yaml
from clutter_search.interfaces import CalibrationError, StereoCamera
from clutter_search.sim import camera as sim_camera
from clutter_search.sim.camera import Bumblebee2Config, gl_projection_from_K
from clutter_search.sim.sensor_noise import GaussianNoise
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.sim.world import SimWorld

SMALL = Bumblebee2Config().at_resolution(512, 384)

# Non-glossy boxes facing the camera at several depths (left cam z ~0.7-1.0 m).
_BOXES = SceneSpec(
    "boxes",
    (
        ObjectPlacement("cereal_box", 0, 0.16, 0.10, 0.0),
        ObjectPlacement("juice_carton", 0, 0.45, 0.05, 10.0),
        ObjectPlacement("tea_box", 0, 0.40, 0.32, -5.0),
        ObjectPlacement("soda_can", 0, 0.56, 0.25, 0.0),
    ),
)


def test_config_scales_focal_length_and_calibration_is_exact_pinhole():
    calib = SMALL.calibration()
    assert SMALL.focal_px == pytest.approx(819.5 / 2)
    assert calib.image_size == (512, 384)
    assert np.allclose(calib.K1, [[409.75, 0, 255.5], [0, 409.75, 191.5], [0, 0, 1]])
    assert np.array_equal(calib.K1, calib.K2) and not np.any(calib.D1) and not np.any(calib.D2)
    assert np.array_equal(calib.R, np.eye(3)) and np.allclose(calib.T, [-0.12, 0, 0])
    # the right camera sits +B along the left camera's x axis: x_right = x_left + T
    left, right = SMALL.left2shelf(), SMALL.right2shelf()
    p_shelf = np.array([0.3, 0.2, 0.1, 1.0])
    p_left = np.linalg.inv(left) @ p_shelf
    p_right = np.linalg.inv(right) @ p_shelf
    assert np.allclose(p_right[:3], p_left[:3] + calib.T)


def test_projection_matrix_maps_points_like_K():
    K = SMALL.K
    proj = gl_projection_from_K(K, SMALL.image_size, 0.05, 8.0)
    w, h = SMALL.image_size
    p_cam = np.array([0.1, -0.05, 0.9])
    clip = proj @ np.array([p_cam[0], -p_cam[1], -p_cam[2], 1.0])
    ndc = clip[:3] / clip[3]
    # TinyRenderer samples window pixel (i, r) at integer (i, r); rows come back top first
    u = (ndc[0] + 1) / 2 * w
    v = h - 1 - (ndc[1] + 1) / 2 * h
    expected = K @ p_cam
    assert np.allclose([u, v], expected[:2] / expected[2])


@pytest.fixture(scope="module")
def boxes_world():
    with SimWorld(_BOXES, camera_config=SMALL) as world:
        yield world


def test_camera_implements_protocol_and_renders_bgr(boxes_world):
    cam = boxes_world.camera
    assert isinstance(cam, StereoCamera)
    frame = cam.capture()
    assert frame.left.shape == (384, 512, 3) and frame.left.dtype == np.uint8
    assert frame.right.shape == frame.left.shape and frame.rectified
    assert not np.array_equal(frame.left, frame.right)


def test_rendered_silhouettes_match_the_pinhole_projection(boxes_world):
    seg = boxes_world.segmentation()
    for key in ("cereal_box#0", "juice_carton#0"):  # the unoccluded front row
        rendered = seg == boxes_world.body_id(key)
        projected = boxes_world.silhouette(key)
        iou = (rendered & projected).sum() / (rendered | projected).sum()
        assert iou > 0.99, key
        ys, xs = np.nonzero(rendered)
        ys2, xs2 = np.nonzero(projected)
        assert abs(xs.mean() - xs2.mean()) < 0.1 and abs(ys.mean() - ys2.mean()) < 0.1, key


def test_depth_truth_is_metric_z_of_a_known_face(boxes_world):
    z = boxes_world.depth_truth()
    assert z.dtype == np.float32 and z.shape == (384, 512)
    pose = boxes_world.pose_shelf("cereal_box#0")
    front_centre = pose @ np.array([0.0, -0.035, 0.0, 1.0])
    p_cam = np.linalg.inv(boxes_world.cam2shelf) @ front_centre
    uv = SMALL.K @ p_cam[:3]
    u, v = int(round(uv[0] / uv[2])), int(round(uv[1] / uv[2]))
    assert z[v, u] == pytest.approx(p_cam[2], abs=2e-4)


def _textured_object_pixels(world, min_grad=20.0):
    """(v, u) of object pixels with strong horizontal texture, away from edges."""
    seg = world.segmentation()
    objects = np.isin(seg, [world.body_id(k) for k in world.instance_keys()])
    objects = cv2.erode(objects.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    left = world.camera.render("left").bgr
    grey = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY).astype(np.float32)
    grad = np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3))
    return np.nonzero(objects & (grad > min_grad))


def test_right_image_is_left_shifted_by_fB_over_z(boxes_world):
    frame = boxes_world.camera.capture()
    z = boxes_world.depth_truth()
    vs, us = _textured_object_pixels(boxes_world)
    assert len(vs) > 2000
    f, b = SMALL.focal_px, SMALL.baseline_m
    left = cv2.cvtColor(frame.left, cv2.COLOR_BGR2GRAY).astype(np.float32)
    right = cv2.cvtColor(frame.right, cv2.COLOR_BGR2GRAY).astype(np.float32)

    def error(extra_px: float) -> float:
        x = us - (f * b / z[vs, us] + extra_px)  # same row: the pair is rectified
        x0 = np.floor(x).astype(int)
        a = x - x0
        sampled = (1 - a) * right[vs, x0] + a * right[vs, x0 + 1]
        return float(np.median(np.abs(sampled - left[vs, us])))

    exact = error(0.0)
    assert exact < 6.0
    assert error(1.0) > 2 * exact and error(-1.0) > 2 * exact


@pytest.mark.parametrize("rig_y_m", [-0.62, -0.85])
def test_sgbm_recovers_face_depth_within_2_percent(rig_y_m):
    config = Bumblebee2Config(rig_xyz_shelf_m=(0.30, rig_y_m, 0.17)).at_resolution(640, 480)
    with SimWorld(_BOXES, camera_config=config) as world:
        frame = world.camera.capture()
        z_true = world.depth_truth()
        seg = world.segmentation()
        f, b = config.focal_px, config.baseline_m
        min_disp = int(f * b / 1.4) // 16 * 16
        sgbm = cv2.StereoSGBM_create(
            minDisparity=min_disp, numDisparities=96, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
            uniquenessRatio=5, speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )
        disp = sgbm.compute(frame.left, frame.right).astype(np.float32) / 16.0
        checked = 0
        for key in world.instance_keys():
            mask = (seg == world.body_id(key)).astype(np.uint8)
            mask = cv2.erode(mask, np.ones((9, 9), np.uint8)).astype(bool) & (disp > min_disp)
            if mask.sum() < 300:
                continue
            z_sgbm = f * b / disp[mask]
            err = abs(np.median(z_sgbm) - np.median(z_true[mask])) / np.median(z_true[mask])
            assert 0.55 < np.median(z_true[mask]) < 1.25
            assert err < 0.02, (key, err)
            checked += 1
        assert checked >= 3


@pytest.fixture
def count_renders(monkeypatch):
    """A list that grows by one entry per pybullet getCameraImage call of the camera module."""
    calls = []
    real = sim_camera.p.getCameraImage

    def counting(*args, **kwargs):
        calls.append(kwargs.get("physicsClientId"))
        return real(*args, **kwargs)

    monkeypatch.setattr(sim_camera.p, "getCameraImage", counting)
    return calls


def test_frames_of_a_static_scene_share_one_render_per_view_and_differ_by_noise(count_renders):
    config = Bumblebee2Config(noise_seed=3).at_resolution(256, 192)
    with SimWorld(_BOXES, camera_config=config, noise=True) as world:
        frames = [world.camera.capture() for _ in range(3)]
        world.ground_truth()  # the same state: no render of its own
        world.depth_truth()
        assert len(count_renders) == 2  # left and right, once
        assert world.camera.stats.renders == 2 and world.camera.stats.captures == 3
        clean = world.camera.render("left").bgr.astype(int)
        assert len(count_renders) == 2
        diffs = [f.left.astype(int) - clean for f in frames]
        for d in diffs:
            assert d.mean() == pytest.approx(-0.5, abs=0.1) and 1.8 < d.std() < 2.3  # truncation: -0.5 DN
        assert not np.array_equal(diffs[0], diffs[1]) and not np.array_equal(diffs[1], diffs[2])
        assert not np.array_equal(frames[0].left, frames[0].right)


def test_a_moved_body_or_camera_renders_again(count_renders):
    with SimWorld(_BOXES, camera_config=Bumblebee2Config().at_resolution(256, 192)) as world:
        world.camera.capture()
        assert len(count_renders) == 2
        pose = world.pose_shelf("tea_box#0")
        pose[0, 3] += 0.001
        world.set_pose_shelf("tea_box#0", pose)
        world.camera.capture()
        assert len(count_renders) == 4
        world.remove("juice_carton#0")
        world.ground_truth()
        assert len(count_renders) == 5  # the left view only
        world.camera.capture()
        assert len(count_renders) == 6  # ground truth's left render serves the capture
        world.camera.config = Bumblebee2Config(pitch_deg=9.0).at_resolution(256, 192)
        n = len(count_renders)
        world.camera.capture()
        assert len(count_renders) == n + 2


def test_cached_renders_are_read_only_and_frames_are_own_copies():
    with SimWorld(_BOXES, camera_config=Bumblebee2Config().at_resolution(128, 96)) as world:
        render = world.camera.render("left")
        with pytest.raises(ValueError):
            render.bgr[0, 0] = 0
        frame = world.camera.capture()  # noise off: a copy of the render
        frame.left[0, 0] = 7
        assert np.array_equal(world.camera.render("left").bgr, render.bgr)


def test_noise_is_the_cameras_gaussian_draw_bit_for_bit():
    # The formula the camera used before the noise got its own module: seeded episodes must see the same images.
    img = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    rng = np.random.default_rng(5)
    noise = GaussianNoise(2.0, seed=5)
    for _ in range(3):
        legacy = np.clip(img.astype(np.float32) + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8)
        assert np.array_equal(noise(img), legacy)


def test_noise_statistics_independent_per_pixel():
    sigma = 2.0
    noise = GaussianNoise(sigma, seed=11)
    flat = np.full((480, 640, 3), 128, np.uint8)
    k = noise(flat).astype(float) - 128
    assert k.mean() == pytest.approx(-0.5, abs=0.01)  # truncation to a whole level
    assert k.std() == pytest.approx(np.sqrt(sigma**2 + 1 / 12), rel=0.005)
    assert np.corrcoef(k[:, :-1].ravel(), k[:, 1:].ravel())[0, 1] == pytest.approx(0.0, abs=0.005)
    assert np.corrcoef(k[..., 0].ravel(), k[..., 1].ravel())[0, 1] == pytest.approx(0.0, abs=0.005)
    again = noise(flat).astype(float) - 128
    assert np.corrcoef(k.ravel(), again.ravel())[0, 1] == pytest.approx(0.0, abs=0.005)


def test_noise_is_seeded_clips_at_the_ends_and_checks_its_input():
    img = np.random.default_rng(0).integers(0, 256, (64, 80, 3), dtype=np.uint8)
    before = img.copy()
    assert np.array_equal(GaussianNoise(2.0, seed=5)(img), GaussianNoise(2.0, seed=5)(img))
    assert not np.array_equal(GaussianNoise(2.0, seed=5)(img), GaussianNoise(2.0, seed=6)(img))
    assert np.array_equal(img, before)
    ends = GaussianNoise(2.0, seed=1)(np.array([[0, 255]] * 20000, np.uint8))
    assert ends[:, 0].min() == 0 and ends[:, 1].max() == 255  # saturated, never wrapped around
    assert ends[:, 0].max() < 20 and ends[:, 1].min() > 235
    assert np.array_equal(GaussianNoise(0.0)(img), img)
    with pytest.raises(ValueError, match="sigma"):
        GaussianNoise(-1.0)
    with pytest.raises(ValueError, match="uint8"):
        GaussianNoise(2.0)(img.astype(np.float32))


def test_calibration_yaml_round_trip(tmp_path):
    calib = Bumblebee2Config().calibration()
    path = calibration_to_yaml(calib, tmp_path / "calib.yml")
    back = calibration_from_yaml(path)
    for name in ("K1", "D1", "K2", "D2", "R", "T"):
        assert np.allclose(getattr(back, name), getattr(calib, name)), name
    assert back.image_size == (1024, 768)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("K1").mat().shape == (3, 3)
    fs.release()


_GOOD = """%YAML:1.0
---
K1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 800., 0., 320., 0., 800., 240., 0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
K2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 800., 0., 320., 0., 800., 240., 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -0.12, 0., 0. ]
image_size: [ 640, 480 ]
"""


def test_calibration_yaml_accepts_a_plain_sequence_image_size(tmp_path):
    path = tmp_path / "c.yml"
    path.write_text(_GOOD)
    assert calibration_from_yaml(path).image_size == (640, 480)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda s: s.replace("K2: !!opencv-matrix", "K9: !!opencv-matrix"), "K2"),
        (lambda s: s.replace("rows: 3\n   cols: 1", "rows: 1\n   cols: 3")
         .replace("[ -0.12, 0., 0. ]", "[ -0.12, 0. ]"), "T"),
        (lambda s: s.replace("image_size: [ 640, 480 ]", "image_size: [ 640 ]"), "image_size"),
        (lambda s: s.replace("data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]",
                             "data: [ 2., 0., 0., 0., 1., 0., 0., 0., 1. ]"), "R"),
        (lambda s: s.replace("[ 800., 0., 320., 0., 800., 240., 0., 0., 1. ]",
                             "[ 800., 0., 320., 0., 800., 240., 0., 1., 1. ]", 1), "K1"),
        (lambda s: s.replace("cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]",
                             "cols: 3\n   dt: d\n   data: [ 0., 0., 0. ]", 1), "D1"),
    ],
)
def test_calibration_yaml_errors_name_file_and_field(tmp_path, edit, field):
    path = tmp_path / "bad.yml"
    path.write_text(edit(_GOOD))
    with pytest.raises(CalibrationError) as err:
        calibration_from_yaml(path)
    assert str(path) in str(err.value) and repr(field) in str(err.value)


def test_calibration_yaml_missing_or_garbage_file(tmp_path):
    with pytest.raises(CalibrationError, match="no such"):
        calibration_from_yaml(tmp_path / "none.yml")
    bad = tmp_path / "garbage.yml"
    bad.write_text("this: [is not: {yaml")
    with pytest.raises(CalibrationError, match=str(bad)):
        calibration_from_yaml(bad)
