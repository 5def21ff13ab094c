"""The real ur_rtde client against the loopback UR controller emulator.

The emulator runs in its own process on a loopback address of its own
(127.x.y.z), because ur_rtde's control interface always uses ports
29999/30003/30004 and its constructor holds the GIL.
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from clutter_search.interfaces import ArmFault
from conftest import KNOWN_FREE_M, patient_config, start_slow_move

from clutter_search.kinematics import UR5E_HOME_Q, fk_pose, ik_nearest, matrix_from_pose
from hardware.ur_arm import URArm
from hardware.ur_config import SafetyEnvelope, URArmConfig
from hardware.ur_plan import check_push, check_remove, plan_remove

pytestmark = pytest.mark.hardware

FAULT_CODES = {
    "protective_stop": "protective_stop",
    "emergency_stop": "emergency_stop",
    "drop_connection": "lost_connection",
    "stop_stream": "stream_stopped",
    "no_remote": "not_remote",
    # every stop of the safety system has its own code, not the program_stopped it leaves behind
    "violation": "safety_violation",
    "safety_fault": "safety_fault",
    "safeguard_stop": "safeguard_stop",
    "system_emergency_stop": "system_emergency_stop",
}
MOVES = {"moveL", "moveJ", "moveUntilContact"}


def moves(admin) -> list[dict]:
    """The recorded motion commands (the driver also sets the tool, zeroes the sensor, detects contact...)."""
    return [c for c in admin.commands() if c["name"] in MOVES]


def test_connects_sets_the_tool_and_payload_and_reads_them_back(controller):
    host, admin = controller
    config = URArmConfig()
    with URArm(host, config) as arm:
        status = arm.status()
        assert status["polyscope"].startswith("5.11")
        assert status["robot_mode"] == 7 and status["safety_mode"] == 1
        # The controller reports the TCP at the rod's tip: the flange pose times the 20 cm offset.
        np.testing.assert_allclose(arm.tcp_pose(), fk_pose(np.asarray(config.home_q), config.tcp2flange()), atol=1e-6)
        assert status["payload_kg"] == pytest.approx(config.payload_mass_kg)
    names = [c["name"] for c in admin.commands()]
    assert names[:4] == ["setWatchdog", "setTcp", "getTCPOffset", "setPayload"] and not set(names) & MOVES
    sent = {c["name"]: c for c in admin.commands()}
    np.testing.assert_allclose(sent["setTcp"]["pose"], (0, 0, 0.20, 0, 0, 0))
    np.testing.assert_allclose(sent["setPayload"]["cog"], config.payload_cog_flange_m)
    assert sent["setWatchdog"]["min_frequency"] == config.watchdog_min_frequency_hz


def test_pre_touch_pose_puts_the_flange_a_rod_length_behind_the_tcp(controller):
    host, admin = controller
    config = patient_config()
    plan = plan_remove(np.array([0.30, 0.20, 0.08]), config)
    front, pre, _ = plan.reach
    with URArm(host, config) as arm:
        arm._run(front)
        arm._run(pre)
        state = admin.request("state")
    # The commanded TCP pose is the rod's tip; the flange stands 20 cm back along the approach.
    np.testing.assert_allclose(state["pose"][:3], pre.target[:3], atol=1e-4)
    np.testing.assert_allclose(state["flange_pose"][:3], pre.target[:3] - 0.20 * plan.direction_base, atol=1e-3)


def test_tool_or_payload_not_taken_by_the_controller_is_refused(controller):
    host, admin = controller
    # The installation's TCP is a 15 cm rod (inside the workspace at home) and setTcp does not change it.
    admin.request("set", freeze_tool=True, tcp_offset=[0.0, 0.0, 0.15, 0.0, 0.0, 0.0])
    with pytest.raises(ArmFault) as info:
        URArm(host, patient_config())
    assert info.value.code == "tool_mismatch" and "TCP offset" in info.value.reason
    assert not set(c["name"] for c in admin.commands()) & MOVES


def test_envelope_checks_move_j_at_the_tcp_not_the_flange():
    env = SafetyEnvelope()
    home = np.asarray(UR5E_HOME_Q)  # tool down, flange 0.49 m above the base
    env.check_joint(home, 1.0, 1.0, "home", np.eye(4))
    long_tool = np.eye(4)
    long_tool[2, 3] = 0.48  # the tip 8 mm above the base plane, below the box's floor
    with pytest.raises(ArmFault, match="outside workspace"):
        env.check_joint(home, 1.0, 1.0, "home", long_tool)


@pytest.mark.parametrize("face_offset_m", [0.0, -0.015, 0.02], ids=["at-face", "face-nearer", "face-farther"])
def test_remove_touches_the_face_then_takes_the_object(controller, face_offset_m):
    host, admin = controller
    config = patient_config()
    # The face stands face_offset_m from where perception put it (within remove_obstruction_m in front).
    admin.request("set", contact_distance_m=config.remove_touch_start_m + face_offset_m)
    point = np.array([0.30, 0.20, 0.08])
    with URArm(host, config) as arm:
        result = arm.remove(point, "milk", free_to_m=KNOWN_FREE_M)
    assert result.ok and result.removed_count == 1 and result.fault is None
    sent = moves(admin)
    # home -> in front of the shelf by joints; then every move near the shelf is straight
    assert [c["name"] for c in sent] == ["moveJ", "moveL", "moveL", "moveL", "moveL", "moveJ"]
    assert all(c["asynchronous"] for c in sent)
    plan = plan_remove(point, config, free_to_m=KNOWN_FREE_M)
    front, pre, touch = plan.reach
    np.testing.assert_allclose(sent[0]["target"], front.target, atol=1e-9)
    assert sent[0]["speed"] == pytest.approx(config.joint_speed_rps)
    # the moveJ's joints put the TCP at the front pose (the path checks' IK agrees with the controller's FK)
    front_pose = plan_remove(point, config, free_to_m=KNOWN_FREE_M).retreat[1].target
    np.testing.assert_allclose(fk_pose(front.target, config.tcp2flange())[:3], front_pose[:3], atol=1e-6)
    np.testing.assert_allclose(sent[1]["target"], pre.target, atol=1e-9)
    assert sent[1]["speed"] == pytest.approx(config.move_speed_mps)
    # The touch: a moveL along the approach (shelf +y) at touch speed to max_touch_travel_m past the pre-touch
    # pose, with contact detection along the approach.
    d_base = np.asarray(config.shelf2base)[:3, :3] @ [0.0, 1.0, 0.0]
    np.testing.assert_allclose(sent[2]["target"][:3], pre.target[:3] + d_base * config.envelope.max_touch_travel_m,
                               atol=2e-3)
    assert sent[2]["speed"] == pytest.approx(config.touch_speed_mps)
    detect = next(c for c in admin.commands() if c["name"] == "startContactDetection")
    np.testing.assert_allclose(detect["direction"][:3], d_base, atol=1e-12)
    grasp = np.asarray(config.shelf2base) @ np.append(point - [0, config.grasp_standoff_m, 0], 1.0)
    np.testing.assert_allclose(pre.target[:3], grasp[:3] - d_base * config.remove_touch_start_m, atol=1e-12)
    # The lift starts where the touch stopped; pull out, home as planned.
    lift = plan_remove(point, config, touch_depth_m=face_offset_m, free_to_m=KNOWN_FREE_M).take[0]
    np.testing.assert_allclose(sent[3]["target"], lift.target, atol=2e-3)
    for cmd, step in zip(sent[4:], plan.take[1:]):
        np.testing.assert_allclose(cmd["target"], step.target, atol=1e-9)


def test_remove_blocked_in_front_of_the_face_retreats_without_grasping(controller):
    host, admin = controller
    config = patient_config(gripper_output="standard:2", gripper_settle_s=0.05)
    # Another object stands 30 mm in front of the face: the touch stops 20 mm after the pre-touch pose.
    admin.request("set", contact_distance_m=config.remove_touch_start_m - 0.03)
    point = np.array([0.30, 0.20, 0.08])
    with URArm(host, config) as arm:
        result = arm.remove(point, "milk", free_to_m=KNOWN_FREE_M)
        assert not result.ok and result.removed_count == 0
        gap = re.match(r"blocked: the touch stopped (\d+) mm before the object's face", result.fault)
        assert gap and 28 <= int(gap[1]) <= 30, result.fault  # the touch stops within a servo tick
        sent = moves(admin)
        assert [c["name"] for c in sent] == ["moveJ", "moveL", "moveL", "moveL", "moveL", "moveJ"]
        plan = plan_remove(point, config, free_to_m=KNOWN_FREE_M)
        for cmd, step in zip(sent[3:], [s for s in plan.retreat if s.kind != "gripper"]):
            np.testing.assert_allclose(cmd["target"], step.target, atol=1e-9)
        np.testing.assert_allclose(admin.request("state")["q"], config.home_q, atol=1e-6)
        # Not a fault of the arm: it takes the next command.
        admin.request("set", contact_distance_m=config.remove_touch_start_m)
        assert arm.remove(point, "milk", free_to_m=KNOWN_FREE_M).ok
    outputs = [c for c in admin.commands() if c["name"] == "setStandardDigitalOut"]
    # suction on before each touch; the blocked one switched it off before backing out
    assert [(c["mask"], c["value"]) for c in outputs] == [(4, 4), (4, 0), (4, 4), (4, 0)]


def test_remove_without_contact_aborts_before_grasping(controller):
    host, admin = controller
    config = patient_config(gripper_output="standard:2", gripper_settle_s=0.05)
    admin.request("set", contact_distance_m=None)
    with URArm(host, config) as arm:
        with pytest.raises(ArmFault) as info:
            arm.remove(np.array([0.30, 0.20, 0.08]), "milk")
        assert info.value.code == "no_contact"
        with pytest.raises(ArmFault):
            arm.home()
        assert arm.halt_report["confirmed"]
    assert [c["name"] for c in moves(admin)] == ["moveJ", "moveL", "moveL"]
    # suction on before the touch, off again before the fault halts the arm
    outputs = [(c["mask"], c["value"]) for c in admin.commands() if c["name"] == "setStandardDigitalOut"]
    assert outputs == [(4, 4), (4, 0)] and admin.request("state")["digital_out"] == 0
    state = admin.request("state")
    assert not state["moving"] and state["runtime_state"] != 2  # halted through the dashboard
    assert [d["command"] for d in admin.request("commands")["dashboard"]] == ["stop"]


def test_push_runs_the_shared_plan_and_ends_home(controller):
    host, admin = controller
    config = patient_config()
    contact, direction = np.array([0.30, 0.10, 0.05]), np.array([0.3, 1.0, 0.0])
    with URArm(host, config) as arm:
        assert arm.push(contact, direction, 0.04, free_to_m=KNOWN_FREE_M).ok
        np.testing.assert_allclose(arm.tcp_pose(), fk_pose(np.asarray(config.home_q), config.tcp2flange()), atol=1e-4)
    sent = moves(admin)
    assert [c["name"] for c in sent] == ["moveJ"] + ["moveL"] * 7 + ["moveJ"]
    # The straight approach's moveJ from home would sweep the TCP below the workspace box: the arm came in
    # tilted 15 degrees down, the simulated arm's next candidate.
    plan = check_push(contact, direction, 0.04, config, free_to_m=KNOWN_FREE_M)
    assert (plan.candidate.yaw_deg, plan.candidate.pitch_deg) == (0.0, -15.0)
    planned = plan.reach + plan.push
    for i in (0, 1, 2, 5, 6, 7):  # transit, outside, near; back near, outside, transit: the shared waypoints
        np.testing.assert_allclose(sent[i]["target"], planned[i].target, atol=1e-9)
    np.testing.assert_allclose(sent[8]["target"], config.home_q, atol=1e-12)
    d_base = plan.direction_base
    np.testing.assert_allclose(d_base, np.asarray(config.shelf2base)[:3, :3] @ plan.waypoints.stroke_direction)
    heading = plan.waypoints.stroke_direction[:2]
    np.testing.assert_allclose(heading / np.linalg.norm(heading), direction[:2] / np.linalg.norm(direction[:2]))
    # The touch: a moveL at touch speed to max_touch_travel_m past the pre-touch pose, detecting contact along it.
    touch = sent[3]
    np.testing.assert_allclose(touch["target"][:3], np.asarray(sent[2]["target"][:3])
                               + d_base * config.envelope.max_touch_travel_m, atol=2e-3)
    assert touch["speed"] == pytest.approx(config.touch_speed_mps)
    detect = next(c for c in admin.commands() if c["name"] == "startContactDetection")
    np.testing.assert_allclose(detect["direction"][:3], d_base, atol=1e-12)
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
        # Refused before anything moved: a failed action, not a fault; the arm is untouched.
        result = action(arm)
        assert not result.ok and result.fault.startswith("unreachable: ") and result.fault.endswith("(envelope)")
        assert arm._fault is None
    assert moves(admin) == []


def test_envelope_rejects_fast_config():
    with pytest.raises(ArmFault, match="TCP speed"):
        URArmConfig(move_speed_mps=1.0)
    with pytest.raises(ValueError, match="workspace box"):
        SafetyEnvelope(workspace_min_base=(0, 0, 0), workspace_max_base=(0, 1, 1))
    with pytest.raises(ValueError, match="remove_touch_start_m"):
        URArmConfig(remove_touch_start_m=0.09)  # beyond max_touch_travel_m: never reaches the face
    with pytest.raises(ValueError, match="remove_obstruction_m"):
        URArmConfig(remove_obstruction_m=0.05)  # not less than remove_touch_start_m: never blocked


@pytest.mark.parametrize(("field", "value"), [
    ("tcp_pose_flange", (0.0, 0.0, 0.2)), ("tcp_pose_flange", (0.0, 0.0, 0.9, 0.0, 0.0, 0.0)),
    ("payload_cog_flange_m", (0.0, 0.0, 0.0)), ("payload_mass_kg", -0.1), ("grasped_object_mass_kg", 6.0),
])
def test_tool_and_payload_config_is_validated(field, value):
    with pytest.raises(ValueError, match=f"URArmConfig.{field}"):
        URArmConfig(**{field: value})


def test_no_contact_within_touch_travel_aborts(controller):
    host, admin = controller
    admin.request("set", contact_distance_m=None)
    with URArm(host, patient_config()) as arm:
        with pytest.raises(ArmFault) as info:
            arm.push(np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]), 0.05)
        assert info.value.code == "no_contact"
        # the message gives the touch's whole travel (it may start before the pre-touch pose) and the last part
        travel = float(info.value.reason.split("no contact within ")[1].split(" m")[0])
        assert travel >= patient_config().envelope.max_touch_travel_m
        assert f"the last {patient_config().envelope.max_touch_travel_m} m past the pre-touch pose" in info.value.reason
    assert not admin.request("state")["moving"]


@pytest.mark.parametrize("fault", sorted(FAULT_CODES))
def test_injected_fault_becomes_arm_fault_and_stops_commanding(controller, fault):
    host, admin = controller
    arm = URArm(host)
    try:
        # A long, slow move: 0.25 m at 0.02 m/s (3 s at the emulator's 4x time scale).
        thread, outcome = start_slow_move(arm, 0.25, 0.02)
        time.sleep(0.3)
        admin.request("fault", fault=fault)
        # Undetected, the move would finish after ~3 s (or ur_rtde would hang): the
        # fault must end it first. The latency itself is measured, not asserted
        # here: python -m hardware.fault_latency.
        thread.join(timeout=10.0)
        assert not thread.is_alive(), f"{fault}: URArm still blocked 10 s after the fault"
        assert "fault" in outcome, outcome
        assert outcome["fault"].code == FAULT_CODES[fault]
        assert [c["name"] for c in moves(admin)] == ["moveL"]
        with pytest.raises(ArmFault):
            arm.home()
        with pytest.raises(ArmFault):
            arm.remove(np.array([0.3, 0.2, 0.08]), "milk")
        # Even once the controller is healthy again, nothing more arrives.
        admin.request("clear_faults")
        time.sleep(0.5)
        assert [c["name"] for c in moves(admin)] == ["moveL"]
        assert not admin.request("state")["moving"]
    finally:
        arm.close()


def test_refuses_to_connect_out_of_remote_control(controller):
    host, admin = controller
    admin.request("fault", fault="no_remote")
    with pytest.raises(ArmFault) as info:
        URArm(host)
    assert info.value.code == "not_remote"


@pytest.mark.parametrize("robot_mode, name", [(3, "POWER_OFF"), (5, "IDLE")])
def test_refuses_an_arm_that_is_not_running_and_says_how_to_power_it_on(controller, robot_mode, name):
    host, admin = controller
    admin.request("set", robot_mode=robot_mode)
    try:
        with pytest.raises(ArmFault) as info:
            URArm(host, patient_config())
        assert info.value.code == "not_running" and name in info.value.reason
        assert f"clutter-search arm power-on ur:{host}" in info.value.reason
        assert not admin.request("commands")["scripts"]  # refused before ur_rtde uploads its control script
    finally:
        admin.request("clear_faults")


def test_slow_speed_slider_warns_at_connect_and_stretches_the_move_timeout(controller, caplog):
    host, admin = controller
    admin.request("set", speed_fraction=0.1)
    # 0.06 m at 0.03 m/s: 2 s of robot time at full speed (0.5 s at the emulator's 4x), ten times that at 10%,
    # far beyond a 1.5 s timeout unless the timeout counts time at full speed.
    with URArm(host, patient_config(command_timeout_s=1.5)) as arm:
        assert arm.status()["speed_fraction"] == pytest.approx(0.1)
        assert any("speed slider stands at 10%" in r.getMessage() for r in caplog.records)
        thread, outcome = start_slow_move(arm, 0.06, 0.03)
        thread.join(timeout=60.0)
        assert outcome == {"result": "finished"}
        assert admin.request("state")["speed_fraction"] == pytest.approx(0.1)


def test_reduced_mode_is_one_warning_and_the_arm_goes_on(controller, caplog):
    host, admin = controller
    try:
        with URArm(host, patient_config()) as arm:
            admin.request("fault", fault="reduced")
            for down_m in (0.02, 0.02):
                thread, outcome = start_slow_move(arm, down_m, 0.1)
                thread.join(timeout=30.0)
                assert outcome == {"result": "finished"}
        assert sum("reduced mode" in r.getMessage() for r in caplog.records) == 1
    finally:
        admin.request("clear_faults")


def test_rtde_runs_at_the_controllers_default_frequency(controller):
    host, admin = controller
    assert URArmConfig().rtde_frequency_hz is None
    with URArm(host) as arm:
        # ur_rtde given -1 asks an e-Series controller (the emulator is PolyScope 5.11) for 500 Hz
        assert admin.request("state")["rtde_output_hz"] == pytest.approx(500.0)
        assert arm.status()["rtde_frequency_hz"] == pytest.approx(500.0)


def test_polyscope_before_5_6_skips_the_remote_check_with_a_warning(controller, caplog):
    host, admin = controller
    admin.request("set", polyscope_version="URSoftware 5.4.2.76197 (Jun 09 2019)")
    with URArm(host, patient_config()) as arm:
        assert arm.status()["remote"] is None
        arm.tcp_pose()  # the state stream has no remote flag either, and that is no fault
    assert any("remote control is not checked" in r.getMessage() for r in caplog.records)


GRIP_EVENTS = MOVES | {"setStandardDigitalOut", "setToolDigitalOut", "setPayload"}


def test_remove_without_a_vacuum_switch_grasps_unchecked_and_says_so(controller, caplog):
    host, admin = controller
    config = patient_config(gripper_output="standard:2", gripper_settle_s=0.05)
    admin.request("set", contact_distance_m=config.remove_touch_start_m)
    with URArm(host, config) as arm:
        assert arm.remove(np.array([0.30, 0.20, 0.08]), "milk", free_to_m=KNOWN_FREE_M).ok
    assert any("grasps are not checked" in r.getMessage() for r in caplog.records)
    names = [c["name"] for c in admin.commands() if c["name"] in GRIP_EVENTS]
    # suction on before the touch, the press past the contact, then the object is payload; off after the pull-out
    assert names == ["setPayload", "moveJ", "moveL", "setStandardDigitalOut", "moveL", "moveL", "setPayload",
                     "moveL", "moveL", "setStandardDigitalOut", "setPayload", "moveJ"]
    outputs = [c for c in admin.commands() if c["name"] == "setStandardDigitalOut"]
    assert [(c["mask"], c["value"]) for c in outputs] == [(4, 4), (4, 0)]
    masses = [c["mass"] for c in admin.commands() if c["name"] == "setPayload"]
    tool, held = config.payload_mass_kg, config.payload_mass_kg + config.grasped_object_mass_kg
    assert masses == [pytest.approx(tool), pytest.approx(held), pytest.approx(tool)]
    assert admin.request("state")["payload_kg"] == pytest.approx(tool)


def test_grasp_without_vacuum_returns_grasp_failed_and_ends_home_with_the_suction_off(controller):
    """Fails on the code before issue 16's major 9: it returned ok=True, removed_count=1 for every grasp."""
    host, admin = controller
    config = patient_config(gripper_output="standard:2", gripper_settle_s=0.05, vacuum_digital_in=3)
    admin.request("set", contact_distance_m=config.remove_touch_start_m, vacuum_input=3, vacuum_fails=True)
    point = np.array([0.30, 0.20, 0.08])
    with URArm(host, config) as arm:
        result = arm.remove(point, "milk", free_to_m=KNOWN_FREE_M)
        assert not result.ok and result.removed_count == 0
        assert result.fault.startswith("grasp_failed: no vacuum on input 3 within vacuum_timeout_s = 0.5 s")
        state = admin.request("state")
        np.testing.assert_allclose(state["q"], config.home_q, atol=1e-6)
        assert state["digital_out"] == 0 and state["payload_kg"] == pytest.approx(config.payload_mass_kg)
        sent = moves(admin)
        # in front, pre-touch, touch, press; then straight back out along the approach before the moveJ home
        assert [c["name"] for c in sent] == ["moveJ", "moveL", "moveL", "moveL", "moveL", "moveL", "moveJ"]
        plan = plan_remove(point, config, free_to_m=KNOWN_FREE_M)
        np.testing.assert_allclose(sent[4]["target"], plan.reach[1].target, atol=1e-9)
        np.testing.assert_allclose(sent[5]["target"], plan.retreat[2].target, atol=1e-9)
        # no ArmFault: the next grasp, with vacuum, takes the object
        admin.request("set", vacuum_fails=False)
        assert arm.remove(point, "milk", free_to_m=KNOWN_FREE_M).ok
    outputs = [(c["mask"], c["value"]) for c in admin.commands() if c["name"] == "setStandardDigitalOut"]
    assert outputs == [(4, 4), (4, 0), (4, 4), (4, 0)]


