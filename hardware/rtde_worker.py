"""Child process that owns the ur_rtde connections of one URArm.

ur_rtde's constructors hold the GIL and its calls can block for minutes on a
dead link, so the arm driver runs them here, in a process it can kill. The
main thread serves requests ``(method, args)`` on the command pipe, calling
``RTDEControlInterface`` (or, for ``dashboard:`` methods, nothing: those go to
the state thread). A state thread sends a snapshot of the receive interface
every ``period_s`` on the state pipe and executes ``halt`` requests (the
dashboard's ``stop``, which works while the control interface is blocked).

This module imports only the standard library and ur_rtde: a spawned child
starts fast.
"""

from __future__ import annotations

import threading
import time
import traceback
from multiprocessing.connection import Connection

PROTECTIVE_BIT, ESTOP_BIT = 2, 7


def _snapshot(rcv, remote: bool | None) -> dict:
    # The getters read the latest RTDE package each: read the runtime state before the safety bits, so
    # a stop that lands between the two reads never shows as a halted program without its safety cause.
    runtime_state = rcv.getRuntimeState()
    bits = rcv.getSafetyStatusBits()
    return {
        "monotonic": time.monotonic(),
        "timestamp": rcv.getTimestamp(),
        "connected": rcv.isConnected(),
        "pose": list(rcv.getActualTCPPose()),
        "q": list(rcv.getActualQ()),
        "force": list(rcv.getActualTCPForce()),
        "robot_mode": rcv.getRobotMode(),
        "safety_mode": rcv.getSafetyMode(),
        "protective_stop": bool(bits >> PROTECTIVE_BIT & 1),
        "emergency_stop": bool(bits >> ESTOP_BIT & 1),
        "runtime_state": runtime_state,
        "remote": remote,
    }


def _state_loop(rcv, host: str, state_conn: Connection, period_s: float, stop: threading.Event) -> None:
    import dashboard_client

    dash = dashboard_client.DashboardClient(host)
    remote: bool | None = None
    tick = 0
    try:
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
            while state_conn.poll():
                if state_conn.recv() == "halt" and dash is not None:
                    dash.stop()
        except (OSError, EOFError, BrokenPipeError):
            return
        except RuntimeError:
            pass
        time.sleep(period_s)


def worker_main(
    host: str, frequency_hz: float, cmd_conn: Connection, state_conn: Connection, period_s: float, use_io: bool
) -> None:
    """Connect to the controller at host, then serve the pipes until told to close.

    Methods named ``io.NAME`` go to an RTDEIOInterface (created when use_io).
    """
    import dashboard_client
    import rtde_control
    import rtde_io
    import rtde_receive

    try:
        dash = dashboard_client.DashboardClient(host)
        dash.connect()
        info = {"polyscope": dash.polyscopeVersion(), "remote": bool(dash.isInRemoteControl())}
        if not info["remote"]:
            cmd_conn.send(("error", ("not_remote", "controller is not in remote control")))
            return
        info["robot_mode"] = dash.robotmode()
        info["safety_status"] = dash.safetystatus()
        dash.disconnect()
        safety = info["safety_status"].split(":")[-1].strip()
        if safety != "NORMAL":
            other = "emergency_stop" if "EMERGENCY" in safety else "safety"
            code = {"PROTECTIVE_STOP": "protective_stop"}.get(safety, other)
            cmd_conn.send(("error", (code, f"safety status {safety}")))
            return
        rcv = rtde_receive.RTDEReceiveInterface(host, frequency_hz)
        ctrl = rtde_control.RTDEControlInterface(host, frequency_hz)
        io = rtde_io.RTDEIOInterface(host) if use_io else None
    except Exception as exc:  # ur_rtde raises bare RuntimeError/logic_error translations
        cmd_conn.send(("error", ("lost_connection", f"{type(exc).__name__}: {exc}")))
        return
    stop = threading.Event()
    threading.Thread(target=_state_loop, args=(rcv, host, state_conn, period_s, stop), daemon=True).start()
    cmd_conn.send(("ready", info))
    while True:
        try:
            method, args = cmd_conn.recv()
        except (EOFError, OSError):
            break
        if method == "close":
            break
        try:
            target = io if method.startswith("io.") else ctrl
            cmd_conn.send(("ok", getattr(target, method.removeprefix("io."))(*args)))
        except Exception as exc:
            cmd_conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=1)}"))
    stop.set()
    try:
        ctrl.disconnect()
        rcv.disconnect()
        if io is not None:
            io.disconnect()
    except RuntimeError:
        pass
