"""The cup's straight approach into the shelf: planned and checked against the static bodies, then run.

The poses come from :mod:`clutter_search.approach_plan` (shared with the real
arm); this module picks the candidate and checks it against the pybullet
bodies. The approach comes in through the opening along the commanded direction,
turned about the vertical or tilted (``ApproachSettings.yaws_deg``,
``pitches_deg``, shared with the real arm) where the straight one would hit
the shelf: the first candidate whose arm poses clear every static body is used.
The cup goes at cartesian speed only as far as the loop's map knows the way
free (``free_to_m``), then creeps at the action's guarded speed, so a body
the camera did not see is met gently (``approach_plan.guard_distance_m``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
import pybullet as p

from clutter_search.approach_plan import (
    MIN_INTO_SHELF,
    ApproachPoses,
    approach_candidates,
    approach_poses,
    guard_distance_m,
    tcp_pose,
    turned,
)
from clutter_search.interfaces import UNREACHABLE_FAULT, ArmFault
from clutter_search.sim.arm_motion import JOINTS, ArmMotion, is_dynamic

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Approach(ApproachPoses):
    """A planned straight approach (:class:`~clutter_search.approach_plan.ApproachPoses`) the arm can reach.

    q_transit: (6,) rad joints at transit. Nothing has moved yet.
    """

    q_transit: np.ndarray


def plan_approach(
    motion: ArmMotion, point: np.ndarray, direction: np.ndarray, gap_m: float, *, pitch: bool,
    ignore: Collection[int] = (),
) -> Approach:
    """The approach to point along direction (turned or tilted if needed).

    point: (3,) m, direction: (3,) unit, both shelf frame. The horizontal
    direction may turn by ``cfg.approach.yaws_deg`` (in that order) and, with
    pitch, tilt by ``pitches_deg`` (``approach_plan.approach_candidates``). ignore: static bodies that are no obstacle
    (the drop tray). Without a collision-free candidate, the first solvable
    one is used (contacts get reported) unless refuse_colliding_approach.
    Raises ArmFault("unreachable") before anything moves.
    """
    cfg = motion.config
    pitches = cfg.approach.pitches_deg if pitch else (0.0,)
    yaws = cfg.approach.yaws_deg
    first, fault = None, None
    for yaw_deg, pitch_deg in approach_candidates(cfg.approach, pitch=pitch):
        d = turned(direction, yaw_deg, pitch_deg)
        if d[1] <= MIN_INTO_SHELF:
            if yaw_deg == 0.0 and pitch_deg == 0.0:
                raise ArmFault(
                    f"approach direction {np.round(d, 3).tolist()} does not point into the shelf",
                    code="bad_command",
                )
            continue
        try:
            approach, checked = _solve_approach(motion, point, d, gap_m, pitch_deg)
        except ArmFault as exc:
            fault = fault or exc
            continue
        if first is None:
            first = approach
        if not collides_static(motion, checked, ignore):
            return approach
    if first is None:
        raise fault
    if cfg.refuse_colliding_approach:
        raise ArmFault(
            f"every approach to shelf {np.round(point, 3).tolist()} (yaws {list(yaws)}, tilts {list(pitches)} deg) "
            "hits the shelf",
            code=UNREACHABLE_FAULT,
        )
    logger.debug("no collision-free approach for %s; using the first reachable one", np.round(point, 3))
    return first


def _solve_approach(
    motion: ArmMotion, point: np.ndarray, d: np.ndarray, gap_m: float, pitch_deg: float
) -> tuple[Approach, list[np.ndarray]]:
    """The approach poses along d (unit, (3,)) and the joint vectors to check for collisions along it."""
    cfg = motion.config
    poses = approach_poses(point, d, gap_m, cfg.approach, pitch_deg)
    q_transit = motion.solve(poses.transit, motion.ready_q)
    q_out = motion.solve(poses.outside, q_transit)
    # intermediate poses too: a link can cross the front edge of a board between the ends
    checked = [q_out]
    start, goal = poses.outside[:3, 3], poses.at[:3, 3]
    n = max(1, math.ceil(float(np.linalg.norm(goal - start)) / cfg.approach_check_step_m))
    for k in range(1, n + 1):
        checked.append(motion.solve(tcp_pose(start + k / n * (goal - start), d), checked[-1]))
    motion.solve(poses.near, checked[-1])
    motion.solve(poses.far, checked[-1])
    return Approach(**vars(poses), q_transit=q_transit), checked


def run_approach(
    motion: ArmMotion, approach: Approach, creep_speed_mps: float, commanded: np.ndarray, free_to_m: float | None
) -> int | None:
    """Execute a planned approach; returns the body the cup pressed on, or None.

    Fast (cartesian_speed_mps) through the opening and on as far as the map
    knows the way free, then at creep_speed_mps with the contact guard to
    ``far`` (``approach_plan.guard_distance_m``: from ``near`` when the way
    is known free that far). commanded: (3,) the action's direction, shelf
    frame; free_to_m: as ``Arm.remove``'s.
    """
    cfg = motion.config
    into = approach.at[:3, 2].copy()
    into[2] = 0.0
    motion.way_in_shelf = into / np.linalg.norm(into)
    point, d = approach.at[:3, 3], approach.direction
    gap_m = float((point - approach.near[:3, 3]) @ d)
    guarded_from = tcp_pose(point - d * guard_distance_m(point, d, commanded, gap_m, free_to_m), d)
    motion.move_joints(approach.q_transit)
    hit = motion.move_line(approach.outside, cfg.cartesian_speed_mps, guard=motion.tool_contact)
    if hit is None:
        hit = motion.move_line(guarded_from, cfg.cartesian_speed_mps, guard=motion.tool_contact)
    if hit is None:
        hit = motion.move_line(approach.far, creep_speed_mps, guard=motion.tool_contact)
    return hit


def collides_static(motion: ArmMotion, qs: list[np.ndarray], ignore: Collection[int] = ()) -> bool:
    """True if the arm at any of the joint vectors qs (each (6,) rad) overlaps a static body not in ignore."""
    client = motion.client
    statics = []
    for i in range(p.getNumBodies(physicsClientId=client)):
        b = p.getBodyUniqueId(i, physicsClientId=client)
        if b != motion.body and b not in ignore and not is_dynamic(client, b):
            statics.append(b)
    states = p.getJointStates(motion.body, JOINTS, physicsClientId=client)
    try:
        for q in qs:
            motion.set_joints(q)
            for b in statics:
                if p.getClosestPoints(motion.body, b, 0.0, physicsClientId=client):
                    return True
        return False
    finally:
        for j, st in zip(JOINTS, states):
            p.resetJointState(motion.body, j, st[0], st[1], physicsClientId=client)
