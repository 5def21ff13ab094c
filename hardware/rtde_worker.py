"""Child process that owns the ur_rtde connections of one URArm, and executes its moves.

ur_rtde's constructors hold the GIL and its calls can block for minutes on a
dead link, so the arm driver runs them here, in a process it can kill. The
main thread serves requests ``(method, args)`` on the command pipe:
``move`` (one asynchronous moveL/moveJ, watched to its end, see ``_Mover``),
``stop``, ``close``, ``check_targets`` (the controller's IK and safety-limit
verdicts on a plan's poses and joints), ``io.NAME`` (RTDEIOInterface) and any other
``RTDEControlInterface`` method. A state thread sends a snapshot of the
receive interface every ``period_s`` on the state pipe.

While idle and during moves the main thread kicks the controller's RTDE
watchdog (``setWatchdog`` at connect), so the arm stops if this process
dies or hangs. SIGINT is ignored: Ctrl-C reaches the driver, which halts
the arm through its own dashboard connection and then ends this process.
If the driver dies (the command pipe closes), this process stops the arm
and the control script before it exits.

At connect it refuses a controller whose safety status stops the arm, or
whose robot mode is not RUNNING (powered off, idle), and reports the
speed slider. This module imports only the standard library, ur_rtde and
``hardware.ur_safety``: a spawned child starts fast.
"""

from __future__ import annotations

import signal
import threading
import time
import traceback
from multiprocessing.connection import Connection

from hardware import ur_safety

#: a move's asynchronous operation must show up in the progress register within this time, seconds
ASYNC_START_TIMEOUT_S = 2.0
#: below this TCP speed (m/s) the arm counts as standing still (the contact's step-back has ended)
STILL_MPS = 1e-3


def _snapshot(rcv, remote: bool | None) -> dict:
    # The getters read the latest RTDE package each: read the runtime state before the safety bits, so
    # a stop that lands between the two reads never shows as a halted program without its safety cause.
    runtime_state = rcv.getRuntimeState()
    bits = rcv.getSafetyStatusBits()
    robot_mode = rcv.getRobotMode()
    return {
        "monotonic": time.monotonic(),
        "timestamp": rcv.getTimestamp(),
        "connected": rcv.isConnected(),
        "pose": list(rcv.getActualTCPPose()),
        "tcp_speed": list(rcv.getActualTCPSpeed()),
        "q": list(rcv.getActualQ()),
        "force": list(rcv.getActualTCPForce()),
        "digital_in": rcv.getActualDigitalInputBits(),
        **_payload(rcv),
        "robot_mode": robot_mode,
        "safety_mode": rcv.getSafetyMode(),
        "safety_bits": bits,
        "runtime_state": runtime_state,
        # the slider times the trajectory limiter's scaling: the fraction of the commanded speed the arm makes
        "speed_fraction": rcv.getTargetSpeedFraction(),
        "speed_scaling": rcv.getSpeedScaling(),
        "remote": remote,
    }


def _payload(rcv) -> dict:
    # Older PolyScope 5 releases have no payload outputs (ur_rtde leaves them out of its recipe): None then.
    try:
        return {"payload_kg": rcv.getPayload(), "payload_cog": list(rcv.getPayloadCog())}
    except RuntimeError:
        return {"payload_kg": None, "payload_cog": None}


def _state_loop(rcv, host: str, state_conn: Connection, period_s: float, stop: threading.Event,
                remote_query: bool) -> None:
    import dashboard_client

    dash = dashboard_client.DashboardClient(host) if remote_query else None
    remote: bool | None = None
    tick = 0
    try:
        if dash is not None:
            dash.connect()
    except RuntimeError:
        dash = None
    while not stop.is_set():
        if dash is not None and tick % 10 == 0:
            try:
                remote = bool(dash.isInRemoteControl())
            except RuntimeError:
                remote = None
        tick += 1
        try:
            state_conn.send(_snapshot(rcv, remote))
        except (OSError, EOFError, BrokenPipeError):
            return
        except RuntimeError:
            pass
        time.sleep(period_s)


class ParentGone(Exception):
    """The driver's end of the command pipe closed: it died or dropped this process."""


