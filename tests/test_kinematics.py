"""UR5e DH forward kinematics, Jacobian, DLS IK and the rotation/UR pose conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutter_search import kinematics as kin

D, A = kin.UR5E_DH.d_m, kin.UR5E_DH.a_m


def _random_rotvecs(rng: np.random.Generator, angles: np.ndarray) -> np.ndarray:
    axes = rng.normal(size=(len(angles), 3))
    return axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]


def _is_rotation(r: np.ndarray) -> bool:
    return np.allclose(r @ r.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(r) - 1.0) < 1e-12


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-15, 1e-10, 1e-7, 1e-4, 0.3, 1.0, 2.0, math.pi / 2, 3.0, math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9],
)
def test_rotvec_round_trip(angle: float) -> None:
    rng = np.random.default_rng(7)
    for v in _random_rotvecs(rng, np.full(20, angle)):
        r = kin.matrix_from_rotvec(v)
        assert _is_rotation(r)
        back = kin.rotvec_from_matrix(r)
        # relative accuracy: near pi the axis is still found to ~1e-9
        np.testing.assert_allclose(back, v, atol=1e-9 + 1e-9 * angle)


def test_rotvec_at_pi_gives_either_sign_of_the_axis() -> None:
    rng = np.random.default_rng(8)
    for v in _random_rotvecs(rng, np.full(20, math.pi)):
        back = kin.rotvec_from_matrix(kin.matrix_from_rotvec(v))
        assert abs(np.linalg.norm(back) - math.pi) < 1e-12
        assert min(np.linalg.norm(back - v), np.linalg.norm(back + v)) < 1e-9


def test_matrix_to_rotvec_round_trip_keeps_angle_in_zero_to_pi() -> None:
    rng = np.random.default_rng(9)
    for v in _random_rotvecs(rng, rng.uniform(0.0, 2 * math.pi, 50)):
        r = kin.matrix_from_rotvec(v)
        back = kin.rotvec_from_matrix(r)
        assert np.linalg.norm(back) <= math.pi + 1e-12
        np.testing.assert_allclose(kin.matrix_from_rotvec(back), r, atol=1e-12)


def test_rotvec_of_quarter_turns_about_the_axes() -> None:
    rx = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(kin.rotvec_from_matrix(rx), [math.pi / 2, 0.0, 0.0], atol=1e-15)
    rz_pi = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(np.abs(kin.rotvec_from_matrix(rz_pi)), [0.0, 0.0, math.pi], atol=1e-15)


def test_pose_matrix_round_trip() -> None:
    rng = np.random.default_rng(10)
    for _ in range(20):
        pose = np.concatenate([rng.uniform(-1, 1, 3), _random_rotvecs(rng, rng.uniform(0, math.pi, 1))[0]])
        t = kin.matrix_from_pose(pose)
        np.testing.assert_allclose(t[3], [0, 0, 0, 1])
        np.testing.assert_allclose(kin.pose_from_matrix(t), pose, atol=1e-12)


def test_quaternion_round_trip_and_pybullet_order() -> None:
    rng = np.random.default_rng(11)
    # 90 deg about z: pybullet's [x, y, z, w]
    rz = kin.matrix_from_rotvec([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(kin.quat_from_matrix(rz), [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    for v in _random_rotvecs(rng, rng.uniform(0, math.pi, 50)):
        r = kin.matrix_from_rotvec(v)
        np.testing.assert_allclose(kin.matrix_from_quat(kin.quat_from_matrix(r)), r, atol=1e-12)


def test_interpolate_rotation_ends_and_middle() -> None:
    r0 = kin.matrix_from_rotvec([0.1, -0.2, 0.3])
    r1 = kin.matrix_from_rotvec([1.0, 0.5, -0.7])
    np.testing.assert_allclose(kin.interpolate_rotation(r0, r1, 0.0), r0, atol=1e-12)
    np.testing.assert_allclose(kin.interpolate_rotation(r0, r1, 1.0), r1, atol=1e-12)
    mid = kin.interpolate_rotation(r0, r1, 0.5)
    half = np.linalg.norm(kin.rotation_error(r0, r1)) / 2
    assert abs(np.linalg.norm(kin.rotation_error(r0, mid)) - half) < 1e-12
    assert abs(np.linalg.norm(kin.rotation_error(mid, r1)) - half) < 1e-12


# Hand-derived from the DH table (standard DH, UR's signs: a2, a3 < 0):
# q = 0 stretches the arm along base -x with the flange z along base -y.
@pytest.mark.parametrize(
    ("q", "xyz", "rotvec"),
    [
        ((0, 0, 0, 0, 0, 0), (A[1] + A[2], -(D[3] + D[5]), D[0] - D[4]), (math.pi / 2, 0, 0)),
        # shoulder pan +90 deg turns that pose about base z: (x, y) -> (-y, x)
        ((math.pi / 2, 0, 0, 0, 0, 0), (D[3] + D[5], A[1] + A[2], D[0] - D[4]), None),
        # shoulder lift -90 deg: upper arm and forearm straight up, wrist 2 axis along -x
        ((0, -math.pi / 2, 0, 0, 0, 0), (-D[4], -(D[3] + D[5]), D[0] - A[1] - A[2]), None),
    ],
)
def test_fk_of_hand_known_configurations(q, xyz, rotvec) -> None:
    t = kin.fk_dh(np.array(q, dtype=float))
    np.testing.assert_allclose(t[:3, 3], xyz, atol=1e-12)
    assert _is_rotation(t[:3, :3])
    if rotvec is not None:
        np.testing.assert_allclose(kin.fk_pose(np.array(q, dtype=float))[3:], rotvec, atol=1e-12)


def test_fk_of_zero_pose_in_numbers() -> None:
    np.testing.assert_allclose(kin.fk_dh(np.zeros(6))[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-12)


def test_fk_pose_with_tcp_offset_moves_along_flange_z() -> None:
    rng = np.random.default_rng(12)
    q = rng.uniform(-math.pi, math.pi, 6)
    tcp2flange = np.eye(4)
    tcp2flange[2, 3] = 0.2
    flange = kin.fk_dh(q)
    np.testing.assert_allclose(kin.fk_pose(q, tcp2flange)[:3], flange[:3, 3] + 0.2 * flange[:3, 2], atol=1e-12)


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(13)
    tcp2flange = np.eye(4)
    tcp2flange[:3, 3] = [0.01, -0.02, 0.15]
    eps = 1e-7
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, 6)
        t0 = kin.fk_dh(q) @ tcp2flange
        numeric = np.empty((6, 6))
        for j in range(6):
            dq = q.copy()
            dq[j] += eps
            numeric[:, j] = kin.transform_error(t0, kin.fk_dh(dq) @ tcp2flange) / eps
        np.testing.assert_allclose(kin.jacobian(q, tcp2flange), numeric, atol=1e-6)


def test_ik_dls_reaches_a_nearby_pose() -> None:
    rng = np.random.default_rng(14)
    for _ in range(5):
        q_goal = rng.uniform(-math.pi, math.pi, 6)
        q_goal[2] = rng.uniform(0.5, 2.5)  # stay away from the elbow singularity
        target = kin.fk_dh(q_goal)
        q = kin.ik_dls(q_goal + rng.uniform(-0.1, 0.1, 6), target, iterations=50)
        err = kin.transform_error(kin.fk_dh(q), target)
        assert np.linalg.norm(err[:3]) < 1e-9 and np.linalg.norm(err[3:]) < 1e-9


def test_dh_parameters_are_frozen() -> None:
    with pytest.raises(AttributeError):
        kin.UR5E_DH.d_m = (0.0,) * 6  # type: ignore[misc]


def test_closed_form_ik_finds_the_configuration_among_its_solutions() -> None:
    rng = np.random.default_rng(7)
    tool = np.eye(4)
    tool[2, 3] = 0.20
    for _ in range(500):
        q = rng.uniform(-np.pi, np.pi, 6)
        target = kin.fk_dh(q) @ tool
        solutions = kin.ik_solutions(target, tcp2flange=tool)
        # solutions come in pairs (elbow up and down), at most 8, none returned twice
        assert len(solutions) in (2, 4, 6, 8)
        distinct = {tuple(np.round(sol, 6)) for sol in solutions}
        assert len(distinct) == len(solutions)
        for s in solutions:  # every solution reaches the pose
            np.testing.assert_allclose(kin.fk_dh(s) @ tool, target, atol=1e-9)
        wrapped = [np.max(np.abs((s - q + np.pi) % (2 * np.pi) - np.pi)) for s in solutions]
        assert min(wrapped) < 1e-6


def test_nearest_ik_keeps_the_branch_and_whole_turns_of_the_reference() -> None:
    q_ref = np.array([0.3, -1.4, 1.6, -1.8, -1.5, 2 * np.pi - 0.5])  # wrist 3 wound up almost a turn
    target = kin.fk_dh(q_ref + 0.05)
    q = kin.ik_nearest(q_ref, target)
    np.testing.assert_allclose(q, q_ref + 0.05, atol=1e-9)
    out_of_reach = kin.fk_dh(q_ref)
    out_of_reach[:3, 3] *= 5.0
    assert kin.ik_nearest(q_ref, out_of_reach) is None
