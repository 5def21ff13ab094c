"""The emulator's RTDE protocol 2 server (port 30004): recipes, start/pause, and data packages.

It answers the protocol version, the controller version (the dashboard's, 5.11 unless set), output and
input recipe setup (``NOT_FOUND`` for unknown names), start and pause, and
streams data packages at the requested frequency, in network byte order with
the types UR documents for each variable. Values come from and go to the
``RobotModel``'s state.
"""

from __future__ import annotations

import logging
import re
import socket
import struct
import threading
import time

import numpy as np

from hardware.ur_emulator.robot import RUNTIME_PLAYING, RobotModel

logger = logging.getLogger(__name__)

RTDE_PORT = 30004
CONTROLLER_VERSION = (5, 11, 1, 108318)

# RTDE package types
V_REQUEST_PROTOCOL, V_URCONTROL, TEXT, DATA = 86, 118, 77, 85
SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE = 79, 73, 83, 80

_STRUCT = {
    "DOUBLE": "d", "VECTOR3D": "3d", "VECTOR6D": "6d", "INT32": "i", "UINT32": "I",
    "UINT64": "Q", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I", "UINT8": "B", "BOOL": "?",
}

_OUTPUT_TYPES = {
    "timestamp": "DOUBLE", "target_q": "VECTOR6D", "target_qd": "VECTOR6D", "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D", "target_moment": "VECTOR6D", "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D", "actual_qdd": "VECTOR6D", "actual_current": "VECTOR6D",
    "actual_moment": "VECTOR6D", "joint_control_output": "VECTOR6D", "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D", "actual_TCP_force": "VECTOR6D", "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D", "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D", "actual_execution_time": "DOUBLE", "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32", "safety_mode": "INT32", "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D", "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE", "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE", "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D", "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32", "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32", "safety_status_bits": "UINT32", "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE", "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE", "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE", "tool_mode": "UINT32", "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE", "tool_analog_input1": "DOUBLE", "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE", "tool_temperature": "DOUBLE", "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "ft_raw_wrench": "VECTOR6D", "payload": "DOUBLE", "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D", "script_control_line": "UINT32",
}

_INPUT_TYPES = {
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def variable_type(name: str, output: bool) -> str:
    """RTDE type name of a recipe variable, or ``NOT_FOUND``."""
    m = _REGISTER.match(name)
    if m:
        limit = 64 if m.group(2) == "bit" else 48
        if int(m.group(3)) >= limit or (not output and m.group(1) == "output"):
            return "NOT_FOUND"
        return {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}[m.group(2)]
    table = _OUTPUT_TYPES if output else _INPUT_TYPES
    return table.get(name, "NOT_FOUND")


def _controller_version(robot: RobotModel) -> tuple[int, int, int, int]:
    """(major, minor, bugfix, build) of the dashboard's version reply: one controller, one version."""
    numbers = [int(n) for n in re.findall(r"\d+", robot.state.polyscope_version)[:4]]
    return tuple(numbers + [0] * (4 - len(numbers))) if numbers else CONTROLLER_VERSION


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return buf


def _package(kind: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind) + payload


def serve_rtde(conn: socket.socket, robot: RobotModel, stop: threading.Event) -> None:
    """Serve one RTDE client on conn until it disconnects; data packages stream until stop is set."""
    send_lock = threading.Lock()
    outputs: list[tuple[list[str], str, float]] = []  # (names, struct format, frequency)
    inputs: dict[int, tuple[list[str], str]] = {}
    streaming = threading.Event()

    def send(data: bytes) -> None:
        with send_lock:
            conn.sendall(data)

    def stream() -> None:
        period = 1.0 / max(1.0, min(outputs[-1][2], 500.0))
        next_t = time.monotonic()
        while streaming.is_set() and not stop.is_set():
            if not robot.state.stream_stopped:
                names, fmt, _ = outputs[-1]
                try:
                    send(_package(DATA, struct.pack(fmt, 1, *_values(robot, names))))
                except OSError:
                    return
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))

    while True:
        size, kind = struct.unpack(">HB", _recv_exact(conn, 3))
        payload = _recv_exact(conn, size - 3)
        if kind == V_REQUEST_PROTOCOL:
            (version,) = struct.unpack(">H", payload[:2])
            send(_package(kind, struct.pack(">B", 1 if version in (1, 2) else 0)))
        elif kind == V_URCONTROL:
            send(_package(kind, struct.pack(">4I", *_controller_version(robot))))
        elif kind == SETUP_OUTPUTS:
            (freq,) = struct.unpack(">d", payload[:8])
            robot.state.rtde_output_hz = freq
            names = [n for n in payload[8:].decode().split(",") if n]
            types = [variable_type(n, output=True) for n in names]
            if "NOT_FOUND" not in types:
                outputs.append((names, ">B" + "".join(_STRUCT[t] for t in types), freq))
            recipe_id = len(outputs) if "NOT_FOUND" not in types else 0
            send(_package(kind, struct.pack(">B", recipe_id) + ",".join(types).encode()))
        elif kind == SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            types = [variable_type(n, output=False) for n in names]
            recipe_id = 0
            if "NOT_FOUND" not in types:
                recipe_id = len(inputs) + 1
                inputs[recipe_id] = (names, ">" + "".join(_STRUCT[t] for t in types))
            send(_package(kind, struct.pack(">B", recipe_id) + ",".join(types).encode()))
        elif kind == START:
            ok = bool(outputs)
            send(_package(kind, struct.pack(">B", int(ok))))
            if ok and not streaming.is_set():
                streaming.set()
                threading.Thread(target=stream, daemon=True).start()
        elif kind == PAUSE:
            streaming.clear()
            send(_package(kind, struct.pack(">B", 1)))
        elif kind == DATA:
            recipe_id = payload[0]
            if recipe_id in inputs:
                names, fmt = inputs[recipe_id]
                _write_inputs(robot, names, struct.unpack(fmt, payload[1:]))
        else:
            logger.debug("ignoring RTDE package %d", kind)


