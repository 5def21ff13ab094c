"""The controller's pre-check (IK, safety limits), refusals before motion as failed actions, checked slow moves.

The real ur_rtde client against the loopback emulator (``conftest.emulator``): the emulated controller answers
getInverseKinematicsHasSolution / isPoseWithinSafetyLimits / isJointsWithinSafetyLimits from the closed-form
UR5e IK and its safety box (``hardware.ur_emulator.limits``; admin ``set safety_box_base``).
"""

from __future__ import annotations

import numpy as np
import pytest

from clutter_search.interfaces import ArmFault
from conftest import KNOWN_FREE_M, patient_config
from hardware.ur_arm import URArm
from hardware.ur_plan import plan_remove
from hardware.ur_safety import BEYOND_SAFETY_LIMITS, NO_IK_SOLUTION, ik_query_supported, target_refusal
from hardware.ur_targets import plan_targets

pytestmark = pytest.mark.hardware

MOVES = {"moveL", "moveJ", "moveUntilContact"}
QUERIES = {"getInverseKinematicsHasSolution", "isPoseWithinSafetyLimits", "isJointsWithinSafetyLimits"}
POINT = np.array([0.30, 0.20, 0.08])  # a milk carton's face, shelf frame: a remove every check passes


def names(admin) -> list[str]:
    return [c["name"] for c in admin.commands()]


def moves(admin) -> list[dict]:
    return [c for c in admin.commands() if c["name"] in MOVES]


def box_cutting_the_approach(config, point_shelf: np.ndarray) -> list[list[float]]:
    """A safety box holding the pre-touch pose but not the grasp pose of the remove at point_shelf (base, m)."""
    plan = plan_remove(point_shelf, config)
    pre, grasp = plan.reach[1].target[:3], plan.touch_base[:3]
    axis = int(np.argmax(np.abs(plan.direction_base)))
    lo, hi = [-5.0] * 3, [5.0] * 3
    limit = float((pre[axis] + grasp[axis]) / 2)
    (hi if grasp[axis] > pre[axis] else lo)[axis] = limit
    return [lo, hi]


def test_a_remove_beyond_the_controllers_safety_limits_is_refused_before_any_motion(controller):
    host, admin = controller
    config = patient_config()
    admin.request("set", safety_box_base=box_cutting_the_approach(config, POINT))
    with URArm(host, config) as arm:
        result = arm.remove(POINT, "milk")
        # every approach candidate reaches the same face: all refused, the first one's reason given
        assert not result.ok and result.fault.startswith("unreachable: ")
        assert "touch the object's face (farthest point)" in result.fault and "beyond its safety limits" in result.fault
        assert result.fault.endswith(f"({BEYOND_SAFETY_LIMITS})") and "TCP pose [" in result.fault
        assert arm._fault is None  # healthy: nothing latched, nothing halted
    assert moves(admin) == []
    assert {"isPoseWithinSafetyLimits", "getInverseKinematicsHasSolution"} <= set(names(admin))


def test_a_reachable_remove_is_asked_of_the_controller_first_and_runs_unchanged(controller):
    host, admin = controller
    config = patient_config()
    with URArm(host, config) as arm:
        result = arm.remove(POINT, "milk", free_to_m=KNOWN_FREE_M)
    assert result.ok and result.removed_count == 1, result.fault
    sent = names(admin)
    first_move = next(i for i, n in enumerate(sent) if n in MOVES)
    asked = [c for c in admin.commands()[:first_move] if c["name"] in QUERIES]
    # every pose and joint target of the plan, both touch ends, each asked once, all accepted
    plan = plan_remove(POINT, config, free_to_m=KNOWN_FREE_M)
    expected = plan_targets(plan.reach + plan.take + plan.retreat)
    poses = [c for c in asked if c["name"] == "isPoseWithinSafetyLimits"]
    assert len(poses) >= sum(t.kind == "pose" for t in expected) and all(c["answer"] for c in asked)
    np.testing.assert_allclose(poses[0]["target"], plan.reach[1].target, atol=1e-9)  # the pre-touch pose
    # the motions are the plan's: moveJ in front, moveL to the pre-touch pose, the touch, lift, pull out, home
    assert [m["name"] for m in moves(admin)] == ["moveJ", "moveL", "moveL", "moveL", "moveL", "moveJ"]


def test_a_remove_outside_the_envelope_is_a_failed_action_and_the_arm_goes_on(controller):
    host, admin = controller
    with URArm(host, patient_config()) as arm:
        refused = arm.remove(np.array([0.3, 2.0, 0.05]), "milk")
        assert not refused.ok and refused.fault.startswith("unreachable: ") and refused.removed_count == 0
        assert moves(admin) == []
        result = arm.remove(POINT, "milk", free_to_m=KNOWN_FREE_M)
    assert result.ok and result.removed_count == 1, result.fault
    assert moves(admin)


