"""The simulated UR5e's body in a shared pybullet client: IK, straight tcp lines, joint moves, suction.

Motions are planned as tcp poses in the shelf frame, solved with pybullet IK
on a private copy of the arm (:class:`~clutter_search.sim.ur5e.ShadowIK`) and
executed with position control while the shared simulation is stepped.
Times are simulated arm time, the time a real arm would need.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
import pybullet as p

from clutter_search.approach_plan import tcp_pose
from clutter_search.interfaces import UNREACHABLE_FAULT, ArmFault, ShelfGeometry
from clutter_search.kinematics import interpolate_rotation, matrix_from_pos_quat, quat_from_matrix
from clutter_search.sim import ur5e
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.world import pose_from_xyz_yaw

logger = logging.getLogger(__name__)

FLANGE_LINK = 6
TOOL_LINK = 7
TCP_LINK = 8
JOINTS = list(range(6))
# fallback IK seeds for the ready pose: elbow up, wrist up, in several reaches
_READY_SEEDS = [
    np.array(q)
    for q in (
        (-1.1, -2.4, 2.4, 0.0, 0.5, -1.57),
        (-0.6, -2.0, 2.3, -0.3, 1.0, -1.57),
        (0.0, -1.6, 1.6, -0.6, 1.57, 0.0),
    )
]


def is_dynamic(client: int, body: int) -> bool:
    """Whether body has mass (an object), as opposed to a static body (shelf, tray, floor)."""
    return p.getDynamicsInfo(body, -1, physicsClientId=client)[0] > 0.0


class ArmMotion:
    """The UR5e with its suction rod in a shared pybullet client, moved by stepping that client.

    client: pybullet client id. shelf2world: 4x4 float64. The arm starts at
    its home pose. Every physics step advances ``sim_time_s`` by ``dt`` and
    calls ``on_step(sim_time_s)`` (the contact log); once ``stop_requested``
    is set, the next step raises ``ArmFault("stopped")``. ``way_in_shelf``
    (3,) unit, horizontal: the direction the cup last came into the shelf
    along; backing out goes against it.
    """

    def __init__(self, client: int, shelf2world: np.ndarray, config: SimArmConfig, shelf: ShelfGeometry) -> None:
        self.client = client
        self.config = config
        self.shelf2world = shelf2world
        self.base2shelf = pose_from_xyz_yaw(*config.base_xyz_shelf, config.base_yaw_rad)
        self.shelf2base = np.linalg.inv(self.base2shelf)
        self.base2world = self.shelf2world @ self.base2shelf
        urdf = ur5e.cached_urdf(config.tool)
        self.body = p.loadURDF(
            str(urdf),
            basePosition=self.base2world[:3, 3].tolist(),
            baseOrientation=quat_from_matrix(self.base2world[:3, :3]),
            useFixedBase=True,
            physicsClientId=client,
        )
        self._ik = ur5e.ShadowIK(urdf, config.tool, tcp_link=TCP_LINK)
        self.dt = float(p.getPhysicsEngineParameters(physicsClientId=client)["fixedTimeStep"])
        into = np.array([0.0, 1.0, 0.0])
        # the ready pose in front of the shelf's middle, joints (6,) rad: the IK seed of every approach
        self.ready_q = self.solve_first(
            tcp_pose([0.5 * shelf.width_m, config.approach.transit_y_m, 0.5 * shelf.height_m], into),
            [np.array(config.ready_seed_q), *_READY_SEEDS],
        )
        self.home_q = self.solve(tcp_pose(config.home_tcp_shelf, self.radial(config.home_tcp_shelf)), self.ready_q)
        self.set_joints(self.home_q)
        self.command(self.home_q, np.zeros(6))
        self._constraint: int | None = None
        self.attached: int | None = None
        self.way_in_shelf = np.array([0.0, 1.0, 0.0])
        self.stop_requested = False
        #: the commanded tcp speed (m/s) of the straight move the last guard fired on: what a contact was met at
        self.hit_speed_mps: float | None = None
        self.sim_time_s = 0.0
        self.on_step: Callable[[float], None] = lambda sim_time_s: None

    def close(self) -> None:
        """Release the private IK client (the shared client stays untouched)."""
        self._ik.close()

    # ------------------------------------------------------------------
    # State
    # ------------------------------------------------------------------

    def joint_positions(self) -> np.ndarray:
        """Measured joint angles (6,) rad."""
        return np.array([s[0] for s in p.getJointStates(self.body, JOINTS, physicsClientId=self.client)])

    def tcp2shelf(self) -> np.ndarray:
        """Measured tcp pose, 4x4 in the shelf frame (from pybullet's link state)."""
        s = p.getLinkState(self.body, TCP_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.linalg.inv(self.shelf2world) @ matrix_from_pos_quat(s[4], s[5])

    def flange2world(self) -> np.ndarray:
        """Flange (DH frame 6) pose, 4x4 in the world frame, from pybullet."""
        s = p.getLinkState(self.body, FLANGE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return matrix_from_pos_quat(s[4], s[5])

    def radial(self, point) -> np.ndarray:
        """Horizontal unit vector (3,) from the base toward point (shelf frame)."""
        d = np.asarray(point, dtype=float) - self.base2shelf[:3, 3]
        d[2] = 0.0
        return d / np.linalg.norm(d)

    def aabb_shelf(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """Shelf-frame bounds (lo (3,), hi (3,)) of body's world AABB corners."""
        lo, hi = (np.array(v) for v in p.getAABB(body, physicsClientId=self.client))
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pts = (np.linalg.inv(self.shelf2world) @ corners.T).T[:, :3]
        return pts.min(axis=0), pts.max(axis=0)

    # ------------------------------------------------------------------
    # Kinematics
    # ------------------------------------------------------------------

    def solve(self, tcp2shelf: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """Joint angles (6,) rad reaching tcp2shelf (4x4) from seed (6,); raises ArmFault("unreachable")."""
        cfg = self.config
        q, pos_err, rot_err = self._ik.solve(
            self.shelf2base @ tcp2shelf, seed, pos_tol_m=cfg.ik_pos_tol_m, rot_tol_rad=cfg.ik_rot_tol_rad
        )
        xyz = tcp2shelf[:3, 3]
        if pos_err > cfg.ik_pos_tol_m or rot_err > cfg.ik_rot_tol_rad:
            raise ArmFault(
                f"tcp pose at shelf ({xyz[0]:.3f}, {xyz[1]:.3f}, {xyz[2]:.3f}) m is out of reach "
                f"(IK residual {pos_err * 1e3:.1f} mm, {math.degrees(rot_err):.2f} deg)",
                code=UNREACHABLE_FAULT,
            )
        if np.any(q < ur5e.JOINT_LOWER) or np.any(q > ur5e.JOINT_UPPER):
            raise ArmFault(
                f"tcp pose at shelf {np.round(xyz, 3).tolist()} needs joints beyond their limits",
                code=UNREACHABLE_FAULT,
            )
        return q

    def solve_first(self, tcp2shelf: np.ndarray, seeds: list[np.ndarray]) -> np.ndarray:
        """IK from the first seed that works (elbow-up, wrist-up seeds first)."""
        fault = None
        for seed in seeds:
            try:
                return self.solve(tcp2shelf, seed)
            except ArmFault as exc:
                fault = fault or exc
        raise fault

    def plan_line(self, start: np.ndarray, goal: np.ndarray, seed: np.ndarray) -> list[np.ndarray]:
        """Joint waypoints of a straight tcp line start -> goal (4x4 shelf poses)."""
        dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        n = max(1, math.ceil(dist / self.config.waypoint_step_m))
        qs = [seed]
        for k in range(1, n + 1):
            s = k / n
            t = np.eye(4)
            t[:3, :3] = interpolate_rotation(start[:3, :3], goal[:3, :3], s)
            t[:3, 3] = start[:3, 3] + s * (goal[:3, 3] - start[:3, 3])
            q = self.solve(t, qs[-1])
            if np.max(np.abs(q - qs[-1])) > self.config.max_joint_step_rad:
                raise ArmFault(
                    f"straight line to {np.round(goal[:3, 3], 3).tolist()} passes a singularity or flips the arm",
                    code=UNREACHABLE_FAULT,
                )
            qs.append(q)
        return qs

    # ------------------------------------------------------------------
    # Execution
    # ------------------------------------------------------------------

    def set_joints(self, q: np.ndarray) -> None:
        """Put the joints at q (6,) rad at once, at rest (no physics)."""
        for j in JOINTS:
            p.resetJointState(self.body, j, float(q[j]), 0.0, physicsClientId=self.client)

    def command(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Position-control targets: joints q (6,) rad, velocities qd (6,) rad/s."""
        p.setJointMotorControlArray(
            self.body, JOINTS, p.POSITION_CONTROL,
            targetPositions=q.tolist(), targetVelocities=qd.tolist(),
            forces=ur5e.JOINT_EFFORT_MAX.tolist(),
            positionGains=[self.config.position_gain] * 6, velocityGains=[1.0] * 6,
            physicsClientId=self.client,
        )

    def step(self) -> None:
        """One physics step of the shared client; raises ArmFault("stopped") once stop was requested."""
        if self.stop_requested:
            raise ArmFault("stop() was called", code="stopped")
        p.stepSimulation(physicsClientId=self.client)
        self.sim_time_s += self.dt
        self.on_step(self.sim_time_s)

    def track(self, qs: np.ndarray, times: np.ndarray, guard: Callable[[], int | None] | None = None) -> int | None:
        """Follow joint waypoints qs (N,6) at times (N,) s, then settle; returns the guard's hit."""
        t = 0.0
        vel = np.diff(qs, axis=0) / np.maximum(np.diff(times), 1e-9)[:, None]
        while t < times[-1]:
            t += self.dt
            k = min(int(np.searchsorted(times, t, side="right")) - 1, len(qs) - 2)
            s = min(1.0, (t - times[k]) / max(times[k + 1] - times[k], 1e-9))
            self.command(qs[k] + s * (qs[k + 1] - qs[k]), vel[k] if t < times[-1] else np.zeros(6))
            self.step()
            if guard is not None:
                hit = guard()
                if hit is not None:
                    self.command(self.joint_positions(), np.zeros(6))
                    return hit
        self.command(qs[-1], np.zeros(6))
        deadline = self.sim_time_s + self.config.settle_timeout_s
        while self.sim_time_s < deadline and np.max(np.abs(self.joint_positions() - qs[-1])) > 1e-4:
            self.step()
            if guard is not None:
                hit = guard()
                if hit is not None:
                    return hit
        return None

    def move_joints(self, q_goal: np.ndarray) -> None:
        """Joint-space move with a cubic time scaling at joint_speed_fraction of the limits."""
        q0 = self.joint_positions()
        logger.debug("t=%.3f joint move to %s", self.sim_time_s, np.round(q_goal, 3))
        dq = q_goal - q0
        vmax = ur5e.JOINT_VEL_MAX * self.config.joint_speed_fraction
        duration = max(1.5 * float(np.max(np.abs(dq) / vmax)), 0.1)
        n = max(2, math.ceil(duration / self.dt))
        tau = np.linspace(0.0, 1.0, n)
        s = 3 * tau**2 - 2 * tau**3
        self.track(q0 + s[:, None] * dq, tau * duration)

    def move_line(
        self, goal: np.ndarray, speed_mps: float, guard: Callable[[], int | None] | None = None
    ) -> int | None:
        """Straight tcp line from the current pose to goal (4x4 shelf) at speed_mps; returns the guard's hit."""
        start = self.tcp2shelf()
        logger.debug("t=%.3f line %s -> %s", self.sim_time_s, np.round(start[:3, 3], 3), np.round(goal[:3, 3], 3))
        q = self.joint_positions()
        qs = np.array(self.plan_line(start, goal, q))
        dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        duration = max(dist / speed_mps, 0.05)
        hit = self.track(qs, np.linspace(0.0, duration, len(qs)), guard)
        if hit is not None:
            self.hit_speed_mps = speed_mps
        return hit

    # ------------------------------------------------------------------
    # The cup
    # ------------------------------------------------------------------

    def tool_contact(self) -> int | None:
        """The body pressing on the cup (normal force above the threshold), else None; a guard for moves."""
        best, force = None, 0.0
        for cp in p.getContactPoints(bodyA=self.body, linkIndexA=TOOL_LINK, physicsClientId=self.client):
            if cp[2] == self.body:
                continue
            if cp[9] > force:
                best, force = cp[2], cp[9]
        if best is not None and force >= self.config.contact_force_n:
            return best
        return None

    def attach(self, body: int) -> None:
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
        self.attached = body

    def release(self) -> None:
        """Suction off: let go of the held body, if any."""
        if self._constraint is not None:
            p.removeConstraint(self._constraint, physicsClientId=self.client)
        self._constraint = None
        self.attached = None
