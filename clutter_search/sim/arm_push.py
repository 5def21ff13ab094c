"""The simulated arm's push: touch a body at a contact point, shift off its centre, push until it has turned.

The waypoints (transit -> outside -> near -> touch -> stroke -> near ->
outside -> transit -> home) are :mod:`clutter_search.approach_plan`'s, the
real arm's too; the off-centre shift and the turn stop need the simulation
(the body's bounds and pose) and happen only here.

A push near the middle of a face mostly slides the object, so after the first
touch the cup backs off, moves across the stroke to part of the body's
half-width off its centre and pushes there: the off-centre load turns it. The
stroke stops once the body has turned ``push_stop_turn_deg`` about the
vertical or starts to tip.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Collection

import numpy as np
import pybullet as p

from clutter_search.approach_plan import offset, push_point, push_waypoints
from clutter_search.interfaces import ArmFault
from clutter_search.kinematics import matrix_from_pos_quat
from clutter_search.sim.arm_approach import plan_approach, run_approach
from clutter_search.sim.arm_contacts import ContactLog
from clutter_search.sim.arm_motion import TOOL_LINK, ArmMotion

logger = logging.getLogger(__name__)


def push_at(
    motion: ArmMotion, contacts: ContactLog, contact: np.ndarray, direction: np.ndarray, distance_m: float, *,
    ignore: Collection[int], free_to_m: float | None = None,
) -> int:
    """Touch contact (3,) m moving along direction (3,), both shelf frame, then push up to distance_m further.

    Returns 0 (nothing removed). ignore: static bodies that are no obstacle
    to the approach (the drop tray). free_to_m: as ``Arm.push``'s: beyond it
    the approach creeps at push speed. Faults raise ArmFault: ``bad_command``,
    ``no_contact``, ``blocked`` (another object stopped the cup before the
    contact point), ``unreachable``.
    """
    cfg = motion.config
    norm = float(np.linalg.norm(direction))
    if not (np.all(np.isfinite(contact)) and np.isfinite(norm) and norm > 1e-9):
        raise ArmFault(
            f"push needs a finite contact point and a nonzero direction, got {contact}, {direction}", code="bad_command"
        )
    if not (math.isfinite(distance_m) and 0.0 <= distance_m <= 0.2):
        raise ArmFault(f"push distance_m must be in [0, 0.2], got {distance_m}", code="bad_command")
    u = direction / norm
    point = push_point(contact, cfg.approach)
    approach = plan_approach(motion, point, u, cfg.approach.push_standoff_m, pitch=True, ignore=ignore)
    plan = push_waypoints(approach, u, distance_m)
    hit = run_approach(motion, approach, cfg.push_speed_mps, u, free_to_m)
    if hit is None:
        raise ArmFault(f"nothing touched within {cfg.approach.contact_search_m:.3f} m past the contact point",
                       code="no_contact")
    lo, hi = motion.aabb_shelf(hit)
    along = approach.direction
    short_m = float(point @ along - np.maximum(lo * along, hi * along).sum())
    if short_m > cfg.push_body_short_m:
        # the touched body ends before the contact point: it stands in front of the target
        # (a target whose face is off in depth still reaches past it), pushing would shove it
        raise ArmFault(
            f"{contacts.body_name(hit)!r} in front of the contact point stopped the cup ({short_m * 1e3:.0f} mm short, "
            f"met at {motion.hit_speed_mps:.2f} m/s)",
            code="blocked",
        )
    contacts.handled = hit
    if cfg.push_offcentre_fraction > 0.0:
        _shift_off_centre(motion, hit, lo, hi, u, plan.stroke_direction)
    guard = _turn_guard(motion, hit, cfg.push_stop_turn_deg or math.inf)
    # the stroke starts where the touch (and the shift) left the cup, not at the planned contact
    motion.move_line(offset(motion.tcp2shelf(), plan.stroke_direction * distance_m), cfg.push_speed_mps, guard=guard)
    for pose, speed_mps in zip(plan.retreat, (cfg.guarded_speed_mps, cfg.cartesian_speed_mps, cfg.free_speed_mps)):
        motion.move_line(pose, speed_mps)
    motion.move_joints(motion.home_q)
    return 0


def _shift_off_centre(
    motion: ArmMotion, body: int, lo: np.ndarray, hi: np.ndarray, u: np.ndarray, stroke: np.ndarray
) -> None:
    """Back off the touched body and move the cup across the stroke, off its centre.

    lo, hi: (3,) shelf-frame AABB bounds of body, m; u, stroke: (3,) unit
    push and stroke directions. The lateral axis is horizontal, across u.
    """
    cfg = motion.config
    side = np.array([-u[1], u[0], 0.0])
    if np.linalg.norm(side) < 1e-6:
        return
    side /= np.linalg.norm(side)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    extent = corners @ side
    centre, half = 0.5 * (extent.max() + extent.min()), 0.5 * (extent.max() - extent.min())
    tcp = motion.tcp2shelf()
    now = float(tcp[:3, 3] @ side) - centre
    # the face's outward normal from the contact geometry: how much nearer the cup the
    # face stands at the shifted point (the cup backs off that much more to get across)
    normal = np.zeros(3)
    for cp in p.getContactPoints(bodyA=motion.body, bodyB=body, linkIndexA=TOOL_LINK, physicsClientId=motion.client):
        normal += cp[9] * np.asarray(cp[7])
    if np.linalg.norm(normal) > 1e-9:
        normal = np.linalg.inv(motion.shelf2world)[:3, :3] @ (normal / np.linalg.norm(normal))
    slope = float(normal @ side)
    # stay on the side of the commanded contact (a caller's off-centre contact picks the turn)
    sign = 1.0 if now >= 0.0 else -1.0
    shift = sign * cfg.push_offcentre_fraction * half - now
    if abs(shift) < 1e-3:
        return
    # back off far enough that the face's nearer end clears the cup on the way across
    back = offset(tcp, -stroke * (cfg.push_retreat_m + abs(slope * shift)))
    motion.move_line(back, cfg.guarded_speed_mps)
    motion.move_line(offset(back, side * shift), cfg.guarded_speed_mps)
    # close the gap again, stopping at the face: the stroke then starts there
    closer = stroke * (cfg.push_retreat_m + 2.0 * abs(slope * shift))
    motion.move_line(offset(motion.tcp2shelf(), closer), cfg.guarded_speed_mps, guard=motion.tool_contact)
    logger.debug("push shifted %.1f mm across the stroke (half-width %.1f mm)", shift * 1e3, half * 1e3)


def _turn_guard(motion: ArmMotion, body: int, limit_deg: float) -> Callable[[], int | None]:
    """A guard that fires once body has turned limit_deg about the vertical (or tilts) from now."""
    client = motion.client
    rot0 = matrix_from_pos_quat(*p.getBasePositionAndOrientation(body, physicsClientId=client))[:3, :3]
    max_tilt_cos = math.cos(math.radians(motion.config.push_max_tilt_deg))

    def guard() -> int | None:
        rot = matrix_from_pos_quat(*p.getBasePositionAndOrientation(body, physicsClientId=client))[:3, :3]
        rel = rot @ rot0.T
        if rel[2, 2] < max_tilt_cos:  # starting to tip: stop before it falls
            return body
        return body if abs(math.degrees(math.atan2(rel[1, 0], rel[0, 0]))) >= limit_deg else None

    return guard
