"""UR5e kinematics and rotation/pose conversions, numpy only (sim and hardware share it).

Frames: ``base`` is DH frame 0, the frame a UR controller reports poses in
(z up along the shoulder-pan axis); ``flange`` is DH frame 6 (z out of the
tool flange); ``tcp`` is a frame fixed on the flange (``tcp2flange``).
Transforms are named ``a2b``: a 4x4 float64 that maps points in frame a to
frame b. Joint vectors are (6,) float64 radians; lengths are metres.

A UR pose is ``[x, y, z, rx, ry, rz]``: the position of the TCP in ``base``
(metres) and its orientation as an axis-angle rotation vector (radians,
angle in [0, pi]), as RTDE reports ``actual_TCP_pose``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DHParameters:
    """Standard Denavit-Hartenberg parameters of a 6-joint arm.

    Link i is ``Rz(q_i) Tz(d_m[i]) Tx(a_m[i]) Rx(alpha_rad[i])``: it maps DH
    frame i+1 into DH frame i. Lengths in metres, angles in radians.
    """

    d_m: tuple[float, float, float, float, float, float]
    a_m: tuple[float, float, float, float, float, float]
    alpha_rad: tuple[float, float, float, float, float, float]


#: Official UR5e DH parameters (Universal Robots, "DH parameters for
#: calculations of kinematics and dynamics").
UR5E_DH = DHParameters(
    d_m=(0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    a_m=(0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    alpha_rad=(math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
)
#: A tucked, tool-down configuration (6,) rad: the UR emulator's start pose and the driver's default home.
UR5E_HOME_Q = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])


# --------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def matrix_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """3x3 float64 rotation matrix of an axis-angle vector (3,) in radians (Rodrigues)."""
    v = np.asarray(rotvec, dtype=float).reshape(3)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        # first order: exact to rounding for such small angles
        return np.eye(3) + _skew(v)
    k = _skew(v / angle)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def rotvec_from_matrix(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) radians, angle in [0, pi], of a 3x3 rotation matrix.

    Accurate near 0 (atan2 instead of arccos) and near pi (axis from the
    symmetric part, its sign from the skew part; at exactly pi either sign).
    """
    r = np.asarray(r, dtype=float)
    skew2 = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])  # 2 sin(angle) axis
    sin = 0.5 * float(np.linalg.norm(skew2))
    cos = 0.5 * (float(np.trace(r)) - 1.0)
    angle = math.atan2(sin, cos)
    if cos >= 0.0:
        scale = 0.5 * angle / sin if sin > 1e-300 else 0.5
        return skew2 * scale
    # (R + R^T)/2 - cos I = (1 - cos) k k^T; its largest column is the best-conditioned axis
    kkt = (0.5 * (r + r.T) - cos * np.eye(3)) / (1.0 - cos)
    i = int(np.argmax(np.diag(kkt)))
    axis = kkt[:, i] / math.sqrt(max(kkt[i, i], 1e-300))
    axis /= np.linalg.norm(axis)
    if float(axis @ skew2) < 0.0:
        axis = -axis
    return axis * angle


