"""Stereo: rectification checks, disparity accuracy and the depth conversions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data

from clutter_search.interfaces import CalibrationError, StereoCalibration, StereoFrame
from clutter_search.stereo import (
    StereoConfig,
    StereoRectifier,
    compute_depth,
    compute_disparity,
    depth_from_disparity,
    depth_to_thesis_scale,
)

W, H = 320, 240
F_PX = 300.0
BASELINE = 0.12


def make_calib(T=(-BASELINE, 0.0, 0.0), size=(W, H), R=None, K=None) -> StereoCalibration:
    K = np.array([[F_PX, 0, size[0] / 2], [0, F_PX, size[1] / 2], [0, 0, 1]]) if K is None else K
    return StereoCalibration(
        K1=K, D1=np.zeros(5), K2=K.copy(), D2=np.zeros(5), R=np.eye(3) if R is None else R,
        T=np.array(T, dtype=float), image_size=size,
    )


def synthetic_pair(rng: np.random.Generator, d_near: int = 24, d_far: int = 10):
    """Rectified pair of a textured far plane with a nearer textured square in front.

    Returns (left, right, true disparity) with HxW uint8 images.
    """
    def texture(h, w):
        t = rng.integers(0, 256, size=(h // 4 + 1, w // 4 + 1)).astype(np.uint8)
        return cv2.resize(t, (t.shape[1] * 4, t.shape[0] * 4), interpolation=cv2.INTER_LINEAR)[:h, :w]

    pad = 64
    far = texture(H, W + pad)
    near = texture(100, 120)
    gt = np.full((H, W), float(d_far), dtype=np.float32)
    # Scene is rendered in right-image coordinates: a left pixel at u sees the point at u - d.
    left = np.empty((H, W), np.uint8)
    right = far[:, pad:pad + W].copy()
    left[:] = far[:, pad - d_far:pad - d_far + W]
    r0, c0 = 70, 120
    right[r0:r0 + 100, c0 - d_near:c0 - d_near + 120] = near
    left[r0:r0 + 100, c0:c0 + 120] = near
    gt[r0:r0 + 100, c0:c0 + 120] = d_near
    return left, right, gt


def test_disparity_of_synthetic_planes_is_accurate():
    left, right, gt = synthetic_pair(np.random.default_rng(0))
    disp = compute_disparity(left, right, StereoConfig(num_disparities=32))
    valid = np.isfinite(disp)
    assert valid.mean() > 0.8
    err = np.abs(disp[valid] - gt[valid])
    assert np.mean(err > 1.0) < 0.05
    # The nearer square's interior is resolved to sub-pixel accuracy.
    assert np.nanmedian(disp[90:150, 140:220]) == pytest.approx(24, abs=0.25)


def test_motorcycle_meets_the_quality_goal():
    left, right, gt = skimage.data.stereo_motorcycle()
    disp = compute_disparity(left[:, :, ::-1].copy(), right[:, :, ::-1].copy(), StereoConfig(num_disparities=64))
    gt_valid = np.isfinite(gt)
    covered = gt_valid & np.isfinite(disp)
    bad2 = np.mean(np.abs(disp[covered] - gt[covered]) > 2)
    assert covered.sum() / gt_valid.sum() >= 0.80
    assert bad2 <= 0.05


def test_rows_of_interest_match_full_frame_and_leave_the_rest_nan():
    left, right, _ = synthetic_pair(np.random.default_rng(1))
    cfg = StereoConfig(num_disparities=32)
    full = compute_disparity(left, right, cfg)
    band = compute_disparity(left, right, cfg, rows=(100, 140))
    assert np.all(np.isnan(band[:100])) and np.all(np.isnan(band[140:]))
    both = np.isfinite(full[100:140]) & np.isfinite(band[100:140])
    assert both.mean() > 0.8
    assert np.median(np.abs(full[100:140][both] - band[100:140][both])) < 0.25


def test_plain_sgbm_mode_is_available():
    left, right, gt = synthetic_pair(np.random.default_rng(2))
    disp = compute_disparity(left, right, StereoConfig(num_disparities=32, wls=False, mode="sgbm"))
    valid = np.isfinite(disp)
    assert np.median(np.abs(disp[valid] - gt[valid])) < 0.5


def test_config_for_depth_range_covers_the_range():
    cfg = StereoConfig.for_depth_range(800.0, 0.12, 0.4, 2.0)
    assert cfg.min_disparity <= 800 * 0.12 / 2.0
    assert cfg.min_disparity + cfg.num_disparities >= 800 * 0.12 / 0.4
    assert cfg.num_disparities % 16 == 0
    with pytest.raises(ValueError, match="z_min_m"):
        StereoConfig.for_depth_range(800.0, 0.12, 2.0, 0.4)
    with pytest.raises(ValueError, match="multiple of 16"):
        StereoConfig(num_disparities=20)


def test_depth_from_disparity_and_thesis_scale():
    K = np.array([[500.0, 0, 2], [0, 500.0, 1], [0, 0, 1]])
    disp = np.array([[60.0, 30.0, np.nan, 0.0]], dtype=np.float32)
    depth = depth_from_disparity(disp, K, 0.12)
    assert depth.z_m[0, 0] == pytest.approx(1.0)
    assert depth.z_m[0, 1] == pytest.approx(2.0)
    assert depth.valid.tolist() == [[True, True, False, False]]
    assert np.isnan(depth.z_m[0, 2:]).all()
    scale = depth_to_thesis_scale(depth, z_min_m=0.5, z_max_m=2.0)
    assert scale.dtype == np.uint8
    assert scale[0].tolist() == [round(254 * 1.0 / 1.5), 0, 0, 0]
    ranged = depth_from_disparity(disp, K, 0.12, z_max_m=1.5)
    assert ranged.valid.tolist() == [[True, False, False, False]]


def test_rectifier_identity_calibration_keeps_geometry():
    rect = StereoRectifier(make_calib())
    assert rect.baseline_m == pytest.approx(BASELINE)
    assert rect.focal_px == pytest.approx(F_PX, rel=0.05)
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (H, W), dtype=np.uint8)
    out = rect.rectify(StereoFrame(img, img, 0.0))
    assert out.rectified and out.left.shape == (H, W)


def test_full_depth_pipeline_recovers_plane_depth():
    left, right, gt = synthetic_pair(np.random.default_rng(4))
    rect = StereoRectifier(make_calib())
    cfg = rect.config_for_depth_range(1.0, 5.0)
    frame, disp, depth = compute_depth(StereoFrame(left, right, 0.0), rect, cfg)
    # Far plane: 10 px with f ~300 and B 0.12 -> about 3.6 m; the near square 24 px -> 1.5 m.
    expected_near = rect.focal_px * BASELINE / 24.0
    assert np.nanmedian(depth.z_m[90:150, 140:220]) == pytest.approx(expected_near, rel=0.03)


def test_image_size_mismatch_names_both_sizes():
    rect = StereoRectifier(make_calib(), source="calib.yml")
    img = np.zeros((480, 640), np.uint8)
    with pytest.raises(CalibrationError, match=r"640x480.*calib.yml.*320x240"):
        rect.rectify(StereoFrame(img, img, 0.0))


def test_left_right_size_mismatch():
    rect = StereoRectifier(make_calib())
    with pytest.raises(CalibrationError, match="left image is 320x240 but right image is 310x240"):
        rect.rectify(StereoFrame(np.zeros((H, W), np.uint8), np.zeros((H, 310), np.uint8), 0.0))
    with pytest.raises(ValueError, match="left image"):
        compute_disparity(np.zeros((H, W), np.uint8), np.zeros((H, 310), np.uint8))


@pytest.mark.parametrize(
    "calib, message",
    [
        (make_calib(T=(0.0, -BASELINE, 0.0)), "vertically"),
        (make_calib(T=(BASELINE, 0.0, 0.0)), "swapped"),
        (make_calib(T=(0.0, 0.0, 0.0)), "baseline"),
        (make_calib(R=np.diag([1.0, 1.0, 2.0])), "R is not a rotation"),
        (make_calib(K=np.array([[0.0, 0, 1], [0, 0, 1], [0, 0, 1]])), "K1 is not a camera matrix"),
        (make_calib(R=cv2.Rodrigues(np.array([0.0, 1.2, 0.0]))[0]), "remain valid"),
        (make_calib(size=(0, 240)), "image_size"),
    ],
    ids=["vertical", "swapped", "zero-baseline", "bad-R", "bad-K", "wild-rotation", "bad-size"],
)
def test_unrectifiable_calibrations_raise(calib, message):
    with pytest.raises(CalibrationError, match=message):
        StereoRectifier(calib, source="calib.yml")


def test_downscaled_matching_keeps_full_resolution_units():
    left, right, gt = synthetic_pair(np.random.default_rng(5))
    disp = compute_disparity(left, right, StereoConfig(num_disparities=32, downscale=2))
    assert disp.shape == gt.shape
    assert np.nanmedian(disp[90:150, 140:220]) == pytest.approx(24, abs=0.5)
    assert np.nanmedian(disp[10:60, 10:300]) == pytest.approx(10, abs=0.5)


def test_disparity_cli_writes_float32_npy(tmp_path):
    from clutter_search.calibration import calibration_to_yaml
    from clutter_search.cli import main

    left, right, gt = synthetic_pair(np.random.default_rng(6))
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    out = tmp_path / "disp.npy"
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--num-disparities", "32",
                 "-o", str(out)]) == 0
    disp = np.load(out)
    assert disp.dtype == np.float32 and disp.shape == (H, W)
    assert np.nanmedian(disp[90:150, 140:220]) == pytest.approx(24, abs=0.5)
    calib = calibration_to_yaml(make_calib(size=(640, 480)), tmp_path / "calib.yml")
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--calib", str(calib),
                 "-o", str(out)]) == 2


@pytest.mark.parametrize("output, message", [("disp.png", "expected a .npy file name"),
                                             ("missing_dir/d.npy", "no such directory")])
def test_disparity_cli_refuses_an_output_it_would_not_write_as_named(tmp_path, capsys, output, message):
    from clutter_search.cli import main

    left, right, _ = synthetic_pair(np.random.default_rng(6))
    cv2.imwrite(str(tmp_path / "l.png"), left)
    cv2.imwrite(str(tmp_path / "r.png"), right)
    assert main(["disparity", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / output)]) == 2
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.png", "r.png"]