def test_grasp_on_a_tool_output_presses_past_the_contact_and_waits_for_the_vacuum_switch(controller):
    host, admin = controller
    config = patient_config(gripper_output="tool:1", gripper_settle_s=0.05, vacuum_digital_in=16)
    admin.request("set", contact_distance_m=config.remove_touch_start_m, vacuum_input=16)
    point = np.array([0.30, 0.20, 0.08])
    with URArm(host, config) as arm:
        assert arm.remove(point, "milk", free_to_m=KNOWN_FREE_M).ok
    events = [c for c in admin.commands() if c["name"] in GRIP_EVENTS]
    assert [c["name"] for c in events][3:7] == ["setToolDigitalOut", "moveL", "moveL", "setPayload"]
    assert [(c["mask"], c["value"]) for c in events if c["name"] == "setToolDigitalOut"] == [(2, 2), (2, 0)]
    touch, press = events[4], events[5]
    assert press["speed"] == pytest.approx(config.touch_speed_mps)
    plan = plan_remove(point, config, free_to_m=KNOWN_FREE_M)
    grasp = plan.touch_base  # where the touch stopped: the face was where expected
    np.testing.assert_allclose(press["target"][:3], grasp[:3] + plan.direction_base * config.grasp_press_m, atol=2e-3)
    assert touch["t"] < press["t"]
    # the object was payload from the confirmed vacuum until the release
    masses = [c["mass"] for c in events if c["name"] == "setPayload"]
    assert masses == [pytest.approx(config.payload_mass_kg),
                      pytest.approx(config.payload_mass_kg + config.grasped_object_mass_kg),
                      pytest.approx(config.payload_mass_kg)]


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