def rotation_error(r_actual: np.ndarray, r_target: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) rad, in the frame both 3x3 rotations are given in, taking r_actual to r_target."""
    return rotvec_from_matrix(np.asarray(r_target) @ np.asarray(r_actual).T)


def interpolate_rotation(r_start: np.ndarray, r_goal: np.ndarray, s: float) -> np.ndarray:
    """3x3 rotation a fraction s in [0, 1] of the way from r_start to r_goal (about one fixed axis)."""
    return matrix_from_rotvec(s * rotation_error(r_start, r_goal)) @ r_start


def quat_from_matrix(r: np.ndarray) -> list[float]:
    """Unit quaternion [x, y, z, w] (pybullet's order) of a 3x3 rotation matrix."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    return q


def matrix_from_quat(quat: np.ndarray) -> np.ndarray:
    """3x3 float64 rotation matrix of a quaternion [x, y, z, w] (normalised here)."""
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# --------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------


def matrix_from_pose(pose: np.ndarray) -> np.ndarray:
    """4x4 float64 tcp2base of a UR pose (6,): metres and an axis-angle vector in radians."""
    pose = np.asarray(pose, dtype=float)
    t = np.eye(4)
    t[:3, :3] = matrix_from_rotvec(pose[3:6])
    t[:3, 3] = pose[:3]
    return t


def pose_from_matrix(tcp2base: np.ndarray) -> np.ndarray:
    """UR pose (6,) float64 [x, y, z, rx, ry, rz] (metres, radians) of a 4x4 tcp2base."""
    return np.concatenate([tcp2base[:3, 3], rotvec_from_matrix(tcp2base[:3, :3])])


def matrix_from_pos_quat(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """4x4 float64 transform of a position (3,) and a quaternion [x, y, z, w], as pybullet reports them."""
    t = np.eye(4)
    t[:3, :3] = matrix_from_quat(quat)
    t[:3, 3] = pos
    return t


def transform_error(actual2base: np.ndarray, target2base: np.ndarray) -> np.ndarray:
    """(6,) error of 4x4 actual2base against target2base, both in base.

    [:3] is target - actual position (metres), [3:] the base-frame
    axis-angle vector (radians) taking the actual to the target orientation.
    """
    return np.concatenate(
        [target2base[:3, 3] - actual2base[:3, 3], rotation_error(actual2base[:3, :3], target2base[:3, :3])]
    )


# --------------------------------------------------------------------------
# Forward kinematics, Jacobian, damped least-squares IK
# --------------------------------------------------------------------------


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, 4x4 float64 (rad, metres)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fk_frames(q: np.ndarray, dh: DHParameters = UR5E_DH) -> list[np.ndarray]:
    """DH frames 0..6 in base (seven 4x4 float64 frame2base) for joints q (6,) rad."""
    frames = [np.eye(4)]
    for theta, d, a, alpha in zip(q, dh.d_m, dh.a_m, dh.alpha_rad):
        frames.append(frames[-1] @ dh_transform(float(theta), d, a, alpha))
    return frames


def fk_dh(q: np.ndarray, dh: DHParameters = UR5E_DH) -> np.ndarray:
    """4x4 float64 flange2base (the flange pose in base) for joints q (6,) rad."""
    return fk_frames(q, dh)[-1]


def fk_pose(q: np.ndarray, tcp2flange: np.ndarray | None = None, dh: DHParameters = UR5E_DH) -> np.ndarray:
    """UR pose (6,) of the TCP in base for joints q (6,) rad; tcp2flange 4x4, default the flange itself."""
    t = fk_dh(q, dh)
    return pose_from_matrix(t if tcp2flange is None else t @ tcp2flange)


def jacobian(q: np.ndarray, tcp2flange: np.ndarray | None = None, dh: DHParameters = UR5E_DH) -> np.ndarray:
    """Geometric Jacobian 6x6 of the TCP in base for joints q (6,) rad.

    Rows 0-2: TCP linear velocity (m/s per rad/s); rows 3-5: angular
    velocity (rad/s per rad/s), both in base; column j is joint j.
    """
    return _jacobian_of_frames(fk_frames(q, dh), tcp2flange)


def _jacobian_of_frames(frames: list[np.ndarray], tcp2flange: np.ndarray | None) -> np.ndarray:
    """:func:`jacobian` from the seven DH frames of :func:`fk_frames` (one cross product for all six columns)."""
    tcp2base = frames[-1] if tcp2flange is None else frames[-1] @ tcp2flange
    axes = np.stack(frames[:6])[:, :3, :]
    z = axes[:, :, 2]
    jac = np.empty((6, 6))
    jac[:3] = np.cross(z, tcp2base[:3, 3] - axes[:, :, 3]).T
    jac[3:] = z.T
    return jac


def ik_dls(
    q: np.ndarray,
    target2base: np.ndarray,
    *,
    tcp2flange: np.ndarray | None = None,
    dh: DHParameters = UR5E_DH,
    iterations: int = 30,
    damping: float = 1e-4,
    tol: float = 1e-9,
) -> np.ndarray:
    """Joints (6,) rad nearer to the TCP pose target2base (4x4, base), by damped least squares from q.

    Stops after ``iterations`` steps or once the error (see
    :func:`transform_error`) has a norm below ``tol``; does not wrap angles
    or check joint limits.
    """
    q = np.array(q, dtype=float)
    for _ in range(iterations):
        frames = fk_frames(q, dh)
        t = frames[-1]
        err = transform_error(t if tcp2flange is None else t @ tcp2flange, target2base)
        if np.linalg.norm(err) < tol:
            break
        jac = _jacobian_of_frames(frames, tcp2flange)
        q += jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
    return q


def ik_solutions(target2base: np.ndarray, *, tcp2flange: np.ndarray | None = None,
                 dh: DHParameters = UR5E_DH) -> list[np.ndarray]:
    """Every joint solution (up to 8, each (6,) rad in (-pi, pi]) placing the TCP at target2base (4x4, base).

    Closed form for arms with the UR's geometry (three parallel middle axes,
    a spherical-offset wrist; Hawkins 2013, "Analytic inverse kinematics for
    the Universal Robots UR-5/UR-10 arms"). Empty when the pose is out of
    reach. At the wrist singularity (joint 5 at 0 or pi) joints 4 and 6 turn
    about one axis: joint 6 is then set to 0.
    """
    flange = np.asarray(target2base, dtype=float)
    if tcp2flange is not None:
        flange = flange @ np.linalg.inv(tcp2flange)
    d1, _, _, d4, d5, d6 = dh.d_m
    _, a2, a3, _, _, _ = dh.a_m
    wrist = flange @ np.array([0.0, 0.0, -d6, 1.0])  # origin of DH frame 5
    reach = math.hypot(wrist[0], wrist[1])
    if reach < abs(d4):
        return []
    base2flange = np.linalg.inv(flange)
    solutions = []
    for shoulder in (1.0, -1.0):
        q1 = math.atan2(wrist[1], wrist[0]) + shoulder * math.acos(d4 / reach) + math.pi / 2
        c1, s1 = math.cos(q1), math.sin(q1)
        c5 = (flange[0, 3] * s1 - flange[1, 3] * c1 - d4) / d6
        if abs(c5) > 1.0:
            continue
        for wrist_sign in (1.0, -1.0):
            q5 = wrist_sign * math.acos(c5)
            s5 = math.sin(q5)
            q6 = 0.0 if abs(s5) < 1e-12 else math.atan2(
                (-base2flange[1, 0] * s1 + base2flange[1, 1] * c1) / s5,
                (base2flange[0, 0] * s1 - base2flange[0, 1] * c1) / s5)
            t14 = (np.linalg.inv(dh_transform(q1, d1, 0.0, dh.alpha_rad[0])) @ flange
                   @ np.linalg.inv(dh_transform(q5, d5, 0.0, dh.alpha_rad[4]) @ dh_transform(q6, d6, 0.0, 0.0)))
            x, y = t14[0, 3], t14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0:
                continue
            for elbow in (1.0, -1.0):
                q3 = elbow * math.acos(c3)
                q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                t34 = np.linalg.inv(dh_transform(q2, 0.0, a2, 0.0) @ dh_transform(q3, 0.0, a3, 0.0)) @ t14
                q4 = math.atan2(t34[1, 0], t34[0, 0])
                q = np.array([q1, q2, q3, q4, q5, q6])
                solutions.append((q + math.pi) % (2 * math.pi) - math.pi)
    return solutions


def ik_nearest(q_ref: np.ndarray, target2base: np.ndarray, *, tcp2flange: np.ndarray | None = None,
               joint_limit_rad: float = 2 * math.pi, dh: DHParameters = UR5E_DH) -> np.ndarray | None:
    """The joint solution (6,) rad for target2base (4x4, base) nearest to q_ref (6,) rad, or None if out of reach.

    Each joint of each closed-form solution is shifted by whole turns to lie
    nearest q_ref's within +-joint_limit_rad (a UR joint turns +-2 pi); the
    solution with the smallest largest joint change wins, as a moveJ to it
    is then the shortest.
    """
    ref = np.asarray(q_ref, dtype=float)
    best, best_cost = None, math.inf
    for q in ik_solutions(target2base, tcp2flange=tcp2flange, dh=dh):
        q = q + 2 * math.pi * np.round((ref - q) / (2 * math.pi))
        q = np.where(q > joint_limit_rad, q - 2 * math.pi, np.where(q < -joint_limit_rad, q + 2 * math.pi, q))
        cost = float(np.max(np.abs(q - ref)))
        if cost < best_cost:
            best, best_cost = q, cost
    return best
