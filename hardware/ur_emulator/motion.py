"""How the emulated UR5e moves: joint and TCP-linear interpolation, and what it meets.

Moves interpolate at the commanded speed; joints and the TCP pose stay
consistent with UR5e forward kinematics and the controller's TCP offset
(``ControllerState.tcp2flange``: ActualTCPPose is the flange pose times
the offset) through a damped-least-squares IK step. Contact is a surface
``contact_distance_m`` along the touch from where the touch started: a
``moveUntilContact`` stops there, and so does a moveL while contact
detection runs (``startContactDetection``). An obstacle nobody told the
arm about is a box in space (``obstacle_box_base``): a linear move under
contact detection stops where the TCP meets it (a contact), any other move
meeting it is a collision (the robot makes it a protective stop), so a
move at move speed into it is told apart from a touch. Pushing on after a contact
reads a TCP force against the motion: ``push_force_n``, growing by
``jam_stiffness_n_per_m`` per metre pushed (a jammed object), plus
``push_lateral_n`` across the motion. The F/T sensor adds ``ft_bias`` to
every reading until ``zeroFtSensor`` subtracts the reading at that moment.
Frames and units as UR's: poses ``[x, y, z, rx, ry, rz]`` in base (metres,
axis-angle), joints in radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from clutter_search.kinematics import (
    fk_pose,
    ik_dls,
    interpolate_rotation,
    matrix_from_pose,
    rotvec_from_matrix,
    transform_error,
)

if TYPE_CHECKING:
    from hardware.ur_emulator.robot import ControllerState

#: a speed-until-contact travelling this far without contact ends in a protective stop, metres
RUNAWAY_M = 1.0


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
    #: the commanded speed, m/s (linear) or rad/s (joint): what a contact or collision is met at
    speed: float = 0.0


def tcp_pose(st: ControllerState, q: np.ndarray) -> np.ndarray:
    """UR pose (6,) of the controller's TCP for joints q (6,) rad."""
    return fk_pose(q, st.tcp2flange)


def ik_step(st: ControllerState, q: np.ndarray, target_pose: np.ndarray, iterations: int) -> np.ndarray:
    """Joints (6,) rad nearer to the TCP pose target_pose (6,): damped least squares from q."""
    return ik_dls(q, matrix_from_pose(target_pose), tcp2flange=st.tcp2flange, iterations=iterations,
                  damping=1e-3, tol=1e-7)


def plan_motion(st: ControllerState, kind: str, target: np.ndarray, speed: float, is_async: bool,
                min_duration_s: float) -> Motion:
    """A joint (target (6,) rad) or linear (target (6,) TCP pose) move from the current state at speed."""
    if kind == "joint":
        duration = float(np.max(np.abs(target - st.q))) / max(speed, 1e-6)
        st.in_contact_dir = None
    else:
        err = transform_error(matrix_from_pose(st.pose), matrix_from_pose(target))
        duration = max(float(np.linalg.norm(err[:3])) / max(speed, 1e-6), float(np.linalg.norm(err[3:])) / 1.0)
        move_dir = err[:3] / (np.linalg.norm(err[:3]) + 1e-12)
        if st.in_contact_dir is not None and float(move_dir @ st.in_contact_dir) < 0.0:
            st.in_contact_dir = None
    return Motion(kind, st.q.copy(), st.pose.copy(), target=target, duration_s=max(duration, min_duration_s),
                  is_async=is_async, speed=float(speed))


def step_motion(st: ControllerState, m: Motion, dt: float) -> str | None:
    """Advance a move by dt seconds: None while it goes on, else ``done``, ``contact``, ``collision`` or
    ``runaway``."""
    m.elapsed_s += dt
    prev = st.pose.copy()
    if m.kind == "contact":
        return _step_until_contact(st, m, dt)
    s = min(1.0, m.elapsed_s / m.duration_s)
    if m.kind == "joint":
        st.q = m.start_q + s * (m.target - m.start_q)
        st.pose = tcp_pose(st, st.q)
        if _inside_obstacle(st, st.pose[:3]):
            _hold(st)
            return "collision"
    else:
        enter = _obstacle_entry(st, m.start_pose[:3], m.target[:3])
        if enter is not None and s >= enter:
            s = enter  # the TCP stops at the obstacle's surface
        r = interpolate_rotation(matrix_from_pose(m.start_pose)[:3, :3], matrix_from_pose(m.target)[:3, :3], s)
        st.pose = np.concatenate([m.start_pose[:3] + s * (m.target[:3] - m.start_pose[:3]), rotvec_from_matrix(r)])
        if enter is not None and s >= enter:
            _hold(st)
            if st.contact_detect is None:
                return "collision"
            way = m.target[:3] - m.start_pose[:3]
            st.in_contact_dir = way / (np.linalg.norm(way) + 1e-12)
            st.contact_detect = None
            st.contact_step_back = 1
            return "contact"
        if _detected_contact(st, m):
            st.q = ik_step(st, st.q, st.pose, iterations=20)
            st.tcp_speed = np.zeros(6)
            st.tcp_force = np.zeros(6)
            return "contact"
        st.q = ik_step(st, st.q, st.pose, iterations=1 if s < 1.0 else 20)
    st.tcp_speed = np.concatenate([(st.pose[:3] - prev[:3]) / dt, np.zeros(3)])
    st.tcp_force = _push_force(st, m) if m.kind == "linear" and s < 1.0 else np.zeros(6)
    if s >= 1.0:
        st.tcp_speed = np.zeros(6)
        st.qd = np.zeros(6)
        return "done"
    return None


