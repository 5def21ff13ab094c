"""The emulated UR5e's controller: state, faults, the watchdog, and ur_rtde's control-script handshake.

The ur_rtde control script (``def rtde_control():``) is emulated, not
interpreted: the model plays its register handshake (``input_int_register_0``
holds the command, ``output_int_register_0`` answers 1 = ready, 2 = done) for
moveJ, moveJ_IK, moveL, moveL_FK (each also asynchronous, with the script's
async progress register, ``output_int_register_2``), moveUntilContact,
start/stop/readContactDetection, stopL, stopJ, setTcp, getTCPOffset,
setPayload, zeroFtSensor, setWatchdog, getInverseKinematicsHasSolution,
isPoseWithinSafetyLimits, isJointsWithinSafetyLimits (answered from
``hardware.ur_emulator.limits``), protective stop and stop-script;
other commands are acknowledged and recorded. How the arm moves is
``hardware.ur_emulator.motion``'s.

The RTDE watchdog (``setWatchdog``) stops the program, as a real controller
does, when the command register gets no update for 1/min_frequency seconds
(of the emulator's own running time, so a starved emulator does not trip it).
A control script starting resets the TCP offset and payload to the
installation's (the flange, 0 kg), as starting a program does.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from clutter_search.kinematics import UR5E_HOME_Q, fk_pose, matrix_from_pose
from hardware.ur_emulator.limits import ik_has_solution, joints_within_limits, pose_within_limits
from hardware.ur_emulator.motion import Motion, ik_step, plan_motion, step_motion, tcp_pose

logger = logging.getLogger(__name__)

# Robot, safety and runtime codes as RTDE reports them
ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_REDUCED, SAFETY_PROTECTIVE_STOP, SAFETY_SAFEGUARD_STOP = 1, 2, 3, 5
SAFETY_SYSTEM_EMERGENCY_STOP, SAFETY_ROBOT_EMERGENCY_STOP, SAFETY_VIOLATION, SAFETY_FAULT = 6, 7, 8, 9
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
# safety_status_bits (UR's RTDE guide)
BIT_NORMAL, BIT_REDUCED, BIT_PROTECTIVE, BIT_SAFEGUARD, BIT_SYSTEM_ESTOP = 0, 1, 2, 4, 5
BIT_ROBOT_ESTOP, BIT_ESTOP, BIT_VIOLATION, BIT_FAULT, BIT_SAFETY_STOP = 6, 7, 8, 9, 10
#: the dashboard's PolyscopeVersion reply (admin ``set polyscope_version`` changes it)
POLYSCOPE_VERSION = "URSoftware 5.11.1.108318 (Nov 04 2021)"

# Control-script command numbers (ur_rtde's RTDE::RobotCommand::Type)
CMD_NAMES = {
    1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 6: "forceMode", 7: "forceModeStop",
    8: "zeroFtSensor", 13: "setStandardDigitalOut", 9: "speedJ", 10: "speedL", 11: "servoJ", 12: "servoC",
    15: "speedStop", 16: "servoStop", 17: "setPayload", 24: "servoL", 25: "toolContact", 26: "getStepTime",
    29: "setTcp", 31: "triggerProtectiveStop", 33: "stopL", 34: "stopJ", 35: "setWatchdog",
    36: "isPoseWithinSafetyLimits", 37: "isJointsWithinSafetyLimits", 40: "getTCPOffset",
    51: "moveUntilContact", 60: "getInverseKinematicsHasSolution", 61: "getInverseKinematicsHasSolution",
    62: "startContactDetection", 63: "stopContactDetection",
    64: "readContactDetection", 254: "contactDetected", 255: "stopScript",
}
#: records that are not control-script commands: the emulator's own events
EVENT_WATCHDOG, EVENT_COLLISION = -1, -2
_REALTIME_CMDS = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
FAULTS = ("protective_stop", "emergency_stop", "violation", "drop_connection", "stop_stream", "no_remote",
          "safeguard_stop", "system_emergency_stop", "safety_fault", "reduced")
#: faults of the safety system that stop the program and power the arm off: (safety mode, status bits)
_POWER_OFF_FAULTS = {
    "emergency_stop": (SAFETY_ROBOT_EMERGENCY_STOP, (1 << BIT_ROBOT_ESTOP) | (1 << BIT_ESTOP)),
    "system_emergency_stop": (SAFETY_SYSTEM_EMERGENCY_STOP, (1 << BIT_SYSTEM_ESTOP) | (1 << BIT_ESTOP)),
    "violation": (SAFETY_VIOLATION, 1 << BIT_VIOLATION),
    "safety_fault": (SAFETY_FAULT, 1 << BIT_FAULT),
}
#: A protective stop can be unlocked this long after it happened (PolyScope's rule), seconds of real time
PROTECTIVE_UNLOCK_DELAY_S = 5.0


@dataclass
class ControllerState:
    """Everything the emulated controller knows; guarded by ``lock``."""

    lock: threading.RLock = field(default_factory=threading.RLock)
    q: np.ndarray = field(default_factory=lambda: UR5E_HOME_Q.copy())
    qd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    pose: np.ndarray = field(default_factory=lambda: fk_pose(UR5E_HOME_Q))
    tcp_offset: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tcp2flange: np.ndarray = field(default_factory=lambda: np.eye(4))
    payload_kg: float = 0.0
    payload_cog: np.ndarray = field(default_factory=lambda: np.zeros(3))
    freeze_tool: bool = False
    #: the installation's TCP (6,) UR pose in the flange frame: what a freshly started control program uses
    installation_tcp: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tcp_speed: np.ndarray = field(default_factory=lambda: np.zeros(6))
    #: the safety planes / tool-position limits: (lo, hi) corners (3,) m in base the TCP may be in; None: anywhere
    safety_box_base: tuple | None = None
    tcp_force: np.ndarray = field(default_factory=lambda: np.zeros(6))
    robot_mode: int = ROBOT_MODE_RUNNING
    #: the speed slider (RTDE target_speed_fraction): every motion runs at this fraction of its speed
    speed_fraction: float = 1.0
    polyscope_version: str = POLYSCOPE_VERSION
    #: the frequency the last RTDE client asked its outputs at, Hz
    rtde_output_hz: float | None = None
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
    #: actual_digital_output_bits: standard outputs in bits 0-7, the tool's in bits 16-17
    digital_out: int = 0
    #: actual_digital_input_bits (the vacuum switch's bit is set by the model)
    digital_in: int = 0
    #: the vacuum switch: input bit vacuum_input goes high vacuum_delay_s (robot time) after a digital output
    #: is high with the TCP in contact, and stays high until the outputs go low; vacuum_fails: it never does
    vacuum_input: int = 0
    vacuum_delay_s: float = 0.1
    vacuum_fails: bool = False
    vacuum_s: float = 0.0
    out_bits: int = 0
    reg_offset: int = 0
    executing: bool = False
    motion: Motion | None = None
    in_contact_dir: np.ndarray | None = None
    contact_detect: np.ndarray | None = None
    contact_step_back: int = 0
    watchdog_hz: float = 0.0
    watchdog_idle_s: float = 0.0
    last_tick: float = field(default_factory=time.monotonic)
    async_wr: int = 0
    async_op: int = 0
    contact_distance_m: float | None = 0.03
    push_force_n: float = 10.0
    push_lateral_n: float = 0.0
    jam_stiffness_n_per_m: float = 0.0
    ft_bias: np.ndarray = field(default_factory=lambda: np.zeros(6))
    ft_zero: np.ndarray = field(default_factory=lambda: np.zeros(6))
    #: an object nobody told the arm about: (lo, hi) corners (3,) m in base of a box the TCP meets; None: none
    obstacle_box_base: tuple | None = None
    time_scale: float = 1.0
    commands: list = field(default_factory=list)
    scripts: list = field(default_factory=list)
    dashboard: list = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)


#: what ``reset`` puts back: the knobs tests turn through the admin channel
_ADMIN_DEFAULTS = {"push_lateral_n": 0.0, "jam_stiffness_n_per_m": 0.0, "freeze_tool": False,
                   "installation_tcp": np.zeros(6), "speed_fraction": 1.0, "polyscope_version": POLYSCOPE_VERSION,
                   "vacuum_fails": False, "vacuum_delay_s": 0.1, "vacuum_input": 0, "digital_out": 0,
                   "safety_box_base": None, "obstacle_box_base": None}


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
        st.contact_detect = None
        st.qd = np.zeros(6)
        st.tcp_speed = np.zeros(6)
        st.tcp_force = np.zeros(6)
        if st.runtime_state == RUNTIME_PLAYING:
            st.runtime_state = runtime_state

    def ft_reading(self) -> np.ndarray:
        """The TCP wrench (6,) the F/T sensor reports: contact wrench plus bias, less the last zeroing."""
        st = self.state
        return st.tcp_force + st.ft_bias - st.ft_zero

    def set_tcp(self, offset: np.ndarray) -> None:
        """Make offset (6,) UR pose in the flange frame the TCP: the reported TCP pose moves, the arm does not."""
        st = self.state
        st.tcp_offset = np.array(offset, dtype=float)
        st.tcp2flange = matrix_from_pose(st.tcp_offset)
        st.pose = tcp_pose(st, st.q)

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
                try:
                    self.tick(self.TICK_S)
                except Exception:  # a bug in the model must not silently freeze the emulated arm
                    logger.exception("controller tick failed")
                    raise
            next_t += self.TICK_S
            time.sleep(max(0.0, next_t - time.monotonic()))

    def tick(self, dt: float) -> None:
        """Advance the running program by dt seconds: the current move, then the command register."""
        st = self.state
        now = time.monotonic()
        real_dt, st.last_tick = min(now - st.last_tick, 0.02), now
        self._vacuum(dt * st.time_scale)
        if st.runtime_state != RUNTIME_PLAYING:
            return
        if self._watchdog_expired(real_dt):
            return
        off = st.reg_offset
        if st.motion is not None:
            outcome = step_motion(st, st.motion, dt * st.time_scale * st.speed_fraction)
            if outcome == "runaway":
                self.inject("protective_stop")
            elif outcome == "collision":
                # the controller's collision detection: a protective stop, at whatever speed the TCP met it
                self.record(EVENT_COLLISION, name="collision", pose=st.pose, speed=st.motion.speed,
                            kind=st.motion.kind)
                self.inject("protective_stop")
            elif outcome is not None:
                was_async = st.motion.is_async
                speed = st.motion.speed
                st.motion = None
                if outcome == "contact":
                    self.record(254, pose=st.pose, speed=speed)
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

    def _vacuum(self, dt: float) -> None:
        """The vacuum switch: a cup sealed on a face (suction on, in contact) for vacuum_delay_s reads vacuum."""
        st = self.state
        if st.digital_out == 0:
            st.vacuum_s = 0.0
        elif st.vacuum_s > 0.0 or (st.in_contact_dir is not None and not st.vacuum_fails):
            st.vacuum_s += dt  # once sealed, the object hangs on the cup wherever the arm goes
        bit = 1 << st.vacuum_input
        st.digital_in = st.digital_in | bit if st.vacuum_s >= st.vacuum_delay_s else st.digital_in & ~bit

    def _watchdog_expired(self, real_dt: float) -> bool:
        """Count idle time of the command register; past 1/min_frequency the watchdog stops the program."""
        st = self.state
        if st.watchdog_hz <= 0.0:
            return False
        # Ticks come late when the emulator is starved: only its own running time counts, at most 20 ms a tick.
        st.watchdog_idle_s += real_dt
        if st.watchdog_idle_s <= 1.0 / st.watchdog_hz:
            return False
        self.record(EVENT_WATCHDOG, name="watchdogExpired", idle_s=round(st.watchdog_idle_s, 3),
                    moving=st.motion is not None)
        logger.warning("RTDE watchdog expired after %.3f s without input: program stopped", st.watchdog_idle_s)
        st.watchdog_hz = 0.0
        self.halt(RUNTIME_STOPPED)
        return True

    def command_register_written(self) -> None:
        """An RTDE input package updated the command register (any value kicks the watchdog)."""
        self.state.watchdog_idle_s = 0.0

    def record(self, cmd: int, **details) -> dict:
        """Append command cmd with its details to the record the admin channel reads."""
        entry = {"t": self.now(), "cmd": cmd, "name": details.pop("name", CMD_NAMES.get(cmd, f"cmd{cmd}"))}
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
                target, kind = ik_step(st, st.q, target, iterations=50), "joint"
            elif cmd == 4:
                target, kind = tcp_pose(st, target), "linear"
            else:
                kind = "joint" if cmd == 1 else "linear"
            if st.motion is not None and st.motion.is_async:
                self._write_async(-1)  # the script kills the running move thread first
            st.motion = plan_motion(st, kind, target, speed, is_async, self.TICK_S)
            if is_async:
                self._write_async(0)
            else:
                done = False
        elif cmd == 51:
            self.record(cmd, xd=d[:6], direction=d[6:12], acceleration=float(d[12]))
            st.motion = Motion("contact", st.q.copy(), st.pose.copy(), velocity=d[:6].copy(), target=d[6:12].copy())
            done = False
        elif cmd in (33, 34):
            self.record(cmd, deceleration=float(st.in_double[off]), asynchronous=is_async,
                        moving=st.motion is not None, pose=st.pose)
            self.halt(st.runtime_state)
        elif cmd in (62, 63, 64):
            self._contact_detection(cmd, d[:6])
        elif cmd in (8, 17, 29, 35, 40):
            self._tool_command(cmd, d)
        elif cmd in (36, 37, 60, 61):
            self._limits_query(cmd, d[:6])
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

    def _contact_detection(self, cmd: int, direction: np.ndarray) -> None:
        """start (62) / stop (63) / read (64) contact detection; stop and read answer in output_int_register_1."""
        st = self.state
        if cmd == 62:
            self.record(cmd, direction=direction)
            st.contact_detect, st.contact_step_back = direction.copy(), 0
            return
        if cmd == 63:
            st.contact_detect = None
        self.record(cmd, contact=st.contact_step_back > 0)
        st.out_int[st.reg_offset + 1] = st.contact_step_back

    def _limits_query(self, cmd: int, target: np.ndarray) -> None:
        """isPoseWithinSafetyLimits (36), isJointsWithinSafetyLimits (37), getInverseKinematicsHasSolution (60,
        61; qnear and the tolerances of 61 are ignored): the answer, 1 or 0, in output_int_register_1."""
        st = self.state
        if cmd == 37:
            answer = joints_within_limits(st, target)
        elif cmd == 36:
            answer = pose_within_limits(st, target)
        else:
            answer = ik_has_solution(st, target)
        self.record(cmd, target=target, answer=answer)
        st.out_int[st.reg_offset + 1] = int(answer)

    def _tool_command(self, cmd: int, d: np.ndarray) -> None:
        """zeroFtSensor (8), setPayload (17), setTcp (29), setWatchdog (35), getTCPOffset (40)."""
        st = self.state
        if cmd == 8:
            self.record(cmd, reading=self.ft_reading())
            st.ft_zero = st.tcp_force + st.ft_bias
        elif cmd == 17:
            # The script keeps the current centre of gravity when all three are zero.
            cog = d[1:4] if np.any(d[1:4] != 0.0) else st.payload_cog
            self.record(cmd, mass=float(d[0]), cog=d[1:4], applied=not st.freeze_tool)
            if not st.freeze_tool:
                st.payload_kg, st.payload_cog = float(d[0]), np.array(cog, dtype=float)
        elif cmd == 29:
            self.record(cmd, pose=d[:6], applied=not st.freeze_tool)
            if not st.freeze_tool:
                self.set_tcp(d[:6])
        elif cmd == 35:
            self.record(cmd, min_frequency=float(d[0]))
            st.watchdog_hz, st.watchdog_idle_s = float(d[0]), 0.0
        else:
            self.record(cmd)
            st.out_double[st.reg_offset : st.reg_offset + 6] = [float(v) for v in st.tcp_offset]

    def start_script(self, text: str, port: int | None) -> None:
        """A script arrived on port: record it; ur_rtde's control script starts the emulated program."""
        st = self.state
        first = text.lstrip().splitlines()[0] if text.strip() else ""
        with st.lock:
            st.scripts.append({"t": self.now(), "port": port, "first_line": first, "chars": len(text)})
            if first.startswith("def rtde_control"):
                m = re.search(r"reg_offset_int\s*=\s*(?:#[^\n\d]*)?\s*(\d+)", text)
                st.reg_offset = int(m.group(1)) if m else 0
                runnable = st.safety_mode in (SAFETY_NORMAL, SAFETY_REDUCED) and st.robot_mode == ROBOT_MODE_RUNNING
                if not runnable or not st.in_remote:
                    logger.info("control script refused: robot not ready")
                    return
                st.motion = None
                st.executing = False
                st.watchdog_hz = 0.0
                st.payload_kg, st.payload_cog = 0.0, np.zeros(3)
                self.set_tcp(st.installation_tcp)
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
            elif fault in _POWER_OFF_FAULTS:
                self.halt(RUNTIME_STOPPED)
                st.safety_mode, bits = _POWER_OFF_FAULTS[fault]
                st.safety_bits = bits | (1 << BIT_SAFETY_STOP)
                st.robot_mode = ROBOT_MODE_POWER_OFF
                st.estop_pressed = fault.endswith("emergency_stop")
            elif fault == "safeguard_stop":
                # a safeguard input opened: the program pauses, the arm stays powered
                self.halt(RUNTIME_PAUSED)
                st.safety_mode = SAFETY_SAFEGUARD_STOP
                st.safety_bits = (1 << BIT_SAFEGUARD) | (1 << BIT_SAFETY_STOP)
            elif fault == "reduced":
                # a reduced-mode plane or input: the program goes on with reduced limits
                st.safety_mode, st.safety_bits = SAFETY_REDUCED, 1 << BIT_REDUCED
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
            st.watchdog_hz = 0.0
            st.ft_bias, st.ft_zero = np.zeros(6), np.zeros(6)
            for name, value in _ADMIN_DEFAULTS.items():
                setattr(st, name, value)
            self.set_tcp(np.zeros(6))
            st.commands.clear()
            st.scripts.clear()
            st.dashboard.clear()
