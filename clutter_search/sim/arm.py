"""The simulated UR5e with a suction cup: removes and pushes objects in the shelf (an :class:`Arm`).

Runs in a pybullet client that another module owns (normally ``SimWorld``).
The parts, one module each: ``arm_config`` (SimArmConfig), ``arm_motion``
(the body: IK, straight lines, joint moves, suction), ``arm_approach`` (the
cup's way into the shelf, checked against the static bodies),
``arm_contacts`` (what an action touched), ``arm_remove`` and ``arm_push``
(the two actions). Reported durations are simulated arm time, the time a
real arm would need.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np
import pybullet as p

from clutter_search.approach_plan import offset
from clutter_search.interfaces import ActionResult, ArmFault, ShelfGeometry
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.arm_contacts import ContactLog
from clutter_search.sim.arm_motion import ArmMotion
from clutter_search.sim.arm_push import push_at
from clutter_search.sim.arm_remove import make_drop_tray, remove_at

logger = logging.getLogger(__name__)


def _check_transform(t: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name}: expected a finite 4x4 transform, got shape {t.shape}")
    return t


class SimArm:
    """UR5e with a suction cup in a shared pybullet client (an :class:`Arm`).

    client: pybullet client id. shelf2world: 4x4 float64. world: optional
    SimWorld, used only to name bodies by instance key in contact reports
    (and to remove dropped objects with ``clear_dropped``). ``motion`` is the
    arm's body (:class:`~clutter_search.sim.arm_motion.ArmMotion`),
    ``contacts`` what the last action touched.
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
        self.motion = ArmMotion(client, self.shelf2world, self.config, self.shelf)
        self.contacts = ContactLog(client, self.motion.body, world)
        self.tray = make_drop_tray(client, self.shelf2world, self.config) if self.config.drop_tray else None
        if self.tray is not None:
            self.contacts.fixtures[self.tray] = "drop_tray"
        self.motion.on_step = self.contacts.record
        self.last_wall_s = 0.0

    @classmethod
    def in_world(cls, world, config: SimArmConfig | None = None) -> SimArm:
        """An arm in a SimWorld's client, naming bodies by the world's instance keys."""
        shelf = getattr(world, "shelf", None)
        shelf = shelf if isinstance(shelf, ShelfGeometry) else None
        return cls(world.client, world.shelf2world, config, world=world, shelf=shelf)

    def close(self) -> None:
        """Release the private IK client (the shared client stays untouched)."""
        self.motion.close()

    # ------------------------------------------------------------------
    # Arm protocol
    # ------------------------------------------------------------------

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult:
        """Take the object whose front face is at point_shelf (3,) m, shelf frame, to the drop zone.

        name (the database name of the object there) is not used: the arm
        acts on the place. The cup approaches along +y, or turned/tilted
        (SimArmConfig) if the straight approach would hit the shelf, holds
        whatever dynamic body it touches and pulls it out back along the
        approach line; removed_count is 1 if that body came to rest in the
        drop zone. contacts leave out the held body, the drop tray and objects
        that were already out of the shelf when touched (world.in_shelf), such
        as earlier drops. free_to_m (``Arm.remove``): the cup goes at
        cartesian speed only that far into the shelf, and on at guarded
        speed; a body met more than remove_obstruction_m before the face is
        ``blocked`` (nothing held, the arm home).
        """
        point = np.asarray(point_shelf, dtype=float)
        return self._run_action(
            "remove",
            lambda: remove_at(self.motion, self.contacts, point, ignore=self.contacts.fixtures, clear=self._clear,
                              free_to_m=free_to_m),
        )

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
             free_to_m: float | None = None) -> ActionResult:
        """Touch contact_shelf (3,) m moving along direction_shelf (3,), then push up to distance_m further.

        Both in the shelf frame; the direction must point into the shelf
        (y component > 0.1 of its length), else the result is a bad_command fault.
        If another object stops the cup before the contact point, nothing is
        pushed: a ``blocked`` fault, with that object in the contacts.
        free_to_m (``Arm.push``): the approach creeps at push speed beyond it.
        """
        contact = np.asarray(contact_shelf, dtype=float).reshape(3)
        direction = np.asarray(direction_shelf, dtype=float).reshape(3)
        return self._run_action(
            "push",
            lambda: push_at(self.motion, self.contacts, contact, direction, float(distance_m),
                            ignore=self.contacts.fixtures, free_to_m=free_to_m),
        )

    def home(self) -> None:
        """Joint move to the home pose (clear of the camera's view)."""
        self.motion.stop_requested = False
        self._release()
        self.motion.move_joints(self.home_q)

    def stop(self) -> None:
        """Hold the current joint positions, drop anything held; aborts a motion in progress."""
        self.motion.stop_requested = True
        self._release()
        self.motion.command(self.joint_positions(), np.zeros(6))

    # ------------------------------------------------------------------
    # State
    # ------------------------------------------------------------------

    @property
    def body(self) -> int:
        """The arm's pybullet body id."""
        return self.motion.body

    @property
    def home_q(self) -> np.ndarray:
        """Joint angles (6,) rad of the home pose."""
        return self.motion.home_q

    @property
    def shelf2base(self) -> np.ndarray:
        """4x4 float64: shelf frame -> robot base (DH frame 0)."""
        return self.motion.shelf2base

    @property
    def sim_time_s(self) -> float:
        """Simulated arm time since the arm was made, s."""
        return self.motion.sim_time_s

    def joint_positions(self) -> np.ndarray:
        """Measured joint angles (6,) rad."""
        return self.motion.joint_positions()

    def tcp2shelf(self) -> np.ndarray:
        """Measured tcp pose, 4x4 in the shelf frame (from pybullet's link state)."""
        return self.motion.tcp2shelf()

    def flange2world(self) -> np.ndarray:
        """Flange (DH frame 6) pose, 4x4 in the world frame, from pybullet."""
        return self.motion.flange2world()

    def solve_ik(self, tcp2shelf: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray:
        """Joint angles (6,) rad reaching tcp2shelf (4x4); raises ArmFault("unreachable")."""
        return self.motion.solve(tcp2shelf, self.joint_positions() if seed is None else seed)

    # ------------------------------------------------------------------
    # One action with its fault handling
    # ------------------------------------------------------------------

    def _run_action(self, name: str, body: Callable[[], int]) -> ActionResult:
        """Run one action (body returns the removed count); an ArmFault becomes a failed result after recovery."""
        self.motion.stop_requested = False
        self.motion.hit_speed_mps = None
        self.contacts.reset()
        self.motion.way_in_shelf = np.array([0.0, 1.0, 0.0])
        wall0, sim0 = time.perf_counter(), self.sim_time_s
        ok, fault, removed = True, None, 0
        try:
            removed = body()
        except ArmFault as exc:
            ok, fault = False, f"{exc.code}: {exc.reason}"
            logger.warning("%s failed: %s", name, fault)
            self._recover()
        contacts = self.contacts.names()
        self.contacts.held = None
        self.last_wall_s = time.perf_counter() - wall0
        result = ActionResult(
            ok=ok, fault=fault, removed_count=removed, duration_s=self.sim_time_s - sim0, contacts=contacts
        )
        logger.info("%s: ok=%s removed=%d sim %.2f s wall %.2f s contacts=%s",
                    name, ok, removed, result.duration_s, self.last_wall_s, contacts)
        return result

    def _recover(self) -> None:
        """After a fault: let go, back out of the shelf along the approach line if possible, go home."""
        self._release()
        motion, cfg = self.motion, self.config
        try:
            tcp = motion.tcp2shelf()
            if tcp[1, 3] > cfg.approach.transit_y_m:
                back_m = (tcp[1, 3] - cfg.approach.transit_y_m) / motion.way_in_shelf[1]
                motion.move_line(offset(tcp, -motion.way_in_shelf * back_m), cfg.cartesian_speed_mps)
            motion.move_joints(self.home_q)
        except ArmFault as exc:
            logger.warning("recovery stopped: %s", exc.reason)

    def _release(self) -> None:
        """Suction off; the object let go of no longer counts as the arm's in the contacts."""
        self.motion.release()
        self.contacts.held = None

    def _clear(self, body: int) -> None:
        """Take a dropped body out of the world (through world.remove for a world object)."""
        name = self.contacts.body_name(body)
        if self._world is not None and name in set(self._world.instance_keys()):
            self._world.remove(name)
        else:
            p.removeBody(body, physicsClientId=self.client)
