"""A Universal Robots arm over RTDE (ur_rtde), behind a safety envelope and a fault watchdog.

Frames: ``shelf`` and ``base`` as in DESIGN.md; ``config.shelf2base`` (4x4)
maps shelf points into the robot base frame. Poses sent to the robot are UR
poses ``[x, y, z, rx, ry, rz]`` of the TCP in ``base`` (metres, axis-angle).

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
from dataclasses import dataclass, field

import numpy as np

from clutter_search.interfaces import ActionResult, ArmFault, ObjectLocation
from clutter_search.kinematics import UR5E_HOME_Q, fk_pose, pose_from_matrix

logger = logging.getLogger(__name__)

RUNTIME_PLAYING = 2
ROBOT_MODE_RUNNING = 7

# Shelf in front of the robot: shelf y (into the shelf) is base -x, shelf z is base z.
DEFAULT_SHELF2BASE = np.array(
    [[0.0, -1.0, 0.0, -0.40], [1.0, 0.0, 0.0, -0.30], [0.0, 0.0, 1.0, 0.10], [0.0, 0.0, 0.0, 1.0]]
)
# Tool z points into the shelf (shelf +y), tool y points down (shelf -z).
DEFAULT_TOOL2SHELF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class SafetyEnvelope:
    """Limits every command is checked against (base frame, SI units)."""

    workspace_min_base: tuple[float, float, float] = (-0.85, -0.45, 0.02)
    workspace_max_base: tuple[float, float, float] = (-0.15, 0.45, 0.75)
    max_tcp_speed_mps: float = 0.25
    max_tcp_accel_mps2: float = 1.2
    max_joint_speed_rps: float = 1.05
    max_joint_accel_rps2: float = 1.4
    max_push_force_n: float = 30.0
    max_push_distance_m: float = 0.10
    max_touch_travel_m: float = 0.08

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min_base), np.asarray(self.workspace_max_base)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"workspace box: expected min < max per axis, got {lo} and {hi}")
        for name in ("max_tcp_speed_mps", "max_tcp_accel_mps2", "max_joint_speed_rps", "max_joint_accel_rps2",
                     "max_push_force_n", "max_push_distance_m", "max_touch_travel_m"):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ValueError(f"SafetyEnvelope.{name}: expected > 0, got {getattr(self, name)}")

    def check_pose(self, pose: np.ndarray, what: str) -> None:
        """Refuse a TCP pose (6,) whose position lies outside the workspace box."""
        p = np.asarray(pose[:3])
        lo, hi = np.asarray(self.workspace_min_base), np.asarray(self.workspace_max_base)
        if not np.all(np.isfinite(pose)) or np.any(p < lo) or np.any(p > hi):
            raise ArmFault(f"{what}: TCP position {np.round(p, 3).tolist()} m outside workspace box "
                           f"{list(lo)}..{list(hi)} (base frame)", code="envelope")  # fmt: skip

    def check_linear(self, speed_mps: float, accel_mps2: float, what: str) -> None:
        if not 0 < speed_mps <= self.max_tcp_speed_mps:
            raise ArmFault(f"{what}: TCP speed {speed_mps} m/s exceeds {self.max_tcp_speed_mps} m/s", code="envelope")
        if not 0 < accel_mps2 <= self.max_tcp_accel_mps2:
            raise ArmFault(f"{what}: TCP acceleration {accel_mps2} m/s^2 exceeds {self.max_tcp_accel_mps2}",
                           code="envelope")  # fmt: skip

    def check_joint(self, q: np.ndarray, speed_rps: float, accel_rps2: float, what: str) -> None:
        if not 0 < speed_rps <= self.max_joint_speed_rps:
            raise ArmFault(f"{what}: joint speed {speed_rps} rad/s exceeds {self.max_joint_speed_rps}", code="envelope")
        if not 0 < accel_rps2 <= self.max_joint_accel_rps2:
            raise ArmFault(f"{what}: joint acceleration {accel_rps2} exceeds {self.max_joint_accel_rps2}",
                           code="envelope")  # fmt: skip
        self.check_pose(fk_pose(np.asarray(q, dtype=float)), what)

    def check_push(self, distance_m: float, force_n: float | None = None) -> None:
        if not 0 < distance_m <= self.max_push_distance_m:
            raise ArmFault(f"push distance {distance_m} m outside (0, {self.max_push_distance_m}] m", code="envelope")
        if force_n is not None and force_n > self.max_push_force_n:
            raise ArmFault(f"push force {force_n:.1f} N exceeds {self.max_push_force_n} N", code="force_limit")


@dataclass(frozen=True)
class URArmConfig:
    """One UR arm: where the shelf is, how it moves, and its limits."""

    shelf2base: np.ndarray = field(default_factory=lambda: DEFAULT_SHELF2BASE.copy())
    tool2shelf: np.ndarray = field(default_factory=lambda: DEFAULT_TOOL2SHELF.copy())
    envelope: SafetyEnvelope = field(default_factory=SafetyEnvelope)
    home_q: tuple[float, ...] = tuple(UR5E_HOME_Q)
    drop_q: tuple[float, ...] | None = None
    #: standard digital output that closes the gripper (suction on) while high; None: no gripper
    gripper_digital_out: int | None = None
    gripper_settle_s: float = 0.3
    move_speed_mps: float = 0.25
    move_accel_mps2: float = 1.2
    joint_speed_rps: float = 1.0
    joint_accel_rps2: float = 1.4
    touch_speed_mps: float = 0.05
    push_speed_mps: float = 0.05
    approach_clearance_m: float = 0.10
    grasp_standoff_m: float = 0.02
    #: the remove's touch starts this far before the expected grasp pose (moveL there at move speed)
    remove_touch_start_m: float = 0.05
    #: a touch stopping more than this before the expected grasp pose met something else: ``blocked``
    remove_obstruction_m: float = 0.025
    lift_m: float = 0.03
    push_approach_m: float = 0.05
    rtde_frequency_hz: float = 125.0
    connect_timeout_s: float = 15.0
    command_timeout_s: float = 30.0
    stream_timeout_s: float = 0.5
    state_period_s: float = 0.02

    def __post_init__(self) -> None:
        t = np.asarray(self.shelf2base, dtype=float)
        if t.shape != (4, 4) or not np.allclose(t[3], [0, 0, 0, 1]) or not np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError("URArmConfig.shelf2base: expected a 4x4 rigid transform")
        r = np.asarray(self.tool2shelf, dtype=float)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError("URArmConfig.tool2shelf: expected a 3x3 rotation")
        for q_name in ("home_q", "drop_q"):
            q = getattr(self, q_name)
            if q is not None and len(q) != 6:
                raise ValueError(f"URArmConfig.{q_name}: expected 6 joint angles in radians, got {len(q)}")
        env = self.envelope
        env.check_linear(self.move_speed_mps, self.move_accel_mps2, "config move speed")
        env.check_linear(self.touch_speed_mps, self.move_accel_mps2, "config touch speed")
        env.check_linear(self.push_speed_mps, self.move_accel_mps2, "config push speed")
        env.check_joint(np.asarray(self.home_q), self.joint_speed_rps, self.joint_accel_rps2, "config home pose")
        if not 0 < self.remove_touch_start_m < env.max_touch_travel_m:
            raise ValueError(f"URArmConfig.remove_touch_start_m: expected in (0, envelope.max_touch_travel_m = "
                             f"{env.max_touch_travel_m}) m, got {self.remove_touch_start_m}")  # fmt: skip
        if not 0 < self.remove_obstruction_m < self.remove_touch_start_m:
            raise ValueError(f"URArmConfig.remove_obstruction_m: expected in (0, remove_touch_start_m = "
                             f"{self.remove_touch_start_m}) m, got {self.remove_obstruction_m}")  # fmt: skip


@dataclass(frozen=True)
class Step:
    """One planned robot command: ``moveL`` / ``moveJ`` / ``moveUntilContact`` / ``gripper``.

    target: (6,) UR pose for moveL, joints for moveJ, tool speed for
    moveUntilContact, (1,) 1.0 close / 0.0 open for gripper. direction: (3,)
    unit vector in base (touch and push).
    """

    kind: str
    target: np.ndarray
    speed: float
    accel: float
    note: str
    direction: np.ndarray | None = None


def shelf2base_from_points(origin_base: np.ndarray, x_point_base: np.ndarray, y_point_base: np.ndarray) -> np.ndarray:
    """4x4 shelf2base from three TCP positions (3,) m in base, touched on the compartment floor.

    origin_base: the front-left floor corner; x_point_base: a point along the
    front edge to the right; y_point_base: a point along the left edge into
    the shelf. z comes out as x cross y (up).
    """
    o = np.asarray(origin_base, dtype=float)
    x = np.asarray(x_point_base, dtype=float) - o
    if np.linalg.norm(x) < 0.05:
        raise ValueError("shelf2base_from_points: x point must be at least 5 cm from the origin")
    x /= np.linalg.norm(x)
    y = np.asarray(y_point_base, dtype=float) - o
    y -= x * float(x @ y)
    if np.linalg.norm(y) < 0.05:
        raise ValueError("shelf2base_from_points: y point must lie at least 5 cm off the front edge")
    y /= np.linalg.norm(y)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, np.cross(x, y), o
    return t


def _pose_base(point_shelf: np.ndarray, config: URArmConfig) -> np.ndarray:
    """UR pose (6,) in base of the TCP at point_shelf (3,) with the approach orientation."""
    t = np.eye(4)
    t[:3, :3] = config.tool2shelf
    t[:3, 3] = point_shelf
    return pose_from_matrix(np.asarray(config.shelf2base) @ t)


@dataclass(frozen=True)
class RemovePlan:
    """The commands of a guarded remove, in three parts.

    reach: in front of the shelf, to the pre-touch pose, then moveUntilContact
    along the approach. take (sent when the touch stopped at the face): grasp,
    lift, pull out, drop, release, home. retreat (sent when it stopped short,
    ``blocked``): back to the pre-touch pose, out in front of the shelf, home.
    touch_base: (6,) UR pose in base where the touch should stop, the grasp
    pose (``grasp_standoff_m`` before the object's point). direction_base:
    (3,) unit approach direction in base.
    """

    reach: list[Step]
    take: list[Step]
    retreat: list[Step]
    touch_base: np.ndarray
    direction_base: np.ndarray


def plan_remove(point_shelf: np.ndarray, config: URArmConfig, touch_depth_m: float = 0.0) -> RemovePlan:
    """Commands that take the object whose face is at point_shelf (3,) metres out of the shelf, then go home.

    touch_depth_m: where the touch stopped, metres along the approach past the
    expected grasp pose (negative: before it); the grasp and lift happen there.
    """
    p = np.asarray(point_shelf, dtype=float)
    front_y = -config.approach_clearance_m
    grasp = p + [0.0, touch_depth_m - config.grasp_standoff_m, 0.0]
    v, a = config.move_speed_mps, config.move_accel_mps2
    qv, qa = config.joint_speed_rps, config.joint_accel_rps2
    grip = config.gripper_digital_out is not None
    # The tool comes in along shelf +y: the touch direction in base.
    d_base = np.asarray(config.shelf2base)[:3, :3] @ np.array([0.0, 1.0, 0.0])
    front = Step("moveL", _pose_base(np.array([p[0], front_y, p[2]]), config), v, a, "approach in front of the shelf")
    pre = Step("moveL", _pose_base(p - [0.0, config.grasp_standoff_m + config.remove_touch_start_m, 0.0], config), v, a,
               "approach the object's face")  # fmt: skip
    xd = np.concatenate([d_base * config.touch_speed_mps, np.zeros(3)])
    touch = Step("moveUntilContact", xd, config.touch_speed_mps, a, "touch the object's face", direction=d_base)
    home = Step("moveJ", np.asarray(config.home_q), qv, qa, "home")
    take = [
        *([Step("gripper", np.array([1.0]), 0.0, 0.0, "grasp")] if grip else []),
        Step("moveL", _pose_base(grasp + [0.0, 0.0, config.lift_m], config), v, a, "lift"),
        Step("moveL", _pose_base(np.array([p[0], front_y, p[2] + config.lift_m]), config), v, a, "pull out"),
        *([Step("moveJ", np.asarray(config.drop_q), qv, qa, "drop")] if config.drop_q is not None else []),
        *([Step("gripper", np.array([0.0]), 0.0, 0.0, "release")] if grip else []),
        home,
    ]
    retreat = [
        Step("moveL", pre.target, v, a, "retreat from the obstruction"),
        Step("moveL", front.target, v, a, "retreat out of the shelf"),
        home,
    ]
    touch_base = _pose_base(p - [0.0, config.grasp_standoff_m, 0.0], config)
    return RemovePlan([front, pre, touch], take, retreat, touch_base, d_base)


def check_remove(point_shelf: np.ndarray, config: URArmConfig) -> RemovePlan:
    """The remove plan for point_shelf (3,) m, after checking every pose any touch outcome can command.

    The touch stops between the pre-touch pose and max_touch_travel_m past it;
    the workspace box is convex, so checking the plans for both ends (and the
    touch's farthest point) covers every stop in between.
    """
    env = config.envelope
    nearest, farthest = -config.remove_touch_start_m, env.max_touch_travel_m - config.remove_touch_start_m
    for depth_m in (nearest, farthest):
        plan = plan_remove(point_shelf, config, touch_depth_m=depth_m)
        check_steps(plan.reach + plan.take + plan.retreat, env)
    far = plan.touch_base.copy()
    far[:3] += plan.direction_base * farthest
    env.check_pose(far, "moveUntilContact (remove touch, farthest point)")
    return plan_remove(point_shelf, config)


def plan_push(contact_shelf: np.ndarray, direction_shelf: np.ndarray, config: URArmConfig) -> tuple[list[Step], np.ndarray]:
    """Approach and touch commands for a push at contact_shelf (3,) along direction_shelf (3,).

    Returns the steps up to the touch, and the push direction (3,) unit vector in base.
    """
    c = np.asarray(contact_shelf, dtype=float)
    d = np.asarray(direction_shelf, dtype=float)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm < 1e-9:
        raise ArmFault(f"push direction {d.tolist()} is not a direction", code="envelope")
    d = d / norm
    d_base = np.asarray(config.shelf2base)[:3, :3] @ d
    pre = _pose_base(c - d * config.push_approach_m, config)
    xd = np.concatenate([d_base * config.touch_speed_mps, np.zeros(3)])
    steps = [
        Step("moveL", pre, config.move_speed_mps, config.move_accel_mps2, "approach the contact"),
        Step("moveUntilContact", xd, config.touch_speed_mps, config.move_accel_mps2, "touch", direction=d_base),
    ]
    return steps, d_base


def check_steps(steps: list[Step], envelope: SafetyEnvelope) -> None:
    """Refuse the whole sequence if any step lies outside the envelope."""
    for step in steps:
        what = f"{step.kind} ({step.note})"
        if step.kind == "moveL":
            envelope.check_linear(step.speed, step.accel, what)
            envelope.check_pose(step.target, what)
        elif step.kind == "moveJ":
            envelope.check_joint(step.target, step.speed, step.accel, what)
        elif step.kind == "moveUntilContact":
            envelope.check_linear(step.speed, step.accel, what)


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
        return ArmFault(f"control program is not running (runtime state {state['runtime_state']})", code="program_stopped")
    force = float(np.linalg.norm(state["force"][:3]))
    if check_force and force > envelope.max_push_force_n:
        return ArmFault(f"push force {force:.1f} N exceeds {envelope.max_push_force_n} N", code="force_limit")
    p = np.asarray(state["pose"][:3])
    # A little slack: the TCP overshoots a limit-touching target by servo noise.
    if np.any(p < np.asarray(envelope.workspace_min_base) - 0.01) or np.any(p > np.asarray(envelope.workspace_max_base) + 0.01):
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
                  self.config.gripper_digital_out is not None),  # fmt: skip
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
                               f"{self.config.connect_timeout_s} s", code="lost_connection")  # fmt: skip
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
                                 f"{now - self._last_stamp_change:.2f} s", code="stream_stopped"))  # fmt: skip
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
                                         code="no_contact"))  # fmt: skip
            if time.monotonic() > deadline:
                self._raise(ArmFault(f"{method} did not finish within {self.config.command_timeout_s} s", code="timeout"))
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
            self._call("moveL", step.target, step.speed, step.accel)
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

    def remove(self, location: ObjectLocation) -> ActionResult:
        """Guarded remove of the object whose face is at location.point_shelf (3,) m, shelf frame.

        A touch that stops more than remove_obstruction_m before the expected
        grasp pose met something in front of the object: the arm retreats
        and goes home without grasping, and the result is not ok with a
        ``blocked: ...`` fault (as SimArm's). Real faults raise ArmFault.
        """
        t0 = time.monotonic()
        cfg = self.config
        plan = check_remove(location.point_shelf, cfg)
        for step in plan.reach:
            self._run(step)
        depth_m = float((self.tcp_pose()[:3] - plan.touch_base[:3]) @ plan.direction_base)
        if -depth_m > cfg.remove_obstruction_m:
            # Something stands in front of the object: grasping would take it instead. Not dangerous
            # (the touch was gentle and stopped), so the arm backs out and the loop may go on.
            reason = (f"the touch stopped {-depth_m * 1e3:.0f} mm before the object's face "
                      f"(more than remove_obstruction_m = {cfg.remove_obstruction_m * 1e3:.0f} mm)")  # fmt: skip
            logger.warning("remove blocked: %s; retreating", reason)
            for step in plan.retreat:
                self._run(step)
            return ActionResult(ok=False, fault=f"blocked: {reason}", duration_s=time.monotonic() - t0)
        for step in plan_remove(location.point_shelf, cfg, touch_depth_m=depth_m).take:
            self._run(step)
        return ActionResult(ok=True, removed_count=1, duration_s=time.monotonic() - t0)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float) -> ActionResult:
        t0 = time.monotonic()
        env = self.config.envelope
        env.check_push(distance_m)
        steps, d_base = plan_push(contact_shelf, direction_shelf, self.config)
        check_steps(steps, env)
        # From the approach pose the touch may travel max_touch_travel_m, the push distance_m beyond.
        far = steps[0].target.copy()
        far[:3] += d_base * (env.max_touch_travel_m + distance_m)
        env.check_pose(far, "push (farthest point)")
        for step in steps:
            self._run(step)
        end = self.tcp_pose().copy()
        end[:3] += d_base * distance_m
        env.check_pose(end, "push")
        self._call("moveL", end, self.config.push_speed_mps, self.config.move_accel_mps2, check_force=True)
        self._call("moveL", steps[0].target, self.config.move_speed_mps, self.config.move_accel_mps2)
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


def arm_config_from_json(path: str) -> URArmConfig:
    """URArmConfig from a JSON file: URArmConfig field names, ``envelope`` a dict of SafetyEnvelope fields.

    Angles in the file are radians (``home_q``, ``drop_q``); ``shelf2base`` a
    4x4 nested list. Unknown keys are refused with their names.
    """
    import dataclasses
    import json
    from pathlib import Path

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read arm config ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object of URArmConfig fields")
    fields = {f.name for f in dataclasses.fields(URArmConfig)}
    env_fields = {f.name for f in dataclasses.fields(SafetyEnvelope)}
    unknown = set(data) - fields
    env = data.pop("envelope", {})
    unknown |= {f"envelope.{k}" for k in set(env) - env_fields}
    if unknown:
        raise ValueError(f"{path}: unknown arm config keys {sorted(unknown)}")
    for key in ("shelf2base", "tool2shelf"):
        if key in data:
            data[key] = np.asarray(data[key], dtype=float)
    for key in ("home_q", "drop_q"):
        if data.get(key) is not None:
            data[key] = tuple(float(v) for v in data[key])
    for key in ("workspace_min_base", "workspace_max_base"):
        if key in env:
            env[key] = tuple(float(v) for v in env[key])
    try:
        return URArmConfig(envelope=SafetyEnvelope(**env), **data)
    except (ValueError, ArmFault) as exc:
        raise ValueError(f"{path}: {exc}") from None
