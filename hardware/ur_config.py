"""One UR arm's settings: where the shelf is, how the arm moves, and the safety envelope it must stay in.

Frames: ``shelf`` and ``base`` (the robot base); ``URArmConfig.shelf2base``
(4x4) maps shelf points into base. Poses are UR poses ``[x, y, z, rx, ry, rz]``
of the TCP in ``base`` (metres, axis-angle). Pure data and checks: nothing
here talks to a robot.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from clutter_search.approach_plan import ApproachSettings
from clutter_search.interfaces import ArmFault, ShelfGeometry
from clutter_search.kinematics import fk_pose, matrix_from_pose

# The simulated rig (clutter_search.sim.SimArmConfig): the base 0.65 m in front of the opening, 0.20 m below the
# compartment floor, in line with its middle (shelf x = 0.30); shelf y (into the shelf) is base -x, shelf z base z.
# Placeholders for a real rig (refused by hardware.readiness), and what the emulator tests and dry runs use.
DEFAULT_SHELF2BASE = np.array(
    [[0.0, -1.0, 0.0, -0.65], [1.0, 0.0, 0.0, -0.30], [0.0, 0.0, 1.0, 0.20], [0.0, 0.0, 0.0, 1.0]]
)
#: The simulated rig's home (6,) rad: the TCP beside the shelf at shelf (0.75, -0.50, 0.0) m, clear of the
#: camera's view, the tool facing away from the base.
DEFAULT_HOME_Q = (-2.116741, -2.055821, 2.710402, -0.654581, 0.703102, -1.570796)
# Tool z points into the shelf (shelf +y), tool y points down (shelf -z).
DEFAULT_TOOL2SHELF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: rated payload of a UR5e, kg
UR5E_MAX_PAYLOAD_KG = 5.0


@dataclass(frozen=True)
class SafetyEnvelope:
    """Limits every command is checked against (base frame, SI units)."""

    #: lower corner (x, y, z) of the box the TCP must stay in, metres in base
    workspace_min_base: tuple[float, float, float] = (-1.15, -0.40, 0.12)
    #: upper corner (x, y, z) of that box, metres in base
    workspace_max_base: tuple[float, float, float] = (-0.10, 0.60, 0.70)
    #: fastest TCP speed of a moveL or a touch, m/s
    max_tcp_speed_mps: float = 0.25
    #: largest TCP acceleration of a moveL or a touch, m/s^2
    max_tcp_accel_mps2: float = 1.2
    #: fastest joint speed of a moveJ, rad/s
    max_joint_speed_rps: float = 1.05
    #: largest joint acceleration of a moveJ, rad/s^2
    max_joint_accel_rps2: float = 1.4
    #: TCP force above which a push is halted (fault ``force_limit``), N
    max_push_force_n: float = 30.0
    #: longest push, metres
    max_push_distance_m: float = 0.10
    #: a touch's moveL ends this far past the pre-touch pose, contact or not (then ``no_contact``); it starts
    #: there, or earlier where the way is not known free (``approach_plan.guard_distance_m``), metres
    max_touch_travel_m: float = 0.08

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min_base), np.asarray(self.workspace_max_base)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"workspace box: expected min < max per axis, got {lo} and {hi}")
        for name in ("max_tcp_speed_mps", "max_tcp_accel_mps2", "max_joint_speed_rps", "max_joint_accel_rps2",
                     "max_push_force_n", "max_push_distance_m", "max_touch_travel_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SafetyEnvelope.{name}: expected > 0, got {getattr(self, name)}")

    def check_pose(self, pose: np.ndarray, what: str) -> None:
        """Refuse a TCP pose (6,) whose position lies outside the workspace box."""
        p = np.asarray(pose[:3])
        lo, hi = np.asarray(self.workspace_min_base), np.asarray(self.workspace_max_base)
        if not np.all(np.isfinite(pose)) or np.any(p < lo) or np.any(p > hi):
            raise ArmFault(f"{what}: TCP position {np.round(p, 3).tolist()} m outside workspace box "
                           f"{list(lo)}..{list(hi)} (base frame)", code="envelope")

    def check_linear(self, speed_mps: float, accel_mps2: float, what: str) -> None:
        if not 0 < speed_mps <= self.max_tcp_speed_mps:
            raise ArmFault(f"{what}: TCP speed {speed_mps} m/s exceeds {self.max_tcp_speed_mps} m/s", code="envelope")
        if not 0 < accel_mps2 <= self.max_tcp_accel_mps2:
            raise ArmFault(f"{what}: TCP acceleration {accel_mps2} m/s^2 exceeds {self.max_tcp_accel_mps2}",
                           code="envelope")

    def check_joint(self, q: np.ndarray, speed_rps: float, accel_rps2: float, what: str,
                    tcp2flange: np.ndarray) -> None:
        """Refuse a moveJ to q (6,) rad whose speed or acceleration is too high or whose TCP ends outside the box.

        tcp2flange: 4x4, the tool the controller moves (``URArmConfig.tcp2flange()``): the box bounds
        the TCP, not the flange.
        """
        if not 0 < speed_rps <= self.max_joint_speed_rps:
            raise ArmFault(f"{what}: joint speed {speed_rps} rad/s exceeds {self.max_joint_speed_rps}",
                           code="envelope")
        if not 0 < accel_rps2 <= self.max_joint_accel_rps2:
            raise ArmFault(f"{what}: joint acceleration {accel_rps2} exceeds {self.max_joint_accel_rps2}",
                           code="envelope")
        self.check_pose(fk_pose(np.asarray(q, dtype=float), tcp2flange), what)

    def check_push(self, distance_m: float, force_n: float | None = None) -> None:
        if not 0 < distance_m <= self.max_push_distance_m:
            raise ArmFault(f"push distance {distance_m} m outside (0, {self.max_push_distance_m}] m", code="envelope")
        if force_n is not None and force_n > self.max_push_force_n:
            raise ArmFault(f"push force {force_n:.1f} N exceeds {self.max_push_force_n} N", code="force_limit")


@dataclass(frozen=True)
class URArmConfig:
    """One UR arm: where the shelf is, how it moves, and its limits."""

    #: 4x4 rigid transform from the shelf frame to the robot base frame (metres)
    shelf2base: np.ndarray = field(default_factory=lambda: DEFAULT_SHELF2BASE.copy())
    #: 3x3 rotation of the tool frame in the shelf frame for every approach (tool z into the shelf)
    tool2shelf: np.ndarray = field(default_factory=lambda: DEFAULT_TOOL2SHELF.copy())
    #: the TCP in the flange frame, UR pose [x, y, z, rx, ry, rz] (m, axis-angle), set with setTcp at connect
    #: (default: the simulated arm's 20 cm suction rod along flange z)
    tcp_pose_flange: tuple[float, ...] = (0.0, 0.0, 0.20, 0.0, 0.0, 0.0)
    #: mass of everything on the flange (rod, cup, hose fittings), kg, set with setPayload at connect
    payload_mass_kg: float = 0.3
    #: centre of gravity (x, y, z) of that payload in the flange frame, metres
    payload_cog_flange_m: tuple[float, float, float] = (0.0, 0.0, 0.08)
    #: mass of a grasped object, kg: added to the payload (at the TCP) from the grasp until the release
    grasped_object_mass_kg: float = 0.5
    #: the limits every command is checked against before it is sent
    envelope: SafetyEnvelope = field(default_factory=SafetyEnvelope)
    #: joint angles (6,) in radians of the home pose: where every remove ends, and ``arm check`` moves
    home_q: tuple[float, ...] = DEFAULT_HOME_Q
    #: joint angles (6,) in radians where a removed object is released; None: released after the pull-out
    drop_q: tuple[float, ...] | None = None
    #: digital output that switches the suction on while high: "standard:N" (N 0-7, control box) or "tool:N"
    #: (N 0-1, the tool flange's connector); None: no gripper
    gripper_output: str | None = None
    #: seconds to wait after switching the gripper output before moving on
    gripper_settle_s: float = 0.3
    #: after the touch's contact the cup presses this much further along the approach to seal, metres
    grasp_press_m: float = 0.005
    #: digital input of the vacuum switch (high = vacuum), an index of RTDE's actual_digital_input_bits:
    #: 0-7 standard, 8-15 configurable, 16-17 tool; None: no sensor, grasps are not checked
    vacuum_digital_in: int | None = None
    #: seconds after the press within which the vacuum switch must report vacuum, else ``grasp_failed``
    vacuum_timeout_s: float = 0.5
    #: TCP speed of the free moveL moves (approach, lift, pull out, retreat, retract), m/s
    move_speed_mps: float = 0.25
    #: TCP acceleration of every moveL and touch, m/s^2
    move_accel_mps2: float = 1.2
    #: joint speed of the moveJ moves (home, drop), rad/s
    joint_speed_rps: float = 1.0
    #: joint acceleration of the moveJ moves, rad/s^2
    joint_accel_rps2: float = 1.4
    #: speed of the touch (a moveL with contact detection) of a remove and of a push, m/s
    touch_speed_mps: float = 0.05
    #: TCP speed while pushing, m/s
    push_speed_mps: float = 0.05
    #: a remove approaches and pulls out this far in front of the shelf opening (shelf y), metres
    approach_clearance_m: float = 0.10
    #: the grasp pose (where the touch should stop) stands this far before the object's point, metres
    grasp_standoff_m: float = 0.02
    #: the remove's touch starts this far before the expected grasp pose (moveL there at move speed, unless the
    #: way is not known free that far: then the touch starts where it ends), metres
    remove_touch_start_m: float = 0.05
    #: a touch stopping more than this before the expected grasp pose met something else: ``blocked``
    remove_obstruction_m: float = 0.025
    #: a push's touch stopping more than this before the contact point met something in front of the pushed
    #: face (which stands about StateConfig.push_depth_m before the contact): ``blocked``, metres
    push_obstruction_m: float = 0.06
    #: lift after the grasp, metres
    lift_m: float = 0.03
    #: a push's transit and opening poses, height and standoff: the simulated arm's (``SimArmConfig.approach``)
    approach: ApproachSettings = field(default_factory=ApproachSettings)
    #: inner size of the compartment: a push's tool path must cross the shelf front inside its opening
    shelf: ShelfGeometry = field(default_factory=ShelfGeometry)
    #: ... at least this far from the opening's edges (the tool's radius and slack), metres
    opening_margin_m: float = 0.02
    #: turns of the tool about its own z axis (free for a suction rod; only the wrist moves), tried in this
    #: order for each of the approach's yaws and tilts until a plan passes every check, deg
    approach_rolls_deg: tuple[float, ...] = (0.0, 180.0, 90.0, -90.0)
    #: frequency of ur_rtde's receive and control interfaces, Hz; None: the controller's own (e-Series 500, CB3 125)
    rtde_frequency_hz: float | None = None
    #: seconds to wait for the ur_rtde client to connect before the fault ``lost_connection``
    connect_timeout_s: float = 15.0
    #: seconds a command may take at full speed before the fault ``timeout`` (scaled by the speed slider)
    command_timeout_s: float = 30.0
    #: seconds without new controller data before the fault ``stream_stopped``
    stream_timeout_s: float = 0.5
    #: seconds between the state snapshots the ur_rtde client sends
    state_period_s: float = 0.02
    #: the controller's RTDE watchdog (setWatchdog): without a kick for 1/this seconds it stops the program,
    #: so the arm stops if the ur_rtde client process dies or hangs; Hz, 0 switches it off
    watchdog_min_frequency_hz: float = 5.0
    #: deceleration of the stopL (m/s^2) or stopJ (rad/s^2) that ends an interrupted move (fault, jam, stop())
    stop_decel: float = 10.0
    #: seconds to wait for the dashboard's ``stop`` to show a stopped program before logging an unconfirmed halt
    halt_confirm_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        t = np.asarray(self.shelf2base, dtype=float)
        if (t.shape != (4, 4) or not np.allclose(t[3], [0, 0, 0, 1])
                or not np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6)):
            raise ValueError("URArmConfig.shelf2base: expected a 4x4 rigid transform")
        r = np.asarray(self.tool2shelf, dtype=float)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError("URArmConfig.tool2shelf: expected a 3x3 rotation")
        tcp = np.asarray(self.tcp_pose_flange, dtype=float)
        if tcp.shape != (6,) or not np.all(np.isfinite(tcp)) or np.linalg.norm(tcp[:3]) > 0.5:
            raise ValueError(f"URArmConfig.tcp_pose_flange: expected a UR pose [x, y, z, rx, ry, rz] of the TCP "
                             f"in the flange frame (m, axis-angle) within 0.5 m of the flange, got {tcp.tolist()}")
        cog = np.asarray(self.payload_cog_flange_m, dtype=float)
        # ur_rtde's control script reads a CoG of exactly (0, 0, 0) as "keep the current one".
        if (cog.shape != (3,) or not np.all(np.isfinite(cog)) or np.linalg.norm(cog) > 0.5
                or not np.any(cog != 0.0)):
            raise ValueError(f"URArmConfig.payload_cog_flange_m: expected (x, y, z) metres in the flange frame "
                             f"within 0.5 m of the flange, not all zero, got {cog.tolist()}")
        # A UR5e carries 5 kg; more is refused by the controller, and a wrong payload trips protective stops.
        for name in ("payload_mass_kg", "grasped_object_mass_kg"):
            if not 0.0 <= getattr(self, name) <= UR5E_MAX_PAYLOAD_KG:
                raise ValueError(f"URArmConfig.{name}: expected kg in [0, {UR5E_MAX_PAYLOAD_KG}], "
                                 f"got {getattr(self, name)}")
        if not self.watchdog_min_frequency_hz >= 0 or not self.stop_decel > 0 or not self.halt_confirm_timeout_s > 0:
            raise ValueError("URArmConfig: expected watchdog_min_frequency_hz >= 0 (0: off), stop_decel > 0 and "
                             f"halt_confirm_timeout_s > 0, got {self.watchdog_min_frequency_hz}, "
                             f"{self.stop_decel}, {self.halt_confirm_timeout_s}")
        if self.rtde_frequency_hz is not None and not 0 < self.rtde_frequency_hz <= 500:
            raise ValueError(f"URArmConfig.rtde_frequency_hz: expected Hz in (0, 500] or null (the controller's "
                             f"default), got {self.rtde_frequency_hz}")
        if self.payload_mass_kg + self.grasped_object_mass_kg > UR5E_MAX_PAYLOAD_KG:
            raise ValueError(f"URArmConfig: payload_mass_kg + grasped_object_mass_kg exceeds the UR5e's "
                             f"{UR5E_MAX_PAYLOAD_KG} kg")
        if self.gripper_output is not None:
            gripper_output_channel(self.gripper_output)
        if self.vacuum_digital_in is not None and not 0 <= self.vacuum_digital_in <= 17:
            raise ValueError(f"URArmConfig.vacuum_digital_in: expected an index of actual_digital_input_bits in "
                             f"[0, 17] (0-7 standard, 8-15 configurable, 16-17 tool) or null, "
                             f"got {self.vacuum_digital_in}")
        if not 0 <= self.grasp_press_m <= 0.02 or not self.vacuum_timeout_s > 0:
            raise ValueError(f"URArmConfig: expected grasp_press_m in [0, 0.02] m and vacuum_timeout_s > 0, "
                             f"got {self.grasp_press_m}, {self.vacuum_timeout_s}")
        for q_name in ("home_q", "drop_q"):
            q = getattr(self, q_name)
            if q is not None and len(q) != 6:
                raise ValueError(f"URArmConfig.{q_name}: expected 6 joint angles in radians, got {len(q)}")
        env = self.envelope
        env.check_linear(self.move_speed_mps, self.move_accel_mps2, "config move speed")
        env.check_linear(self.touch_speed_mps, self.move_accel_mps2, "config touch speed")
        env.check_linear(self.push_speed_mps, self.move_accel_mps2, "config push speed")
        env.check_joint(np.asarray(self.home_q), self.joint_speed_rps, self.joint_accel_rps2, "config home pose",
                        self.tcp2flange())
        if not 0 < self.remove_touch_start_m < env.max_touch_travel_m:
            raise ValueError(f"URArmConfig.remove_touch_start_m: expected in (0, envelope.max_touch_travel_m = "
                             f"{env.max_touch_travel_m}) m, got {self.remove_touch_start_m}")
        if not self.approach.push_standoff_m < env.max_touch_travel_m:
            raise ValueError(f"URArmConfig.approach.push_standoff_m: expected below envelope.max_touch_travel_m = "
                             f"{env.max_touch_travel_m} m (the touch must reach the contact), "
                             f"got {self.approach.push_standoff_m}")
        if not 0 <= self.opening_margin_m < 0.5 * min(self.shelf.width_m, self.shelf.height_m):
            raise ValueError(f"URArmConfig.opening_margin_m: expected in [0, half the opening), "
                             f"got {self.opening_margin_m}")
        if not (isinstance(self.approach_rolls_deg, tuple) and self.approach_rolls_deg
                and all(abs(r) <= 180.0 for r in self.approach_rolls_deg)):
            raise ValueError(f"URArmConfig.approach_rolls_deg: expected a non-empty tuple of angles within "
                             f"+-180 deg, got {self.approach_rolls_deg!r}")
        if not self.push_obstruction_m > self.approach.push_standoff_m:
            raise ValueError(f"URArmConfig.push_obstruction_m: expected more than approach.push_standoff_m = "
                             f"{self.approach.push_standoff_m} m (a touch meeting the face where it starts is no "
                             f"obstruction), got {self.push_obstruction_m}")
        if not 0 < self.remove_obstruction_m < self.remove_touch_start_m:
            raise ValueError(f"URArmConfig.remove_obstruction_m: expected in (0, remove_touch_start_m = "
                             f"{self.remove_touch_start_m}) m, got {self.remove_obstruction_m}")

    def tcp2flange(self) -> np.ndarray:
        """4x4 tcp2flange of ``tcp_pose_flange``: what the controller's fk adds to the flange."""
        return matrix_from_pose(np.asarray(self.tcp_pose_flange, dtype=float))

    def payload(self, holding: bool) -> tuple[float, list[float]]:
        """(mass kg, centre of gravity (3,) m in the flange frame) of the tool, with a grasped object if holding.

        The object's mass is taken at the TCP (the cup face): a simple estimate, good enough for the
        controller's dynamics at these speeds.
        """
        mass, cog = self.payload_mass_kg, np.asarray(self.payload_cog_flange_m, dtype=float)
        if holding and self.grasped_object_mass_kg > 0:
            extra = self.grasped_object_mass_kg
            cog = (mass * cog + extra * np.asarray(self.tcp_pose_flange[:3])) / (mass + extra)
            mass += extra
        return float(mass), cog.tolist()


