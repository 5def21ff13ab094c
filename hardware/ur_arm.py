"""A Universal Robots arm over RTDE (ur_rtde): the Arm protocol's remove, push and home, behind a safety envelope.

Frames: ``shelf``, ``base`` and ``flange`` (see ``hardware.ur_config``);
poses sent to the robot are UR poses ``[x, y, z, rx, ry, rz]`` of the TCP in
``base`` (metres, axis-angle). The commands come from ``hardware.ur_plan``;
they are sent, watched and halted on a fault by ``hardware.ur_channel``
(``CommandChannel``: the ur_rtde child process, the fault watch, the halt).

At connect the driver sets the tool (``setTcp``: ``tcp_pose_flange``) and the
payload (``setPayload``), reads both back and refuses the controller
(``tool_mismatch``) if they differ (``hardware.ur_tool``); the payload grows by
the grasped object's mass from the grasp to the release.

Every command is checked against ``config.envelope`` before it leaves the
process; a refusal is an ``ArmFault`` with code ``envelope``.

Removes and pushes reach the object with a touch: a moveL at
``touch_speed_mps`` to ``max_touch_travel_m`` with the controller's contact
detection, so no touch goes further, contact or not (``no_contact``). The
F/T sensor is zeroed before each touch, at the stationary pre-touch pose. A
remove whose touch stops well before the expected face has met another
object, and a push stroke stopped by its force limit (checked along the
push in the child at the RTDE rate) has met a jam: neither is a fault (the
arm backs out, the result is ``ok=False`` with a ``blocked`` fault string),
so the loop can go on.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from clutter_search.interfaces import ActionResult, ArmFault
from hardware.ur_channel import CommandChannel
from hardware.ur_config import URArmConfig
from hardware.ur_tool import ToolControl
from hardware.ur_plan import (
    Step,
    check_paths,
    check_push,
    check_remove,
    check_steps,
    plan_back_out,
    plan_push,
    plan_remove,
)

logger = logging.getLogger(__name__)


class URArm(CommandChannel, ToolControl):
    """Arm protocol implementation for a UR controller at host (robot or emulator)."""

    def __init__(self, host: str, config: URArmConfig | None = None) -> None:
        super().__init__(host, config)
        cfg = self.config
        self._holding = False
        if cfg.gripper_output is not None and cfg.vacuum_digital_in is None:
            logger.warning("no vacuum switch configured (vacuum_digital_in is null): grasps are not checked, "
                           "every remove that reaches the face counts as removed")
        self._set_tool()
        self._watch_workspace = True
        logger.info("connected to UR at %s: %s", host, self.info)

    # ------------------------------------------------------------------ steps

    def _run(self, step: Step) -> dict | None:
        """Execute one planned step; a move's outcome dict (``rtde_worker._Mover.move``), None for the gripper."""
        logger.debug("%s %s: %s", step.kind, step.note, np.round(step.target, 4).tolist())
        with self._halt_on_interrupt():
            if step.kind == "moveL":
                force_direction = None
                if step.check_force:
                    travel = step.target[:3] - self.tcp_pose()[:3]
                    force_direction = travel / max(float(np.linalg.norm(travel)), 1e-9)
                return self._move("moveL", step.target, step.speed, step.accel, force_direction=force_direction)
            if step.kind == "moveJ":
                return self._move("moveJ", step.target, step.speed, step.accel)
            if step.kind == "touch":
                return self._touch(step)
            if step.kind == "gripper":
                self._suction(bool(step.target[0]))
                return None
            if step.kind == "check_vacuum":
                return {"vacuum": self._wait_vacuum()}
        raise ValueError(f"unknown step kind {step.kind!r}")

    def _touch(self, step: Step) -> dict:
        # Zeroed here, stationary in free space before the contact: the push stroke's force is measured from it.
        self._call("zeroFtSensor")
        target = self.tcp_pose().copy()
        target[:3] += step.target
        result = self._move("moveL", target, step.speed, step.accel, contact_direction=step.direction)
        if result["outcome"] != "contact":
            if self.config.gripper_output is not None:
                self._suction(False)  # the controller is well: the pump need not run on after this fault
            self._raise(ArmFault(f"no contact within {self.config.envelope.max_touch_travel_m} m ({step.note})",
                                 code="no_contact"))
        return result

    # -------------------------------------------------------------------- Arm

    def remove(self, point_shelf: np.ndarray, name: str) -> ActionResult:
        """Guarded remove of the object whose face is at point_shelf (3,) m, shelf frame.

        name: the database name of the object there, or ``interfaces.UNKNOWN_OBJECT``;
        the arm moves the same for every object.

        A touch that stops more than remove_obstruction_m before the expected
        grasp pose met something in front of the object: the arm retreats
        and goes home without grasping, and the result is not ok with a
        ``blocked: ...`` fault (as SimArm's). With a gripper and a vacuum switch,
        no vacuum within vacuum_timeout_s after the press is the same retreat
        with a ``grasp_failed: ...`` fault. Real faults raise ArmFault.
        """
        t0 = time.monotonic()
        cfg = self.config
        plan = check_remove(point_shelf, cfg)
        for step in plan.reach:
            self._run(step)
        depth_m = float((self.tcp_pose()[:3] - plan.touch_base[:3]) @ plan.direction_base)
        if -depth_m > cfg.remove_obstruction_m:
            # Something stands in front of the object: grasping would take it instead. Not dangerous
            # (the touch was gentle and stopped), so the arm backs out and the loop may go on.
            reason = (f"the touch stopped {-depth_m * 1e3:.0f} mm before the object's face "
                      f"(more than remove_obstruction_m = {cfg.remove_obstruction_m * 1e3:.0f} mm)")
            return self._retreat(plan.retreat, "blocked", reason, t0)
        for step in plan_remove(point_shelf, cfg, touch_depth_m=depth_m, candidate=plan.candidate).take:
            result = self._run(step)
            if step.kind == "check_vacuum" and not result["vacuum"]:
                # Nothing held: suction off, out of the shelf and home; the loop may try again.
                reason = (f"no vacuum on input {cfg.vacuum_digital_in} within vacuum_timeout_s = "
                          f"{cfg.vacuum_timeout_s} s after pressing {cfg.grasp_press_m * 1e3:.0f} mm past contact")
                return self._retreat(plan.retreat, "grasp_failed", reason, t0)
        return ActionResult(ok=True, removed_count=1, duration_s=time.monotonic() - t0)

    def _retreat(self, retreat: list[Step], fault: str, reason: str, t0: float) -> ActionResult:
        """A remove that took nothing: the retreat (suction off, out of the shelf, home), then not ok."""
        logger.warning("remove %s: %s; retreating", fault, reason)
        for step in retreat:
            self._run(step)
        return ActionResult(ok=False, fault=f"{fault}: {reason}", duration_s=time.monotonic() - t0)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float) -> ActionResult:
        """Push distance_m metres at contact_shelf (3,) m along direction_shelf (3,), shelf frame.

        The simulated arm's plan (``ur_plan.plan_push``): in front of the
        shelf, through the opening to the touch, the stroke from where the
        touch found contact (the TCP force watched), back out and home. A stroke
        stopped by the force limit (along the push) is a jam: the arm goes on
        with the steps after the stroke (backing out, home) and the result is
        ``blocked``.
        """
        t0 = time.monotonic()
        plan = check_push(contact_shelf, direction_shelf, distance_m, self.config)
        for step in plan.reach:
            self._run(step)
        push = plan_push(contact_shelf, direction_shelf, distance_m, self.config, touch_base=self.tcp_pose(),
                         candidate=plan.candidate).push
        check_steps(push, self.config)
        for i, step in enumerate(push):
            result = self._run(step)
            if step.check_force and result["outcome"] == "force":
                reason = (f"the push met {result['force_n']:.1f} N along its direction (more than "
                          f"max_push_force_n = {self.config.envelope.max_push_force_n} N)")
                logger.warning("push blocked: %s; backing out", reason)
                for later in push[i + 1:]:
                    self._run(later)
                return ActionResult(ok=False, fault=f"blocked: {reason}", duration_s=time.monotonic() - t0)
        return ActionResult(ok=True, duration_s=time.monotonic() - t0)

    def home(self) -> None:
        """Go home; from inside the shelf (after a fault, or an arm left there) first back out along the tool.

        The back-out is a slow moveL along the tool's axis until the TCP stands
        ``approach_clearance_m`` in front of the opening (``plan_back_out``),
        never a moveJ from inside the shelf. The moveJ home is checked through
        joint space from where the back-out ends.
        """
        cfg = self.config
        q = np.asarray(cfg.home_q)
        cfg.envelope.check_joint(q, cfg.joint_speed_rps, cfg.joint_accel_rps2, "home", cfg.tcp2flange())
        back_out = plan_back_out(self.tcp_pose(), cfg)
        home = Step("moveJ", q, cfg.joint_speed_rps, cfg.joint_accel_rps2, "home")
        if back_out is not None:
            check_steps([back_out], cfg)
            check_paths([back_out], self._state["q"], cfg, keepout=[])
            logger.warning("the TCP is inside the shelf: backing out along the tool before going home")
            self._watch_workspace = False  # it may start outside the box; the target lies inside
            try:
                self._run(back_out)
            finally:
                self._watch_workspace = True
        # the joints the controller took, not a prediction: its moveJ interpolates from them
        check_paths([home], self.status()["q"], cfg)
        self._run(home)
