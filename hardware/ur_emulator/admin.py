"""The emulator's admin channel: JSON lines to read the recorded commands and state, and to inject faults.

Requests (one JSON object a line, port 30099 by default): ``{"op":
"commands"}``, ``{"op": "state"}``, ``{"op": "fault", "fault": NAME}`` (one
of ``robot.FAULTS``), ``{"op": "clear_faults"}``, ``{"op": "release_estop"}`` (the operator turns
the emergency-stop button back: safety normal, the robot still powered
off), ``{"op": "reset"}``,
``{"op": "set", "contact_distance_m": .., "push_force_n": .., "time_scale":
.., "q": [..]}`` (also ``push_lateral_n``, ``jam_stiffness_n_per_m``,
``ft_bias`` [6 values] and ``freeze_tool``: the controller takes setTcp and
setPayload without applying them; ``speed_fraction``: the speed slider, every motion
runs at that fraction; ``polyscope_version``: the dashboard's version reply; ``reset`` puts
these back; ``tcp_offset`` [6 values]: the TCP the installation has before any setTcp;
``robot_mode``: 3 power off, 5 idle, 7 running, until ``clear_faults``; the vacuum switch:
``vacuum_input`` (its bit of actual_digital_input_bits), ``vacuum_delay_s``, ``vacuum_fails``
(no vacuum ever: a failed grasp), put back by ``reset``; ``safety_box_base`` [[x, y, z], [x, y, z]] m in
base or null: the controller's safety limits, the box a pose must lie in for isPoseWithinSafetyLimits,
null (the default, and after ``reset``) allowing every reachable pose; ``obstacle_box_base`` [[x, y, z], [x, y,
z]] m in base or null: an object nobody told the arm about, which a linear move under contact detection stops
at (a contact) and any other move runs into (a collision: protective stop), null after ``reset``). Each
reply is a JSON object with ``ok``. ``AdminClient`` is the client side
(tests, demos).
"""

from __future__ import annotations

import json
import socket
from typing import TYPE_CHECKING

import numpy as np

from clutter_search.kinematics import fk_pose

if TYPE_CHECKING:
    from hardware.ur_emulator.server import FakeURController

ADMIN_PORT = 30099


def serve_admin(conn: socket.socket, controller: FakeURController) -> None:
    """Serve one admin client on conn: a JSON request a line, a JSON reply a line."""
    reader = conn.makefile("rb")
    for raw in reader:
        try:
            request = json.loads(raw)
            reply = {"ok": True, **admin_reply(controller, request)}
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": str(exc)}
        conn.sendall((json.dumps(reply) + "\n").encode())


def admin_reply(controller: FakeURController, request: dict) -> dict:
    """Carry out one admin request; the reply's fields (``ok`` is added by the caller)."""
    st = controller.robot.state
    op = request["op"]
    if op == "fault":
        controller.inject(request["fault"])
        return {}
    if op == "reset":
        controller.reset()
        return {}
    if op == "clear_faults":
        controller.clear_faults()
        return {}
    if op == "release_estop":
        controller.robot.release_estop()
        return {}
    if op == "set":
        with st.lock:
            if "contact_distance_m" in request:
                st.contact_distance_m = request["contact_distance_m"]
            if "time_scale" in request:
                st.time_scale = float(request["time_scale"])
            for name in ("push_force_n", "push_lateral_n", "jam_stiffness_n_per_m"):
                if name in request:
                    setattr(st, name, float(request[name]))
            if "ft_bias" in request:
                st.ft_bias = np.array(request["ft_bias"], dtype=float).reshape(6)
            if "freeze_tool" in request:
                st.freeze_tool = bool(request["freeze_tool"])
            if "tcp_offset" in request:  # the installation's TCP: a started program has it before any setTcp
                st.installation_tcp = np.array(request["tcp_offset"], dtype=float).reshape(6)
                controller.robot.set_tcp(st.installation_tcp)
            for name, kind in (("vacuum_fails", bool), ("vacuum_delay_s", float), ("vacuum_input", int)):
                if name in request:
                    setattr(st, name, kind(request[name]))
            for name in ("safety_box_base", "obstacle_box_base"):
                if name in request:
                    box = request[name]
                    setattr(st, name, None if box is None else tuple(
                        tuple(corner) for corner in np.asarray(box, dtype=float).reshape(2, 3).tolist()))
            if "speed_fraction" in request:
                st.speed_fraction = float(request["speed_fraction"])
            if "robot_mode" in request:
                st.robot_mode = int(request["robot_mode"])
            if "polyscope_version" in request:
                st.polyscope_version = str(request["polyscope_version"])
            if "q" in request:
                st.q = np.array(request["q"], dtype=float)
                st.pose = fk_pose(st.q, st.tcp2flange)
        return {}
    if op == "commands":
        with st.lock:
            return {"commands": list(st.commands), "scripts": list(st.scripts), "dashboard": list(st.dashboard)}
    if op == "state":
        with st.lock:
            return {
                "q": st.q.tolist(), "pose": st.pose.tolist(), "flange_pose": fk_pose(st.q).tolist(),
                "tcp_offset": st.tcp_offset.tolist(), "payload_kg": st.payload_kg,
                "payload_cog": st.payload_cog.tolist(), "watchdog_hz": st.watchdog_hz,
                "robot_mode": st.robot_mode,
                "safety_mode": st.safety_mode, "runtime_state": st.runtime_state,
                "in_remote": st.in_remote, "stream_stopped": st.stream_stopped,
                "moving": st.motion is not None, "ports_open": controller.ports_open,
                "digital_out": st.digital_out, "digital_in": st.digital_in, "speed_fraction": st.speed_fraction,
                "rtde_output_hz": st.rtde_output_hz, "safety_box_base": st.safety_box_base,
                "obstacle_box_base": st.obstacle_box_base,
            }
    raise ValueError(f"unknown op {op!r}")


class AdminClient:
    """Talks to a running emulator's admin channel (tests, demos)."""

    def __init__(self, host: str = "127.0.0.1", port: int = ADMIN_PORT, timeout_s: float = 5.0) -> None:
        self._sock = socket.create_connection((host, port), timeout=timeout_s)
        self._reader = self._sock.makefile("rb")

    def request(self, op: str, **kwargs) -> dict:
        self._sock.sendall((json.dumps({"op": op, **kwargs}) + "\n").encode())
        reply = json.loads(self._reader.readline())
        if not reply.pop("ok"):
            raise RuntimeError(f"emulator refused {op}: {reply.get('error')}")
        return reply

    def commands(self) -> list[dict]:
        return self.request("commands")["commands"]

    def close(self) -> None:
        self._sock.close()
