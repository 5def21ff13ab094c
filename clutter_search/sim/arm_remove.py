"""The simulated arm's remove: touch the object's face, hold it, pull it out, drop it in the drop zone.

The drop zone is a rectangle beside the shelf (``SimArmConfig.drop_zone_*``),
optionally with a static tray the arm brings along.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection

import numpy as np
import pybullet as p

from clutter_search.approach_plan import REMOVE_DIRECTION, offset, tcp_pose
from clutter_search.interfaces import ArmFault
from clutter_search.kinematics import quat_from_matrix
from clutter_search.sim.arm_approach import plan_approach, run_approach
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.arm_contacts import ContactLog
from clutter_search.sim.arm_motion import ArmMotion, is_dynamic

logger = logging.getLogger(__name__)


def remove_at(
    motion: ArmMotion, contacts: ContactLog, point: np.ndarray, *, ignore: Collection[int],
    clear: Callable[[int], None], free_to_m: float | None = None,
) -> int:
    """Take the object whose front face is at point (3,) m, shelf frame, to the drop zone; 1 if it landed there.

    The cup holds whatever dynamic body it touches on the approach and pulls
    it out back along the approach line. ignore: static bodies that are no
    obstacle to the approach (the drop tray). clear: takes a body that landed
    in the drop zone out of the world (with ``clear_dropped``). free_to_m:
    as ``Arm.remove``'s: beyond it the approach creeps at guarded speed.
    Faults raise ArmFault: ``no_contact``, ``no_object`` (a static body),
    ``blocked`` (something in front of the face), ``unreachable``.
    """
    cfg = motion.config
    way_in = np.array(REMOVE_DIRECTION)
    approach = plan_approach(motion, point, way_in, cfg.approach_gap_m, pitch=True, ignore=ignore)
    hit = run_approach(motion, approach, cfg.guarded_speed_mps, way_in, free_to_m)
    if hit is None:
        raise ArmFault(
            f"no object touched within {cfg.approach.contact_search_m:.3f} m behind y={point[1]:.3f}", code="no_contact"
        )
    if not is_dynamic(motion.client, hit):
        raise ArmFault(f"the cup touched the static body {contacts.body_name(hit)!r}, not an object", code="no_object")
    tcp = motion.tcp2shelf()
    short_m = float((point - tcp[:3, 3]) @ approach.direction)
    if short_m > cfg.remove_obstruction_m:
        # stopped well before the face: another object stands in front; holding it would take the wrong one
        raise ArmFault(
            f"{contacts.body_name(hit)!r} stopped the cup {short_m * 1e3:.0f} mm before the object's face "
            f"(met at {motion.hit_speed_mps:.2f} m/s)",
            code="blocked",
        )
    motion.attach(hit)
    contacts.handled = hit
    logger.debug("attached body %s (%s)", hit, contacts.body_name(hit))
    lo, hi = motion.aabb_shelf(hit)
    hang_m = tcp[2, 3] - lo[2]
    motion.move_line(offset(tcp, [0.0, 0.0, cfg.lift_m]), cfg.guarded_speed_mps)
    contacts.held = hit
    pull_m = max(hi[1] + cfg.pull_clearance_m, tcp[1, 3] - cfg.approach.outside_y_m)
    # back out along the (horizontal) approach line, the way the arm came in clear of the shelf
    way_in = motion.way_in_shelf
    motion.move_line(offset(motion.tcp2shelf(), -way_in * pull_m / way_in[1]), cfg.cartesian_speed_mps)
    held = motion.tcp2shelf()
    if held[1, 3] > cfg.approach.transit_y_m:
        held[1, 3] = cfg.approach.transit_y_m
        motion.move_line(held, cfg.free_speed_mps)
    drop = np.array(cfg.drop_zone_shelf, dtype=float) + [0.0, 0.0, hang_m + cfg.drop_clearance_m]
    q_drop = motion.solve(tcp_pose(drop, motion.radial(drop)), motion.home_q)
    # carry sideways in a straight line in front of the shelf (a joint move would
    # swing the held object along an arc about the base, into the shelf front)
    beside = motion.tcp2shelf()
    beside[0, 3] = drop[0]
    try:
        motion.move_line(beside, cfg.free_speed_mps)
    except ArmFault as exc:
        logger.debug("no straight carry to the drop zone (%s); joint move instead", exc.reason)
    motion.move_joints(q_drop)
    contacts.held = None
    motion.release()
    in_zone = _settle_dropped(motion, hit)
    if in_zone and cfg.clear_dropped:
        clear(hit)
    motion.move_joints(motion.home_q)
    return int(in_zone)


def make_drop_tray(client: int, shelf2world: np.ndarray, config: SimArmConfig) -> int:
    """A static grey tray (body id) whose top is the drop-zone surface; shelf2world: 4x4 float64."""
    half = [config.drop_zone_half_m[0], config.drop_zone_half_m[1], 0.01]
    tray2shelf = np.eye(4)
    tray2shelf[:3, 3] = np.array(config.drop_zone_shelf) - [0.0, 0.0, 0.01]
    tray2world = shelf2world @ tray2shelf
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.3, 0.3, 0.3, 1], physicsClientId=client)
    return p.createMultiBody(
        0.0, col, vis, tray2world[:3, 3].tolist(), quat_from_matrix(tray2world[:3, :3]), physicsClientId=client
    )


def _settle_dropped(motion: ArmMotion, body: int) -> bool:
    """Step until body rests (or drop_settle_s passes); True if it lies in the drop zone."""
    cfg = motion.config
    start = motion.sim_time_s
    still_since = None
    while motion.sim_time_s < start + cfg.drop_settle_s:
        motion.step()
        lin, ang = p.getBaseVelocity(body, physicsClientId=motion.client)
        if np.linalg.norm(lin) < 5e-3 and np.linalg.norm(ang) < 5e-2:
            still_since = motion.sim_time_s if still_since is None else still_since
            if motion.sim_time_s - still_since > 0.1 and motion.sim_time_s - start > 0.2:
                break
        else:
            still_since = None
    pos = p.getBasePositionAndOrientation(body, physicsClientId=motion.client)[0]
    xyz = (np.linalg.inv(motion.shelf2world) @ np.append(pos, 1.0))[:3]
    dx, dy = np.abs(xyz[:2] - np.array(cfg.drop_zone_shelf[:2]))
    zone = cfg.drop_zone_half_m
    return bool(dx <= zone[0] and dy <= zone[1] and xyz[2] < cfg.drop_zone_shelf[2] + 0.5)
