"""UR5e kinematics from the official DH parameters, and a URDF built from them.

The URDF is generated, not copied: each joint's origin is the DH transform
``Tz(d) Tx(a) Rx(alpha)`` of the link before it, so pybullet's forward
kinematics of the ``flange`` link equals
:func:`clutter_search.kinematics.fk_dh` exactly. Frames (as there): ``base``
is DH frame 0 (the frame a real UR controller reports poses in), ``flange``
is DH frame 6; the suction tool is a cylinder on the flange along
its z axis and ``tcp`` is the centre of the cup's face.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clutter_search.atomic_io import atomic_write
from clutter_search.kinematics import UR5E_DH, dh_transform, fk_dh, ik_dls, quat_from_matrix, rotation_error

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
# UR5e data sheet: +-360 deg on every joint except the elbow (+-180 deg,
# as in ur_description), 180 deg/s on every joint, 150 Nm (size-3 joints)
# and 28 Nm (size-1 wrist joints).
JOINT_LOWER = np.array([-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi])
JOINT_UPPER = -JOINT_LOWER
JOINT_VEL_MAX = np.full(6, math.pi)
JOINT_EFFORT_MAX = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])

# Link masses (kg) and centres of mass in DH frame i (metres), UR's published
# dynamics parameters for the UR5e; index 0 is the fixed base.
LINK_MASS = np.array([4.0, 3.761, 8.058, 2.846, 1.37, 1.3, 0.365])
_COM_DH = np.array(
    [
        [0.0, -0.02561, 0.00193],
        [0.2125, 0.0, 0.11336],
        [0.15, 0.0, 0.0265],
        [0.0, -0.0018, 0.01634],
        [0.0, 0.0018, 0.01634],
        [0.0, 0.0, -0.001159],
    ]
)
LINK_NAMES = (
    "base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"
)


@dataclass(frozen=True)
class ToolGeometry:
    """The suction tool: a cylinder on the flange, along the flange z axis."""

    radius_m: float = 0.02
    length_m: float = 0.06
    mass_kg: float = 0.1


def tcp2flange(tool: ToolGeometry) -> np.ndarray:
    """tcp2flange, 4x4 float64: the cup face centre, ``length_m`` along flange z."""
    t = np.eye(4)
    t[2, 3] = tool.length_m
    return t


def fk_tcp(q: np.ndarray, tool: ToolGeometry) -> np.ndarray:
    """tcp2base, 4x4 float64, for joint angles q (6,) in radians."""
    return fk_dh(q) @ tcp2flange(tool)


# --------------------------------------------------------------------------
# URDF
# --------------------------------------------------------------------------


def _fmt(values) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (fixed-axis x, y, z) of a 3x3 rotation matrix."""
    pitch = math.asin(-max(-1.0, min(1.0, r[2, 0])))
    if abs(r[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:
        roll = 0.0
        yaw = math.atan2(-r[0, 1], r[1, 1])
    return roll, pitch, yaw


def _origin(t: np.ndarray) -> str:
    return f'<origin xyz="{_fmt(t[:3, 3])}" rpy="{_fmt(_rpy_from_matrix(t[:3, :3]))}"/>'


def _cylinder_between(p0: np.ndarray, p1: np.ndarray, radius: float) -> tuple[np.ndarray, str]:
    """Pose (4x4) and URDF geometry of a cylinder whose axis runs from p0 to p1."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    t = np.eye(4)
    t[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    t[:3, 3] = (p0 + p1) / 2.0
    return t, f'<cylinder radius="{radius:.6g}" length="{length:.6g}"/>'


def _shapes_xml(shapes: list[tuple[np.ndarray, str]], rgba: str) -> str:
    parts = []
    for pose, geom in shapes:
        parts.append(
            f"    <visual>{_origin(pose)}<geometry>{geom}</geometry>"
            f'<material name="m{rgba.replace(" ", "_")}"><color rgba="{rgba}"/></material></visual>\n'
            f"    <collision>{_origin(pose)}<geometry>{geom}</geometry></collision>"
        )
    return "\n".join(parts)


def _inertial_xml(mass: float, com: np.ndarray, radius: float, length: float) -> str:
    """Inertial block of a solid cylinder along z (a plausible stand-in)."""
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    izz = mass * radius**2 / 2.0
    return (
        f'    <inertial><origin xyz="{_fmt(com)}" rpy="0 0 0"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{ixx:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>'
    )


# Link radii (m) of the simple cylinder geometry: size-3 joints, size-1 wrists.
_HOUSING_RADIUS = (0.075, 0.06, 0.06, 0.05, 0.045, 0.045, 0.045)


def _link_shapes(i: int) -> list[tuple[np.ndarray, str]]:
    """Collision/visual cylinders of link i in its URDF frame (DH frame i-1 turned by q_i)."""
    r = _HOUSING_RADIUS[i]
    if i == 0:
        t, g = _cylinder_between(np.zeros(3), np.array([0.0, 0.0, 0.09]), r)
        return [(t, g)]
    k = i - 1
    offset = dh_transform(0.0, UR5E_DH.d_m[k], UR5E_DH.a_m[k], UR5E_DH.alpha_rad[k])
    p_next = offset[:3, 3]
    shapes = []
    if np.linalg.norm(p_next) > 1e-9:
        shapes.append(_cylinder_between(np.zeros(3), p_next, r * 0.8))
    # housing of the next joint, along its axis
    z_next = offset[:3, 2]
    if i == 6:
        # the wrist-3 body ends at the flange (63 mm diameter)
        return [_cylinder_between(np.zeros(3), p_next, 0.0315)]
    half = 0.06 if i < 4 else 0.045
    shapes.append(_cylinder_between(p_next - half * z_next, p_next + half * z_next, r))
    return shapes


def ur5e_urdf(tool: ToolGeometry = ToolGeometry()) -> str:
    """URDF text of the UR5e with a suction tool; link frames follow the DH chain.

    Links in order (pybullet link index in brackets): base_link (base, -1),
    shoulder_link (0) ... wrist_3_link (5), flange (6), tool (7), tcp (8).
    """
    links = []
    joints = []
    for i, name in enumerate(LINK_NAMES):
        if i == 0:
            com = np.array([0.0, 0.0, 0.045])
            inertial = _inertial_xml(LINK_MASS[0], com, 0.075, 0.09)
        else:
            k = i - 1
            offset = dh_transform(0.0, UR5E_DH.d_m[k], UR5E_DH.a_m[k], UR5E_DH.alpha_rad[k])
            com = (offset @ np.append(_COM_DH[k], 1.0))[:3]
            length = max(float(np.linalg.norm(offset[:3, 3])), 0.1)
            inertial = _inertial_xml(LINK_MASS[i], com, _HOUSING_RADIUS[i], length)
        rgba = "0.2 0.4 0.8 1" if i % 2 else "0.75 0.75 0.78 1"
        links.append(f'  <link name="{name}">\n{inertial}\n{_shapes_xml(_link_shapes(i), rgba)}\n  </link>')
    for i, jname in enumerate(JOINT_NAMES):
        if i == 0:
            origin = np.eye(4)
        else:
            origin = dh_transform(0.0, UR5E_DH.d_m[i - 1], UR5E_DH.a_m[i - 1], UR5E_DH.alpha_rad[i - 1])
        joints.append(
            f'  <joint name="{jname}" type="revolute">\n'
            f'    <parent link="{LINK_NAMES[i]}"/><child link="{LINK_NAMES[i + 1]}"/>\n'
            f'    {_origin(origin)}<axis xyz="0 0 1"/>\n'
            f'    <limit lower="{JOINT_LOWER[i]:.10g}" upper="{JOINT_UPPER[i]:.10g}" '
            f'effort="{JOINT_EFFORT_MAX[i]:.6g}" velocity="{JOINT_VEL_MAX[i]:.10g}"/>\n'
            f'    <dynamics damping="0.0" friction="0.0"/>\n  </joint>'
        )
    # flange = DH frame 6: the last DH offset, fixed on wrist_3_link
    flange_origin = dh_transform(0.0, UR5E_DH.d_m[5], UR5E_DH.a_m[5], UR5E_DH.alpha_rad[5])
    tiny = (
        '    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/>'
        '<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>'
    )
    cup_pose, cup_geom = _cylinder_between(np.zeros(3), np.array([0.0, 0.0, tool.length_m]), tool.radius_m)
    tool_inertial = _inertial_xml(tool.mass_kg, cup_pose[:3, 3], tool.radius_m, tool.length_m)
    links.append(f'  <link name="flange">\n{tiny}\n  </link>')
    cup_xml = _shapes_xml([(cup_pose, cup_geom)], "0.1 0.1 0.1 1")
    links.append(f'  <link name="tool">\n{tool_inertial}\n{cup_xml}\n  </link>')
    links.append(f'  <link name="tcp">\n{tiny}\n  </link>')
    tcp_origin = tcp2flange(tool)
    for parent, child, origin in (
        ("wrist_3_link", "flange", flange_origin),
        ("flange", "tool", np.eye(4)),
        ("flange", "tcp", tcp_origin),
    ):
        joints.append(
            f'  <joint name="{parent}-{child}" type="fixed">\n'
            f'    <parent link="{parent}"/><child link="{child}"/>\n    {_origin(origin)}\n  </joint>'
        )
    body = "\n".join(links + joints)
    return (
        "<?xml version=\"1.0\"?>\n"
        "<!-- Generated by clutter_search.sim.ur5e.ur5e_urdf from the UR5e DH parameters; do not edit. -->\n"
        f'<robot name="ur5e">\n{body}\n</robot>\n'
    )


def write_ur5e_urdf(path: Path, tool: ToolGeometry = ToolGeometry()) -> Path:
    """Write :func:`ur5e_urdf` to path (only if its content changed); returns path."""
    text = ur5e_urdf(tool)
    path = Path(path)
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, text)
    return path


# --------------------------------------------------------------------------
# Inverse kinematics
# --------------------------------------------------------------------------


def wrap_near(q: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Joint angles equivalent to q (mod 2 pi) nearest to seed, inside the joint limits."""
    q = seed + (q - seed + math.pi) % (2 * math.pi) - math.pi
    q = np.where(q > JOINT_UPPER, q - 2 * math.pi, q)
    return np.where(q < JOINT_LOWER, q + 2 * math.pi, q)


def pose_error(q: np.ndarray, tcp2base: np.ndarray, tool: ToolGeometry) -> tuple[float, float]:
    """(position error m, rotation error rad) of fk_tcp(q) against a target tcp2base."""
    t = fk_tcp(q, tool)
    pos_err_m = float(np.linalg.norm(t[:3, 3] - tcp2base[:3, 3]))
    return pos_err_m, float(np.linalg.norm(rotation_error(t[:3, :3], tcp2base[:3, :3])))


class ShadowIK:
    """pybullet IK on a private copy of the arm, so solving never disturbs the world.

    The copy lives in its own DIRECT client with its base at the origin, so
    targets are tcp2base poses. Each solve runs pybullet's IK for a few rounds,
    restarting from its own last answer, then polishes with damped least
    squares on the numpy DH model, and checks the result against the DH FK.
    """

    def __init__(self, urdf_path: Path, tool: ToolGeometry, *, tcp_link: int = 8) -> None:
        import pybullet as p

        self._p = p
        self._tool = tool
        self._client = p.connect(p.DIRECT)
        self._body = p.loadURDF(str(urdf_path), useFixedBase=True, physicsClientId=self._client)
        self._tcp_link = tcp_link

    def close(self) -> None:
        if self._client is not None and self._p.isConnected(self._client):
            self._p.disconnect(self._client)
        self._client = None

    def _set(self, q: np.ndarray) -> None:
        for j in range(6):
            self._p.resetJointState(self._body, j, float(q[j]), physicsClientId=self._client)

    def solve(
        self,
        tcp2base: np.ndarray,
        seed: np.ndarray,
        *,
        pos_tol_m: float = 1e-4,
        rot_tol_rad: float = 1e-3,
        rounds: int = 8,
    ) -> tuple[np.ndarray, float, float]:
        """Joint angles (6,) rad reaching tcp2base (4x4, base frame), and the residual errors.

        The answer is wrapped to the branch nearest ``seed``; the caller
        decides whether the returned (pos_err_m, rot_err_rad) are acceptable.
        """
        p = self._p
        pos = [float(v) for v in tcp2base[:3, 3]]
        orn = quat_from_matrix(tcp2base[:3, :3])
        q = np.asarray(seed, dtype=float).copy()
        best = (q, *pose_error(q, tcp2base, self._tool))
        for _ in range(rounds):
            self._set(q)
            sol = p.calculateInverseKinematics(
                self._body, self._tcp_link, pos, orn,
                maxNumIterations=200, residualThreshold=1e-7, physicsClientId=self._client,
            )
            q = wrap_near(np.array(sol[:6]), seed)
            err = pose_error(q, tcp2base, self._tool)
            if err[0] + 0.1 * err[1] < best[1] + 0.1 * best[2]:
                best = (q, *err)
            if err[0] < pos_tol_m * 0.1 and err[1] < rot_tol_rad * 0.1:
                break
        q = ik_dls(best[0], tcp2base, tcp2flange=tcp2flange(self._tool))
        q = wrap_near(q, seed)
        return q, *pose_error(q, tcp2base, self._tool)


def cached_urdf(tool: ToolGeometry = ToolGeometry()) -> Path:
    """Path of the generated URDF for this tool in a cache dir (written on first use)."""
    import hashlib
    import tempfile

    text = ur5e_urdf(tool)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    return write_ur5e_urdf(Path(tempfile.gettempdir()) / "clutter_search_cache" / f"ur5e-{digest}.urdf", tool)
