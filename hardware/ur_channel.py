"""The fault-watching command channel to a UR controller: the ur_rtde child process, its requests and the halt.

``CommandChannel`` is the part of ``hardware.ur_arm.URArm`` that talks to the
controller; ``URArm`` adds the tool (``hardware.ur_tool``) and the actions.
ur_rtde runs in a child process (``hardware.rtde_worker``, started with
Ctrl-C ignored) that sends every move asynchronously and watches it to its
end, kicking the controller's RTDE watchdog meanwhile (the arm stops if the
process dies). ``_call`` sends one request and, until it is answered,
watches the controller's state stream: any stop of the safety system (each
its own code, see ``hardware.ur_safety``; reduced mode is a warning), a
robot mode leaving RUNNING, a lost connection, a stopped stream, a
controller out of remote control or a TCP leaving the workspace is an
``ArmFault``; so is a command outlasting its timeout (counted at full speed:
a 10% slider allows ten times as long). Ctrl-C and ``stop()`` from another
thread interrupt a move too.

On every fault the channel halts the arm: the child's stopL/stopJ and the
dashboard's ``stop`` over its own connection (``hardware.ur_dashboard``),
confirmed (program stopped, or the stream shows the arm still) or logged as
unconfirmed; then the child is ended and every further call raises the same
fault: nothing more is sent.

At connect the robot must be RUNNING (powered on, brakes released); the
speed slider is read (a warning under 100%).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import signal
import threading
import time

import numpy as np

from clutter_search.interfaces import ArmFault
from hardware.ur_config import URArmConfig
from hardware.ur_dashboard import DashboardHalt
from hardware.ur_safety import fault_from_state, is_reduced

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


class CommandChannel:
    """The ur_rtde child for the controller at host (robot or emulator), its watched requests and the halt.

    Every fault is latched (``_latch``): the arm is halted and every later request raises it.
    """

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
        # The installation's TCP (or wherever a fault left the arm) may lie outside the box: the
        # workspace is watched once the caller has set its tool (URArm), and home() first backs out of the shelf.
        self._watch_workspace = False
        self._wait_state()
        self._check_state()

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

    # ------------------------------------------------------------ public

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

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
