"""Calibration with the arm in the loop: the real ur_rtde client against the loopback controller emulator.

The camera cannot run here; a stand-in renders what the simulated rig's
left camera would see (``calibrate.render_plane_view``): the ChArUco board
fixed to the tool wherever the emulated controller says the TCP stands, or
an ArUco marker lying on the shelf floor. Ground truth: the simulated rig's
camera -> base (its cam2shelf and the default shelf2base).
"""

from __future__ import annotations

import json

import numpy as np

from clutter_search.interfaces import StereoFrame
from clutter_search.kinematics import matrix_from_pose
from conftest import patient_config
from hardware.calibrate import render_plane_view, transform_disagreement
from hardware.calibration_rig import record_hand_eye, solve_recording, visit_marker
from hardware.hand_eye import CharucoSpec, hand_eye_poses
from hardware.marker_check import plan_marker_visit
from hardware.ur_arm import URArm
from hardware.ur_paths import PathLimits
from test_hand_eye import CALIB, CAMERA, CAM2BASE, K_RECT, MARGIN_PX, PRINT, PX_PER_SQUARE, _floor_marker_frame


class BoardOnToolCamera:
    """StereoCamera stand-in: the board at board2tcp on the arm's TCP, as the simulated rig's left camera sees it."""

    def __init__(self, arm: URArm, board2tcp: np.ndarray, spec: CharucoSpec) -> None:
        self.arm, self.board2tcp, self.spec = arm, board2tcp, spec
        self.calibration = CALIB
        self.frames = 0

    def capture(self) -> StereoFrame:
        board2cam = np.linalg.inv(CAM2BASE) @ matrix_from_pose(self.arm.tcp_pose()) @ self.board2tcp
        image = render_plane_view(K_RECT, board2cam, PRINT, self.spec.square_m / PX_PER_SQUARE, MARGIN_PX - 0.5,
                                  CALIB.image_size)
        noise = np.random.default_rng(self.frames).normal(0, 2, image.shape)
        self.frames += 1
        left = np.clip(image + noise, 0, 255).astype(np.uint8)
        return StereoFrame(left, left, float(self.frames), rectified=True)


def test_a_hand_eye_session_on_the_emulated_arm_recovers_the_camera_in_base(controller, tmp_path):
    host, admin = controller
    spec = CharucoSpec()
    config = patient_config()
    with URArm(host, config) as arm:
        # where an operator would jog the board: in front of the shelf, facing the camera, centred on the TCP
        entry = plan_marker_visit(np.array([0.30, 0.10, 0.0]), config)
        centre = entry.entry_pose
        arm.move_joints(entry.entry_q, "to the centre pose")
        tcp_in_cam = np.linalg.inv(CAM2BASE) @ matrix_from_pose(arm.tcp_pose())
        cols, rows = spec.squares
        board2cam = np.eye(4)
        board2cam[:3, 3] = tcp_in_cam[:3, 3] - [cols * spec.square_m / 2, rows * spec.square_m / 2, 0.0]
        board2tcp = np.linalg.inv(tcp_in_cam) @ board2cam
        camera = BoardOnToolCamera(arm, board2tcp, spec)
        start = arm.tcp_pose()
        said: list[str] = []
        recording = record_hand_eye(arm, camera, CALIB, spec, hand_eye_poses(centre, 8, tilt_deg=12.0, shift_m=0.03),
                                    tmp_path / "rec", speed_mps=0.05, progress=said.append)
        assert np.allclose(arm.tcp_pose()[:3], start[:3], atol=2e-3)  # back where the session started
    doc = json.loads(recording.read_text())
    assert len(said) == 8 and all("board found" in line for line in said), said
    assert len(doc["poses"]) == 8 and (tmp_path / "rec" / "left_007.png").is_file()
    # the TCP recorded is the controller's reading, within the emulator's tracking of the commanded pose
    for entry in doc["poses"]:
        assert np.allclose(entry["tcp_pose_base"][:3], entry["commanded_pose_base"][:3], atol=2e-3)
    result, total = solve_recording(tmp_path / "rec", CALIB)
    distance_m, angle_deg = transform_disagreement(result.cam2base, CAM2BASE)
    assert total == 8 and result.used == 8
    assert distance_m < 2e-3 and angle_deg < 0.15
    moves = [c for c in admin.commands() if c["name"] == "moveL"]
    assert len(moves) >= 9 and max(c["speed"] for c in moves) <= config.touch_speed_mps + 1e-9


class FloorMarkerCamera:
    """StereoCamera stand-in: an ArUco marker on the shelf floor, as the simulated rig's pair sees it."""

    def __init__(self, centre_shelf: np.ndarray) -> None:
        self.left, self.right = _floor_marker_frame(centre_shelf)
        self.calibration = CALIB

    def capture(self) -> StereoFrame:
        return StereoFrame(self.left, self.right, 0.0, rectified=True)


def test_the_verify_step_stands_the_tool_above_the_marker_the_camera_found(controller):
    host, admin = controller
    truth = np.array([0.25, 0.08, 0.0])
    config = patient_config()
    asked, waited = [], []
    with URArm(host, config) as arm:
        report = visit_marker(arm, FloorMarkerCamera(truth), CALIB, CAMERA.left2shelf(), height_m=0.02,
                              confirm=lambda q: asked.append(q) or True, wait=waited.append)
        home_after = arm.status()["q"]
    assert len(asked) == 1 and "20 mm above it" in asked[0] and len(waited) == 1
    shelf2base = np.asarray(config.shelf2base)
    wanted = shelf2base[:3, :3] @ (truth + [0, 0, 0.02 + PathLimits().tool_radius_m]) + shelf2base[:3, 3]
    # the whole chain: camera -> shelf -> base -> TCP, within the marker's localisation and the arm's tracking
    assert np.linalg.norm(report.reached_pose[:3] - wanted) < 4e-3
    assert np.allclose(home_after, config.home_q, atol=1e-3)  # backed out and home
    moves = [c["name"] for c in admin.commands() if c["name"] in ("moveL", "moveJ")]
    # above the front waypoint, down to it, in above the marker, back out, up, (home's own back-out,) home
    assert moves[:5] == ["moveJ", "moveL", "moveL", "moveL", "moveL"] and moves[-1] == "moveJ"


def test_a_declined_visit_moves_nothing(controller):
    host, admin = controller
    with URArm(host, patient_config()) as arm:
        report = visit_marker(arm, FloorMarkerCamera(np.array([0.25, 0.08, 0.0])), CALIB, CAMERA.left2shelf(),
                              confirm=lambda q: False, wait=lambda m: None)
    assert report is None
    assert not [c for c in admin.commands() if c["name"] in ("moveL", "moveJ")]
