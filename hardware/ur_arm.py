"""A Universal Robots arm over RTDE (ur_rtde), behind a safety envelope and a fault watchdog.

Frames: ``shelf``, ``base`` and ``flange`` (see ``hardware.ur_config``);
poses sent to the robot are UR poses ``[x, y, z, rx, ry, rz]`` of the TCP in
``base`` (metres, axis-angle). The commands come from ``hardware.ur_plan``.

At connect the driver sets the tool (``setTcp``: ``tcp_pose_flange``) and the
payload (``setPayload``), reads both back and refuses the controller
(``tool_mismatch``) if they differ; the payload grows by the grasped
object's mass from the grasp to the release.

Every command is checked against ``config.envelope`` before it leaves the
process; a refusal is an ``ArmFault`` with code ``envelope``. ur_rtde runs
in a child process (``hardware.rtde_worker``) that sends every move
asynchronously and watches it to its end, kicking the controller's RTDE
watchdog meanwhile (the arm stops if the process dies). While a move runs
the driver watches the controller's state stream and raises ``ArmFault`` on
any stop of the safety system (each its own code, see ``hardware.ur_safety``;
reduced mode is a warning), a robot mode leaving RUNNING, a lost connection,
a stopped stream, a controller out of remote control or a TCP leaving the
workspace; Ctrl-C
and ``stop()`` from another thread interrupt it too. On every fault the
driver halts the arm: the child's stopL/stopJ and the dashboard's ``stop``
over the driver's own connection (``hardware.ur_dashboard``), confirmed
(program stopped, or the stream shows the arm still) or logged as
unconfirmed; then the child is ended and every further call raises the same
fault: nothing more is sent.

At connect the robot must be RUNNING (powered on, brakes released); the
speed slider is read (a warning under 100%), and command timeouts count
time at full speed: a move at a 10% slider may take ten times as long.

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

import contextlib
import logging
import multiprocessing as mp
import signal
import threading
import time

import numpy as np

from clutter_search.interfaces import ActionResult, ArmFault
from hardware.ur_config import URArmConfig
from hardware.ur_dashboard import DashboardHalt
from hardware.ur_safety import fault_from_state, is_reduced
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

#: below this TCP speed (m/s) the state stream shows the arm standing still
STILL_MPS = 1e-3
#: a slower slider still counts this fraction of a command's timeout: a slider at 0 stops the arm, so a
#: command waiting on it ends in ``timeout`` after command_timeout_s / MIN_SPEED_FRACTION seconds
MIN_SPEED_FRACTION = 0.05


@contextlib.contextmanager
def _sigint_ignored():
    """Hold Ctrl-C off in the main thread: a child spawned meanwhile inherits the ignored SIGINT."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _plain(value):
    return value.tolist() if isinstance(value, np.ndarray) else value


