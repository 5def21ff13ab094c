"""Whole-path checks of UR plans (hardware.ur_paths): keep-out boxes, joint travel, singularities.

Geometry of the simulated rig (the UR5e 0.65 m in front of the shelf, 0.2 m
below its floor, the 20 cm suction rod), so the joint configurations are the
ones the simulated arm uses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutter_search.interfaces import ArmFault, ShelfGeometry
from clutter_search.kinematics import fk_frames, fk_pose, ik_dls, matrix_from_pose
from hardware.ur_config import SafetyEnvelope, URArmConfig
from hardware.ur_paths import (
    KeepOutBox,
    PathLimits,
    check_plan_paths,
    joint_move_samples,
    shelf_keepout,
)
from hardware.ur_plan import ALONG_THE_LINE, Step, check_remove, check_steps, plan_remove

SHELF2BASE = np.array([[0.0, -1.0, 0.0, -0.65], [1.0, 0.0, 0.0, -0.30], [0.0, 0.0, 1.0, 0.20], [0.0, 0.0, 0.0, 1.0]])
TOOL = np.eye(4)
TOOL[2, 3] = 0.20
# The simulated arm's joints at its ready pose (tool into the shelf, in front of the opening) and at home.
READY_Q = np.array([-0.617, -2.0436, 2.2782, -0.2346, 0.9538, -1.5708])
HOME_Q = np.array([-2.1167, -2.0558, 2.7104, -0.6546, 0.7031, -1.5708])
SHELF = ShelfGeometry()
WIDE = SafetyEnvelope(workspace_min_base=(-1.2, -0.6, -0.1), workspace_max_base=(0.3, 0.8, 0.9))


def _config() -> URArmConfig:
    return URArmConfig(shelf2base=SHELF2BASE, home_q=tuple(HOME_Q), envelope=WIDE)


def _transit_q(point_shelf: np.ndarray, config: URArmConfig) -> np.ndarray:
    """Joints at the remove's approach pose in front of the shelf: the target of the plan's moveJ from home."""
    front = plan_remove(point_shelf, config).reach[0]
    assert front.kind == "moveJ"
    return front.target


def _paths(steps: list[Step], q_start: np.ndarray, **kwargs) -> np.ndarray:
    return check_plan_paths(steps, q_start, tcp2flange=TOOL, shelf2base=SHELF2BASE, shelf=SHELF, **kwargs)


def test_box_depth_matches_the_distance_to_the_box():
    box = KeepOutBox("b", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    centres = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.9], [1.3, 0.5, 0.5], [1.3, 1.4, 0.5], [-0.05, 0.5, 0.5]])
    depth = box.depth_inside(centres, np.full(5, 0.1))
    # inside: radius + distance to the nearest face; outside: radius - distance to the box
    np.testing.assert_allclose(depth, [0.6, 0.2, -0.2, 0.1 - 0.5, 0.05], atol=1e-12)


@pytest.mark.parametrize("point", [(0.30, 0.10, 0.05), (0.10, 0.20, 0.10), (0.55, 0.05, 0.22)])
def test_a_remove_entered_from_a_joint_move_in_front_of_the_shelf_is_clear(point):
    config = _config()
    p = np.array(point)
    plan = check_remove(p, config)
    assert plan.reach[0].kind == "moveJ"  # home -> in front of the shelf by joints, then straight in
    q_end = _paths([*plan.reach, *plan.take], HOME_Q)
    np.testing.assert_allclose(q_end, HOME_Q)


def test_a_deep_low_reach_is_refused_where_the_wrist_meets_the_floor_board():
    config = _config()
    p = np.array([0.05, 0.35, 0.04])
    plan = plan_remove(p, config, free_to_m=ALONG_THE_LINE)  # the moveL to the pre-touch pose, sampled
    check_steps(plan.reach + plan.take + plan.retreat, config)  # every end pose lies inside the workspace
    with pytest.raises(ArmFault, match="below the floor") as info:
        _paths(plan.reach, HOME_Q)
    assert info.value.code == "envelope"
    # no turned or rolled approach gets the wrist over the board's edge either: check_remove refuses it, also
    # when the way is not known free and the touch covers that stretch of the line (ur_paths skips touches)
    for free_to_m in (ALONG_THE_LINE, None, 0.1):
        with pytest.raises(ArmFault, match="below the floor"):
            check_remove(p, config, free_to_m=free_to_m)


def test_a_joint_move_whose_ends_are_clear_is_refused_where_its_path_sweeps_a_box():
    a = READY_Q.copy()
    a[0] -= 0.8
    b = READY_Q.copy()
    b[0] += 0.8
    mid = joint_move_samples(a, b, PathLimits())
    tcp_mid = (fk_frames(mid[len(mid) // 2])[-1] @ TOOL)[:3, 3]
    centre = np.linalg.inv(SHELF2BASE)[:3, :3] @ tcp_mid + np.linalg.inv(SHELF2BASE)[:3, 3]
    pillar = KeepOutBox("pillar", tuple(centre - 0.05), tuple(centre + 0.05))
    move = [Step("moveJ", b, 1.0, 1.0, "sweep")]
    check_steps(move, _config())  # the end pose is fine
    _paths([Step("moveJ", a, 1.0, 1.0, "start")], a, keepout=[pillar])  # so is the start
    for q in (a, b):
        tcp = fk_pose(q, TOOL)[:3]
        assert np.linalg.norm(tcp - tcp_mid) > 0.3
    with pytest.raises(ArmFault, match="pillar"):
        _paths(move, a, keepout=[pillar])


def test_a_joint_move_never_enters_the_compartment():
    config = _config()
    p = np.array([0.30, 0.10, 0.05])
    inside = check_remove(p, config).reach[1].target  # the pre-touch pose, inside the shelf
    q_inside = ik_dls(_transit_q(p, config), matrix_from_pose(inside), tcp2flange=TOOL, iterations=300,
                      damping=1e-4, tol=1e-10)
    steps = [Step("moveJ", q_inside, 1.0, 1.0, "straight in")]
    check_steps(steps, _config())
    with pytest.raises(ArmFault, match="inside the compartment"):
        _paths(steps, HOME_Q)
    # the same pose reached by a straight move from the transit pose is allowed
    _paths([Step("moveL", inside, 0.1, 1.0, "straight in")], _transit_q(p, config))


def test_a_wrist_turned_a_full_circle_is_refused_though_the_pose_is_the_same():
    unwound = HOME_Q.copy()
    unwound[5] += 2 * math.pi
    np.testing.assert_allclose(fk_pose(unwound, TOOL), fk_pose(HOME_Q, TOOL), atol=1e-9)
    with pytest.raises(ArmFault, match="joint 5 would travel 360 deg"):
        _paths([Step("moveJ", unwound, 1.0, 1.0, "unwind")], HOME_Q)


def test_a_line_out_of_reach_is_refused_before_anything_moves():
    far = fk_pose(READY_Q, TOOL)
    far[:3] += SHELF2BASE[:3, :3] @ np.array([0.0, 0.9, 0.0])  # 90 cm further into the shelf than the arm reaches
    with pytest.raises(ArmFault, match="no joint solution|singularity"):
        _paths([Step("moveL", far, 0.1, 1.0, "too far")], READY_Q, keepout=[])


def test_the_default_cabinet_surrounds_the_compartment_and_leaves_the_opening_free():
    boxes = shelf_keepout(SHELF)
    inside = np.array([[0.3, 0.2, 0.15]])
    in_front = np.array([[0.3, -0.05, 0.15]])
    walls = np.array([[-0.05, 0.2, 0.15], [0.65, 0.2, 0.15], [0.3, 0.2, -0.05], [0.3, 0.2, 0.35], [0.3, 0.41, 0.15]])
    for pts, hit in ((inside, False), (in_front, False)):
        assert all((box.depth_inside(pts, np.zeros(1)) > 0).any() == hit for box in boxes)
    for wall in walls:
        assert any(box.depth_inside(wall[None], np.zeros(1))[0] > 0 for box in boxes), wall
