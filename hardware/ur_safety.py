"""What a UR controller's start-up and safety reports mean: safety status bits, robot modes, versions.

Pure functions and tables, standard library only (``fault_from_state`` imports
``ArmFault`` when called): both the driver
(``hardware.ur_channel``, ``hardware.ur_arm``) and its ur_rtde child (``hardware.rtde_worker``) read
them. Bit numbers and mode codes are those of UR's RTDE guide
(``safety_status_bits``, ``robot_mode``).
"""

from __future__ import annotations

import re

#: safety_status_bits: the bits that stop the arm, most specific first, with the ArmFault code and text of each.
#: Bit 10 ("stopped due to safety") accompanies every stop, so it comes last.
SAFETY_STOP_BITS = (
    (5, "system_emergency_stop", "system emergency stop (an emergency-stop input of the cell)"),
    (6, "emergency_stop", "robot emergency stop (the teach pendant's or the robot's button)"),
    (7, "emergency_stop", "emergency stop"),
    (8, "safety_violation", "safety violation (a safety limit was exceeded; restart safety)"),
    (9, "safety_fault", "safety fault (the safety system found a fault; restart safety)"),
    (4, "safeguard_stop", "safeguard stop (a safeguard input opened: a light curtain, a door)"),
    (2, "protective_stop", "protective stop"),
    (3, "recovery_mode", "recovery mode (a joint is past its limits: move it back on the teach pendant)"),
    (10, "safety_stop", "stopped by the safety system"),
)
#: safety_status_bits: the robot runs with reduced limits (a reduced-mode plane or input); not a stop
REDUCED_BIT = 1

#: the dashboard's ``safetystatus`` names and the ArmFault code of each; NORMAL and REDUCED let the arm connect
SAFETY_STATUS_CODES = {
    "PROTECTIVE_STOP": "protective_stop", "SAFEGUARD_STOP": "safeguard_stop",
    "SYSTEM_EMERGENCY_STOP": "system_emergency_stop", "ROBOT_EMERGENCY_STOP": "emergency_stop",
    "VIOLATION": "safety_violation", "FAULT": "safety_fault", "RECOVERY": "recovery_mode",
    "AUTOMATIC_MODE_SAFEGUARD_STOP": "safeguard_stop", "SYSTEM_THREE_POSITION_ENABLING_STOP": "safeguard_stop",
}
SAFETY_STATUS_RUNNABLE = ("NORMAL", "REDUCED")

#: robot_mode of RTDE: the arm is powered, the brakes released, ready to move
ROBOT_MODE_RUNNING = 7
#: runtime_state of RTDE: a program (ur_rtde's control script) is playing
RUNTIME_PLAYING = 2
#: the first PolyScope (e-Series) whose dashboard answers ``is in remote control``
REMOTE_QUERY_MIN_VERSION = (5, 6)
#: the first PolyScope releases (e-Series, CB3) whose control script answers getInverseKinematicsHasSolution
IK_QUERY_MIN_VERSION_ESERIES, IK_QUERY_MIN_VERSION_CB3 = (5, 10), (3, 15)
#: ArmFault codes of a target the controller refuses before anything is sent (``target_refusal``): no joints
#: reach the pose (getInverseKinematicsHasSolution), or it lies beyond the installation's safety planes,
#: tool-position or joint limits (isPoseWithinSafetyLimits / isJointsWithinSafetyLimits)
NO_IK_SOLUTION, BEYOND_SAFETY_LIMITS = "no_ik_solution", "safety_limits"
#: ur_rtde's default RTDE frequency (frequency -1): 500 Hz on e-Series (PolyScope 5), 125 Hz on CB3 (3.x), Hz
RTDE_DEFAULT_HZ_ESERIES, RTDE_DEFAULT_HZ_CB3 = 500.0, 125.0


def safety_fault(bits: int) -> tuple[str, str] | None:
    """(ArmFault code, text) of the stop safety_status_bits shows, None while the arm may move."""
    for bit, code, text in SAFETY_STOP_BITS:
        if bits >> bit & 1:
            return code, text
    return None


def is_reduced(bits: int) -> bool:
    """True when safety_status_bits show reduced mode."""
    return bool(bits >> REDUCED_BIT & 1)


def power_on_hint(host: str) -> str:
    """What an operator does about an arm that is powered off or idle."""
    return f"power it on and release the brakes: clutter-search arm power-on ur:{host}"