class _Mover:
    """The child's side of motion: asynchronous moves watched at the RTDE rate, and the watchdog's kicks."""

    def __init__(self, ctrl, rcv, cmd_conn: Connection, settings: dict) -> None:
        self.ctrl, self.rcv, self.cmd_conn = ctrl, rcv, cmd_conn
        self.period_s = 1.0 / settings["effective_hz"]
        self.stop_decel = settings["stop_decel"]
        hz = settings["watchdog_hz"]
        # Four kicks per watchdog period: one late kick is no expiry.
        self.kick_period_s = 0.25 / hz if hz > 0 else None
        self._last_kick = 0.0
        self._last_kind = "moveL"

    def kick(self) -> None:
        """Kick the controller's watchdog if a kick is due."""
        if self.kick_period_s is not None and time.monotonic() - self._last_kick >= self.kick_period_s:
            self.ctrl.kickWatchdog()
            self._last_kick = time.monotonic()

    def idle_wait(self) -> bool:
        """Wait for the next request, kicking the watchdog meanwhile; True when one is there."""
        timeout = self.kick_period_s if self.kick_period_s is not None else 0.1
        if self.cmd_conn.poll(timeout):
            return True
        self.kick()
        return False

    def stop(self) -> None:
        """Decelerate the current (or last) move to a stop: stopJ after a moveJ, else stopL."""
        if self._last_kind == "moveJ":
            self.ctrl.stopJ(self.stop_decel)
        else:
            self.ctrl.stopL(self.stop_decel)

    def check_targets(self, poses: list[list], joints: list[list], ask_ik: bool) -> dict:
        """The controller's verdicts: ``poses`` [(has IK solution or None if not ask_ik, within safety limits)]
        for each UR pose (6,) in base, ``joints`` [within safety limits] for each (6,) rad."""
        verdicts = {"poses": [], "joints": []}
        for pose in poses:
            has_ik = bool(self.ctrl.getInverseKinematicsHasSolution(pose)) if ask_ik else None
            verdicts["poses"].append((has_ik, bool(self.ctrl.isPoseWithinSafetyLimits(pose))))
            self.kick()
        for q in joints:
            verdicts["joints"].append(bool(self.ctrl.isJointsWithinSafetyLimits(q)))
            self.kick()
        return verdicts

    def move(self, kind: str, target: list, speed: float, accel: float, contact_direction: list | None = None,
             force_direction: list | None = None, force_limit_n: float | None = None) -> dict:
        """One asynchronous moveL/moveJ, watched until it ends; its outcome as a dict.

        contact_direction: (3,) unit vector in base: contact detection along it
        (the move stops at a contact). force_direction, force_limit_n: the move
        is stopped (stopL) once the TCP force along that (3,) unit vector in base
        exceeds force_limit_n. Outcomes: ``done`` (target reached), ``contact``,
        ``force``, ``stopped`` (a ``stop`` request), ``refused`` (the controller
        refused it), ``not_started``. Also ``force_n``, the largest force seen
        along force_direction (N), and ``pose``, the TCP pose at the end.
        """
        ctrl = self.ctrl
        self._last_kind = kind
        previous_op = ctrl.getAsyncOperationProgressEx().operationId()
        if not getattr(ctrl, kind)(target, speed, accel, True):
            return {"outcome": "refused", "force_n": 0.0, "pose": list(self.rcv.getActualTCPPose())}
        if contact_direction is not None:
            # After the move has started: an asynchronous move may re-upload the control script,
            # which would end a contact detection started before it (ur_rtde's note on this call).
            ctrl.startContactDetection(list(contact_direction) + [0.0, 0.0, 0.0])
        outcome, peak = self._watch(previous_op, force_direction, force_limit_n)
        if contact_direction is not None:
            self._wait_still()
            contact = ctrl.stopContactDetection()
            if outcome == "done" and contact:
                outcome = "contact"
        return {"outcome": outcome, "force_n": peak, "pose": list(self.rcv.getActualTCPPose())}

    def _watch(self, previous_op: int, force_direction: list | None, force_limit_n: float | None) -> tuple[str, float]:
        """Poll the move at the RTDE rate until it ends; (outcome, peak force along force_direction)."""
        started, t0, peak = False, time.monotonic(), 0.0
        while True:
            if self.cmd_conn.poll():
                try:
                    method, _ = self.cmd_conn.recv()
                except (EOFError, OSError):
                    raise ParentGone from None
                if method == "stop":
                    self.stop()
                    return "stopped", peak
            status = self.ctrl.getAsyncOperationProgressEx()
            started = started or status.operationId() != previous_op
            if started and not status.isAsyncOperationRunning():
                return "done", peak
            if not started and time.monotonic() - t0 > ASYNC_START_TIMEOUT_S:
                return "not_started", peak
            if force_direction is not None:
                wrench = self.rcv.getActualTCPForce()
                # The magnitude along the push: the sign of UR's TCP force depends on its convention.
                along = abs(sum(f * d for f, d in zip(wrench[:3], force_direction)))
                peak = max(peak, along)
                if along > force_limit_n:
                    self.stop()
                    return "force", peak
            self.kick()
            time.sleep(self.period_s)

    def _wait_still(self, timeout_s: float = 1.0) -> None:
        # After a contact the script steps back to where contact began; stopContactDetection sent
        # during that step-back would be answered before it is processed.
        still, deadline = 0, time.monotonic() + timeout_s
        while still < 3 and time.monotonic() < deadline:
            speed = self.rcv.getActualTCPSpeed()
            still = still + 1 if sum(v * v for v in speed[:3]) ** 0.5 < STILL_MPS else 0
            self.kick()
            time.sleep(self.period_s)


