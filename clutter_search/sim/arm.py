"""The simulated UR5e with a suction cup: removes and pushes objects in the shelf.

Implements :class:`clutter_search.interfaces.Arm` in a pybullet client that
another module owns (normally ``SimWorld``). Motions are planned as tcp poses
in the shelf frame, solved with pybullet IK on a private copy of the arm
(:class:`~clutter_search.sim.ur5e.ShadowIK`) and executed with position
control while the shared simulation is stepped. Reported durations are
simulated arm time, the time a real arm would need.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from clutter_search.interfaces import ActionResult, ArmFault, ObjectLocation, ShelfGeometry
from clutter_search.kinematics import interpolate_rotation, matrix_from_pos_quat, quat_from_matrix
from clutter_search.sim import ur5e
from clutter_search.sim.world import pose_from_xyz_yaw

log = logging.getLogger(__name__)

FLANGE_LINK = 6
TOOL_LINK = 7
TCP_LINK = 8
_JOINTS = list(range(6))
# fallback IK seeds for the ready pose: elbow up, wrist up, in several reaches
_READY_SEEDS = [np.array(q) for q in ((-1.1, -2.4, 2.4, 0.0, 0.5, -1.57), (-0.6, -2.0, 2.3, -0.3, 1.0, -1.57), (0.0, -1.6, 1.6, -0.6, 1.57, 0.0))]


@dataclass(frozen=True)
class SimArmConfig:
    """Mounting, speeds and motion parameters of the simulated UR5e.

    Positions are metres in the shelf frame; ``base_yaw_rad`` turns the DH
    base frame about the shelf z axis (-pi/2: at q = 0 the arm points into
    the shelf). The drop zone is a rectangle beside the shelf, centred at
    ``drop_zone_shelf`` (its surface height is the z), half sizes
    ``drop_zone_half_m``; with ``drop_tray`` a static tray is added there.
    ``clear_dropped`` hands each dropped object to ``world.remove`` (or deletes
    it) so drops do not pile up. A push goes at most ``distance_m`` past the
    first touch and stops early once the touched body has turned
    ``push_stop_turn_deg`` about the vertical (the thesis turned segments 2-3
    degrees; None pushes the full distance) or starts to tip
    ``push_max_tilt_deg``; pushes go no higher than ``push_height_m`` above
    the floor so tall objects slide and turn instead of tipping. The suction rod is 20 cm long so
    the wrist stays near the opening when reaching a face 30 cm deep.

    Approaches are tried in order of ``approach_yaws_deg`` (the cup comes in
    through the opening turned about the vertical, which keeps the wrist off
    the floor and the forearm off the side wall for faces at the back
    corners), then ``approach_pitches_deg``; the first whose poses every
    ``approach_check_step_m`` along the way clear every static body is used.
    A push stroke keeps the commanded heading. A push whose cup is stopped by
    a body ending more than ``push_obstruction_m`` before the contact point
    has met an object in front of the target: a ``blocked`` fault, with that
    object in the contacts. Likewise a remove whose cup touches something
    more than ``remove_obstruction_m`` before the object's face (along the
    approach, measured at the tool tip, as a real arm would) holds nothing:
    a ``blocked`` fault. A push near the middle of a face mostly slides
    the object, so after the first touch the cup backs off
    ``push_retreat_m``, shifts sideways (horizontally, across the stroke) to
    ``push_offcentre_fraction`` of the touched body's half-width (from its
    AABB) off its centre, on the side the contact already was, and pushes
    there: the off-centre load turns the object (0 keeps the contact).
    """

    base_xyz_shelf: tuple[float, float, float] = (0.30, -0.65, -0.20)
    base_yaw_rad: float = -math.pi / 2
    home_tcp_shelf: tuple[float, float, float] = (0.75, -0.50, 0.0)
    transit_y_m: float = -0.12
    tool: ur5e.ToolGeometry = field(default_factory=lambda: ur5e.ToolGeometry(radius_m=0.015, length_m=0.20))
    joint_speed_fraction: float = 0.7
    cartesian_speed_mps: float = 0.25
    free_speed_mps: float = 0.4
    guarded_speed_mps: float = 0.05
    waypoint_step_m: float = 0.01
    outside_y_m: float = -0.08
    approach_gap_m: float = 0.02
    contact_search_m: float = 0.05
    lift_m: float = 0.01
    pull_clearance_m: float = 0.03
    drop_zone_shelf: tuple[float, float, float] = (0.90, -0.40, -0.10)
    drop_zone_half_m: tuple[float, float] = (0.15, 0.15)
    drop_clearance_m: float = 0.03
    drop_tray: bool = True
    clear_dropped: bool = True
    approach_pitches_deg: tuple[float, ...] = (0.0, -15.0, -30.0, 15.0)
    approach_yaws_deg: tuple[float, ...] = (0.0, 15.0, -15.0, 30.0, -30.0)
    approach_check_step_m: float = 0.05
    refuse_colliding_approach: bool = True
    #: 3 deg, the top of the thesis's 2-3: a glossy face still washed out
    #: (within ~1.5 deg of its mirror angle, sim.glossy) leaves the 2 deg lobe
    #: whichever way it turns; 2.5 deg left it inside when it turned the wrong way
    push_stop_turn_deg: float | None = 3.0
    push_max_tilt_deg: float = 4.0
    push_height_m: float | None = 0.04
    push_standoff_m: float = 0.04
    push_speed_mps: float = 0.03
    push_obstruction_m: float = 0.02
    remove_obstruction_m: float = 0.025
    push_offcentre_fraction: float = 0.6
    push_retreat_m: float = 0.01
    contact_force_n: float = 0.5
    ik_pos_tol_m: float = 1e-4
    ik_rot_tol_rad: float = 1e-3
    max_joint_step_rad: float = 0.25
    position_gain: float = 0.3
    settle_timeout_s: float = 0.5
    drop_settle_s: float = 1.5
    ready_seed_q: tuple[float, ...] = (0.0, -1.0, 1.6, -0.6, 1.5708, 0.0)


def tool_rotation(direction: np.ndarray) -> np.ndarray:
    """3x3 tcp orientation whose z axis (the cup's normal) points along direction.

    The tool x axis points as close to straight down (-z) as the direction
    allows, or along +y for a vertical direction.
    """
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([0.0, 0.0, -1.0]) if abs(z[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    x = ref - z * float(ref @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _check_transform(t: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: expected a finite 4x4 transform, got shape {t.shape}")
    return t


class SimArm:
    """UR5e with a suction cup in a shared pybullet client (an :class:`Arm`).

    client: pybullet client id. shelf2world: 4x4 float64. world: optional
    SimWorld, used only to name bodies by instance key in contact reports
    (and to remove dropped objects with ``clear_dropped``).
    """

    def __init__(
        self,
        client: int,
        shelf2world: np.ndarray,
        config: SimArmConfig | None = None,
        *,
        world=None,
        shelf: ShelfGeometry | None = None,
    ) -> None:
        self.client = client
        self.config = config or SimArmConfig()
        self.shelf = shelf or ShelfGeometry()
        self.shelf2world = _check_transform(shelf2world, "shelf2world")
        self._world = world
        self.base2shelf = pose_from_xyz_yaw(*self.config.base_xyz_shelf, self.config.base_yaw_rad)
        self.shelf2base = np.linalg.inv(self.base2shelf)
        self.base2world = self.shelf2world @ self.base2shelf
        urdf = ur5e.cached_urdf(self.config.tool)
        self.body = p.loadURDF(
            str(urdf),
            basePosition=self.base2world[:3, 3].tolist(),
            baseOrientation=quat_from_matrix(self.base2world[:3, :3]),
            useFixedBase=True,
            physicsClientId=client,
        )
        self._ik = ur5e.ShadowIK(urdf, self.config.tool, tcp_link=TCP_LINK)
        self.dt = float(p.getPhysicsEngineParameters(physicsClientId=client)["fixedTimeStep"])
        into = np.array([0.0, 1.0, 0.0])
        self._ready_q = self._solve_first(
            self._tcp_shelf([0.5 * self.shelf.width_m, self.config.transit_y_m, 0.5 * self.shelf.height_m], into),
            [np.array(self.config.ready_seed_q), *_READY_SEEDS],
        )
        self.home_q = self._solve(self._tcp_shelf(self.config.home_tcp_shelf, self._radial(self.config.home_tcp_shelf)), self._ready_q)
        self._set_joints(self.home_q)
        self._command(self.home_q, np.zeros(6))
        self._names: dict[int, str] = {}
        self.tray = self._make_tray() if self.config.drop_tray else None
        self._constraint: int | None = None
        self._attached: int | None = None
        self._touched: set[int] = set()
        self._outside_shelf: set[int] = set()
        self._out_dir = np.array([0.0, 1.0, 0.0])
        self._handled: int | None = None
        self._monitor_attached = False
        self._stop_requested = False
        self.sim_time_s = 0.0
        self.last_wall_s = 0.0

    @classmethod
    def in_world(cls, world, config: SimArmConfig | None = None) -> SimArm:
        """An arm in a SimWorld's client, naming bodies by the world's instance keys."""
        shelf = getattr(world, "shelf", None)
        shelf = shelf if isinstance(shelf, ShelfGeometry) else None
        return cls(world.client, world.shelf2world, config, world=world, shelf=shelf)

    def close(self) -> None:
        """Release the private IK client (the shared client stays untouched)."""
        self._ik.close()

    # ------------------------------------------------------------------
    # Arm protocol
    # ------------------------------------------------------------------

    def remove(self, location: ObjectLocation) -> ActionResult:
        """Take the object whose front face is at location.point_shelf (3,) m, shelf frame, to the drop zone.

        The cup approaches along +y, or turned/tilted (SimArmConfig) if the
        straight approach would hit the shelf, holds whatever dynamic body it
        touches and pulls it out back along the approach line; removed_count
        is 1 if that body came to rest in the drop zone. contacts leave out
        the held body, the drop tray and objects that were already out of the
        shelf when touched (world.in_shelf), such as earlier drops.
        """
        return self._run_action("remove", lambda: self._remove(np.asarray(location.point_shelf, dtype=float)))

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float) -> ActionResult:
        """Touch contact_shelf (3,) m moving along direction_shelf (3,), then push up to distance_m further.

        Both in the shelf frame; the direction must point into the shelf
        (y component > 0.1 of its length), else the result is a bad_command fault.
        If another object stops the cup before the contact point, nothing is
        pushed: a ``blocked`` fault, with that object in the contacts.
        """
        contact = np.asarray(contact_shelf, dtype=float).reshape(3)
        direction = np.asarray(direction_shelf, dtype=float).reshape(3)
        return self._run_action("push", lambda: self._push(contact, direction, float(distance_m)))

    def home(self) -> None:
        """Joint move to the home pose (clear of the camera's view)."""
        self._stop_requested = False
        self._release()
        self._move_joints(self.home_q)

    def stop(self) -> None:
        """Hold the current joint positions, drop anything held; aborts a motion in progress."""
        self._stop_requested = True
        self._release()
        self._command(self.joint_positions(), np.zeros(6))

    # ------------------------------------------------------------------
    # State
    # ------------------------------------------------------------------

    def joint_positions(self) -> np.ndarray:
        """Measured joint angles (6,) rad."""
        return np.array([s[0] for s in p.getJointStates(self.body, _JOINTS, physicsClientId=self.client)])

    def tcp2shelf(self) -> np.ndarray:
        """Measured tcp pose, 4x4 in the shelf frame (from pybullet's link state)."""
        s = p.getLinkState(self.body, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.linalg.inv(self.shelf2world) @ matrix_from_pos_quat(s[4], s[5])

    def flange2world(self) -> np.ndarray:
        """Flange (DH frame 6) pose, 4x4 in the world frame, from pybullet."""
        s = p.getLinkState(self.body, FLANGE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return matrix_from_pos_quat(s[4], s[5])

    def solve_ik(self, tcp2shelf: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray:
        """Joint angles (6,) rad reaching tcp2shelf (4x4); raises ArmFault("unreachable")."""
        return self._solve(tcp2shelf, self.joint_positions() if seed is None else seed)

    # ------------------------------------------------------------------
    # Actions
    # ------------------------------------------------------------------

    def _run_action(self, name: str, body: Callable[[], int]) -> ActionResult:
        self._stop_requested = False
        self._touched = set()
        self._outside_shelf = set()
        self._out_dir = np.array([0.0, 1.0, 0.0])
        self._handled = None
        self._monitor_attached = False
        wall0, sim0 = time.perf_counter(), self.sim_time_s
        ok, fault, removed = True, None, 0
        try:
            removed = body()
        except ArmFault as exc:
            ok, fault = False, f"{exc.code}: {exc.reason}"
            log.warning("%s failed: %s", name, fault)
            self._recover()
        contacts = self._contact_names()
        self._monitor_attached = False
        self.last_wall_s = time.perf_counter() - wall0
        result = ActionResult(ok=ok, fault=fault, removed_count=removed, duration_s=self.sim_time_s - sim0, contacts=contacts)
        log.info("%s: ok=%s removed=%d sim %.2f s wall %.2f s contacts=%s", name, ok, removed, result.duration_s, self.last_wall_s, contacts)
        return result

    def _remove(self, point: np.ndarray) -> int:
        cfg = self.config
        along, plan = self._plan_approach(point, np.array([0.0, 1.0, 0.0]), cfg.approach_gap_m, pitch=True)
        hit = self._approach(plan, cfg.guarded_speed_mps)
        if hit is None:
            raise ArmFault(f"no object touched within {cfg.contact_search_m:.3f} m behind y={point[1]:.3f}", code="no_contact")
        if not self._is_dynamic(hit):
            raise ArmFault(f"the cup touched the static body {self._body_name(hit)!r}, not an object", code="no_object")
        tcp = self.tcp2shelf()
        short_m = float((point - tcp[:3, 3]) @ along)
        if short_m > cfg.remove_obstruction_m:
            # stopped well before the face: another object stands in front; holding it would take the wrong one
            raise ArmFault(
                f"{self._body_name(hit)!r} stopped the cup {short_m * 1e3:.0f} mm before the object's face",
                code="blocked",
            )
        self._attach(hit)
        lo, hi = self._aabb_shelf(hit)
        hang_m = tcp[2, 3] - lo[2]
        self._move_line(self._offset(tcp, [0.0, 0.0, cfg.lift_m]), cfg.guarded_speed_mps)
        self._monitor_attached = True
        pull_m = max(hi[1] + cfg.pull_clearance_m, tcp[1, 3] - cfg.outside_y_m)
        # back out along the (horizontal) approach line, the way the arm came in clear of the shelf
        self._move_line(self._offset(self.tcp2shelf(), -self._out_dir * pull_m / self._out_dir[1]), cfg.cartesian_speed_mps)
        held = self.tcp2shelf()
        if held[1, 3] > cfg.transit_y_m:
            held[1, 3] = cfg.transit_y_m
            self._move_line(held, cfg.free_speed_mps)
        drop = np.array(cfg.drop_zone_shelf, dtype=float) + [0.0, 0.0, hang_m + cfg.drop_clearance_m]
        q_drop = self._solve(self._tcp_shelf(drop, self._radial(drop)), self.home_q)
        # carry sideways in a straight line in front of the shelf (a joint move would
        # swing the held object along an arc about the base, into the shelf front)
        beside = self.tcp2shelf()
        beside[0, 3] = drop[0]
        try:
            self._move_line(beside, cfg.free_speed_mps)
        except ArmFault as exc:
            log.debug("no straight carry to the drop zone (%s); joint move instead", exc.reason)
        self._move_joints(q_drop)
        self._monitor_attached = False
        self._release()
        in_zone = self._settle_dropped(hit)
        if in_zone and cfg.clear_dropped:
            self._clear(hit)
        self._move_joints(self.home_q)
        return int(in_zone)

    def _push(self, contact: np.ndarray, direction: np.ndarray, distance_m: float) -> int:
        cfg = self.config
        norm = float(np.linalg.norm(direction))
        if not (np.all(np.isfinite(contact)) and np.isfinite(norm) and norm > 1e-9):
            raise ArmFault(f"push needs a finite contact point and a nonzero direction, got {contact}, {direction}", code="bad_command")
        if not (math.isfinite(distance_m) and 0.0 <= distance_m <= 0.2):
            raise ArmFault(f"push distance_m must be in [0, 0.2], got {distance_m}", code="bad_command")
        u = direction / norm
        if cfg.push_height_m is not None:
            # push low: a tall object pushed at mid-height tips over instead of turning
            contact = np.array([contact[0], contact[1], min(contact[2], cfg.push_height_m)])
        along, plan = self._plan_approach(contact, u, cfg.push_standoff_m, pitch=True)
        hit = self._approach(plan, cfg.push_speed_mps)
        if hit is None:
            raise ArmFault(f"nothing touched within {cfg.contact_search_m:.3f} m past the contact point", code="no_contact")
        lo, hi = self._aabb_shelf(hit)
        short_m = float(contact @ along - np.maximum(lo * along, hi * along).sum())
        if short_m > cfg.push_obstruction_m:
            # the touched body ends before the contact point: it stands in front of the target
            # (a target whose face is off in depth still reaches past it), pushing would shove it
            raise ArmFault(
                f"{self._body_name(hit)!r} in front of the contact point stopped the cup ({short_m * 1e3:.0f} mm short)",
                code="blocked",
            )
        self._handled = hit
        # the stroke keeps the commanded heading even when the cup came in turned
        stroke = self._turned(u, 0.0, plan["pitch_deg"])
        if cfg.push_offcentre_fraction > 0.0:
            self._shift_off_centre(hit, lo, hi, u, stroke)
        turned = self._turn_guard(hit, cfg.push_stop_turn_deg or math.inf)
        self._move_line(self._offset(self.tcp2shelf(), stroke * distance_m), cfg.push_speed_mps, guard=turned)
        self._move_line(plan["near"], cfg.guarded_speed_mps)
        self._move_line(plan["outside"], cfg.cartesian_speed_mps)
        self._move_line(plan["transit"], cfg.free_speed_mps)
        self._move_joints(self.home_q)
        return 0

    def _shift_off_centre(self, body: int, lo: np.ndarray, hi: np.ndarray, u: np.ndarray, stroke: np.ndarray) -> None:
        """Back off the touched body and move the cup across the stroke, off its centre.

        lo, hi: (3,) shelf-frame AABB bounds of body, m; u, stroke: (3,) unit
        push and stroke directions. The lateral axis is horizontal, across u.
        """
        cfg = self.config
        side = np.array([-u[1], u[0], 0.0])
        if np.linalg.norm(side) < 1e-6:
            return
        side /= np.linalg.norm(side)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        extent = corners @ side
        centre, half = 0.5 * (extent.max() + extent.min()), 0.5 * (extent.max() - extent.min())
        tcp = self.tcp2shelf()
        now = float(tcp[:3, 3] @ side) - centre
        # the face's outward normal from the contact geometry: how much nearer the cup the
        # face stands at the shifted point (the cup backs off that much more to get across)
        normal = np.zeros(3)
        for cp in p.getContactPoints(bodyA=self.body, bodyB=body, linkIndexA=TOOL_LINK, physicsClientId=self.client):
            normal += cp[9] * np.asarray(cp[7])
        if np.linalg.norm(normal) > 1e-9:
            normal = np.linalg.inv(self.shelf2world)[:3, :3] @ (normal / np.linalg.norm(normal))
        slope = float(normal @ side)
        # stay on the side of the commanded contact (a caller's off-centre contact picks the turn)
        sign = 1.0 if now >= 0.0 else -1.0
        shift = sign * cfg.push_offcentre_fraction * half - now
        if abs(shift) < 1e-3:
            return
        # back off far enough that the face's nearer end clears the cup on the way across
        back = self._offset(tcp, -stroke * (cfg.push_retreat_m + abs(slope * shift)))
        self._move_line(back, cfg.guarded_speed_mps)
        self._move_line(self._offset(back, side * shift), cfg.guarded_speed_mps)
        # close the gap again, stopping at the face: the stroke then starts there
        self._move_line(self._offset(self.tcp2shelf(), stroke * (cfg.push_retreat_m + 2.0 * abs(slope * shift))), cfg.guarded_speed_mps,
                        guard=self._tool_contact)
        log.debug("push shifted %.1f mm across the stroke (half-width %.1f mm)", shift * 1e3, half * 1e3)

    def _plan_approach(self, point: np.ndarray, direction: np.ndarray, gap_m: float, *, pitch: bool) -> tuple[np.ndarray, dict]:
        """Tcp poses of a straight approach to point along direction (turned or tilted if needed).

        point: (3,) m, direction: (3,) unit, both shelf frame. The horizontal
        direction may turn by approach_yaws_deg (in that order) and, with pitch, tilt
        by approach_pitches_deg. Returns the direction used and poses
        'transit' (in front of the shelf), 'outside' (at the opening), 'near'
        (gap_m before point), 'far' (contact_search_m past it), plus
        'q_transit' and 'pitch_deg'. Without a collision-free candidate, the first solvable
        one is used (contacts get reported) unless refuse_colliding_approach.
        Raises ArmFault("unreachable") before anything moves.
        """
        cfg = self.config
        pitches = cfg.approach_pitches_deg if pitch else (0.0,)
        yaws = cfg.approach_yaws_deg
        first, fault = None, None
        for yaw_deg in yaws:
            for pitch_deg in pitches:
                d = self._turned(direction, yaw_deg, pitch_deg)
                if d[1] <= 0.1:
                    if yaw_deg == 0.0 and pitch_deg == 0.0:
                        raise ArmFault(f"approach direction {np.round(d, 3).tolist()} does not point into the shelf", code="bad_command")
                    continue
                try:
                    plan, checked = self._solve_approach(point, d, gap_m)
                except ArmFault as exc:
                    fault = fault or exc
                    continue
                plan["pitch_deg"] = pitch_deg
                if first is None:
                    first = (d, plan)
                if not self._collides_static(checked):
                    return d, plan
        if first is None:
            raise fault
        if cfg.refuse_colliding_approach:
            raise ArmFault(
                f"every approach to shelf {np.round(point, 3).tolist()} (yaws {list(yaws)}, tilts {list(pitches)} deg) hits the shelf",
                code="unreachable",
            )
        log.debug("no collision-free approach for %s; using the first reachable one", np.round(point, 3))
        return first

    @staticmethod
    def _turned(direction: np.ndarray, yaw_deg: float, pitch_deg: float) -> np.ndarray:
        """direction (3,) turned yaw_deg about shelf z, then (if pitch_deg) tilted to pitch_deg above the horizontal."""
        d = np.asarray(direction, dtype=float).copy()
        if yaw_deg:
            c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
            d[:2] = [c * d[0] - s * d[1], s * d[0] + c * d[1]]
        if pitch_deg:
            horiz = np.array([d[0], d[1], 0.0]) / max(np.linalg.norm(d[:2]), 1e-9)
            d = math.cos(math.radians(pitch_deg)) * horiz + [0.0, 0.0, math.sin(math.radians(pitch_deg))]
        return d / np.linalg.norm(d)

    def _solve_approach(self, point: np.ndarray, d: np.ndarray, gap_m: float) -> tuple[dict, list[np.ndarray]]:
        """The approach poses along d (unit, (3,)) and the joint vectors to check for collisions along it."""
        cfg = self.config

        def along(y: float) -> np.ndarray:
            return point + d * (y - point[1]) / d[1]

        plan = {
            "transit": self._tcp_shelf(along(min(cfg.transit_y_m, point[1] - gap_m)), d),
            "outside": self._tcp_shelf(along(min(cfg.outside_y_m, point[1] - gap_m)), d),
            "near": self._tcp_shelf(point - d * gap_m, d),
            "at": self._tcp_shelf(point, d),
            "far": self._tcp_shelf(point + d * cfg.contact_search_m, d),
        }
        q_transit = self._solve(plan["transit"], self._ready_q)
        q_out = self._solve(plan["outside"], q_transit)
        # intermediate poses too: a link can cross the front edge of a board between the ends
        checked = [q_out]
        start, goal = plan["outside"][:3, 3], plan["at"][:3, 3]
        n = max(1, math.ceil(float(np.linalg.norm(goal - start)) / cfg.approach_check_step_m))
        for k in range(1, n + 1):
            checked.append(self._solve(self._tcp_shelf(start + k / n * (goal - start), d), checked[-1]))
        self._solve(plan["near"], checked[-1])
        self._solve(plan["far"], checked[-1])
        plan["q_transit"] = q_transit
        return plan, checked

    def _approach(self, plan: dict, creep_speed_mps: float) -> int | None:
        """Execute a planned approach; returns the body the cup pressed on, or None."""
        cfg = self.config
        into = plan["at"][:3, 2].copy()
        into[2] = 0.0
        self._out_dir = into / np.linalg.norm(into)
        self._move_joints(plan["q_transit"])
        hit = self._move_line(plan["outside"], cfg.cartesian_speed_mps, guard=self._tool_contact)
        if hit is None:
            hit = self._move_line(plan["near"], cfg.cartesian_speed_mps, guard=self._tool_contact)
        if hit is None:
            hit = self._move_line(plan["far"], creep_speed_mps, guard=self._tool_contact)
        return hit

    def _collides_static(self, qs: list[np.ndarray]) -> bool:
        """True if the arm at any of the joint vectors qs overlaps a static body (shelf, ...)."""
        statics = []
        for i in range(p.getNumBodies(physicsClientId=self.client)):
            b = p.getBodyUniqueId(i, physicsClientId=self.client)
            if b not in (self.body, self.tray) and not self._is_dynamic(b):
                statics.append(b)
        states = p.getJointStates(self.body, _JOINTS, physicsClientId=self.client)
        try:
            for q in qs:
                self._set_joints(q)
                for b in statics:
                    if p.getClosestPoints(self.body, b, 0.0, physicsClientId=self.client):
                        return True
            return False
        finally:
            for j, st in zip(_JOINTS, states):
                p.resetJointState(self.body, j, st[0], st[1], physicsClientId=self.client)

    def _recover(self) -> None:
        """After a fault: let go, back out of the shelf along the approach line if possible, go home."""
        self._release()
        try:
            tcp = self.tcp2shelf()
            if tcp[1, 3] > self.config.transit_y_m:
                back_m = (tcp[1, 3] - self.config.transit_y_m) / self._out_dir[1]
                self._move_line(self._offset(tcp, -self._out_dir * back_m), self.config.cartesian_speed_mps)
            self._move_joints(self.home_q)
        except ArmFault as exc:
            log.warning("recovery stopped: %s", exc.reason)

    # ------------------------------------------------------------------
    # Kinematics
    # ------------------------------------------------------------------

    def _tcp_shelf(self, point, direction) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = tool_rotation(np.asarray(direction, dtype=float))
        t[:3, 3] = point
        return t

    def _radial(self, point) -> np.ndarray:
        """Horizontal unit vector (3,) from the base toward point (shelf frame)."""
        d = np.asarray(point, dtype=float) - self.base2shelf[:3, 3]
        d[2] = 0.0
        return d / np.linalg.norm(d)

    @staticmethod
    def _offset(tcp2shelf: np.ndarray, delta) -> np.ndarray:
        t = tcp2shelf.copy()
        t[:3, 3] += np.asarray(delta, dtype=float)
        return t

    def _solve(self, tcp2shelf: np.ndarray, seed: np.ndarray) -> np.ndarray:
        cfg = self.config
        q, pos_err, rot_err = self._ik.solve(
            self.shelf2base @ tcp2shelf, seed, pos_tol_m=cfg.ik_pos_tol_m, rot_tol_rad=cfg.ik_rot_tol_rad
        )
        xyz = tcp2shelf[:3, 3]
        if pos_err > cfg.ik_pos_tol_m or rot_err > cfg.ik_rot_tol_rad:
            raise ArmFault(
                f"tcp pose at shelf ({xyz[0]:.3f}, {xyz[1]:.3f}, {xyz[2]:.3f}) m is out of reach "
                f"(IK residual {pos_err * 1e3:.1f} mm, {math.degrees(rot_err):.2f} deg)",
                code="unreachable",
            )
        if np.any(q < ur5e.JOINT_LOWER) or np.any(q > ur5e.JOINT_UPPER):
            raise ArmFault(f"tcp pose at shelf {np.round(xyz, 3).tolist()} needs joints beyond their limits", code="unreachable")
        return q

    def _solve_first(self, tcp2shelf: np.ndarray, seeds: list[np.ndarray]) -> np.ndarray:
        """IK from the first seed that works (elbow-up, wrist-up seeds first)."""
        fault = None
        for seed in seeds:
            try:
                return self._solve(tcp2shelf, seed)
            except ArmFault as exc:
                fault = fault or exc
        raise fault

    def _plan_line(self, start: np.ndarray, goal: np.ndarray, seed: np.ndarray) -> list[np.ndarray]:
        """Joint waypoints of a straight tcp line start -> goal (4x4 shelf poses)."""
        dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        n = max(1, math.ceil(dist / self.config.waypoint_step_m))
        qs = [seed]
        for k in range(1, n + 1):
            s = k / n
            t = np.eye(4)
            t[:3, :3] = interpolate_rotation(start[:3, :3], goal[:3, :3], s)
            t[:3, 3] = start[:3, 3] + s * (goal[:3, 3] - start[:3, 3])
            q = self._solve(t, qs[-1])
            if np.max(np.abs(q - qs[-1])) > self.config.max_joint_step_rad:
                raise ArmFault(f"straight line to {np.round(goal[:3, 3], 3).tolist()} passes a singularity or flips the arm", code="unreachable")
            qs.append(q)
        return qs

    # ------------------------------------------------------------------
    # Execution
    # ------------------------------------------------------------------

    def _set_joints(self, q: np.ndarray) -> None:
        for j in _JOINTS:
            p.resetJointState(self.body, j, float(q[j]), 0.0, physicsClientId=self.client)

    def _command(self, q: np.ndarray, qd: np.ndarray) -> None:
        p.setJointMotorControlArray(
            self.body, _JOINTS, p.POSITION_CONTROL,
            targetPositions=q.tolist(), targetVelocities=qd.tolist(),
            forces=ur5e.JOINT_EFFORT_MAX.tolist(),
            positionGains=[self.config.position_gain] * 6, velocityGains=[1.0] * 6,
            physicsClientId=self.client,
        )

    def _step(self) -> None:
        if self._stop_requested:
            raise ArmFault("stop() was called", code="stopped")
        p.stepSimulation(physicsClientId=self.client)
        self.sim_time_s += self.dt
        self._record_contacts()

    def _track(self, qs: np.ndarray, times: np.ndarray, guard: Callable[[], int | None] | None = None) -> int | None:
        """Follow joint waypoints qs (N,6) at times (N,) s, then settle; returns the guard's hit."""
        t = 0.0
        vel = np.diff(qs, axis=0) / np.maximum(np.diff(times), 1e-9)[:, None]
        while t < times[-1]:
            t += self.dt
            k = min(int(np.searchsorted(times, t, side="right")) - 1, len(qs) - 2)
            s = min(1.0, (t - times[k]) / max(times[k + 1] - times[k], 1e-9))
            self._command(qs[k] + s * (qs[k + 1] - qs[k]), vel[k] if t < times[-1] else np.zeros(6))
            self._step()
            if guard is not None:
                hit = guard()
                if hit is not None:
                    self._command(self.joint_positions(), np.zeros(6))
                    return hit
        self._command(qs[-1], np.zeros(6))
        deadline = self.sim_time_s + self.config.settle_timeout_s
        while self.sim_time_s < deadline and np.max(np.abs(self.joint_positions() - qs[-1])) > 1e-4:
            self._step()
            if guard is not None:
                hit = guard()
                if hit is not None:
                    return hit
        return None

    def _move_joints(self, q_goal: np.ndarray) -> None:
        """Joint-space move with a cubic time scaling at joint_speed_fraction of the limits."""
        q0 = self.joint_positions()
        log.debug("t=%.3f joint move to %s", self.sim_time_s, np.round(q_goal, 3))
        dq = q_goal - q0
        vmax = ur5e.JOINT_VEL_MAX * self.config.joint_speed_fraction
        duration = max(1.5 * float(np.max(np.abs(dq) / vmax)), 0.1)
        n = max(2, math.ceil(duration / self.dt))
        tau = np.linspace(0.0, 1.0, n)
        s = 3 * tau**2 - 2 * tau**3
        self._track(q0 + s[:, None] * dq, tau * duration)

    def _move_line(self, goal: np.ndarray, speed_mps: float, guard: Callable[[], int | None] | None = None) -> int | None:
        """Straight tcp line from the current pose to goal (4x4 shelf) at speed_mps."""
        start = self.tcp2shelf()
        log.debug("t=%.3f line %s -> %s", self.sim_time_s, np.round(start[:3, 3], 3), np.round(goal[:3, 3], 3))
        q = self.joint_positions()
        qs = np.array(self._plan_line(start, goal, q))
        dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        duration = max(dist / speed_mps, 0.05)
        return self._track(qs, np.linspace(0.0, duration, len(qs)), guard)

    # ------------------------------------------------------------------
    # Suction, contacts, drop zone
    # ------------------------------------------------------------------

    def _is_dynamic(self, body: int) -> bool:
        return p.getDynamicsInfo(body, -1, physicsClientId=self.client)[0] > 0.0

    def _tool_contact(self) -> int | None:
        """The body pressing on the cup (normal force above the threshold), else None."""
        best, force = None, 0.0
        for cp in p.getContactPoints(bodyA=self.body, linkIndexA=TOOL_LINK, physicsClientId=self.client):
            if cp[2] == self.body:
                continue
            if cp[9] > force:
                best, force = cp[2], cp[9]
        if best is not None and force >= self.config.contact_force_n:
            return best
        return None

    def _turn_guard(self, body: int, limit_deg: float) -> Callable[[], int | None]:
        """A guard that fires once body has turned limit_deg about the vertical (or tilts) from now."""
        rot0 = matrix_from_pos_quat(*p.getBasePositionAndOrientation(body, physicsClientId=self.client))[:3, :3]

        max_tilt_cos = math.cos(math.radians(self.config.push_max_tilt_deg))

        def guard() -> int | None:
            rot = matrix_from_pos_quat(*p.getBasePositionAndOrientation(body, physicsClientId=self.client))[:3, :3]
            rel = rot @ rot0.T
            if rel[2, 2] < max_tilt_cos:  # starting to tip: stop before it falls
                return body
            return body if abs(math.degrees(math.atan2(rel[1, 0], rel[0, 0]))) >= limit_deg else None

        return guard

    def _attach(self, body: int) -> None:
        """Suction on: a fixed constraint holding body where it is relative to the tool."""
        tool = p.getLinkState(self.body, TOOL_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        inv_pos, inv_orn = p.invertTransform(tool[0], tool[1])
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn)
        self._constraint = p.createConstraint(
            self.body, TOOL_LINK, body, -1, p.JOINT_FIXED, [0, 0, 0],
            parentFramePosition=rel_pos, childFramePosition=[0, 0, 0],
            parentFrameOrientation=rel_orn, childFrameOrientation=[0, 0, 0, 1],
            physicsClientId=self.client,
        )
        p.changeConstraint(self._constraint, maxForce=200.0, physicsClientId=self.client)
        self._attached = body
        self._handled = body
        log.debug("attached body %s (%s)", body, self._body_name(body))

    def _release(self) -> None:
        if self._constraint is not None:
            p.removeConstraint(self._constraint, physicsClientId=self.client)
        self._constraint = None
        self._attached = None

    def _record_contacts(self) -> None:
        points = list(p.getContactPoints(bodyA=self.body, physicsClientId=self.client))
        if self._monitor_attached and self._attached is not None:
            points += p.getContactPoints(bodyA=self._attached, physicsClientId=self.client)
        for cp in points:
            if cp[8] < 1e-3 and cp[2] != self.body and cp[2] not in self._touched:
                self._touched.add(cp[2])
                if not self._in_shelf(cp[2]):
                    self._outside_shelf.add(cp[2])
                log.debug("t=%.3f contact %s link %d with %s", self.sim_time_s, cp[1], cp[3], self._body_name(cp[2]))

    def _contact_names(self) -> list[str]:
        # the tray is the arm's own fixture, and objects already out of the shelf (dropped
        # ones in the tray) are no longer part of the scene: touching them is not a collision
        skip = {self._handled, self.tray} | self._outside_shelf
        return sorted({self._body_name(b) for b in self._touched if b not in skip})

    def _in_shelf(self, body: int) -> bool:
        """Whether body is a world object inside the shelf (True for bodies the world cannot tell)."""
        in_shelf = getattr(self._world, "in_shelf", None)
        if in_shelf is None:
            return True
        name = self._body_name(body)
        if name not in set(self._world.instance_keys()):
            return True
        return bool(in_shelf(name))

    def _body_name(self, body: int) -> str:
        if body in self._names:
            return self._names[body]
        if self._world is not None:
            key_of_body = getattr(self._world, "key_of_body", None)
            if key_of_body is not None:
                key = key_of_body(body)
                if key is not None:
                    return key
            for key in self._world.instance_keys():
                if self._world.body_id(key) == body:
                    return key
        try:
            info = p.getBodyInfo(body, physicsClientId=self.client)
            name = (info[1] or info[0]).decode()
        except p.error:
            name = ""
        return name or f"body{body}"

    def _aabb_shelf(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """Shelf-frame bounds (lo (3,), hi (3,)) of body's world AABB corners."""
        lo, hi = (np.array(v) for v in p.getAABB(body, physicsClientId=self.client))
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pts = (np.linalg.inv(self.shelf2world) @ corners.T).T[:, :3]
        return pts.min(axis=0), pts.max(axis=0)

    def _make_tray(self) -> int:
        cfg = self.config
        half = [cfg.drop_zone_half_m[0], cfg.drop_zone_half_m[1], 0.01]
        tray2shelf = np.eye(4)
        tray2shelf[:3, 3] = np.array(cfg.drop_zone_shelf) - [0.0, 0.0, 0.01]
        tray2world = self.shelf2world @ tray2shelf
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.3, 0.3, 0.3, 1], physicsClientId=self.client)
        body = p.createMultiBody(0.0, col, vis, tray2world[:3, 3].tolist(), quat_from_matrix(tray2world[:3, :3]), physicsClientId=self.client)
        self._names[body] = "drop_tray"
        return body

    def _settle_dropped(self, body: int) -> bool:
        """Step until body rests (or drop_settle_s passes); True if it lies in the drop zone."""
        cfg = self.config
        start = self.sim_time_s
        still_since = None
        while self.sim_time_s < start + cfg.drop_settle_s:
            self._step()
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.client)
            if np.linalg.norm(lin) < 5e-3 and np.linalg.norm(ang) < 5e-2:
                still_since = self.sim_time_s if still_since is None else still_since
                if self.sim_time_s - still_since > 0.1 and self.sim_time_s - start > 0.2:
                    break
            else:
                still_since = None
        pos = p.getBasePositionAndOrientation(body, physicsClientId=self.client)[0]
        xyz = (np.linalg.inv(self.shelf2world) @ np.append(pos, 1.0))[:3]
        dx, dy = np.abs(xyz[:2] - np.array(cfg.drop_zone_shelf[:2]))
        return bool(dx <= cfg.drop_zone_half_m[0] and dy <= cfg.drop_zone_half_m[1] and xyz[2] < cfg.drop_zone_shelf[2] + 0.5)

    def _clear(self, body: int) -> None:
        name = self._body_name(body)
        if self._world is not None and name in set(self._world.instance_keys()):
            self._world.remove(name)
        else:
            p.removeBody(body, physicsClientId=self.client)
