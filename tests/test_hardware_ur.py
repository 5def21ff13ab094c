"""The real ur_rtde client against the loopback UR controller emulator.

The emulator runs in its own process on a loopback address of its own
(127.x.y.z), because ur_rtde's control interface always uses ports
29999/30003/30004 and its constructor holds the GIL.
"""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest

from clutter_search.interfaces import ArmFault
from clutter_search.kinematics import UR5E_HOME_Q, fk_pose, matrix_from_pose
from hardware.ur_emulator.process import EmulatorProcess
from hardware.ur_arm import URArm
from hardware.ur_config import SafetyEnvelope, URArmConfig
from hardware.ur_plan import plan_push, plan_remove

pytestmark = pytest.mark.hardware

FAULT_CODES = {
    "protective_stop": "protective_stop",
    "emergency_stop": "emergency_stop",
    "drop_connection": "lost_connection",
    "stop_stream": "stream_stopped",
    "no_remote": "not_remote",
}

#: Stream watchdog for the tests that are not about it: an emulator process starved of CPU on a loaded
#: test machine must not turn the fault under test into ``stream_stopped`` (the default is 0.5 s).
PATIENT_STREAM_S = 3.0


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess(time_scale=4.0) as emu:
        yield emu.host, emu.admin


@pytest.fixture
def controller(emulator):
    host, admin = emulator
    admin.request("reset")
    admin.request("set", contact_distance_m=0.03, push_force_n=10.0, q=list(UR5E_HOME_Q))
    return host, admin


def test_connects_and_reports_controller_state(controller):
    host, _ = controller
    with URArm(host) as arm:
        status = arm.status()
        assert status["polyscope"].startswith("5.11")
        assert status["robot_mode"] == 7 and status["safety_mode"] == 1
        np.testing.assert_allclose(arm.tcp_pose(), fk_pose(np.asarray(arm.config.home_q)), atol=1e-6)


@pytest.mark.parametrize("face_offset_m", [0.0, -0.015, 0.02], ids=["at-face", "face-nearer", "face-farther"])
def test_remove_touches_the_face_then_takes_the_object(controller, face_offset_m):
    host, admin = controller
    config = URArmConfig(stream_timeout_s=PATIENT_STREAM_S)
    # The face stands face_offset_m from where perception put it (within remove_obstruction_m in front).
    admin.request("set", contact_distance_m=config.remove_touch_start_m + face_offset_m)
    point = np.array([0.30, 0.20, 0.08])
    with URArm(host, config) as arm:
        result = arm.remove(point, "milk")
    assert result.ok and result.removed_count == 1 and result.fault is None
    sent = admin.commands()
    assert [c["name"] for c in sent] == ["moveL", "moveL", "moveUntilContact", "moveL", "moveL", "moveJ"]
    plan = plan_remove(point, config)
    front, pre, touch = plan.reach
    for cmd, step in zip(sent[:2], (front, pre)):
        np.testing.assert_allclose(cmd["target"], step.target, atol=1e-9)
        assert cmd["speed"] == pytest.approx(config.move_speed_mps)
    # The touch goes along the approach (shelf +y) at touch speed, from remove_touch_start_m before the grasp pose.
    d_base = np.asarray(config.shelf2base)[:3, :3] @ [0.0, 1.0, 0.0]
    np.testing.assert_allclose(sent[2]["xd"][:3], d_base * config.touch_speed_mps, atol=1e-12)
    np.testing.assert_allclose(sent[2]["direction"][:3], d_base, atol=1e-12)
    grasp = np.asarray(config.shelf2base) @ np.append(point - [0, config.grasp_standoff_m, 0], 1.0)
    np.testing.assert_allclose(pre.target[:3], grasp[:3] - d_base * config.remove_touch_start_m, atol=1e-12)
    # The lift starts where the touch stopped; pull out, home as planned.
    lift = plan_remove(point, config, touch_depth_m=face_offset_m).take[0]
    np.testing.assert_allclose(sent[3]["target"], lift.target, atol=2e-3)
    for cmd, step in zip(sent[4:], plan.take[1:]):
        np.testing.assert_allclose(cmd["target"], step.target, atol=1e-9)


def test_remove_blocked_in_front_of_the_face_retreats_without_grasping(controller):
    host, admin = controller
    config = URArmConfig(stream_timeout_s=PATIENT_STREAM_S, gripper_digital_out=2, gripper_settle_s=0.05)
    # Another object stands 30 mm in front of the face: the touch stops 20 mm after the pre-touch pose.
    admin.request("set", contact_distance_m=config.remove_touch_start_m - 0.03)
    point = np.array([0.30, 0.20, 0.08])
    with URArm(host, config) as arm:
        result = arm.remove(point, "milk")
        assert not result.ok and result.removed_count == 0
        gap = re.match(r"blocked: the touch stopped (\d+) mm before the object's face", result.fault)
        assert gap and 28 <= int(gap[1]) <= 30, result.fault  # the touch stops within a servo tick
        sent = admin.commands()
        assert [c["name"] for c in sent] == ["moveL", "moveL", "moveUntilContact", "moveL", "moveL", "moveJ"]
        plan = plan_remove(point, config)
        for cmd, step in zip(sent[3:], plan.retreat):
            np.testing.assert_allclose(cmd["target"], step.target, atol=1e-9)
        np.testing.assert_allclose(admin.request("state")["q"], config.home_q, atol=1e-6)
        # Not a fault of the arm: it takes the next command.
        admin.request("set", contact_distance_m=config.remove_touch_start_m)
        assert arm.remove(point, "milk").ok
    outputs = [c for c in admin.commands() if c["name"] == "setStandardDigitalOut"]
    assert [(c["mask"], c["value"]) for c in outputs] == [(4, 4), (4, 0)]  # only the second remove grasped