def worker_main(host: str, settings: dict, cmd_conn: Connection, state_conn: Connection) -> None:
    """Connect to the controller at host, then serve the pipes until told to close.

    settings: ``frequency_hz`` (RTDE; None: the controller's default), ``period_s`` (state snapshots),
    ``use_io`` (create an RTDEIOInterface for ``io.NAME`` methods),
    ``watchdog_hz`` (0: no watchdog), ``stop_decel`` (stopL/stopJ, m/s^2 or rad/s^2).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import dashboard_client
    import rtde_control
    import rtde_io
    import rtde_receive

    try:
        dash = dashboard_client.DashboardClient(host)
        dash.connect()
        info = _startup_checks(dash, host, settings)
        dash.disconnect()
        if "refused" in info:
            cmd_conn.send(("error", info["refused"]))
            return
        # -1: ur_rtde asks for the controller's own frequency (e-Series 500 Hz, CB3 125 Hz)
        frequency = settings["frequency_hz"] or -1.0
        rcv = rtde_receive.RTDEReceiveInterface(host, frequency)
        ctrl = rtde_control.RTDEControlInterface(host, frequency)
        io = rtde_io.RTDEIOInterface(host) if settings["use_io"] else None
        if settings["watchdog_hz"] > 0 and not ctrl.setWatchdog(settings["watchdog_hz"]):
            cmd_conn.send(("error", ("controller", "the controller refused setWatchdog")))
            return
        info["speed_fraction"], info["speed_scaling"] = rcv.getTargetSpeedFraction(), rcv.getSpeedScaling()
    except Exception as exc:  # ur_rtde raises bare RuntimeError/logic_error translations
        cmd_conn.send(("error", ("lost_connection", f"{type(exc).__name__}: {exc}")))
        return
    settings = {**settings, "effective_hz": info["rtde_frequency_hz"]}
    stop = threading.Event()
    threading.Thread(target=_state_loop, args=(rcv, host, state_conn, settings["period_s"], stop,
                                               info["remote_checked"]), daemon=True).start()
    mover = _Mover(ctrl, rcv, cmd_conn, settings)
    cmd_conn.send(("ready", info))
    try:
        _serve(mover, io, cmd_conn)
        ctrl.stopScript()
    except ParentGone:
        # Nobody watches the arm any more: stop it and the control script, then go.
        mover.stop()
        ctrl.stopScript()
    stop.set()
    try:
        ctrl.disconnect()
        rcv.disconnect()
        if io is not None:
            io.disconnect()
    except RuntimeError:
        pass


def _startup_checks(dash, host: str, settings: dict) -> dict:
    """The dashboard's view at connect: info for the driver, with ``refused`` (code, reason) if it may not go on.

    ``is in remote control`` exists from PolyScope 5.6: below, the check is
    skipped with a ``warnings`` entry (the driver logs it) rather than failing.
    """
    reply = dash.polyscopeVersion()
    version = ur_safety.polyscope_version(reply)
    info = {"polyscope": reply, "warnings": [], "remote_checked": ur_safety.remote_query_supported(version),
            "ik_checked": ur_safety.ik_query_supported(version),
            "rtde_frequency_hz": settings["frequency_hz"] or ur_safety.default_rtde_frequency_hz(version)}
    if not info["ik_checked"]:
        info["warnings"].append(f"PolyScope {reply!r} has no getInverseKinematicsHasSolution (from 5.10 / 3.15): "
                                "poses are pre-checked with isPoseWithinSafetyLimits only")
    if info["remote_checked"]:
        info["remote"] = bool(dash.isInRemoteControl())
        if not info["remote"]:
            info["refused"] = ("not_remote", "controller is not in remote control")
            return info
    else:
        info["remote"] = None
        info["warnings"].append(f"PolyScope {reply!r} has no 'is in remote control' query (from 5.6): remote "
                                f"control is not checked; put the pendant in remote mode yourself")
    info["robot_mode"] = dash.robotmode()
    info["safety_status"] = dash.safetystatus()
    safety = info["safety_status"].split(":")[-1].strip()
    mode = info["robot_mode"].split(":")[-1].strip()
    if safety not in ur_safety.SAFETY_STATUS_RUNNABLE:
        info["refused"] = (ur_safety.SAFETY_STATUS_CODES.get(safety, "safety"), f"safety status {safety}")
    elif mode != "RUNNING":
        info["refused"] = ("not_running", f"robot mode {mode}, not RUNNING: {ur_safety.power_on_hint(host)}")
    elif safety == "REDUCED":
        info["warnings"].append("the safety system is in reduced mode: the arm runs with reduced limits")
    return info


def _serve(mover: _Mover, io, cmd_conn: Connection) -> None:
    """Answer requests until ``close``; ParentGone when the pipe closes."""
    while True:
        if not mover.idle_wait():
            continue
        try:
            method, args = cmd_conn.recv()
        except (EOFError, OSError):
            raise ParentGone from None
        if method == "close":
            return
        try:
            if method == "move":
                result = mover.move(**args[0])
            elif method == "stop":
                result = mover.stop()
            elif method == "check_targets":
                result = mover.check_targets(*args)
            else:
                target = io if method.startswith("io.") else mover.ctrl
                result = getattr(target, method.removeprefix("io."))(*args)
            cmd_conn.send(("ok", result))
        except ParentGone:
            raise
        except Exception as exc:
            cmd_conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=1)}"))