def test_home_from_inside_the_shelf_backs_out_along_the_tool_before_the_joint_move(controller):
    """After a fault (a new connection finds the arm at a remove's pre-touch pose), home never moveJs from there."""
    host, admin = controller
    config = patient_config()
    plan = check_remove(np.array([0.30, 0.20, 0.08]), config)
    pre_touch = plan.reach[1].target
    # where the remove's moveJ and moveL took the arm: the branch of its moveJ joints
    q_inside = ik_nearest(plan.reach[0].target, matrix_from_pose(pre_touch), tcp2flange=config.tcp2flange())
    admin.request("set", q=list(q_inside))
    with URArm(host, config) as arm:
        np.testing.assert_allclose(arm.tcp_pose()[:3], pre_touch[:3], atol=1e-3)
        arm.home()
        sent = moves(admin)
        assert [c["name"] for c in sent] == ["moveL", "moveJ"]
        out = np.linalg.inv(config.shelf2base) @ matrix_from_pose(np.asarray(sent[0]["target"]))
        assert out[1, 3] == pytest.approx(-config.approach_clearance_m, abs=1e-6)  # in front of the opening
        # straight back along the tool: same x and z in the shelf, same orientation
        inside = np.linalg.inv(config.shelf2base) @ matrix_from_pose(pre_touch)
        np.testing.assert_allclose(out[[0, 2], 3], inside[[0, 2], 3], atol=1e-6)
        np.testing.assert_allclose(out[:3, :3], inside[:3, :3], atol=1e-9)
        np.testing.assert_allclose(arm.tcp_pose()[:3], fk_pose(np.asarray(config.home_q), config.tcp2flange())[:3],
                                   atol=2e-3)


def test_home_from_in_front_of_the_shelf_is_one_joint_move(controller):
    host, admin = controller
    with URArm(host, patient_config()) as arm:
        arm.home()
        assert [c["name"] for c in moves(admin)] == ["moveJ"]