#: gripper_output's kinds: the digital outputs of the control box and of the tool connector, and how many each has
GRIPPER_OUTPUTS = {"standard": 8, "tool": 2}


def gripper_output_channel(spec: str) -> tuple[str, int]:
    """("standard" | "tool", output number) of a ``gripper_output`` such as "standard:2" or "tool:0"."""
    kind, _, number = str(spec).partition(":")
    if kind not in GRIPPER_OUTPUTS or not number.isdigit() or int(number) >= GRIPPER_OUTPUTS[kind]:
        raise ValueError(f"URArmConfig.gripper_output: expected \"standard:N\" (N 0-7) or \"tool:N\" (N 0-1), "
                         f"got {spec!r}")
    return kind, int(number)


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


def arm_config_from_json(path: str) -> URArmConfig:
    """URArmConfig from a JSON file of its field names (``envelope``, ``approach``, ``shelf``: nested objects).

    The nested objects hold SafetyEnvelope, ApproachSettings and ShelfGeometry
    fields. Angles in the file are radians (``home_q``, ``drop_q``); ``shelf2base`` a
    4x4 nested list. Unknown keys are refused with their names.
    """
    try:
        data = json.loads(Path(path).read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad UTF-8 or JSON, a 5000-digit number
        raise ValueError(f"{path}: cannot read arm config ({_shown(exc)})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object of URArmConfig fields")
    fields = {f.name for f in dataclasses.fields(URArmConfig)}
    if "gripper_digital_out" in data:
        raise ValueError(f"{path}: gripper_digital_out was replaced by gripper_output: write "
                         f"\"gripper_output\": \"standard:{data['gripper_digital_out']}\" (or \"tool:N\")")
    unknown = set(data) - fields
    parts = {}
    for key, cls in _NESTED.items():
        part = data.pop(key, {})
        if not isinstance(part, dict):
            raise ValueError(f"{path}: {key}: expected a JSON object of {cls.__name__} fields")
        unknown |= {f"{key}.{k}" for k in set(part) - {f.name for f in dataclasses.fields(cls)}}
        parts[key] = part
    if unknown:
        nested = "; ".join(f"in {key}: {', '.join(sorted(f.name for f in dataclasses.fields(cls)))}"
                           for key, cls in _NESTED.items())
        raise ValueError(f"{path}: unknown arm config keys {sorted(unknown)}; valid: {', '.join(sorted(fields))}; "
                         f"{nested}")
    for key, shape in (("shelf2base", (4, 4)), ("tool2shelf", (3, 3))):
        if key in data:
            data[key] = np.array(_numbers(path, key, data[key], shape))
    for key in ("home_q", "drop_q", "tcp_pose_flange", "payload_cog_flange_m", "approach_rolls_deg"):
        if data.get(key) is not None:
            data[key] = _numbers(path, key, data[key])
    for name, part, keys in (("envelope", parts["envelope"], ("workspace_min_base", "workspace_max_base")),
                             ("approach", parts["approach"], ("yaws_deg", "pitches_deg"))):
        for key in keys:
            if key in part:
                part[key] = _numbers(path, f"{name}.{key}", part[key])
    try:
        return URArmConfig(**{key: cls(**parts[key]) for key, cls in _NESTED.items()}, **data)
    except (ValueError, ArmFault, TypeError, OverflowError) as exc:  # OverflowError: a 400-digit integer
        raise ValueError(f"{path}: {exc}") from None


def _numbers(path: str, key: str, value: object, shape: tuple[int, int] | None = None) -> tuple:
    """A JSON list of numbers (or, with ``shape``, rows x cols nested lists) as a tuple of floats (of tuples).

    Raises ValueError naming the file and key for anything else: a string, a ragged matrix, an integer
    too large for a float.
    """
    rows = value if shape is not None and isinstance(value, list) else [value]
    expected = f"{shape[0]}x{shape[1]} nested lists of numbers" if shape else "a list of numbers"
    if shape is not None and len(rows) != shape[0]:
        raise ValueError(f"{path}: {key}: expected {expected}, got {_shown(value)}")
    out = []
    for row in rows:
        if not isinstance(row, list) or (shape is not None and len(row) != shape[1]) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
            raise ValueError(f"{path}: {key}: expected {expected}, got {_shown(value)}")
        try:
            out.append(tuple(float(v) for v in row))
        except OverflowError:
            raise ValueError(f"{path}: {key}: expected {expected} within float range, got {_shown(value)}") from None
    return tuple(out) if shape is not None else out[0]


def _shown(value: object, limit: int = 80) -> str:
    """``value`` for a message, cut to ``limit`` characters (a fuzzed file may hold megabytes in one field)."""
    text = str(value) if isinstance(value, Exception) else repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


#: URArmConfig fields that are dataclasses of their own, read from nested JSON objects
_NESTED = {"envelope": SafetyEnvelope, "approach": ApproachSettings, "shelf": ShelfGeometry}