def test_remove_without_contact_aborts_before_grasping(controller):
    host, admin = controller
    config = URArmConfig(stream_timeout_s=PATIENT_STREAM_S, gripper_digital_out=2, gripper_settle_s=0.05)
    admin.request("set", contact_distance_m=None)
    with URArm(host, config) as arm:
        with pytest.raises(ArmFault) as info:
            arm.remove(np.array([0.30, 0.20, 0.08]), "milk")
        assert info.value.code == "no_contact"
        with pytest.raises(ArmFault):
            arm.home()
    assert [c["name"] for c in admin.commands()] == ["moveL", "moveL", "moveUntilContact"]
    state = admin.request("state")
    assert not state["moving"] and state["runtime_state"] != 2  # halted through the dashboard


def test_push_runs_the_shared_plan_and_ends_home(controller):
    host, admin = controller
    config = URArmConfig(stream_timeout_s=PATIENT_STREAM_S)
    contact, direction = np.array([0.30, 0.10, 0.05]), np.array([0.3, 1.0, 0.0])
    with URArm(host, config) as arm:
        assert arm.push(contact, direction, 0.04).ok
        np.testing.assert_allclose(arm.tcp_pose(), fk_pose(np.asarray(config.home_q)), atol=1e-4)
    sent = admin.commands()
    assert [c["name"] for c in sent] == ["moveL"] * 3 + ["moveUntilContact"] + ["moveL"] * 4 + ["moveJ"]
    plan = plan_push(contact, direction, 0.04, config)
    planned = plan.reach + plan.push
    for i in (0, 1, 2, 5, 6, 7):  # transit, outside, near; back near, outside, transit: the shared waypoints
        np.testing.assert_allclose(sent[i]["target"], planned[i].target, atol=1e-9)
    np.testing.assert_allclose(sent[8]["target"], config.home_q, atol=1e-12)
    d_base = plan.direction_base
    np.testing.assert_allclose(d_base, np.asarray(config.shelf2base)[:3, :3] @ (direction / np.linalg.norm(direction)))
    touch = sent[3]
    np.testing.assert_allclose(touch["xd"][:3], d_base * config.touch_speed_mps, atol=1e-12)
    np.testing.assert_allclose(touch["direction"][:3], d_base, atol=1e-12)
    # Contact came 0.03 m after the pre-touch pose; the stroke goes 0.04 m further, the tool facing along it.
    np.testing.assert_allclose(sent[4]["target"][:3], np.asarray(sent[2]["target"][:3]) + d_base * 0.07, atol=2e-3)
    np.testing.assert_allclose(matrix_from_pose(np.asarray(sent[4]["target"]))[:3, 2], d_base, atol=1e-6)
    assert sent[4]["speed"] == pytest.approx(config.push_speed_mps)


@pytest.mark.parametrize(
    "action",
    [
        lambda arm: arm.push(np.array([0.3, 0.1, 0.05]), np.array([0.0, 1.0, 0.0]), 0.5),
        lambda arm: arm.remove(np.array([0.3, 2.0, 0.05]), "milk"),
        lambda arm: arm.remove(np.array([0.3, 0.2, -0.5]), "milk"),
        # The grasp pose is inside the box, the touch's farthest point (and a lift there) is not.
        lambda arm: arm.remove(np.array([0.3, 0.45, 0.08]), "milk"),
        lambda arm: arm.push(np.array([0.3, 0.1, 0.05]), np.array([0.0, 0.0, 0.0]), 0.05),
    ],
    ids=["push-too-far", "remove-out-of-reach", "remove-below-floor", "remove-touch-beyond-reach", "push-no-direction"],
)
def test_commands_outside_the_envelope_never_leave(controller, action):
    host, admin = controller
    with URArm(host) as arm:
        with pytest.raises(ArmFault) as info:
            action(arm)
        assert info.value.code == "envelope"
    assert admin.commands() == []


def test_envelope_rejects_fast_config():
    with pytest.raises(ArmFault, match="TCP speed"):
        URArmConfig(move_speed_mps=1.0)
    with pytest.raises(ValueError, match="workspace box"):
        SafetyEnvelope(workspace_min_base=(0, 0, 0), workspace_max_base=(0, 1, 1))
    with pytest.raises(ValueError, match="remove_touch_start_m"):
        URArmConfig(remove_touch_start_m=0.09)  # beyond max_touch_travel_m: never reaches the face
    with pytest.raises(ValueError, match="remove_obstruction_m"):
        URArmConfig(remove_obstruction_m=0.05)  # not less than remove_touch_start_m: never blocked