def _write_inputs(robot: RobotModel, names: list[str], values: tuple) -> None:
    """Write an input recipe's values into the registers and outputs they name."""
    st = robot.state
    flat = list(values)
    fields: dict[str, int] = {}
    with st.lock:
        for name in names:
            m = _REGISTER.match(name)
            n = 6 if name == "external_force_torque" else 1
            value, flat = flat[:n], flat[n:]
            if m and m.group(2) == "int":
                st.in_int[int(m.group(3))] = int(value[0])
                if m.group(1) == "input" and int(m.group(3)) == st.reg_offset:
                    robot.command_register_written()
            elif m and m.group(2) == "double":
                st.in_double[int(m.group(3))] = float(value[0])
            elif name == "input_bit_registers0_to_31":
                st.in_bits = (st.in_bits & ~0xFFFFFFFF) | int(value[0])
            elif name in ("standard_digital_output_mask", "standard_digital_output", "tool_digital_output_mask",
                          "tool_digital_output"):
                fields[name] = int(value[0])
        # the tool connector's outputs are bits 16-17 of actual_digital_output_bits
        for kind, shift, cmd, name in (("standard", 0, 13, "setStandardDigitalOut"),
                                       ("tool", 16, 13, "setToolDigitalOut")):
            mask = fields.get(f"{kind}_digital_output_mask", 0) << shift
            if mask:
                new = (st.digital_out & ~mask) | ((fields.get(f"{kind}_digital_output", 0) << shift) & mask)
                if new != st.digital_out:
                    robot.record(cmd, name=name, mask=mask >> shift, value=new >> shift)
                st.digital_out = new


def _values(robot: RobotModel, names: list[str]) -> list:
    """The flat values of an output recipe's variables, in recipe order."""
    st = robot.state
    with st.lock:
        status_bits = 0b1 | ((st.runtime_state == RUNTIME_PLAYING) << 1)
        wrench = robot.ft_reading()
        fixed = {
            "timestamp": time.monotonic() - st.started,
            "target_q": st.q, "actual_q": st.q, "target_qd": st.qd, "actual_qd": st.qd,
            "actual_TCP_pose": st.pose, "target_TCP_pose": st.pose,
            "actual_TCP_speed": st.tcp_speed, "target_TCP_speed": st.tcp_speed,
            "actual_TCP_force": wrench, "ft_raw_wrench": st.tcp_force + st.ft_bias,
            "tcp_force_scalar": float(np.linalg.norm(wrench[:3])),
            "payload": st.payload_kg, "payload_cog": st.payload_cog,
            "robot_mode": st.robot_mode, "safety_mode": st.safety_mode, "safety_status": st.safety_mode,
            "safety_status_bits": st.safety_bits, "robot_status_bits": status_bits,
            "runtime_state": st.runtime_state, "joint_mode": [253] * 6,
            "actual_digital_output_bits": st.digital_out, "actual_digital_input_bits": st.digital_in,
            "speed_scaling": 1.0, "target_speed_fraction": st.speed_fraction, "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0, "joint_temperatures": [30.0] * 6,
            "actual_tool_accelerometer": [0.0, 0.0, 9.81], "actual_execution_time": 0.1,
            "output_bit_registers0_to_31": st.out_bits & 0xFFFFFFFF,
            "output_bit_registers32_to_63": st.out_bits >> 32,
            "input_bit_registers0_to_31": st.in_bits & 0xFFFFFFFF,
            "input_bit_registers32_to_63": st.in_bits >> 32,
        }
        out: list = []
        for name in names:
            m = _REGISTER.match(name)
            if m:
                idx = int(m.group(3))
                table = {"int": st.out_int if m.group(1) == "output" else st.in_int,
                         "double": st.out_double if m.group(1) == "output" else st.in_double}
                out.append(table[m.group(2)][idx] if m.group(2) != "bit" else False)
                continue
            value = fixed.get(name)
            kind = _OUTPUT_TYPES[name]
            if value is None:
                value = {"VECTOR6D": [0.0] * 6, "VECTOR3D": [0.0] * 3, "VECTOR6INT32": [0] * 6}.get(
                    kind, 0.0 if kind == "DOUBLE" else 0
                )
            if kind.startswith("VECTOR"):
                out.extend(float(v) if kind.endswith("D") else int(v) for v in value)
            else:
                out.append(value)
        return out
