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

Every command is checked against ``config.envelope`` and followed through
joint space (``hardware.ur_paths``) before it leaves the process, and every
place a plan sends the arm is asked of the controller
(getInverseKinematicsHasSolution, isPoseWithinSafetyLimits,
isJointsWithinSafetyLimits; ``hardware.ur_targets``). A remove or push
refused so, before anything moved, is a failed action
(``ActionResult(ok=False, fault="unreachable: ...")``, as the simulated
arm's): the arm is untouched and the loop goes on. A refusal once motion
has started (the push stroke re-planned from where the touch stopped) is an
``ArmFault`` that halts the arm. ``move_tcp`` / ``move_joints`` (slow
checked moves, for calibration) raise the refusal as an ``ArmFault``
(``envelope``, or ``no_ik_solution`` / ``safety_limits`` from the
controller) before anything is sent.

Removes and pushes reach the object with a touch: a moveL at
``touch_speed_mps`` to ``max_touch_travel_m`` past the pre-touch pose with
the controller's contact detection, so no touch goes further, contact or not
(``no_contact``). The moveL at move speed before it goes only as far into the
shelf as the loop's map knows the way free (``free_to_m``); the touch covers
the rest, so nothing standing on the way unseen is met at move speed. The
F/T sensor is zeroed before each touch, where it starts, standing still. A
remove whose touch stops well before the expected face, or a push whose
touch stops well before its contact, has met another object, and a push
stroke stopped by its force limit (checked along the push in the child at
the RTDE rate) has met a jam: none is a fault (the arm backs out, the result
is ``ok=False`` with a ``blocked`` fault string), so the loop can go on.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from clutter_search.interfaces import ActionResult, ArmFault
from hardware.ur_channel import CommandChannel
from hardware.ur_back_out import plan_back_out
from hardware.ur_config import URArmConfig
from hardware.ur_plan import (
    Step,
    check_paths,
    check_push,
    check_remove,
    check_steps,
    plan_push,
    plan_remove,
    refused,
)
from hardware.ur_safety import target_refusal
from hardware.ur_targets import Target, plan_targets
from hardware.ur_tool import ToolControl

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
            # the touch's own length: max_touch_travel_m past the pre-touch pose, plus the guarded way before it
            travel = float(np.linalg.norm(step.target))
            self._raise(ArmFault(f"no contact within {travel:.3f} m of touch travel, the last "
                                 f"{self.config.envelope.max_touch_travel_m} m past the pre-touch pose ({step.note})",
                                 code="no_contact"))
        return result

    # -------------------------------------------------------------------- Arm

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult:
        """Guarded remove of the object whose face is at point_shelf (3,) m, shelf frame.

        name: the database name of the object there, or ``interfaces.UNKNOWN_OBJECT``;
        the arm moves the same for every object. free_to_m (``Arm.remove``):
        the moveL at move speed goes only as far into the shelf as the way is
        known free; the touch (at touch speed, under contact detection)
        starts there, before the pre-touch pose if need be.

        A touch that stops more than remove_obstruction_m before the expected
        grasp pose met something in front of the object: the arm retreats
        and goes home without grasping, and the result is not ok with a
        ``blocked: ...`` fault (as SimArm's). With a gripper and a vacuum switch,
        no vacuum within vacuum_timeout_s after the press is the same retreat
        with a ``grasp_failed: ...`` fault. A remove the checks or the
        controller refuse before anything moves is not ok with an
        ``unreachable: ...`` fault. Real faults raise ArmFault.
        """
        t0 = time.monotonic()
        cfg = self.config
        try:
            plan = check_remove(point_shelf, cfg, self._check_targets, free_to_m=free_to_m)
        except ArmFault as exc:
            return self._refused(exc, t0)
        for step in plan.reach:
            self._run(step)
        depth_m = float((self.tcp_pose()[:3] - plan.touch_base[:3]) @ plan.direction_base)
        if -depth_m > cfg.remove_obstruction_m:
            # Something stands in front of the object: grasping would take it instead. Not dangerous
            # (the touch was gentle and stopped), so the arm backs out and the loop may go on.
            reason = (f"the touch stopped {-depth_m * 1e3:.0f} mm before the object's face "
                      f"(more than remove_obstruction_m = {cfg.remove_obstruction_m * 1e3:.0f} mm; "
                      f"met at the touch speed, {cfg.touch_speed_mps} m/s)")
            return self._retreat(plan.retreat, "blocked", reason, t0)
        for step in plan_remove(point_shelf, cfg, touch_depth_m=depth_m, candidate=plan.candidate,
                                free_to_m=free_to_m).take:
            result = self._run(step)
            if step.kind == "check_vacuum" and not result["vacuum"]:
                # Nothing held: suction off, out of the shelf and home; the loop may try again.
                reason = (f"no vacuum on input {cfg.vacuum_digital_in} within vacuum_timeout_s = "
                          f"{cfg.vacuum_timeout_s} s after pressing {cfg.grasp_press_m * 1e3:.0f} mm past contact")
                return self._retreat(plan.retreat, "grasp_failed", reason, t0)
        return ActionResult(ok=True, removed_count=1, duration_s=time.monotonic() - t0)

    def _check_targets(self, targets: list[Target]) -> None:
        """Ask the controller about every target (a ``ur_targets.TargetCheck``); ArmFault for the first it refuses.

        The IK query where the controller's script has it (PolyScope 5.10 / 3.15 on), the safety limits always.
        A refusal is not latched: nothing has moved; a fault while asking is (``_call``).
        """
        poses = [t for t in targets if t.kind == "pose"]
        joints = [t for t in targets if t.kind == "joints"]
        verdicts = self._call("check_targets", [t.value.tolist() for t in poses], [t.value.tolist() for t in joints],
                              self.info["ik_checked"])
        answers = {id(t): verdict for t, verdict in zip(poses, verdicts["poses"])}
        answers.update({id(t): (None, within) for t, within in zip(joints, verdicts["joints"])})
        for target in targets:
            fault = target_refusal(target.kind, target.value, target.note, *answers[id(target)])
            if fault is not None:
                raise fault

    def _refused(self, fault: ArmFault, t0: float) -> ActionResult:
        """An action its checks refused before anything moved: a failed result; a latched fault goes on up."""
        if self._fault is not None:
            raise self._fault
        return refused(fault, time.monotonic() - t0)

    def _retreat(self, retreat: list[Step], fault: str, reason: str, t0: float) -> ActionResult:
        """A remove that took nothing: the retreat (suction off, out of the shelf, home), then not ok."""
        logger.warning("remove %s: %s; retreating", fault, reason)
        for step in retreat:
            self._run(step)
        return ActionResult(ok=False, fault=f"{fault}: {reason}", duration_s=time.monotonic() - t0)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
             free_to_m: float | None = None) -> ActionResult:
        """Push distance_m metres at contact_shelf (3,) m along direction_shelf (3,), shelf frame.

        The simulated arm's plan (``ur_plan.plan_push``): in front of the
        shelf, through the opening (at move speed only as far as the way is
        known free, free_to_m as ``Arm.push``'s) to the touch, the stroke
        from where the touch found contact (the TCP force watched), back out
        and home. A touch stopping more than push_obstruction_m before the
        contact point met something in front of the face: nothing is pushed,
        the arm backs out and goes home, ``blocked``. A stroke stopped by the
        force limit (along the push) is a jam: the arm goes on with the steps
        after the stroke (backing out, home) and the result is ``blocked``. A
        push refused before anything moves is not ok with an
        ``unreachable: ...`` fault; the stroke planned from where the touch
        stopped and refused then is an ArmFault (the arm is halted).
        """
        t0 = time.monotonic()
        cfg = self.config
        try:
            plan = check_push(contact_shelf, direction_shelf, distance_m, cfg, self._check_targets,
                              free_to_m=free_to_m)
        except ArmFault as exc:
            return self._refused(exc, t0)
        for step in plan.reach:
            self._run(step)
        tcp = self.tcp_pose()
        contact_base = np.asarray(cfg.shelf2base) @ np.append(plan.waypoints.approach.at[:3, 3], 1.0)
        short_m = float((contact_base[:3] - tcp[:3]) @ plan.reach[-1].direction)
        if short_m > cfg.push_obstruction_m:
            reason = (f"the touch stopped {short_m * 1e3:.0f} mm before the contact point (more than "
                      f"push_obstruction_m = {cfg.push_obstruction_m * 1e3:.0f} mm; met at the touch speed, "
                      f"{cfg.touch_speed_mps} m/s)")
            logger.warning("push blocked: %s; backing out", reason)
            for step in plan.retreat:
                self._run(step)
            return ActionResult(ok=False, fault=f"blocked: {reason}", duration_s=time.monotonic() - t0)
        push = plan_push(contact_shelf, direction_shelf, distance_m, cfg, touch_base=tcp,
                         candidate=plan.candidate, free_to_m=free_to_m).push
        try:
            check_steps(push, self.config)
        except ArmFault as exc:
            self._raise(exc)  # the arm stands in the shelf at the touch: halted, the operator takes over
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

    def move_tcp(self, pose_base: np.ndarray, speed_mps: float, note: str) -> None:
        """A slow moveL of the TCP to the UR pose pose_base (6,) in base (m, axis-angle), for calibration.

        speed_mps: TCP speed, capped at the config's touch_speed_mps. Checked
        as every planned step is (the envelope, the path through joint space
        from the arm's joints, the controller's IK and safety limits) and
        refused with ArmFault (nothing sent); watched and interruptible as
        every move. note: names the move in logs and refusals.
        """
        pose = np.asarray(pose_base, dtype=float)
        if pose.shape != (6,) or speed_mps <= 0:
            raise ValueError(f"move_tcp({note}): expected a UR pose (6,) and a speed > 0 m/s, got shape "
                             f"{pose.shape} and {speed_mps} m/s")
        cfg = self.config
        self._checked_move(Step("moveL", pose, min(float(speed_mps), cfg.touch_speed_mps), cfg.move_accel_mps2,
                                note))

    def move_joints(self, q: np.ndarray, note: str) -> None:
        """A moveJ to joints q (6,) rad at the config's joint speed, checked as move_tcp is (ArmFault if refused)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (6,):
            raise ValueError(f"move_joints({note}): expected joints (6,) rad, got shape {q.shape}")
        cfg = self.config
        self._checked_move(Step("moveJ", q, cfg.joint_speed_rps, cfg.joint_accel_rps2, note))

    def _checked_move(self, step: Step) -> None:
        """Check one step as a plan's (envelope, path from the arm's joints, controller), then send it."""
        if self._fault is not None:
            raise self._fault
        check_steps([step], self.config)
        check_paths([step], self.status()["q"], self.config)
        self._check_targets(plan_targets([step]))
        self._run(step)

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