def polyscope_version(reply: str) -> tuple[int, ...] | None:
    """The version numbers in the dashboard's ``PolyscopeVersion`` reply ("URSoftware 5.11.1.108318 (...)")."""
    m = re.search(r"(\d+)\.(\d+)(?:\.(\d+))?", reply)
    return tuple(int(g) for g in m.groups() if g is not None) if m else None


def remote_query_supported(version: tuple[int, ...] | None) -> bool:
    """Whether the dashboard answers ``is in remote control`` (PolyScope 5.6 and later)."""
    return version is not None and version[:2] >= REMOTE_QUERY_MIN_VERSION


def ik_query_supported(version: tuple[int, ...] | None) -> bool:
    """Whether ur_rtde's control script answers getInverseKinematicsHasSolution (PolyScope 5.10 / 3.15 on)."""
    if version is None:
        return False
    first = IK_QUERY_MIN_VERSION_ESERIES if version[0] >= 5 else IK_QUERY_MIN_VERSION_CB3
    return version[:2] >= first


def target_refusal(kind: str, value, note: str, has_ik: bool | None, within_limits: bool):
    """The ArmFault for a target the controller refuses, None if it accepts it (pure).

    kind: ``pose`` (value a UR pose (6,) of the TCP in base, m and axis-angle) or ``joints`` (value (6,) rad).
    has_ik: getInverseKinematicsHasSolution's answer for a pose (None: not asked); within_limits:
    isPoseWithinSafetyLimits' / isJointsWithinSafetyLimits'. note: the plan step's.
    """
    from clutter_search.interfaces import ArmFault

    shown = [round(float(v), 3) for v in value]
    what = f"TCP pose {shown} (base, m and axis-angle)" if kind == "pose" else f"joints {shown} rad"
    if has_ik is False:
        return ArmFault(f"{note}: the controller finds no inverse kinematics solution for the {what}",
                        code=NO_IK_SOLUTION)
    if not within_limits:
        return ArmFault(f"{note}: the controller reports the {what} beyond its safety limits (safety planes, "
                        "tool position or joint limits of the installation)", code=BEYOND_SAFETY_LIMITS)
    return None


def default_rtde_frequency_hz(version: tuple[int, ...] | None) -> float:
    """The frequency ur_rtde picks when given -1: the controller's own (e-Series 500 Hz, CB3 125 Hz)."""
    return RTDE_DEFAULT_HZ_ESERIES if version is not None and version[0] >= 5 else RTDE_DEFAULT_HZ_CB3


def fault_from_state(state: dict, envelope, *, check_workspace: bool = True):
    """The ArmFault a controller state snapshot shows, if any (pure; see hardware.rtde_worker._snapshot).

    envelope: the ``SafetyEnvelope`` whose workspace box the TCP must stay in.
    check_workspace: also fault a TCP outside that box (off until the driver's tool is set and
    confirmed, and while backing out of the shelf, which may start outside it).
    """
    from clutter_search.interfaces import ArmFault

    if not state["connected"]:
        return ArmFault("lost connection to the controller (RTDE disconnected)", code="lost_connection")
    # The safety cause before the halted program it leaves behind (the snapshot reads the runtime state first).
    stop = safety_fault(state["safety_bits"])
    if stop is not None:
        return ArmFault(stop[1], code=stop[0])
    if state["robot_mode"] != ROBOT_MODE_RUNNING:
        return ArmFault(f"robot mode {state['robot_mode']}, not RUNNING ({ROBOT_MODE_RUNNING})", code="not_running")
    if state["remote"] is False:
        return ArmFault("controller is not in remote control", code="not_remote")
    if state["runtime_state"] != RUNTIME_PLAYING:
        return ArmFault(f"control program is not running (runtime state {state['runtime_state']})",
                        code="program_stopped")
    if not check_workspace:
        return None
    p = state["pose"][:3]
    # A little slack: the TCP overshoots a limit-touching target by servo noise.
    lo = [v - 0.01 for v in envelope.workspace_min_base]
    hi = [v + 0.01 for v in envelope.workspace_max_base]
    if any(v < low or v > high for v, low, high in zip(p, lo, hi)):
        return ArmFault(f"TCP left the workspace at {[round(v, 3) for v in p]} m", code="envelope")
    return None
