"""The way out of the shelf for an arm found inside it: a slow moveL back along the tool's axis.

``URArm.home`` sends it before the moveJ home when the TCP stands in the
compartment (after a fault, or an arm left there): every approach enters
with the tool's z axis along its line, so backing out along -z retraces it.
Poses are UR poses ``[x, y, z, rx, ry, rz]`` of the TCP in ``base``.
"""

from __future__ import annotations

import numpy as np

from clutter_search.interfaces import ArmFault
from clutter_search.kinematics import matrix_from_pose, pose_from_matrix
from hardware.ur_config import URArmConfig
from hardware.ur_plan import Step

#: how near a front waypoint (shelf y = -approach_clearance_m) a TCP still counts as standing at it, m
FRONT_WAYPOINT_TOLERANCE_M = 0.005


def plan_back_out(tcp_pose_base: np.ndarray, config: URArmConfig) -> Step | None:
    """The slow moveL that takes a TCP at tcp_pose_base (6,) out of the shelf along the tool's axis; None outside.

    Inside means in front of the cabinet's plane by less than the approach
    clearance (shelf y > -approach_clearance_m) within the opening's width and
    height (a margin of the clearance around them). Every approach enters with
    the tool's z axis along its line, so backing out along -z retraces it,
    whatever candidate brought the tool in; the target stands
    ``approach_clearance_m`` in front of the opening. A tool that does not
    point into the shelf cannot have come in that way: ArmFault (``envelope``),
    jog it out by hand.
    """
    shelf2base = np.asarray(config.shelf2base, dtype=float)
    tcp2shelf = np.linalg.inv(shelf2base) @ matrix_from_pose(np.asarray(tcp_pose_base, dtype=float))
    x, y, z = tcp2shelf[:3, 3]
    clearance, shelf = config.approach_clearance_m, config.shelf
    # a TCP standing at a front waypoint (the controller ends a move within millimetres of it) is outside
    inside = (y > -clearance + FRONT_WAYPOINT_TOLERANCE_M and -clearance < x < shelf.width_m + clearance
              and -clearance < z < shelf.height_m + clearance)
    if not inside:
        return None
    axis = tcp2shelf[:3, 2]
    if axis[1] < 0.1:
        raise ArmFault(f"the TCP is in the shelf at {np.round([x, y, z], 3).tolist()} m (shelf) with the tool "
                       f"pointing {np.round(axis, 2).tolist()}, not into it: no straight way out; jog the arm out "
                       "on the teach pendant", code="envelope")
    target = np.array(tcp2shelf)
    target[:3, 3] -= axis * (y + clearance) / axis[1]
    return Step("moveL", pose_from_matrix(shelf2base @ target), config.touch_speed_mps, config.move_accel_mps2,
                "back out of the shelf along the tool")
