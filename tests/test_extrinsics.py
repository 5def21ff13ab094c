"""cam2shelf from a board on the shelf floor, rigid-transform checks on load, and the cross-check.

The views are synthetic: ``render_board_view`` projects a checkerboard lying
on the floor of the simulated compartment into the simulated Bumblebee2's
left camera at its default mounting (17 cm above the floor, 8 degrees down:
a grazing view, squares 6-7 px tall), with sensor noise.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from clutter_search.calibration import calibration_to_yaml, transform_from_file, transform_to_yaml
from clutter_search.cli import main
from clutter_search.interfaces import CalibrationError, StereoCalibration
from clutter_search.sim.camera import Bumblebee2Config
from clutter_search.stereo import StereoRectifier
from hardware.calibrate import (
    board2shelf,
    cam2shelf_from_board,
    find_corners,
    render_board_view,
    transform_disagreement,
    _shelf_ordered,
)
from hardware.ur_config import DEFAULT_SHELF2BASE

#: Tolerances of the recovered cam2shelf (measured: 0.5-0.7 mm, 0.04-0.05 deg with noise sigma 2 DN).
TOL_MM, TOL_DEG = 2.0, 0.2
BOARD, SQUARE_M, ORIGIN = (9, 6), 0.025, (0.15, 0.05, 0.0)


def _view(K, cam2shelf, size, seed=0, origin=ORIGIN):
    board2cam = np.linalg.inv(cam2shelf) @ board2shelf(origin)
    img = render_board_view(K, board2cam, BOARD, SQUARE_M, size)
    noise = np.random.default_rng(seed).normal(0.0, 2.0, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_extrinsics_recovers_the_simulated_mounting_from_the_cli(tmp_path, capsys):
    cfg = Bumblebee2Config()
    truth = cfg.left2shelf()
    cv2.imwrite(str(tmp_path / "left.png"), _view(cfg.K, truth, cfg.image_size))
    calibration_to_yaml(cfg.calibration(), tmp_path / "calib.yml")
    out = tmp_path / "cam2shelf.yml"
    assert main(["calibrate", "extrinsics", "--image", str(tmp_path / "left.png"), "--calib",
                 str(tmp_path / "calib.yml"), "--board", "9x6", "--square-mm", "25", "--origin-corner", "150,50",
                 "--rectified", "-o", str(out)]) == 0
    assert "RMS error" in capsys.readouterr().out
    distance_m, angle_deg = transform_disagreement(transform_from_file(out, "cam2shelf"), truth)
    assert distance_m * 1000 < TOL_MM and angle_deg < TOL_DEG


def test_extrinsics_of_an_unrectified_distorted_image_give_the_rectified_cameras_pose():
    k = np.array([[820.0, 0, 515.0], [0, 818.0, 380.0], [0, 0, 1]])
    r, _ = cv2.Rodrigues(np.array([0.004, -0.01, 0.002]))
    calib = StereoCalibration(k, np.array([-0.12, 0.05, 0.001, -0.0005, 0.0]), k.copy(), np.zeros(5), r,
                              np.array([-0.12, 0.001, 0.0]), (1024, 768))
    rect = StereoRectifier(calib)
    truth = Bumblebee2Config().left2shelf()  # the rectified left camera's mounting
    rectified = _view(rect.K_rect, truth, (1024, 768), seed=1)
    # what the raw sensor saw: each raw pixel looks up its rectified position
    u, v = np.meshgrid(np.arange(1024, dtype=np.float32), np.arange(768, dtype=np.float32))
    pts = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), calib.K1, calib.D1, R=rect.R1, P=rect.P1)
    maps = pts.reshape(768, 1024, 2)
    raw = cv2.remap(rectified, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderValue=128)
    result = cam2shelf_from_board(raw, calib, BOARD, SQUARE_M, ORIGIN)
    distance_m, angle_deg = transform_disagreement(result.cam2shelf, truth)
    assert distance_m * 1000 < TOL_MM and angle_deg < TOL_DEG
    # taken for rectified, the same image gives a pose off by the rectification and the distortion
    wrong = cam2shelf_from_board(raw, calib, BOARD, SQUARE_M, ORIGIN, rectified=True, max_rms_px=5.0)
    distance_m, angle_deg = transform_disagreement(wrong.cam2shelf, truth)
    assert distance_m * 1000 > 5 * TOL_MM or angle_deg > 5 * TOL_DEG


def test_the_origin_is_the_front_left_corner_whatever_the_detection_order():
    cfg = Bumblebee2Config()
    corners = find_corners(_view(cfg.K, cfg.left2shelf(), cfg.image_size), BOARD)
    obj, img = _shelf_ordered(corners, BOARD, SQUARE_M)
    assert img[0, 0] < img[-1, 0] and img[0, 1] > img[-1, 1]  # origin bottom left, last corner top right
    for other in (corners[::-1], corners.reshape(6, 9, 2)[:, ::-1].reshape(-1, 1, 2),
                  corners.reshape(6, 9, 2)[::-1].reshape(-1, 1, 2)):
        obj2, img2 = _shelf_ordered(np.ascontiguousarray(other), BOARD, SQUARE_M)
        np.testing.assert_array_equal(obj2, obj)
        np.testing.assert_array_equal(img2, img)


def test_extrinsics_refuses_a_poor_fit_and_a_missing_board():
    cfg = Bumblebee2Config()
    image = _view(cfg.K, cfg.left2shelf(), cfg.image_size)
    with pytest.raises(CalibrationError, match=r"reproject with 0\.\d\d px RMS, more than 0.01 px"):
        cam2shelf_from_board(image, cfg.calibration(), BOARD, SQUARE_M, ORIGIN, rectified=True, max_rms_px=0.01)
    with pytest.raises(CalibrationError, match="board 9x6 .* not found"):
        cam2shelf_from_board(np.full_like(image, 128), cfg.calibration(), BOARD, SQUARE_M, ORIGIN, rectified=True)


def _rigid(angle=0.3):
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.array([0.1, angle, -0.2]))[0]
    m[:3, 3] = [0.3, -0.6, 0.2]
    return m


@pytest.mark.parametrize("corrupt, message", [
    (lambda m: m @ np.diag([1.01, 1.0, 1.0, 1.0]), "not orthonormal"),
    (lambda m: m @ np.diag([1.0, -1.0, 1.0, 1.0]), "determinant -1.0000, expected \\+1"),
    (lambda m: np.vstack([m[:3], [0.0, 0.0, 0.1, 1.0]]), "last row must be 0 0 0 1"),
    (lambda m: np.vstack([np.hstack([m[:3, :3], m[:3, 3:] * 1000]), m[3:]]), "millimetres"),
])
@pytest.mark.parametrize("suffix", [".txt", ".npy", ".yml"])
def test_transform_loaders_refuse_non_rigid_matrices(tmp_path, corrupt, message, suffix):
    path = tmp_path / f"cam2shelf{suffix}"
    bad = corrupt(_rigid())
    if suffix == ".npy":
        np.save(path, bad)
    elif suffix == ".txt":
        np.savetxt(path, bad)
    else:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("cam2shelf", bad)
        fs.release()
    with pytest.raises(CalibrationError, match=f"{path.name}.*cam2shelf.*{message}"):
        transform_from_file(path, "cam2shelf")


def test_transform_yaml_round_trip_and_missing_field(tmp_path):
    m = _rigid()
    transform_to_yaml(tmp_path / "t.yml", "cam2shelf", m, reprojection_rms_px=0.1)
    np.testing.assert_allclose(transform_from_file(tmp_path / "t.yml", "cam2shelf"), m, atol=1e-12)
    with pytest.raises(CalibrationError, match="field 'shelf2base' is missing"):
        transform_from_file(tmp_path / "t.yml", "shelf2base")


def test_a_mirrored_shelf2base_in_the_arm_config_is_refused(tmp_path, capsys):
    mirrored = DEFAULT_SHELF2BASE @ np.diag([1.0, -1.0, 1.0, 1.0])
    path = tmp_path / "arm.json"
    path.write_text(json.dumps({"shelf2base": mirrored.tolist()}))
    assert main(["arm", "check", "dry-run", "--no-move", "--arm-config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "arm.json: field 'shelf2base'" in err and "determinant" in err


def test_calibrate_check_reports_the_disagreement_of_the_two_chains(tmp_path, capsys):
    cam2shelf = Bumblebee2Config().left2shelf()
    shelf2base = DEFAULT_SHELF2BASE.copy()
    shelf2base[:3, 3] += [0.004, 0.0, -0.001]
    (tmp_path / "arm.json").write_text(json.dumps({"shelf2base": shelf2base.tolist()}))
    transform_to_yaml(tmp_path / "cam2shelf.yml", "cam2shelf", cam2shelf)
    estimate = shelf2base @ cam2shelf
    estimate[:3, 3] += [0.003, 0.0, 0.004]  # 5 mm off
    transform_to_yaml(tmp_path / "cam2base.yml", "cam2base", estimate)
    argv = ["calibrate", "check", "--cam2shelf", str(tmp_path / "cam2shelf.yml"), "--arm-config",
            str(tmp_path / "arm.json"), "--cam2base", str(tmp_path / "cam2base.yml")]
    assert main(argv) == 0
    assert "disagreement  5.0 mm, 0.00 deg" in capsys.readouterr().out
    assert main([*argv, "--max-distance-mm", "4"]) == 1
    assert "calibrate check FAILED" in capsys.readouterr().err


def test_stereo_calibration_needs_the_square_size(tmp_path, capsys):
    assert main(["calibrate", "--images", str(tmp_path)]) == 2
    assert "--square-mm" in capsys.readouterr().err


def test_calibrate_shelf2base_from_three_pendant_readings(tmp_path, capsys):
    measured = DEFAULT_SHELF2BASE.copy()
    measured[:3, 3] += [0.012, -0.004, 0.003]
    pts_mm = [(measured @ [x, y, 0.0, 1.0])[:3] * 1000 for x, y in ((0, 0), (0.5, 0), (0.01, 0.3))]
    opts = [f"--{name}={','.join(f'{v:.2f}' for v in p)}" for name, p in zip(("origin", "x-point", "y-point"), pts_mm)]
    out = tmp_path / "shelf2base.yml"
    assert main(["calibrate", "shelf2base", *opts, "-o", str(out)]) == 0
    entry = capsys.readouterr().out.splitlines()[0].split("\"shelf2base\": ")[1]
    np.testing.assert_allclose(np.array(json.loads(entry)), measured, atol=1e-4)
    np.testing.assert_allclose(transform_from_file(out, "shelf2base"), measured, atol=1e-4)
    assert main(["calibrate", "shelf2base", "--origin=1,2", "--x-point=0,0,0", "--y-point=0,0,0"]) == 2
    assert "expected X,Y,Z in millimetres" in capsys.readouterr().err