class URArm(ToolControl):
    """Arm protocol implementation for a UR controller at host (robot or emulator)."""

    def __init__(self, host: str, config: URArmConfig | None = None) -> None:
        from hardware.rtde_worker import worker_main

        self.host = host
        self.config = cfg = config or URArmConfig()
        self._fault: ArmFault | None = None
        self._state: dict | None = None
        self._last_stamp_change = time.monotonic()
        self._last_snapshot = time.monotonic()
        self._busy = threading.Event()
        self._stop_requested = threading.Event()
        #: how the last halt went: {"confirmed": bool, "detail": str, "child_alive": bool}
        self.halt_report: dict | None = None
        try:
            self._dash = DashboardHalt(host, timeout_s=cfg.halt_confirm_timeout_s)
        except OSError as exc:
            raise ArmFault(f"no dashboard connection to {host} for the halt path: {exc}",
                           code="lost_connection") from None
        ctx = mp.get_context("spawn")
        self._cmd, child_cmd = ctx.Pipe()
        self._states, child_states = ctx.Pipe(duplex=False)
        settings = {"frequency_hz": cfg.rtde_frequency_hz, "period_s": cfg.state_period_s,
                    "use_io": cfg.gripper_output is not None, "watchdog_hz": cfg.watchdog_min_frequency_hz,
                    "stop_decel": cfg.stop_decel}
        self._proc = ctx.Process(target=worker_main, args=(host, settings, child_cmd, child_states),
                                 daemon=True, name=f"ur_rtde-{host}")
        with _sigint_ignored():
            self._proc.start()
        child_cmd.close()
        child_states.close()
        deadline = time.monotonic() + cfg.connect_timeout_s
        while not self._cmd.poll(0.05):
            if not self._proc.is_alive() or time.monotonic() > deadline:
                self._kill()
                raise ArmFault(f"could not connect to the UR controller at {host} within "
                               f"{cfg.connect_timeout_s} s", code="lost_connection")
        try:
            status, payload = self._cmd.recv()
        except (EOFError, OSError):
            status, payload = "error", ("lost_connection", "the ur_rtde client process died while connecting")
        if status != "ready":
            self._kill()
            code, reason = payload
            raise ArmFault(f"UR controller at {host}: {reason}", code=code)
        self.info: dict = payload
        for warning in self.info.pop("warnings"):
            logger.warning("UR at %s: %s", host, warning)
        if self.info["speed_fraction"] < 1.0:
            logger.warning("UR at %s: the speed slider stands at %.0f%%: every move takes longer (its timeouts are "
                           "scaled by the slider)", host, 100 * self.info["speed_fraction"])
        self._reduced = False
        self._holding = False
        if cfg.gripper_output is not None and cfg.vacuum_digital_in is None:
            logger.warning("no vacuum switch configured (vacuum_digital_in is null): grasps are not checked, "
                           "every remove that reaches the face counts as removed")
        # The installation's TCP (or wherever a fault left the arm) may lie outside the box: the
        # workspace is watched once the tool is ours, and home() first backs out of the shelf.
        self._watch_workspace = False
        self._wait_state()
        self._check_state()
        self._set_tool()
        self._watch_workspace = True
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

    def _latch(self, fault: ArmFault) -> None:
        """Record the first fault and halt the arm; later faults change nothing."""
        if self._fault is None:
            self._fault = fault
            logger.error("arm fault (%s): %s", fault.code, fault.reason)
            self._halt()

    def _raise(self, fault: ArmFault) -> None:
        self._latch(fault)
        raise self._fault

    def _halt(self) -> None:
        """Stop the arm (the child's stopL/stopJ, the dashboard's stop), confirm it, then end the child."""
        with _sigint_ignored():
            try:
                self._cmd.send(("stop", []))
                # The child's stopL/stopJ decelerates along the path: let it go first (it answers once sent),
                # then the dashboard's stop makes sure.
                if self._proc.is_alive() and self._cmd.poll(min(0.5, self.config.halt_confirm_timeout_s)):
                    self._cmd.recv()
            except (OSError, EOFError):
                pass
            confirmed, detail = self._dash.halt(self.config.halt_confirm_timeout_s)
            if not confirmed and self._stream_shows_still():
                confirmed, detail = True, f"{detail}; the state stream shows the arm standing still"
            self.halt_report = {"confirmed": confirmed, "detail": detail, "child_alive": self._proc.is_alive()}
            if confirmed:
                logger.info("halt confirmed (%s); ending the ur_rtde client (alive: %s)", detail,
                            self.halt_report["child_alive"])
            else:
                logger.error("halt NOT confirmed: %s. Check the robot: it may still be moving.", detail)
            self._kill()

    def _stream_shows_still(self) -> bool:
        deadline = time.monotonic() + 4 * self.config.state_period_s + 0.1
        while time.monotonic() < deadline:
            time.sleep(self.config.state_period_s)
            self._drain_states()
        fresh = time.monotonic() - self._last_stamp_change < self.config.stream_timeout_s
        return fresh and float(np.linalg.norm(self._state["tcp_speed"][:3])) < STILL_MPS

    def _check_state(self) -> None:
        now = time.monotonic()
        self._drain_states()
        if not self._proc.is_alive():
            self._raise(ArmFault("the ur_rtde client process died", code="lost_connection"))
        if now - self._last_snapshot > 2 * self.config.stream_timeout_s + 0.2:
            self._raise(ArmFault("the ur_rtde client stopped reporting state", code="lost_connection"))
        if now - self._last_stamp_change > self.config.stream_timeout_s:
            self._raise(ArmFault(f"RTDE stream stopped: no new controller data for "
                                 f"{now - self._last_stamp_change:.2f} s", code="stream_stopped"))
        if is_reduced(self._state["safety_bits"]) != self._reduced:
            self._reduced = not self._reduced
            if self._reduced:
                logger.warning("the safety system entered reduced mode: the arm runs with reduced limits")
        fault = fault_from_state(self._state, self.config.envelope, check_workspace=self._watch_workspace)
        if fault is not None:
            self._raise(fault)

    def _speed_fraction(self) -> float:
        """The fraction of commanded speed the arm makes now: the speed slider times the speed scaling."""
        return float(self._state["speed_fraction"]) * float(self._state["speed_scaling"])

    def _settle_then_raise(self, fault: ArmFault) -> None:
        # ur_rtde gives up with False or an exception; the state stream says why, a moment later.
        settle = time.monotonic() + self.config.stream_timeout_s + 0.1
        while time.monotonic() < settle:
            self._check_state()
            time.sleep(self.config.state_period_s)
        self._raise(fault)

    def _call(self, method: str, *args):
        """Run one request in the child, watching the state until it answers; a stop() request is passed on."""
        if self._fault is not None:
            raise self._fault
        self._check_state()
        self._busy.set()
        try:
            self._cmd.send((method, [_plain(a) for a in args]))
            # The timeout counts time at full speed: each wait counts times the slider and the speed scaling
            # of the moment, so a 10% slider gives a move ten times as long (down to MIN_SPEED_FRACTION).
            budget_s, last = self.config.command_timeout_s, time.monotonic()
            stop_sent = False
            while not self._cmd.poll(0.01):
                if self._stop_requested.is_set() and not stop_sent:
                    self._cmd.send(("stop", []))
                    stop_sent = True
                self._check_state()
                now = time.monotonic()
                budget_s -= (now - last) * max(self._speed_fraction(), MIN_SPEED_FRACTION)
                last = now
                if budget_s < 0:
                    self._raise(ArmFault(f"{method} did not finish within {self.config.command_timeout_s} s at "
                                         f"full speed", code="timeout"))
            try:
                status, result = self._cmd.recv()
            except (EOFError, OSError):
                status, result = "error", "the ur_rtde client process died"
        finally:
            self._busy.clear()
        if status != "ok":
            self._settle_then_raise(ArmFault(f"{method} failed: {result}", code="controller"))
        if result is False:
            self._settle_then_raise(ArmFault(f"controller refused or aborted {method}", code="controller"))
        time.sleep(2 * self.config.state_period_s)
        self._check_state()
        return result

    def _move(self, kind: str, target: np.ndarray, speed: float, accel: float, *,
              contact_direction: np.ndarray | None = None, force_direction: np.ndarray | None = None) -> dict:
        """One asynchronous moveL/moveJ in the child (see ``rtde_worker._Mover.move``); its outcome dict."""
        self._stop_requested.clear()
        request = {"kind": kind, "target": _plain(np.asarray(target, dtype=float)), "speed": speed, "accel": accel,
                   "contact_direction": None if contact_direction is None else _plain(contact_direction),
                   "force_direction": None if force_direction is None else _plain(force_direction),
                   "force_limit_n": self.config.envelope.max_push_force_n}
        result = self._call("move", request)
        if result["outcome"] == "stopped":
            self._raise(ArmFault(f"{kind} stopped on request", code="stopped"))
        if result["outcome"] in ("refused", "not_started"):
            self._settle_then_raise(ArmFault(f"controller {result['outcome'].replace('_', ' ')} {kind}",
                                             code="controller"))
        return result

    @contextlib.contextmanager
    def _halt_on_interrupt(self):
        """Ctrl-C (KeyboardInterrupt) while commanding halts the arm, then goes on up."""
        try:
            yield
        except KeyboardInterrupt:
            self._latch(ArmFault("interrupted by the operator (Ctrl-C)", code="interrupted"))
            raise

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

    def tcp_pose(self) -> np.ndarray:
        """Current TCP pose (6,) in base from the state stream."""
        if self._fault is not None:
            raise self._fault
        self._check_state()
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

    def stop(self) -> None:
        """Stop any motion now; a move under way (in another thread) ends with ArmFault ``stopped``.

        A faulted or closed arm does nothing.
        """
        if self._fault is not None or not self._proc.is_alive():
            return
        if self._busy.is_set():
            self._stop_requested.set()
            deadline = time.monotonic() + self.config.halt_confirm_timeout_s + 1.0
            while self._busy.is_set() and time.monotonic() < deadline:
                time.sleep(0.01)
            return
        self._call("stop")

    def close(self) -> None:
        """Disconnect and end the ur_rtde client process (it stops the control script first)."""
        if self._fault is None and self._proc.is_alive():
            try:
                self._cmd.send(("close", []))
                self._proc.join(timeout=3.0)
            except (OSError, BrokenPipeError):
                pass
        self._kill()
        self._dash.close()

    def __enter__(self) -> URArm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
