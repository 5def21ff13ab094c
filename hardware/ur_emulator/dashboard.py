"""The emulator's dashboard server (port 29999): the queries ur_rtde and operators make.

Plain text, one command a line; the replies are PolyScope 5.11's (below 5.6,
``is in remote control`` is not understood, as on those versions). ``stop``
and ``pause`` halt the ``RobotModel``; ``unlock protective stop`` clears a
protective stop once ``PROTECTIVE_UNLOCK_DELAY_S`` have passed (scaled by
the emulator's time scale); ``power on`` (to IDLE), ``brake release`` (to
RUNNING) and ``power off`` change the robot mode; ``restart safety`` clears
a safety violation (the robot then powers off, as a real one does).
"""

from __future__ import annotations

import re
import socket
import time

from hardware.ur_emulator.robot import (
    PROTECTIVE_UNLOCK_DELAY_S,
    ROBOT_MODE_IDLE,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_RUNNING,
    RUNTIME_PAUSED,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_FAULT,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SAFETY_REDUCED,
    SAFETY_ROBOT_EMERGENCY_STOP,
    SAFETY_SAFEGUARD_STOP,
    SAFETY_SYSTEM_EMERGENCY_STOP,
    SAFETY_VIOLATION,
    RobotModel,
)


DASHBOARD_PORT = 29999
SERIAL_NUMBER = "20235500001"
_ROBOT_MODES = {ROBOT_MODE_POWER_OFF: "POWER_OFF", ROBOT_MODE_IDLE: "IDLE", ROBOT_MODE_RUNNING: "RUNNING"}
_SAFETY_NAMES = {SAFETY_NORMAL: "NORMAL", SAFETY_REDUCED: "REDUCED", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP",
                 SAFETY_SAFEGUARD_STOP: "SAFEGUARD_STOP", SAFETY_SYSTEM_EMERGENCY_STOP: "SYSTEM_EMERGENCY_STOP",
                 SAFETY_ROBOT_EMERGENCY_STOP: "ROBOT_EMERGENCY_STOP", SAFETY_VIOLATION: "VIOLATION",
                 SAFETY_FAULT: "FAULT"}

#: the commands that change something, recorded for the admin channel's ``commands`` (queries are not)
_RECORDED = {"stop", "pause", "play", "unlock protective stop", "close safety popup", "restart safety",
             "power on", "power off", "brake release"}


def _knows_remote_query(version_reply: str) -> bool:
    # PolyScope added the query in 5.6; the emulator keeps its own reading of the version, not the driver's.
    m = re.search(r"(\d+)\.(\d+)", version_reply)
    return m is not None and (int(m.group(1)), int(m.group(2))) >= (5, 6)


def serve_dashboard(conn: socket.socket, robot: RobotModel) -> None:
    """Serve one dashboard client on conn: a line in, a line out, until ``quit`` or disconnect."""
    conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
    reader = conn.makefile("rb")
    for raw in reader:
        line = raw.decode(errors="replace").strip()
        reply, close = dashboard_reply(robot, line)
        if line.lower() in _RECORDED:
            with robot.state.lock:
                robot.state.dashboard.append({"t": robot.now(), "command": line, "reply": reply})
        conn.sendall((reply + "\n").encode())
        if close:
            return


def dashboard_reply(robot: RobotModel, line: str) -> tuple[str, bool]:
    """The reply to one dashboard command line, and whether the server closes the connection."""
    st = robot.state
    cmd = line.lower()
    with st.lock:
        if cmd == "polyscopeversion":
            return st.polyscope_version, False
        if cmd == "get serial number":
            return SERIAL_NUMBER, False
        if cmd == "get robot model":
            return "UR5", False
        if cmd == "is in remote control" and _knows_remote_query(st.polyscope_version):
            return "true" if st.in_remote else "false", False
        if cmd == "robotmode":
            return "Robotmode: " + _ROBOT_MODES[st.robot_mode], False
        if cmd in ("safetystatus", "safetymode"):
            name = _SAFETY_NAMES[st.safety_mode]
            return ("Safetystatus: " if cmd == "safetystatus" else "Safetymode: ") + name, False
        if cmd == "programstate":
            playing = st.runtime_state == RUNTIME_PLAYING
            return ("PLAYING rtde_control" if playing else "STOPPED <unnamed>"), False
        if cmd == "running":
            return f"Program running: {str(st.runtime_state == RUNTIME_PLAYING).lower()}", False
        if cmd == "stop":
            if not st.in_remote:
                return "Failed to execute: stop", False
            robot.halt(RUNTIME_STOPPED)
            return "Stopped", False
        if cmd == "pause":
            robot.halt(RUNTIME_PAUSED)
            return "Pausing program", False
        if cmd == "play":
            return "Failed to execute: play", False
        if cmd == "unlock protective stop":
            waited_s = (time.monotonic() - st.protective_since) * st.time_scale
            if st.safety_mode == SAFETY_PROTECTIVE_STOP and waited_s >= PROTECTIVE_UNLOCK_DELAY_S:
                robot.set_normal()
                return "Protective stop releasing", False
            return ("Cannot unlock protective stop until 5s after occurrence. "
                    "Always inspect cause of protective stop before unlocking"), False
        if cmd == "close safety popup":
            return "closing safety popup", False
        if cmd == "restart safety":
            if st.safety_mode in (SAFETY_VIOLATION, SAFETY_FAULT):
                st.safety_mode, st.safety_bits = SAFETY_NORMAL, 1
                st.robot_mode = ROBOT_MODE_POWER_OFF
            return "Restarting safety", False
        if cmd == "power on":
            if st.safety_mode == SAFETY_NORMAL and st.robot_mode == ROBOT_MODE_POWER_OFF:
                st.robot_mode = ROBOT_MODE_IDLE
            return "Powering on", False
        if cmd == "brake release":
            if st.safety_mode == SAFETY_NORMAL and st.robot_mode == ROBOT_MODE_IDLE:
                st.robot_mode = ROBOT_MODE_RUNNING
            return "Brake releasing", False
        if cmd == "power off":
            robot.halt(RUNTIME_STOPPED)
            st.robot_mode = ROBOT_MODE_POWER_OFF
            return "Powering off", False
        if cmd == "get loaded program":
            return "No program loaded", False
        if cmd == "quit":
            return "Disconnected", True
    return f"could not understand: '{line}'", False