def test_move_tcp_goes_slowly_to_a_checked_pose(controller):
    host, admin = controller
    config = patient_config()
    with URArm(host, config) as arm:
        target = arm.tcp_pose().copy()
        target[:3] += [0.03, -0.02, -0.04]
        arm.move_tcp(target, speed_mps=1.0, note="2 cm above the marker")
        np.testing.assert_allclose(arm.tcp_pose(), target, atol=2e-4)
        sent = moves(admin)[-1]
        assert sent["name"] == "moveL" and sent["speed"] == pytest.approx(config.touch_speed_mps)
        np.testing.assert_allclose(sent["target"], target, atol=1e-9)
        asked = [c for c in admin.commands() if c["name"] in QUERIES]
        assert [c["name"] for c in asked[-2:]] == ["getInverseKinematicsHasSolution", "isPoseWithinSafetyLimits"]


def test_move_tcp_refuses_before_sending(controller):
    host, admin = controller
    config = patient_config()
    with URArm(host, config) as arm:
        outside = arm.tcp_pose().copy()
        outside[2] = config.envelope.workspace_min_base[2] - 0.05
        with pytest.raises(ArmFault) as info:
            arm.move_tcp(outside, 0.01, "below the workspace")
        assert info.value.code == "envelope" and "below the workspace" in info.value.reason
        # the controller's limits: a box just below the TCP refuses a pose 3 cm above it
        above = arm.tcp_pose().copy()
        above[2] += 0.03
        admin.request("set", safety_box_base=[[-5, -5, -5], [5, 5, above[2] - 0.01]])
        with pytest.raises(ArmFault) as info:
            arm.move_tcp(above, 0.01, "up")
        assert info.value.code == BEYOND_SAFETY_LIMITS and "up:" in info.value.reason
        assert moves(admin) == []
        admin.request("set", safety_box_base=None)
        arm.move_tcp(above, 0.01, "up")  # not latched: the arm still moves
    assert len(moves(admin)) == 1


def test_move_joints_is_path_checked_and_asked_of_the_controller(controller):
    host, admin = controller
    config = patient_config()
    with URArm(host, config) as arm:
        q = np.asarray(arm.status()["q"]) + [0.1, -0.05, 0.05, 0.0, 0.0, 0.2]
        arm.move_joints(q, "turn a little")
        np.testing.assert_allclose(arm.status()["q"], q, atol=1e-3)
        assert "isJointsWithinSafetyLimits" in names(admin)
        with pytest.raises(ArmFault) as info:
            arm.move_joints(q + [0, 0, 0, 0, 0, 3.5], "unwind the wrist")  # more than half a turn: the hose
        assert info.value.code == "envelope"
    assert len(moves(admin)) == 1


def test_the_emulated_controller_answers_ur_rtdes_queries(controller):
    """ur_rtde's own calls (its script's commands 36, 37, 60) against the emulator, outside the driver."""
    import rtde_control
    import rtde_receive

    host, admin = controller
    ctrl, rcv = rtde_control.RTDEControlInterface(host), rtde_receive.RTDEReceiveInterface(host)
    try:
        pose, q = list(rcv.getActualTCPPose()), list(rcv.getActualQ())
        far = [3.0, *pose[1:]]  # 3 m from the base: beyond the UR5e's reach
        assert ctrl.getInverseKinematicsHasSolution(pose) and ctrl.isPoseWithinSafetyLimits(pose)
        assert not ctrl.getInverseKinematicsHasSolution(far) and not ctrl.isPoseWithinSafetyLimits(far)
        assert ctrl.isJointsWithinSafetyLimits(q)
        admin.request("set", safety_box_base=[[-5, -5, pose[2] + 0.1], [5, 5, 5]])
        assert ctrl.getInverseKinematicsHasSolution(pose) and not ctrl.isPoseWithinSafetyLimits(pose)
        assert not ctrl.isJointsWithinSafetyLimits(q)
    finally:
        ctrl.stopScript()
        ctrl.disconnect()
        rcv.disconnect()


def test_target_refusal_names_the_step_the_target_and_the_cause():
    pose = np.array([-0.4, 0.1, 0.3, 0.0, 3.14, 0.0])
    assert target_refusal("pose", pose, "lift", True, True) is None
    no_ik = target_refusal("pose", pose, "lift", False, False)
    assert no_ik.code == NO_IK_SOLUTION and no_ik.reason.startswith("lift: ") and "[-0.4, 0.1, 0.3," in no_ik.reason
    beyond = target_refusal("joints", np.zeros(6), "home", None, False)
    assert beyond.code == BEYOND_SAFETY_LIMITS and "joints [0.0" in beyond.reason
    assert ik_query_supported((5, 11, 1)) and ik_query_supported((3, 15)) and not ik_query_supported((5, 9))
    assert not ik_query_supported((3, 14, 2)) and not ik_query_supported(None)