def _hold(st: ControllerState) -> None:
    """Stop the arm where it is: the joints solved for st.pose, no speed, no force."""
    st.q = ik_step(st, st.q, st.pose, iterations=20)
    st.tcp_speed = np.zeros(6)
    st.tcp_force = np.zeros(6)
    st.qd = np.zeros(6)


def _inside_obstacle(st: ControllerState, point: np.ndarray) -> bool:
    """Whether point (3,) m in base lies strictly inside ``obstacle_box_base``."""
    if st.obstacle_box_base is None:
        return False
    lo, hi = (np.asarray(corner, dtype=float) for corner in st.obstacle_box_base)
    return bool(np.all(point > lo + 1e-9) and np.all(point < hi - 1e-9))


def _obstacle_entry(st: ControllerState, start: np.ndarray, end: np.ndarray) -> float | None:
    """The fraction s in [0, 1] of the straight TCP path start -> end (3,) m in base where it enters
    ``obstacle_box_base``, or None if it does not pass through the box (a path leaving its surface does not)."""
    if st.obstacle_box_base is None:
        return None
    lo, hi = (np.asarray(corner, dtype=float) for corner in st.obstacle_box_base)
    step = end - start
    t_in, t_out = 0.0, 1.0
    for axis in range(3):
        if abs(step[axis]) < 1e-12:
            if not lo[axis] < start[axis] < hi[axis]:
                return None
            continue
        t1, t2 = sorted(((lo[axis] - start[axis]) / step[axis], (hi[axis] - start[axis]) / step[axis]))
        t_in, t_out = max(t_in, t1), min(t_out, t2)
    return t_in if t_out > t_in + 1e-9 else None


def _step_until_contact(st: ControllerState, m: Motion, dt: float) -> str | None:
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
    st.q = ik_step(st, st.q, st.pose, iterations=1)
    st.tcp_speed = m.velocity.copy()
    if st.contact_distance_m is not None and m.travelled_m >= st.contact_distance_m:
        st.in_contact_dir = m.velocity[:3] / (np.linalg.norm(m.velocity[:3]) + 1e-12)
        st.tcp_speed = np.zeros(6)
        return "done"
    return "runaway" if m.travelled_m > RUNAWAY_M else None


def _detected_contact(st: ControllerState, m: Motion) -> bool:
    """Contact detection on a linear move: clip st.pose to the surface and end detection when it is reached."""
    if st.contact_detect is None or st.contact_distance_m is None:
        return False
    d = np.asarray(st.contact_detect, dtype=float)[:3]
    if np.linalg.norm(d) < 1e-9:  # all zeros: ur_rtde's "detect along the TCP's motion"
        d = m.target[:3] - m.start_pose[:3]
    d = d / (np.linalg.norm(d) + 1e-12)
    moved = st.pose[:3] - m.start_pose[:3]
    along = float(moved @ d)
    if along < st.contact_distance_m:
        return False
    st.pose = np.concatenate([m.start_pose[:3] + moved * (st.contact_distance_m / along), st.pose[3:]])
    st.in_contact_dir = d
    st.contact_detect = None
    st.contact_step_back = 1
    return True


def _push_force(st: ControllerState, m: Motion) -> np.ndarray:
    """The contact wrench (6,) while a linear move pushes on after a contact; zeros out of contact."""
    d = st.in_contact_dir
    if d is None:
        return np.zeros(6)
    pushed = max(0.0, float((st.pose[:3] - m.start_pose[:3]) @ d))
    along = st.push_force_n + st.jam_stiffness_n_per_m * pushed
    across = np.array([0.0, 0.0, 1.0]) - d * d[2]
    across = across / np.linalg.norm(across) if np.linalg.norm(across) > 1e-6 else np.array([1.0, 0.0, 0.0])
    return np.concatenate([-d * along + across * st.push_lateral_n, np.zeros(3)])