def test_excess_push_force_aborts_the_push(controller):
    host, admin = controller
    admin.request("set", push_force_n=80.0)
    with URArm(host) as arm:
        with pytest.raises(ArmFault) as info:
            arm.push(np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]), 0.08)
        assert info.value.code == "force_limit"
    state = admin.request("state")
    assert state["runtime_state"] != 2 and not state["moving"]  # halted through the dashboard


def test_no_contact_within_touch_travel_aborts(controller):
    host, admin = controller
    admin.request("set", contact_distance_m=None)
    with URArm(host, URArmConfig(stream_timeout_s=PATIENT_STREAM_S)) as arm:
        with pytest.raises(ArmFault) as info:
            arm.push(np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]), 0.05)
        assert info.value.code == "no_contact"
    assert not admin.request("state")["moving"]


@pytest.mark.parametrize("fault", sorted(FAULT_CODES))
def test_injected_fault_becomes_arm_fault_and_stops_commanding(controller, fault):
    host, admin = controller
    arm = URArm(host)
    try:
        # A long, slow move: 0.4 m at 0.02 m/s (5 s at the emulator's 4x time scale).
        target = arm.tcp_pose().copy()
        target[2] -= 0.4
        outcome: dict = {}

        def move() -> None:
            try:
                arm._call("moveL", target, 0.02, 0.5)
                outcome["result"] = "finished"
            except ArmFault as exc:
                outcome["fault"] = exc

        thread = threading.Thread(target=move)
        thread.start()
        time.sleep(0.3)
        admin.request("fault", fault=fault)
        # Undetected, the move would finish after ~5 s (or ur_rtde would hang): the
        # fault must end it first. The latency itself is measured, not asserted
        # here: python -m hardware.fault_latency.
        thread.join(timeout=10.0)
        assert not thread.is_alive(), f"{fault}: URArm still blocked 10 s after the fault"
        assert "fault" in outcome, outcome
        assert outcome["fault"].code == FAULT_CODES[fault]
        assert [c["name"] for c in admin.commands()] == ["moveL"]
        with pytest.raises(ArmFault):
            arm.home()
        with pytest.raises(ArmFault):
            arm.remove(np.array([0.3, 0.2, 0.08]), "milk")
        # Even once the controller is healthy again, nothing more arrives.
        admin.request("clear_faults")
        time.sleep(0.5)
        assert [c["name"] for c in admin.commands()] == ["moveL"]
    finally:
        arm.close()


def test_refuses_to_connect_out_of_remote_control(controller):
    host, admin = controller
    admin.request("fault", fault="no_remote")
    with pytest.raises(ArmFault) as info:
        URArm(host)
    assert info.value.code == "not_remote"


def test_remove_closes_and_opens_the_gripper_output(controller):
    host, admin = controller
    config = URArmConfig(stream_timeout_s=PATIENT_STREAM_S, gripper_digital_out=2, gripper_settle_s=0.05)
    admin.request("set", contact_distance_m=config.remove_touch_start_m)
    with URArm(host, config) as arm:
        assert arm.remove(np.array([0.30, 0.20, 0.08]), "milk").ok
    names = [c["name"] for c in admin.commands()]
    # closed once the touch found the face, before the lift; opened after the pull-out
    assert names == ["moveL", "moveL", "moveUntilContact", "setStandardDigitalOut", "moveL", "moveL",
                     "setStandardDigitalOut", "moveJ"]
    outputs = [c for c in admin.commands() if c["name"] == "setStandardDigitalOut"]
    assert [(c["mask"], c["value"]) for c in outputs] == [(4, 4), (4, 0)]


def test_raw_receive_interface_decodes_every_default_variable(controller):
    import rtde_receive

    host, admin = controller
    admin.request("set", q=[0.1, -1.2, 1.3, -1.4, -1.5, 0.6])
    rcv = rtde_receive.RTDEReceiveInterface(host, 500.0)
    try:
        state = admin.request("state")
        np.testing.assert_allclose(rcv.getActualQ(), state["q"], atol=1e-12)
        np.testing.assert_allclose(rcv.getActualTCPPose(), state["pose"], atol=1e-12)
        assert rcv.getRobotMode() == 7 and rcv.getSafetyMode() == 1
        assert rcv.getSafetyStatusBits() == 1 and not rcv.isProtectiveStopped()
        assert rcv.getJointMode() == [253] * 6
        assert len(rcv.getPayloadCog()) == 3 and rcv.getActualMainVoltage() == 48.0
        t0 = rcv.getTimestamp()
        time.sleep(0.1)
        assert rcv.getTimestamp() > t0
    finally:
        rcv.disconnect()


def test_unknown_output_variable_is_not_found(controller):
    import rtde_receive

    host, _ = controller
    with pytest.raises(RuntimeError, match="no_such_variable"):
        rtde_receive.RTDEReceiveInterface(host, 125.0, ["timestamp", "no_such_variable"])
