"""``clutter-search arm check``, ``record`` and ``calibrate``; DryRunArm and make_arm."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from clutter_search.calibration import calibration_from_yaml
from clutter_search.cli import main
from clutter_search.interfaces import Arm, ArmFault
from hardware import make_arm, make_camera
from hardware.calibrate import render_board_view
from hardware.dry_run import DryRunArm
from hardware.ur_emulator.process import EmulatorProcess
from clutter_search.kinematics import fk_pose, matrix_from_pose
from hardware.replay import ReplayCamera
from hardware.ur_config import DEFAULT_SHELF2BASE, URArmConfig, arm_config_from_json, shelf2base_from_points
from hardware.ur_plan import check_push, plan_push, plan_remove
from conftest import KNOWN_FREE_M


def test_dry_run_logs_what_urarm_would_send_and_refuses_the_same():
    arm = make_arm("dry-run")
    assert isinstance(arm, DryRunArm) and isinstance(arm, Arm)
    arm.remove(np.array([0.3, 0.2, 0.08]), "milk")
    plan = plan_remove(np.array([0.3, 0.2, 0.08]), arm.config)
    planned = plan.reach + plan.take
    assert [s.note for s in arm.sent] == [s.note for s in planned]
    assert [s.kind for s in plan.reach] == ["moveJ", "moveL", "touch"]  # leaves home by joints
    arm.push(np.array([0.3, 0.1, 0.05]), np.array([0.0, 1.0, 0.0]), 0.05)
    pushed = [s.kind for s in arm.sent[len(planned):]]
    assert pushed == ["moveJ"] + ["moveL"] * 2 + ["touch"] + ["moveL"] * 4 + ["moveJ"]
    n = len(arm.sent)
    # refused before anything is sent: a failed action, as URArm's
    for result, reason in [
        (arm.push(np.array([0.3, 0.1, 0.05]), np.array([0.0, 1.0, 0.0]), 0.5), "push distance"),
        (arm.remove(np.array([0.3, 3.0, 0.08]), "milk"), "outside workspace"),
        # the touch could go past the workspace, or the lift already puts the rod into the back wall
        (arm.remove(np.array([0.3, 0.45, 0.08]), "milk"), "farthest point|outside workspace|keep-out box 'back'"),
    ]:
        assert not result.ok and re.match(rf"unreachable: .*({reason})", result.fault), result.fault
    assert len(arm.sent) == n


def test_dry_run_push_sends_the_push_plan_and_refuses_what_urarm_refuses():
    arm = DryRunArm()
    contact, direction = np.array([0.3, 0.1, 0.05]), np.array([0.0, 2.0, 0.0])
    arm.push(contact, direction, 0.05, free_to_m=KNOWN_FREE_M)
    plan = plan_push(contact, direction, 0.05, arm.config, free_to_m=KNOWN_FREE_M)
    assert [s.note for s in arm.sent] == [
        "in front of the shelf", "at the opening", "before the contact", "touch",
        "push", "back before the contact", "out of the shelf", "in front of the shelf", "home",
    ]
    for sent, planned in zip(arm.sent, plan.reach + plan.push, strict=True):
        np.testing.assert_array_equal(sent.target, planned.target)
        assert (sent.speed, sent.accel, sent.check_force) == (planned.speed, planned.accel, planned.check_force)
    assert [s.check_force for s in arm.sent] == [False] * 4 + [True] + [False] * 4
    # The touch contacts at the contact point: the push ends distance_m past it; the way out retraces the way in.
    d_base = np.asarray(arm.config.shelf2base)[:3, :3] @ [0.0, 1.0, 0.0]
    near = arm.sent[2].target[:3]
    np.testing.assert_allclose(arm.sent[4].target[:3], near + d_base * (arm.config.approach.push_standoff_m + 0.05))
    for back, way_in in ((5, 2), (6, 1)):
        np.testing.assert_array_equal(arm.sent[back].target, arm.sent[way_in].target)
    # back to the transit pose the first moveJ reached (its joints by IK)
    np.testing.assert_allclose(matrix_from_pose(arm.sent[7].target),
                               matrix_from_pose(fk_pose(arm.sent[0].target, arm.config.tcp2flange())), atol=1e-9)
    # The push end is inside the box, but a touch that finds no contact could carry it out, or the wrist would
    # scrape the floor board on the way in: refused by both arms.
    result = arm.push(np.array([0.3, 0.42, 0.05]), np.array([0.0, 1.0, 0.0]), 0.02)
    assert not result.ok and re.match(r"unreachable: .*(touch \(farthest point\)|keep-out box)", result.fault)
    assert len(arm.sent) == 9


def test_push_plan_starts_where_the_touch_stopped():
    config = URArmConfig()
    contact, direction = np.array([0.25, 0.15, 0.1]), np.array([1.0, 0.5, 0.0])
    expected = check_push(contact, direction, 0.04, config)  # a candidate turned from the straight approach
    touch_base = expected.push[0].target.copy()
    touch_base[:3] += np.array([0.01, -0.002, 0.003])
    stopped = plan_push(contact, direction, 0.04, config, touch_base=touch_base, candidate=expected.candidate)
    stroke = expected.waypoints.stroke_direction
    np.testing.assert_allclose(stroke[:2] / np.linalg.norm(stroke[:2]), direction[:2] / np.linalg.norm(direction[:2]))
    np.testing.assert_allclose(stopped.direction_base, np.asarray(config.shelf2base)[:3, :3] @ stroke)
    np.testing.assert_allclose(stopped.push[0].target[:3], touch_base[:3] + stopped.direction_base * 0.04)
    np.testing.assert_array_equal(stopped.push[0].target[3:], touch_base[3:])
    for a, b in zip(stopped.reach + stopped.push[1:], expected.reach + expected.push[1:]):
        np.testing.assert_array_equal(a.target, b.target)
    with pytest.raises(ArmFault, match="not a direction"):
        plan_push(contact, np.zeros(3), 0.04, config)


def test_make_arm_and_camera_reject_unknown_specs():
    with pytest.raises(ValueError, match="ur:HOST"):
        make_arm("kuka:1.2.3.4")
    with pytest.raises(ValueError, match="expected ur:HOST"):
        make_arm("ur:")
    with pytest.raises(ValueError, match="replay:DIR"):
        make_camera("webcam")


def test_arm_config_from_json(tmp_path):
    path = tmp_path / "arm.json"
    path.write_text(json.dumps({"home_q": [0, -1.5708, 1.5708, -1.5708, -1.5708, 0],
                                "envelope": {"max_push_force_n": 12.0}}))
    config = arm_config_from_json(str(path))
    assert config.envelope.max_push_force_n == 12.0 and isinstance(config, URArmConfig)
    path.write_text(json.dumps({"envelope": {"max_force": 1}}))
    with pytest.raises(ValueError, match="envelope.max_force.*in envelope: .*max_push_force_n"):
        arm_config_from_json(str(path))
    path.write_text(json.dumps({"gripper_out": 1}))
    with pytest.raises(ValueError, match=r"\['gripper_out'\]; valid: .*gripper_output"):
        arm_config_from_json(str(path))
    path.write_text(json.dumps({"gripper_digital_out": 1}))  # the field gripper_output replaced
    with pytest.raises(ValueError, match=r"replaced by gripper_output: write \"gripper_output\": \"standard:1\""):
        arm_config_from_json(str(path))
    path.write_text(json.dumps({"gripper_output": "tool:2"}))
    with pytest.raises(ValueError, match=r"gripper_output: expected \"standard:N\" \(N 0-7\) or \"tool:N\""):
        arm_config_from_json(str(path))
    path.write_text(json.dumps({"approach": {"push_height_m": 0.06}, "shelf": {"width_m": 0.8}}))
    config = arm_config_from_json(str(path))
    assert config.approach.push_height_m == 0.06 and config.shelf.width_m == 0.8
    path.write_text(json.dumps({"approach": {"push_standoff_m": 0.09}}))  # beyond max_touch_travel_m
    with pytest.raises(ValueError, match="push_standoff_m"):
        arm_config_from_json(str(path))
    path.write_text(json.dumps({"approach": {"standoff": 0.04}}))
    with pytest.raises(ValueError, match="approach.standoff"):
        arm_config_from_json(str(path))
    # the approach candidates: JSON lists become the tuples the configs hold (and are checked)
    path.write_text(json.dumps({"approach": {"yaws_deg": [0, 20], "pitches_deg": [0]}, "approach_rolls_deg": [0, 180]}))
    config = arm_config_from_json(str(path))
    assert (config.approach.yaws_deg, config.approach.pitches_deg, config.approach_rolls_deg) == ((0.0, 20.0), (0.0,),
                                                                                                 (0.0, 180.0))
    path.write_text(json.dumps({"approach": {"yaws_deg": []}}))
    with pytest.raises(ValueError, match="yaws_deg"):
        arm_config_from_json(str(path))


def test_arm_check_dry_run(capsys):
    assert main(["arm", "check", "dry-run"]) == 0
    assert "arm check OK" in capsys.readouterr().out


def test_arm_check_sim(capsys):
    assert main(["arm", "check", "sim"]) == 0
    out = capsys.readouterr().out
    assert "simulated UR5e" in out and "home         reached" in out and "arm check OK" in out
    assert main(["arm", "check", "sim", "--arm-config", "arm.json"]) == 2
    assert "--arm-config applies to ur:HOST and dry-run only" in capsys.readouterr().err


def test_arm_check_refuses_bad_config(tmp_path, capsys):
    path = tmp_path / "arm.json"
    path.write_text(json.dumps({"envelope": {"max_tcp_speed_mps": 0.1}}))
    assert main(["arm", "check", "dry-run", "--arm-config", str(path)]) == 2
    assert "exceeds 0.1 m/s" in capsys.readouterr().err


@pytest.mark.hardware
def test_arm_check_against_the_emulator(capsys):
    with EmulatorProcess(time_scale=4.0) as emu:
        emu.admin.request("set", q=[0.3, -1.4, 1.5, -1.6, -1.5, 0.1])
        assert main(["arm", "check", f"ur:{emu.host}", "--yes"]) == 0
        out = capsys.readouterr().out
        assert "PolyScope 5.11" in out and "Safetystatus: NORMAL" in out and "arm check OK" in out
        home = [c for c in emu.admin.commands() if c["name"] == "moveJ"]
        np.testing.assert_allclose(home[-1]["target"], URArmConfig().home_q)
        emu.admin.request("fault", fault="emergency_stop")
        assert main(["arm", "check", f"ur:{emu.host}", "--yes"]) == 1
        assert "FAILED (emergency_stop)" in capsys.readouterr().err


def test_calibrate_writes_calib_yml(tmp_path, capsys):
    rng = np.random.default_rng(5)
    k = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    left2right = np.eye(4)
    left2right[0, 3] = -0.1
    for i in range(8):
        r, _ = cv2.Rodrigues(rng.uniform(-0.5, 0.5, 3))
        pose = np.eye(4)
        pose[:3, :3] = r
        centre = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.45, 0.65)])
        pose[:3, 3] = centre - r @ [0.1, 0.0625, 0]
        for side, b2c in (("left", pose), ("right", left2right @ pose)):
            cv2.imwrite(str(tmp_path / f"{side}_{i:06d}.png"), render_board_view(k, b2c, (9, 6), 0.025, (640, 480)))
    out = tmp_path / "calib.yml"
    assert main(["calibrate", "--images", str(tmp_path), "--board", "9x6", "--square-mm", "25", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RMS error" in text
    calib = calibration_from_yaml(out)
    assert calib.image_size == (640, 480)
    assert calib.baseline_m == pytest.approx(0.1, abs=0.003)


def test_calibrate_reports_missing_images(tmp_path, capsys):
    assert main(["calibrate", "--images", str(tmp_path), "--square-mm", "25", "-o", str(tmp_path / "c.yml")]) == 1
    assert "no left_*.png" in capsys.readouterr().err


def test_record_sim_then_replay(tmp_path, capsys):
    out = tmp_path / "rec"
    assert main(["record", "--camera", "sim", "--frames", "1", "--out", str(out)]) == 0
    cam = make_camera(f"replay:{out}")
    assert isinstance(cam, ReplayCamera)
    frame = cam.capture()
    w, h = cam.calibration.image_size
    assert frame.left.shape[:2] == (h, w) and frame.right.shape == frame.left.shape


def test_record_options_for_the_bumblebee2_only(tmp_path, capsys):
    assert main(["record", "--camera", "sim", "--calib", "calib.yml", "--out", str(tmp_path / "r")]) == 2
    assert "--calib and --bayer apply to --camera bumblebee2 only" in capsys.readouterr().err


def test_shelf2base_from_touched_points():
    t = DEFAULT_SHELF2BASE
    pts = [t @ np.array([x, y, 0.0, 1.0]) for x, y in ((0, 0), (0.5, 0.0), (0.02, 0.3))]
    np.testing.assert_allclose(shelf2base_from_points(*(p[:3] for p in pts)), t, atol=1e-12)
    with pytest.raises(ValueError, match="x point"):
        shelf2base_from_points(pts[0][:3], pts[0][:3], pts[2][:3])


def test_dry_run_plans_gripper_steps_only_when_configured():
    plain = plan_remove(np.array([0.3, 0.2, 0.08]), URArmConfig())
    gripped = plan_remove(np.array([0.3, 0.2, 0.08]), URArmConfig(gripper_output="standard:0"))
    assert "gripper" not in [s.kind for s in plain.reach + plain.take + plain.retreat]
    # suction on before the touch; the press past the contact and the vacuum check before the lift
    assert [s.kind for s in gripped.reach] == ["moveJ", "moveL", "gripper", "touch"]
    assert [s.kind for s in gripped.take][:3] == ["moveL", "check_vacuum", "moveL"]
    assert [s.note for s in gripped.take if s.kind == "gripper"] == ["release"]
    assert [s.kind for s in gripped.retreat][0] == "gripper"  # suction off before backing out
