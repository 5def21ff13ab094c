"""The emulated UR5e and its controller: state, moves, faults, and ur_rtde's control-script handshake.

The ur_rtde control script (``def rtde_control():``) is emulated, not
interpreted: the model plays its register handshake (``input_int_register_0``
holds the command, ``output_int_register_0`` answers 1 = ready, 2 = done) for
moveJ, moveJ_IK, moveL, moveL_FK, moveUntilContact, stopL, stopJ, protective
stop, watchdog and stop-script; other commands are acknowledged and recorded.

Kinematics are simple: moves interpolate at the commanded speed; joints and
the TCP pose are kept consistent with UR5e forward kinematics and a
damped-least-squares IK step. A moveUntilContact finds contact after
``contact_distance_m`` of travel; while pushing in contact the TCP force
reads ``push_force_n`` against the motion. Frames and units as UR's: poses
``[x, y, z, rx, ry, rz]`` of the TCP in the base frame (metres, axis-angle),
joints in radians.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from clutter_search.kinematics import (
    UR5E_HOME_Q,
    fk_pose,
    ik_dls,
    interpolate_rotation,
    matrix_from_pose,
    rotvec_from_matrix,
    transform_error,
)

logger = logging.getLogger(__name__)

# Robot, safety and runtime codes as RTDE reports them
ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP, SAFETY_VIOLATION = 1, 3, 7, 8
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
BIT_NORMAL, BIT_PROTECTIVE, BIT_ROBOT_ESTOP, BIT_ESTOP, BIT_SAFETY_STOP = 0, 2, 6, 7, 10

# Control-script command numbers (ur_rtde's RTDE::RobotCommand::Type)
CMD_NAMES = {
    1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 6: "forceMode", 7: "forceModeStop",
    8: "zeroFtSensor", 13: "setStandardDigitalOut", 9: "speedJ", 10: "speedL", 11: "servoJ", 12: "servoC",
    15: "speedStop", 16: "servoStop", 17: "setPayload", 24: "servoL", 25: "toolContact", 26: "getStepTime",
    29: "setTcp", 31: "triggerProtectiveStop", 33: "stopL", 34: "stopJ", 35: "setWatchdog",
    51: "moveUntilContact", 255: "stopScript",
}
_REALTIME_CMDS = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
FAULTS = ("protective_stop", "emergency_stop", "violation", "drop_connection", "stop_stream", "no_remote")
#: A protective stop can be unlocked this long after it happened (PolyScope's rule), seconds of real time
PROTECTIVE_UNLOCK_DELAY_S = 5.0


def _ik(q: np.ndarray, target_pose: np.ndarray, iterations: int) -> np.ndarray:
    """Joints (6,) rad nearer to the flange UR pose target_pose (6,): damped least squares from q."""
    return ik_dls(q, matrix_from_pose(target_pose), iterations=iterations, damping=1e-3, tol=1e-7)


@dataclass
class Motion:
    """A move in progress: TCP-linear, joint, or speed-until-contact."""

    kind: str
    start_q: np.ndarray
    start_pose: np.ndarray
    target: np.ndarray | None = None
    velocity: np.ndarray | None = None
    duration_s: float = 0.0
    elapsed_s: float = 0.0
    travelled_m: float = 0.0
    is_async: bool = False


@dataclass
class ControllerState:
    """Everything the emulated controller knows; guarded by ``lock``."""

    lock: threading.RLock = field(default_factory=threading.RLock)
    q: np.ndarray = field(default_factory=lambda: UR5E_HOME_Q.copy())
    qd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    pose: np.ndarray = field(default_factory=lambda: fk_pose(UR5E_HOME_Q))
    tcp_speed: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tcp_force: np.ndarray = field(default_factory=lambda: np.zeros(6))
    robot_mode: int = ROBOT_MODE_RUNNING
    safety_mode: int = SAFETY_NORMAL
    safety_bits: int = 1 << BIT_NORMAL
    protective_since: float = 0.0
    estop_pressed: bool = False
    runtime_state: int = RUNTIME_STOPPED
    in_remote: bool = True
    stream_stopped: bool = False
    in_int: list = field(default_factory=lambda: [0] * 48)
    in_double: list = field(default_factory=lambda: [0.0] * 48)
    out_int: list = field(default_factory=lambda: [0] * 48)
    out_double: list = field(default_factory=lambda: [0.0] * 48)
    in_bits: int = 0
    digital_out: int = 0
    out_bits: int = 0
    reg_offset: int = 0
    executing: bool = False
    motion: Motion | None = None
    in_contact_dir: np.ndarray | None = None
    async_wr: int = 0
    async_op: int = 0
    contact_distance_m: float | None = 0.03
    push_force_n: float = 10.0
    time_scale: float = 1.0
    commands: list = field(default_factory=list)
    scripts: list = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)


class RobotModel:
    """The robot behind the servers: ``state`` (guarded by ``state.lock``) and what changes it."""

    TICK_S = 0.004

    def __init__(self) -> None:
        self.state = ControllerState()

    def now(self) -> float:
        """Seconds since the emulator started, as the command record stamps them."""
        return round(time.monotonic() - self.state.started, 4)

    def _write_async(self, value: int) -> None:
        # The control script's async progress register (see its write_async_progress_register).
        st = self.state
        st.async_wr = (st.async_wr + 1) % 128
        if value == 0:
            st.async_op = (st.async_op + 1) % 128
        reg = st.async_wr * 65536 + st.async_op * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        st.out_int[st.reg_offset + 2] = reg

    def halt(self, runtime_state: int) -> None:
        """Stop any motion; a playing program goes to runtime_state."""
        st = self.state
        if st.motion is not None and st.motion.is_async:
            self._write_async(-1)
        st.motion = None
        st.qd = np.zeros(6)
        st.tcp_speed = np.zeros(6)
        st.tcp_force = np.zeros(6)
        if st.runtime_state == RUNTIME_PLAYING:
            st.runtime_state = runtime_state

    def set_normal(self) -> None:
        """Safety normal, robot running."""
        st = self.state
        st.safety_mode = SAFETY_NORMAL
        st.safety_bits = 1 << BIT_NORMAL
        st.robot_mode = ROBOT_MODE_RUNNING

    def run(self, stop: threading.Event) -> None:
        """The controller loop: a tick every TICK_S until stop is set."""
        next_t = time.monotonic()
        while not stop.is_set():
            with self.state.lock:
                self.tick(self.TICK_S)
            next_t += self.TICK_S
            time.sleep(max(0.0, next_t - time.monotonic()))

    def tick(self, dt: float) -> None:
        """Advance the running program by dt seconds: the current move, then the command register."""
        st = self.state
        if st.runtime_state != RUNTIME_PLAYING:
            return
        off = st.reg_offset
        if st.motion is not None:
            if self._step_motion(st.motion, dt * st.time_scale):
                was_async = st.motion.is_async
                st.motion = None
                if was_async:
                    self._write_async(-1)
                else:
                    st.out_int[off] = 2
        cmd = st.in_int[off]
        if st.motion is not None and not st.motion.is_async:
            return
        if cmd in _REALTIME_CMDS:
            # Streamed commands stay in the register; record each new one once.
            if not st.commands or st.commands[-1]["cmd"] != cmd:
                self.record(cmd)
            st.out_int[off] = 1
        elif cmd == 0:
            st.executing = False
            st.out_int[off] = 1
        elif not st.executing:
            st.executing = True
            self._start_command(cmd)

    def record(self, cmd: int, **details) -> dict:
        """Append command cmd with its details to the record the admin channel reads."""
        entry = {"t": self.now(), "cmd": cmd, "name": CMD_NAMES.get(cmd, f"cmd{cmd}")}
        entry.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in details.items()})
        self.state.commands.append(entry)
        logger.info("command %s", entry)
        return entry

    def _start_command(self, cmd: int) -> None:
        st = self.state
        off = st.reg_offset
        d = np.array(st.in_double[off : off + 14])
        is_async = st.in_int[off + 1] == 1
        done = True
        if cmd in (1, 2, 3, 4):
            target, speed, accel = d[:6].copy(), float(d[6]), float(d[7])
            self.record(cmd, target=target, speed=speed, acceleration=accel, asynchronous=is_async)
            if cmd == 2:
                target, kind = _ik(st.q, target, iterations=50), "joint"
            elif cmd == 4:
                target, kind = fk_pose(target), "linear"
            else:
                kind = "joint" if cmd == 1 else "linear"
            st.motion = self._plan(kind, target, speed, is_async)
            if is_async:
                self._write_async(0)
            else:
                done = False
        elif cmd == 51:
            self.record(cmd, xd=d[:6], direction=d[6:12], acceleration=float(d[12]))
            st.motion = Motion("contact", st.q.copy(), st.pose.copy(), velocity=d[:6].copy(), target=d[6:12].copy())
            done = False
        elif cmd in (33, 34):
            self.record(cmd, deceleration=float(st.in_double[off]), asynchronous=is_async)
            self.halt(st.runtime_state)
        elif cmd == 31:
            self.record(cmd)
            self.inject("protective_stop")
        elif cmd == 255:
            self.record(cmd)
            self.halt(RUNTIME_STOPPED)
            st.runtime_state = RUNTIME_STOPPED
            return
        else:
            self.record(cmd, supported=cmd in CMD_NAMES)
        if done:
            st.out_int[off] = 2

    def _plan(self, kind: str, target: np.ndarray, speed: float, is_async: bool) -> Motion:
        st = self.state
        if kind == "joint":
            duration = float(np.max(np.abs(target - st.q))) / max(speed, 1e-6)
        else:
            err = transform_error(matrix_from_pose(st.pose), matrix_from_pose(target))
            duration = max(float(np.linalg.norm(err[:3])) / max(speed, 1e-6), float(np.linalg.norm(err[3:])) / 1.0)
            move_dir = err[:3] / (np.linalg.norm(err[:3]) + 1e-12)
            if st.in_contact_dir is not None and float(move_dir @ st.in_contact_dir) < 0.0:
                st.in_contact_dir = None
        if kind == "joint":
            st.in_contact_dir = None
        return Motion(kind, st.q.copy(), st.pose.copy(), target=target, duration_s=max(duration, self.TICK_S),
                      is_async=is_async)

    def _step_motion(self, m: Motion, dt: float) -> bool:
        """Advance a move by dt seconds; True when it has finished."""
        st = self.state
        m.elapsed_s += dt
        prev = st.pose.copy()
        if m.kind == "contact":
            step = m.velocity[:3] * dt
            if st.contact_distance_m is not None:
                # The surface stops the tool where it is, however long this tick was (a loaded
                # machine gives long ticks): travel ends exactly at the contact distance.
                speed = float(np.linalg.norm(step))
                left = st.contact_distance_m - m.travelled_m
                if speed > left > 0.0:
                    step = step * (left / speed)
            st.pose = np.concatenate([st.pose[:3] + step, st.pose[3:]])
            m.travelled_m += float(np.linalg.norm(step))
            st.q = _ik(st.q, st.pose, iterations=1)
            st.tcp_speed = m.velocity.copy()
            if st.contact_distance_m is not None and m.travelled_m >= st.contact_distance_m:
                direction = m.velocity[:3] / (np.linalg.norm(m.velocity[:3]) + 1e-12)
                st.in_contact_dir = direction
                st.tcp_speed = np.zeros(6)
                return True
            if m.travelled_m > 1.0:
                self.inject("protective_stop")
            return False
        s = min(1.0, m.elapsed_s / m.duration_s)
        if m.kind == "joint":
            st.q = m.start_q + s * (m.target - m.start_q)
            st.pose = fk_pose(st.q)
        else:
            r = interpolate_rotation(matrix_from_pose(m.start_pose)[:3, :3], matrix_from_pose(m.target)[:3, :3], s)
            st.pose = np.concatenate([m.start_pose[:3] + s * (m.target[:3] - m.start_pose[:3]), rotvec_from_matrix(r)])
            st.q = _ik(st.q, st.pose, iterations=1 if s < 1.0 else 20)
        st.tcp_speed = np.concatenate([(st.pose[:3] - prev[:3]) / dt, np.zeros(3)])
        if st.in_contact_dir is not None and m.kind == "linear" and s < 1.0:
            st.tcp_force = np.concatenate([-st.in_contact_dir * st.push_force_n, np.zeros(3)])
        else:
            st.tcp_force = np.zeros(6)
        if s >= 1.0:
            st.tcp_speed = np.zeros(6)
            st.qd = np.zeros(6)
            return True
        return False

    def start_script(self, text: str, port: int | None) -> None:
        """A script arrived on port: record it; ur_rtde's control script starts the emulated program."""
        st = self.state
        first = text.lstrip().splitlines()[0] if text.strip() else ""
        with st.lock:
            st.scripts.append({"t": self.now(), "port": port, "first_line": first, "chars": len(text)})
            if first.startswith("def rtde_control"):
                m = re.search(r"reg_offset_int\s*=\s*(?:#[^\n\d]*)?\s*(\d+)", text)
                st.reg_offset = int(m.group(1)) if m else 0
                if st.safety_mode != SAFETY_NORMAL or not st.in_remote or st.robot_mode != ROBOT_MODE_RUNNING:
                    logger.info("control script refused: robot not ready")
                    return
                st.motion = None
                st.executing = False
                st.runtime_state = RUNTIME_PLAYING
                self._write_async(-1)
                st.out_int[st.reg_offset] = 1
                logger.info("control script started (register offset %d)", st.reg_offset)

    def inject(self, fault: str) -> None:
        """Inject one of FAULTS into the robot's state (``drop_connection`` is the server's part)."""
        st = self.state
        with st.lock:
            if fault == "protective_stop":
                self.halt(RUNTIME_PAUSED)
                st.safety_mode = SAFETY_PROTECTIVE_STOP
                st.safety_bits = (1 << BIT_PROTECTIVE) | (1 << BIT_SAFETY_STOP)
                st.protective_since = time.monotonic()
            elif fault == "emergency_stop":
                self.halt(RUNTIME_STOPPED)
                st.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
                st.safety_bits = (1 << BIT_ROBOT_ESTOP) | (1 << BIT_ESTOP) | (1 << BIT_SAFETY_STOP)
                st.robot_mode = ROBOT_MODE_POWER_OFF
                st.estop_pressed = True
            elif fault == "violation":
                self.halt(RUNTIME_STOPPED)
                st.safety_mode = SAFETY_VIOLATION
                st.safety_bits = 1 << BIT_SAFETY_STOP
                st.robot_mode = ROBOT_MODE_POWER_OFF
            elif fault == "stop_stream":
                st.stream_stopped = True
            elif fault == "no_remote":
                st.in_remote = False
            elif fault != "drop_connection":
                raise ValueError(f"unknown fault {fault!r}; expected one of {FAULTS}")
        logger.warning("fault injected: %s", fault)

    def release_estop(self) -> None:
        """The emergency-stop button turned back: safety normal, the robot still powered off."""
        st = self.state
        with st.lock:
            if st.estop_pressed:
                st.estop_pressed = False
                st.safety_mode, st.safety_bits = SAFETY_NORMAL, 1 << BIT_NORMAL

    def clear_faults(self) -> None:
        """Back to a healthy robot (stream on, remote, safety normal); keeps the record."""
        st = self.state
        with st.lock:
            self.set_normal()
            st.estop_pressed = False
            st.in_remote = True
            st.stream_stopped = False

    def reset(self) -> None:
        """Stop the program and forget the recorded commands (faults stay until clear_faults)."""
        st = self.state
        with st.lock:
            self.halt(RUNTIME_STOPPED)
            st.in_contact_dir = None
            st.commands.clear()
            st.scripts.clear()
