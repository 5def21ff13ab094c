"""A Universal Robots arm over RTDE (ur_rtde), behind a safety envelope and a fault watchdog.

Frames: ``shelf`` and ``base`` (see ``hardware.ur_config``); poses sent to
the robot are UR poses ``[x, y, z, rx, ry, rz]`` of the TCP in ``base``
(metres, axis-angle). The commands come from ``hardware.ur_plan``.

Every command is checked against ``config.envelope`` before it leaves the
process; a refusal is an ``ArmFault`` with code ``envelope``. ur_rtde runs
in a child process (``hardware.rtde_worker``); while a command runs, the
driver watches the controller's state stream and raises ``ArmFault`` on a
protective stop, an emergency stop, a lost connection, a stopped stream, a
controller out of remote control, a push force above the limit or a TCP
leaving the workspace. After any fault the child is killed and every
further call raises the same fault: nothing more is sent.

Removes and pushes reach the object with ``moveUntilContact`` at
``touch_speed_mps``. A remove whose touch stops well before the expected
face has met another object: that is no fault (nothing is grasped, the arm
backs out and goes home, the result is ``ok=False`` with a ``blocked`` fault
string), so the loop can go on.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import time

import numpy as np

from clutter_search.interfaces import ActionResult, ArmFault
from hardware.ur_config import SafetyEnvelope, URArmConfig
from hardware.ur_plan import Step, check_push, check_remove, check_steps, plan_push, plan_remove

logger = logging.getLogger(__name__)

RUNTIME_PLAYING = 2


def fault_from_state(state: dict, envelope: SafetyEnvelope, *, check_force: bool) -> ArmFault | None:
    """The fault a controller state snapshot shows, if any (pure; see hardware.rtde_worker)."""
    if not state["connected"]:
        return ArmFault("lost connection to the controller (RTDE disconnected)", code="lost_connection")
    if state["emergency_stop"]:
        return ArmFault("emergency stop", code="emergency_stop")
    if state["protective_stop"]:
        return ArmFault("protective stop", code="protective_stop")
    if state["remote"] is False:
        return ArmFault("controller is not in remote control", code="not_remote")
    if state["runtime_state"] != RUNTIME_PLAYING:
        return ArmFault(f"control program is not running (runtime state {state['runtime_state']})",
                        code="program_stopped")
    force = float(np.linalg.norm(state["force"][:3]))
    if check_force and force > envelope.max_push_force_n:
        return ArmFault(f"push force {force:.1f} N exceeds {envelope.max_push_force_n} N", code="force_limit")
    p = np.asarray(state["pose"][:3])
    # A little slack: the TCP overshoots a limit-touching target by servo noise.
    lo, hi = np.asarray(envelope.workspace_min_base) - 0.01, np.asarray(envelope.workspace_max_base) + 0.01
    if np.any(p < lo) or np.any(p > hi):
        return ArmFault(f"TCP left the workspace at {np.round(p, 3).tolist()} m", code="envelope")
    return None


class URArm:
    """Arm protocol implementation for a UR controller at host (robot or emulator)."""

    def __init__(self, host: str, config: URArmConfig | None = None) -> None:
        from hardware.rtde_worker import worker_main

        self.host = host
        self.config = config or URArmConfig()
        self._fault: ArmFault | None = None
        self._state: dict | None = None
        self._last_stamp_change = time.monotonic()
        self._last_snapshot = time.monotonic()
        ctx = mp.get_context("spawn")
        self._cmd, child_cmd = ctx.Pipe()
        self._states, child_states = ctx.Pipe()
        self._proc = ctx.Process(
            target=worker_main,
            args=(host, self.config.rtde_frequency_hz, child_cmd, child_states, self.config.state_period_s,
                  self.config.gripper_digital_out is not None),
            daemon=True,
            name=f"ur_rtde-{host}",
        )
        self._proc.start()
        child_cmd.close()
        child_states.close()
        deadline = time.monotonic() + self.config.connect_timeout_s
        while not self._cmd.poll(0.05):
            if not self._proc.is_alive() or time.monotonic() > deadline:
                self._kill()
                raise ArmFault(f"could not connect to the UR controller at {host} within "
                               f"{self.config.connect_timeout_s} s", code="lost_connection")
        status, payload = self._cmd.recv()
        if status != "ready":
            self._kill()
            code, reason = payload
            raise ArmFault(f"UR controller at {host}: {reason}", code=code)
        self.info: dict = payload
        self._wait_state()
        self._check_state(check_force=False)
        logger.info("connected to UR at %s: %s", host, self.info)

    # ----------------------------------------------------------- state & faults

    def _kill(self) -> None:
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join(timeout=2.0)

    def _drain_states(self) -> None:
        try:
            while self._states.poll():
                state = self._states.recv()
                if self._state is None or state["timestamp"] != self._state["timestamp"]:
                    self._last_stamp_change = time.monotonic()
                self._state = state
                self._last_snapshot = time.monotonic()
        except (EOFError, OSError):
            pass

    def _wait_state(self) -> None:
        deadline = time.monotonic() + 2.0
        while self._state is None:
            self._drain_states()
            if time.monotonic() > deadline:
                self._raise(ArmFault("no state from the controller", code="lost_connection"))
            time.sleep(0.01)

    def _raise(self, fault: ArmFault) -> None:
        """Record the fault, halt the robot if the link still works, kill the client, raise."""
        if self._fault is None:
            self._fault = fault
            logger.error("arm fault (%s): %s", fault.code, fault.reason)
            if fault.code in ("force_limit", "envelope", "no_contact", "timeout"):
                try:
                    self._states.send("halt")
                    time.sleep(0.1)
                except (OSError, BrokenPipeError):
                    pass
            self._kill()
        raise self._fault

    def _check_state(self, *, check_force: bool) -> None:
        now = time.monotonic()
        self._drain_states()
        if not self._proc.is_alive():
            self._raise(ArmFault("the ur_rtde client process died", code="lost_connection"))
        if now - self._last_snapshot > 2 * self.config.stream_timeout_s + 0.2:
            self._raise(ArmFault("the ur_rtde client stopped reporting state", code="lost_connection"))
        if now - self._last_stamp_change > self.config.stream_timeout_s:
            self._raise(ArmFault(f"RTDE stream stopped: no new controller data for "
                                 f"{now - self._last_stamp_change:.2f} s", code="stream_stopped"))
        fault = fault_from_state(self._state, self.config.envelope, check_force=check_force)
        if fault is not None:
            self._raise(fault)

    def _call(self, method: str, *args, check_force: bool = False, touch_from: np.ndarray | None = None):
        """Run one ur_rtde control call in the child, watching the state until it answers."""
        if self._fault is not None:
            raise self._fault
        self._check_state(check_force=False)
        self._cmd.send((method, [a.tolist() if isinstance(a, np.ndarray) else a for a in args]))
        deadline = time.monotonic() + self.config.command_timeout_s
        while not self._cmd.poll(0.01):
            self._check_state(check_force=check_force)
            if touch_from is not None:
                travel = float(np.linalg.norm(np.asarray(self._state["pose"][:3]) - touch_from))
                if travel > self.config.envelope.max_touch_travel_m:
                    self._raise(ArmFault(f"no contact within {self.config.envelope.max_touch_travel_m} m",
                                         code="no_contact"))
            if time.monotonic() > deadline:
                self._raise(ArmFault(f"{method} did not finish within {self.config.command_timeout_s} s",
                                     code="timeout"))
        try:
            status, result = self._cmd.recv()
        except (EOFError, OSError):
            status, result = "error", "the ur_rtde client process died"
        if status != "ok" or result is False:
            # ur_rtde gives up with False or an exception; the state stream says why.
            settle = time.monotonic() + self.config.stream_timeout_s + 0.1
            while time.monotonic() < settle:
                self._check_state(check_force=False)
                time.sleep(self.config.state_period_s)
        else:
            time.sleep(2 * self.config.state_period_s)
            self._check_state(check_force=False)
        if status != "ok":
            self._raise(ArmFault(f"{method} failed: {result}", code="controller"))
        if result is False:
            self._raise(ArmFault(f"controller refused or aborted {method}", code="controller"))
        return result

    def _run(self, step: Step) -> None:
        logger.debug("%s %s: %s", step.kind, step.note, np.round(step.target, 4).tolist())
        if step.kind == "moveL":
            self._call("moveL", step.target, step.speed, step.accel, check_force=step.check_force)
        elif step.kind == "moveJ":
            self._call("moveJ", step.target, step.speed, step.accel)
        elif step.kind == "moveUntilContact":
            direction = np.concatenate([step.direction, np.zeros(3)])
            start = np.asarray(self._state["pose"][:3])
            self._call("moveUntilContact", step.target, direction, step.accel, touch_from=start)
        elif step.kind == "gripper":
            self._call("io.setStandardDigitalOut", self.config.gripper_digital_out, bool(step.target[0]))
            time.sleep(self.config.gripper_settle_s)
        else:
            raise ValueError(f"unknown step kind {step.kind!r}")

    # -------------------------------------------------------------------- Arm

    def tcp_pose(self) -> np.ndarray:
        """Current TCP pose (6,) in base from the state stream."""
        if self._fault is not None:
            raise self._fault
        self._check_state(check_force=False)
        return np.asarray(self._state["pose"])

    def status(self) -> dict:
        """Controller info and the latest state snapshot."""
        self._drain_states()
        return {**self.info, **(self._state or {})}

    def remove(self, point_shelf: np.ndarray, name: str) -> ActionResult:
        """Guarded remove of the object whose face is at point_shelf (3,) m, shelf frame.

        name: the database name of the object there, or ``interfaces.UNKNOWN_OBJECT``;
        the arm moves the same for every object.

        A touch that stops more than remove_obstruction_m before the expected
        grasp pose met something in front of the object: the arm retreats
        and goes home without grasping, and the result is not ok with a
        ``blocked: ...`` fault (as SimArm's). Real faults raise ArmFault.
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
            logger.warning("remove blocked: %s; retreating", reason)
            for step in plan.retreat:
                self._run(step)
            return ActionResult(ok=False, fault=f"blocked: {reason}", duration_s=time.monotonic() - t0)
        for step in plan_remove(point_shelf, cfg, touch_depth_m=depth_m).take:
            self._run(step)
        return ActionResult(ok=True, removed_count=1, duration_s=time.monotonic() - t0)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float) -> ActionResult:
        """Push distance_m metres at contact_shelf (3,) m along direction_shelf (3,), shelf frame.

        The simulated arm's plan (``ur_plan.plan_push``): in front of the
        shelf, through the opening to the touch, the stroke from where the
        touch found contact (the TCP force watched), back out and home.
        """
        t0 = time.monotonic()
        plan = check_push(contact_shelf, direction_shelf, distance_m, self.config)
        for step in plan.reach:
            self._run(step)
        push = plan_push(contact_shelf, direction_shelf, distance_m, self.config, touch_base=self.tcp_pose()).push
        check_steps(push, self.config.envelope)
        for step in push:
            self._run(step)
        return ActionResult(ok=True, duration_s=time.monotonic() - t0)

    def home(self) -> None:
        q = np.asarray(self.config.home_q)
        self.config.envelope.check_joint(q, self.config.joint_speed_rps, self.config.joint_accel_rps2, "home")
        self._call("moveJ", q, self.config.joint_speed_rps, self.config.joint_accel_rps2)

    def stop(self) -> None:
        """Stop any motion now (stopL); a faulted or closed arm does nothing."""
        if self._fault is None and self._proc.is_alive():
            self._call("stopL", self.config.envelope.max_tcp_accel_mps2)

    def close(self) -> None:
        """Disconnect and end the ur_rtde client process."""
        if self._fault is None and self._proc.is_alive():
            try:
                self._cmd.send(("close", []))
                self._proc.join(timeout=3.0)
            except (OSError, BrokenPipeError):
                pass
        self._kill()

    def __enter__(self) -> URArm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

