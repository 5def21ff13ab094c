"""The emulated controller's answers to ur_rtde's reachability queries: IK solutions and safety limits.

``getInverseKinematicsHasSolution`` (script commands 60, 61): the closed-form
UR5e IK (``clutter_search.kinematics.ik_solutions``) finds a solution for
the pose with the controller's TCP offset. ``isPoseWithinSafetyLimits``
(36): it has one and the TCP lies in the emulated safety box;
``isJointsWithinSafetyLimits`` (37): every joint within +-2 pi and the TCP
of those joints in the box. The box stands for PolyScope's safety planes and
tool-position limits: ``ControllerState.safety_box_base``, ``(lo, hi)``
corners (3,) m in base, None (the default) allowing everything. Poses are UR
poses ``[x, y, z, rx, ry, rz]`` in base (metres, axis-angle), joints radians.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from clutter_search.kinematics import fk_pose, ik_solutions, matrix_from_pose

if TYPE_CHECKING:
    from hardware.ur_emulator.robot import ControllerState

#: a UR joint turns this far either way, rad
JOINT_LIMIT_RAD = 2 * math.pi


def ik_has_solution(st: ControllerState, pose: np.ndarray) -> bool:
    """Whether some joints (6,) place the controller's TCP at the UR pose pose (6,)."""
    return bool(ik_solutions(matrix_from_pose(np.asarray(pose, dtype=float)), tcp2flange=st.tcp2flange))


def in_safety_box(st: ControllerState, point_base: np.ndarray) -> bool:
    """Whether point_base (3,) m lies in the safety box (always, without one)."""
    if st.safety_box_base is None:
        return True
    lo, hi = (np.asarray(corner, dtype=float) for corner in st.safety_box_base)
    return bool(np.all(point_base >= lo) and np.all(point_base <= hi))


def pose_within_limits(st: ControllerState, pose: np.ndarray) -> bool:
    """isPoseWithinSafetyLimits: the UR pose pose (6,) is reachable and its TCP in the safety box."""
    return ik_has_solution(st, pose) and in_safety_box(st, np.asarray(pose, dtype=float)[:3])


def joints_within_limits(st: ControllerState, q: np.ndarray) -> bool:
    """isJointsWithinSafetyLimits: every joint of q (6,) rad within its range and the TCP there in the box."""
    q = np.asarray(q, dtype=float)
    return bool(np.all(np.abs(q) <= JOINT_LIMIT_RAD)) and in_safety_box(st, fk_pose(q, st.tcp2flange)[:3])
