"""Hand-eye calibration and the marker check, on boards rendered where a known rig would see them.

Ground truth: the simulated rig (the Bumblebee2 model's cam2shelf, the
default shelf2base) gives the true camera -> base; a board fixed to the
tool at a known offset is rendered (``calibrate.render_plane_view``, a
pinhole camera with the rectified intrinsics, sensor noise added) at every
pose the arm would visit, and the solution must recover the truth.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from clutter_search.calibration import calibration_to_yaml, transform_from_file, transform_to_yaml
from clutter_search.cli import main
from clutter_search.interfaces import CalibrationError
from clutter_search.kinematics import matrix_from_pose, pose_from_matrix
from clutter_search.sim.camera import Bumblebee2Config
from clutter_search.stereo import StereoRectifier
from hardware.calibrate import render_plane_view, transform_disagreement
from hardware.calibration_rig import RECORDING_FILE, load_recording, solve_recording
from hardware.hand_eye import CharucoSpec, HandEyeSample, find_board, hand_eye_poses, solve_hand_eye
from hardware.marker_check import locate_marker, plan_marker_visit
from hardware.ur_config import DEFAULT_SHELF2BASE, URArmConfig

CAMERA = Bumblebee2Config().at_resolution(640, 480)
CALIB = CAMERA.calibration()
K_RECT = StereoRectifier(CALIB).K_rect
CAM2BASE = np.asarray(DEFAULT_SHELF2BASE) @ CAMERA.left2shelf()
SPEC = CharucoSpec()
PX_PER_SQUARE, MARGIN_PX = 100, 40
PRINT = SPEC.image(PX_PER_SQUARE, MARGIN_PX)


def _rigid(rvec, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = cv2.Rodrigues(np.asarray(rvec, dtype=float))[0], t
    return m


#: the board on the tool: turned and offset as a bracket would hold it
BOARD2TCP = _rigid([0.1, 3.0, 0.2], [0.03, -0.06, 0.05])


def _inv(t: np.ndarray) -> np.ndarray:
    return np.linalg.inv(t)


def _centre_pose() -> np.ndarray:
    """The TCP pose with the board 0.5 m in front of the camera, facing it, its middle on the optical axis."""
    cols, rows = SPEC.squares
    board2cam = _rigid([0, 0, 0], [-cols * SPEC.square_m / 2, -rows * SPEC.square_m / 2, 0.5])
    return pose_from_matrix(CAM2BASE @ board2cam @ _inv(BOARD2TCP))


def _render(tcp2base: np.ndarray, board2tcp: np.ndarray = BOARD2TCP, seed: int = 0) -> np.ndarray:
    """The rectified left image of the board on the tool at tcp2base, with sensor noise."""
    board2cam = _inv(CAM2BASE) @ tcp2base @ board2tcp
    image = render_plane_view(K_RECT, board2cam, PRINT, SPEC.square_m / PX_PER_SQUARE, MARGIN_PX - 0.5,
                              CALIB.image_size)
    noise = np.random.default_rng(seed).normal(0.0, 2.0, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def _samples(poses, board2tcp_at=lambda k: BOARD2TCP) -> list[HandEyeSample]:
    out = []
    for k, pose in enumerate(poses):
        tcp2base = matrix_from_pose(pose)
        out.append(HandEyeSample(tcp2base, find_board(_render(tcp2base, board2tcp_at(k), k), SPEC, CALIB,
                                                      rectified=True)))
    return out


def test_hand_eye_recovers_the_camera_in_base_and_the_board_on_the_tool():
    poses = hand_eye_poses(_centre_pose(), 10)
    samples = _samples(poses)
    assert all(s.sighting is not None for s in samples)
    result = solve_hand_eye(samples, K_RECT)
    distance_m, angle_deg = transform_disagreement(result.cam2base, CAM2BASE)
    assert distance_m < 1.5e-3 and angle_deg < 0.1
    assert np.linalg.norm(result.board2tcp[:3, 3] - BOARD2TCP[:3, 3]) < 1.5e-3
    assert result.rms_px < 0.5 and result.used == 10


def test_poses_stay_near_the_centre_and_turn_about_more_than_one_axis():
    centre = matrix_from_pose(_centre_pose())
    poses = [matrix_from_pose(p) for p in hand_eye_poses(_centre_pose(), 12, tilt_deg=15.0, shift_m=0.04)]
    assert np.allclose(poses[0], centre)
    shifts = [np.linalg.norm(p[:3, 3] - centre[:3, 3]) for p in poses[1:]]
    assert max(shifts) <= 0.04 + 1e-9 and min(shifts) > 0.01
    axes = []
    for p in poses[1:]:
        rvec = cv2.Rodrigues(centre[:3, :3].T @ p[:3, :3])[0].ravel()
        assert 14.0 < np.degrees(np.linalg.norm(rvec)) < 17.0
        axes.append(rvec / np.linalg.norm(rvec))
    # the rotation axes span all three directions of the tool (one axis alone leaves a translation unknown)
    assert np.linalg.matrix_rank(np.array(axes), tol=0.2) == 3


def test_a_board_that_slipped_on_the_tool_halfway_is_refused():
    slipped = BOARD2TCP @ _rigid([0, 0, 0.05], [0.01, 0.0, 0.0])
    samples = _samples(hand_eye_poses(_centre_pose(), 10), lambda k: BOARD2TCP if k < 5 else slipped)
    with pytest.raises(CalibrationError, match="board moved on the tool"):
        solve_hand_eye(samples, K_RECT)


def test_poses_that_barely_turn_are_refused():
    samples = _samples(hand_eye_poses(_centre_pose(), 8, tilt_deg=2.0))
    with pytest.raises(CalibrationError, match="turned at most"):
        solve_hand_eye(samples, K_RECT)


def test_too_few_poses_with_the_board_in_view_are_refused():
    away = matrix_from_pose(_centre_pose()) @ _rigid([0, 0, 0], [0.0, 0.0, -2.0])  # the board behind the camera
    samples = _samples(hand_eye_poses(_centre_pose(), 8))[:5] + [HandEyeSample(away, None)] * 3
    with pytest.raises(CalibrationError, match="found at 5 of 8 poses"):
        solve_hand_eye(samples, K_RECT)


def _write_recording(directory, poses) -> None:
    entries = []
    for k, pose in enumerate(poses):
        name = f"left_{k:03d}.png"
        cv2.imwrite(str(directory / name), _render(matrix_from_pose(pose), seed=k))
        entries.append({"image": name, "tcp_pose_base": list(pose), "commanded_pose_base": list(pose)})
    board = {"squares": list(SPEC.squares), "square_m": SPEC.square_m, "marker_m": SPEC.marker_m,
             "dictionary": SPEC.dictionary}
    (directory / RECORDING_FILE).write_text(json.dumps({"board": board, "rectified": True, "poses": entries}))


def test_calibrate_handeye_from_a_recording_writes_cam2base_and_compares_it_with_the_chain(tmp_path, capsys):
    rec = tmp_path / "rec"
    rec.mkdir()
    _write_recording(rec, hand_eye_poses(_centre_pose(), 8))
    calibration_to_yaml(CALIB, tmp_path / "calib.yml")
    transform_to_yaml(tmp_path / "cam2shelf.yml", "cam2shelf", CAMERA.left2shelf())
    out = tmp_path / "cam2base.yml"
    code = main(["calibrate", "handeye", "--from", str(rec), "--calib", str(tmp_path / "calib.yml"),
                 "--cam2shelf", str(tmp_path / "cam2shelf.yml"), "-o", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    distance_m, angle_deg = transform_disagreement(transform_from_file(out, "cam2base"), CAM2BASE)
    assert distance_m < 2e-3 and angle_deg < 0.1
    assert "poses used    8 of 8" in printed
    chain_mm = float(printed.split("vs the chain")[1].split("mm")[0])
    assert chain_mm == pytest.approx(distance_m * 1000, abs=0.05)
    # the same recording solves the same way through the library
    result, total = solve_recording(rec, CALIB)
    assert total == 8 and np.allclose(result.cam2base, transform_from_file(out, "cam2base"), atol=1e-9)


def test_a_malformed_recording_names_its_file_and_field(tmp_path):
    with pytest.raises(CalibrationError, match="hand_eye.json: expected a hand-eye recording"):
        load_recording(tmp_path)
    (tmp_path / RECORDING_FILE).write_text(json.dumps({"board": {"squares": [5, 7]}, "poses": []}))
    with pytest.raises(CalibrationError, match="hand_eye.json: missing or malformed field 'square_m'"):
        load_recording(tmp_path)
    board = {"squares": [5, 7], "square_m": 0.03, "marker_m": 0.022, "dictionary": "DICT_5X5_100"}
    bad = {"board": board, "poses": [{"image": "left_000.png", "tcp_pose_base": [0.1, 0.2]}]}
    (tmp_path / RECORDING_FILE).write_text(json.dumps(bad))
    with pytest.raises(CalibrationError, match=r"poses\[0\].tcp_pose_base: expected 6 finite numbers"):
        load_recording(tmp_path)


def test_the_printed_board_is_found_whole(tmp_path, capsys):
    out = tmp_path / "board.png"
    assert main(["calibrate", "handeye", "--print-board", str(out)]) == 0
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(SPEC.board()).detectBoard(image)
    assert ids is not None and len(ids) == (SPEC.squares[0] - 1) * (SPEC.squares[1] - 1)


def test_a_session_without_measured_sizes_is_refused_before_anything_connects(tmp_path, capsys):
    code = main(["calibrate", "handeye", "--arm", "ur:127.0.0.1", "--record", str(tmp_path / "rec")])
    assert code == 2
    assert "--square-mm and --marker-mm" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the marker on the shelf floor

MARKER_M = 0.10


def _floor_marker_frame(centre_shelf, marker_id: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rectified (left, right) images of an ArUco marker lying on the shelf floor, its top edge to the back."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    px, margin = 200, 60
    texture = cv2.copyMakeBorder(cv2.aruco.generateImageMarker(dictionary, marker_id, px), margin, margin, margin,
                                 margin, cv2.BORDER_CONSTANT, value=255)
    # marker frame: x right, y towards the front of the shelf (texture v grows downwards), z down into the floor
    plane2shelf = np.eye(4)
    plane2shelf[:3, :3] = np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1]])
    plane2shelf[:3, 3] = np.asarray(centre_shelf) + [-MARKER_M / 2, MARKER_M / 2, 0.0]
    rng = np.random.default_rng(3)
    images = []
    for cam2shelf in (CAMERA.left2shelf(), CAMERA.right2shelf()):
        image = render_plane_view(K_RECT, _inv(cam2shelf) @ plane2shelf, texture, MARKER_M / px, margin - 0.5,
                                  CALIB.image_size, background=180)
        images.append(np.clip(image + rng.normal(0, 2, image.shape), 0, 255).astype(np.uint8))
    return images[0], images[1]


def test_a_marker_on_the_floor_is_localised_in_the_shelf_frame():
    truth = np.array([0.25, 0.08, 0.0])
    left, right = _floor_marker_frame(truth)
    sighting = locate_marker(left, right, CALIB, CAMERA.left2shelf(), rectified=True)
    assert np.linalg.norm(sighting.centre_shelf - truth) < 3e-3
    assert sighting.normal_shelf @ [0, 0, 1] > np.cos(np.radians(3))
    assert sighting.width_m == pytest.approx(MARKER_M, abs=2e-3)
    with pytest.raises(CalibrationError, match=r"marker 7 .* found 0 times in the left image; markers seen: \[0\]"):
        locate_marker(left, right, CALIB, CAMERA.left2shelf(), marker_id=7, rectified=True)
    with pytest.raises(CalibrationError, match="found 0 times in the right image"):
        locate_marker(left, np.full_like(right, 180), CALIB, CAMERA.left2shelf(), rectified=True)


def test_the_marker_visit_stands_the_tool_above_the_marker_through_the_front_waypoint():
    from clutter_search.kinematics import fk_pose
    from hardware.marker_check import ENTRY_RISE_M
    from hardware.ur_paths import PathLimits

    config = URArmConfig()
    point = np.array([0.25, 0.18, 0.0])
    visit = plan_marker_visit(point, config, height_m=0.02)
    shelf2base = np.asarray(config.shelf2base)
    axis_m = 0.02 + PathLimits().tool_radius_m  # the gap is below the tool; its axis stands its radius higher
    assert np.allclose(visit.above_pose[:3], shelf2base[:3, :3] @ (point + [0, 0, axis_m]) + shelf2base[:3, 3])
    front_shelf = _inv(shelf2base) @ np.append(visit.front_pose[:3], 1.0)
    assert front_shelf[1] == pytest.approx(-config.approach_clearance_m)
    assert np.allclose(front_shelf[[0, 2]], [0.25, axis_m])
    entry_shelf = _inv(shelf2base) @ np.append(visit.entry_pose[:3], 1.0)
    assert np.allclose(entry_shelf[:3], front_shelf[:3] + [0, 0, ENTRY_RISE_M])
    # the entry joints reach the entry pose with the configured tool
    assert np.allclose(fk_pose(visit.entry_q, config.tcp2flange())[:3], visit.entry_pose[:3], atol=1e-6)
