"""The simulated UR5e: DH kinematics, IK, remove and push in a small pybullet shelf."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from clutter_search import kinematics
from clutter_search.approach_plan import ApproachSettings
from clutter_search.interfaces import Arm, ArmFault, ShelfGeometry
from clutter_search.sim import ur5e
from clutter_search.sim.arm import SimArm
from clutter_search.sim.arm_approach import plan_approach
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.shelf import build_shelf

SHELF_Z_WORLD = 0.5  # the compartment floor stands on a 0.5 m high cabinet
BOX_SIZE = (0.08, 0.06, 0.15)  # width (x), depth (y), height (z), metres


class MiniWorld:
    """Floor, a 60 x 40 x 30 cm compartment (one static body) and boxes, like SimWorld's API."""

    def __init__(self, boxes: dict[str, tuple], friction: float = 0.5) -> None:
        """boxes: key -> (x, y) of the box centre in the shelf frame, metres,
        optionally followed by its (width, depth, height) (default BOX_SIZE)."""
        self.client = p.connect(p.DIRECT)
        c = self.client
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=1 / 240, physicsClientId=c)
        self.shelf2world = np.eye(4)
        self.shelf2world[2, 3] = SHELF_Z_WORLD
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c)
        z0 = SHELF_Z_WORLD
        parts = [  # (centre xyz in shelf, half extents): floor, left, right, back, top
            ((0.30, 0.20, -0.01), (0.32, 0.22, 0.01)),
            ((-0.01, 0.20, 0.15), (0.01, 0.22, 0.16)),
            ((0.61, 0.20, 0.15), (0.01, 0.22, 0.16)),
            ((0.30, 0.41, 0.15), (0.32, 0.01, 0.16)),
            ((0.30, 0.20, 0.31), (0.32, 0.22, 0.01)),
        ]
        shapes = [
            p.createCollisionShape(p.GEOM_BOX, halfExtents=h, collisionFramePosition=[x, y, z + z0], physicsClientId=c)
            for (x, y, z), h in parts
        ]
        n = len(shapes)
        self.shelf = p.createMultiBody(
            0, -1, -1, [0, 0, 0],
            linkMasses=[0] * n, linkCollisionShapeIndices=shapes, linkVisualShapeIndices=[-1] * n,
            linkPositions=[[0, 0, 0]] * n, linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n, linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=c,
        )
        self._ids: dict[str, int] = {}
        for key, (x, y, *size) in boxes.items():
            half = [s / 2 for s in (size[0] if size else BOX_SIZE)]
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            body = p.createMultiBody(0.3, col, -1, [x, y, z0 + half[2]], physicsClientId=c)
            p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=c)
            self._ids[key] = body
        for _ in range(30):
            p.stepSimulation(physicsClientId=c)

    def instance_keys(self) -> list[str]:
        return list(self._ids)

    def body_id(self, key: str) -> int:
        return self._ids[key]

    def remove(self, key: str) -> None:
        p.removeBody(self._ids.pop(key), physicsClientId=self.client)

    def pose_shelf(self, key: str) -> np.ndarray:
        pos, orn = p.getBasePositionAndOrientation(self._ids[key], physicsClientId=self.client)
        t = np.eye(4)
        t[:3, :3] = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        t[:3, 3] = pos
        return np.linalg.inv(self.shelf2world) @ t

    def in_shelf(self, key: str) -> bool:
        x, y, _ = self.pose_shelf(key)[:3, 3]
        return 0.0 <= x <= 0.60 and 0.0 <= y <= 0.40

    def yaw_deg(self, key: str) -> float:
        t = self.pose_shelf(key)
        return math.degrees(math.atan2(t[1, 0], t[0, 0]))

    def close(self) -> None:
        p.disconnect(self.client)


@pytest.fixture
def make_world():
    made: list[tuple[MiniWorld, SimArm]] = []

    def _make(boxes, config: SimArmConfig | None = None, **world_args):
        world = MiniWorld(boxes, **world_args)
        arm = SimArm.in_world(world, config)
        made.append((world, arm))
        return world, arm

    yield _make
    for world, arm in made:
        arm.close()
        world.close()


def _front_point(world: MiniWorld, key: str) -> np.ndarray:
    """What perception would report: the centre of the box's front face, (3,) m, shelf frame."""
    return world.pose_shelf(key)[:3, 3] - [0.0, BOX_SIZE[1] / 2, 0.0]


# --------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------


def test_pybullet_fk_matches_dh_on_random_configurations():
    client = p.connect(p.DIRECT)
    try:
        base2world = np.eye(4)
        c, s = math.cos(0.7), math.sin(0.7)
        base2world[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        base2world[:3, 3] = [0.3, -0.2, 0.4]
        body = p.loadURDF(
            str(ur5e.cached_urdf()), base2world[:3, 3].tolist(), kinematics.quat_from_matrix(base2world[:3, :3]),
            useFixedBase=True, physicsClientId=client,
        )
        rng = np.random.default_rng(5)
        worst_m = worst_rad = 0.0
        for _ in range(100):
            q = rng.uniform(ur5e.JOINT_LOWER, ur5e.JOINT_UPPER)
            for j in range(6):
                p.resetJointState(body, j, q[j], physicsClientId=client)
            state = p.getLinkState(body, 6, computeForwardKinematics=True, physicsClientId=client)
            rot = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            want = base2world @ kinematics.fk_dh(q)
            worst_m = max(worst_m, float(np.linalg.norm(np.array(state[4]) - want[:3, 3])))
            worst_rad = max(worst_rad, float(np.linalg.norm(kinematics.rotation_error(rot, want[:3, :3]))))
        assert worst_m < 1e-6
        assert worst_rad < 1e-6
    finally:
        p.disconnect(client)


def test_dh_fk_of_zero_pose_is_the_published_ur5e_geometry():
    # at q = 0 the UR5e stretches along base -x: x = a2 + a3, y = -(d4 + d6), z = d1 - d5
    t = kinematics.fk_dh(np.zeros(6))
    np.testing.assert_allclose(t[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-9)


def test_urdf_declares_the_ur5e_joint_limits():
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(ur5e.cached_urdf()), useFixedBase=True, physicsClientId=client)
        infos = [p.getJointInfo(body, j, physicsClientId=client) for j in range(6)]
        np.testing.assert_allclose([i[8] for i in infos], ur5e.JOINT_LOWER)
        np.testing.assert_allclose([i[9] for i in infos], ur5e.JOINT_UPPER)
        np.testing.assert_allclose([i[11] for i in infos], np.full(6, math.pi))
        assert infos[2][9] == pytest.approx(math.pi)
    finally:
        p.disconnect(client)


def test_ik_reaches_poses_at_the_shelf_front(make_world):
    world, arm = make_world({})
    rng = np.random.default_rng(1)
    for _ in range(15):
        point = rng.uniform([0.08, -0.02, 0.05], [0.52, 0.15, 0.25])
        target = np.eye(4)
        target[:3, :3] = np.column_stack([[0, 0, -1.0], [-1.0, 0, 0], [0, 1.0, 0]])
        target[:3, 3] = point
        q = arm.solve_ik(target, arm.home_q)
        arm.motion.set_joints(q)  # check in pybullet, not only against the DH model
        got = arm.tcp2shelf()
        assert np.linalg.norm(got[:3, 3] - point) < 1e-4
        assert np.linalg.norm(kinematics.rotation_error(got[:3, :3], target[:3, :3])) < 1e-3


# --------------------------------------------------------------------------
# Actions
# --------------------------------------------------------------------------


def _reachable_fraction(config: SimArmConfig, points: np.ndarray) -> float:
    """Share of front-face points (N,3) m, shelf frame, with a collision-free remove approach in the real shelf."""
    client = p.connect(p.DIRECT)
    shelf2world = np.eye(4)
    shelf2world[2, 3] = 0.8
    try:
        build_shelf(client, ShelfGeometry(), shelf2world, 0.8)
        arm = SimArm(client, shelf2world, config)
        reached = 0
        for point in points:
            try:
                plan_approach(arm.motion, point, np.array([0.0, 1.0, 0.0]), config.approach_gap_m, pitch=True,
                              ignore=arm.contacts.fixtures)
                reached += 1
            except ArmFault:
                pass
        arm.close()
        return reached / len(points)
    finally:
        p.disconnect(client)


def test_remove_approaches_cover_the_compartment_floor():
    # coarse grid over the whole floor; the back-right corner failed with straight (+y) approaches only
    grid = np.array(
        [(x, y, z) for x in np.linspace(0.05, 0.55, 6) for y in (0.03, 0.18, 0.28, 0.33) for z in (0.03, 0.15)]
    )
    corner = np.array([(x, y, 0.03) for x in (0.40, 0.45, 0.50) for y in (0.27, 0.30)])
    straight = SimArmConfig(approach=ApproachSettings(yaws_deg=(0.0,)))
    # measured: 0.875 straight, 0.9375 turned (the misses: x = 0.55 or y = 0.33 at z = 3 cm)
    assert _reachable_fraction(SimArmConfig(), grid) >= 0.93 > _reachable_fraction(straight, grid)
    assert _reachable_fraction(SimArmConfig(), corner) == 1.0
    assert _reachable_fraction(straight, corner) < 0.5


def test_sim_arm_is_an_arm(make_world):
    _, arm = make_world({})
    assert isinstance(arm, Arm)


def test_remove_takes_the_front_box_to_the_drop_zone_without_touching_its_neighbour(make_world):
    world, arm = make_world({"box#0": (0.20, 0.08), "box#1": (0.35, 0.08)}, SimArmConfig(clear_dropped=False))
    neighbour0 = world.pose_shelf("box#1")[:3, 3]
    result = arm.remove(_front_point(world, "box#0"), "box")
    assert result.ok, result.fault
    assert result.removed_count == 1
    assert result.contacts == []
    assert 2.0 < result.duration_s < 20.0
    xyz = world.pose_shelf("box#0")[:3, 3]
    zone = np.array(arm.config.drop_zone_shelf)
    assert np.all(np.abs(xyz[:2] - zone[:2]) <= arm.config.drop_zone_half_m)
    assert np.linalg.norm(world.pose_shelf("box#1")[:3, 3] - neighbour0) < 2e-3
    np.testing.assert_allclose(arm.joint_positions(), arm.home_q, atol=2e-3)


def test_remove_from_the_back_right_corner_comes_in_turned(make_world):
    # a low box: its face centre 3 cm above the floor, where a straight approach drags the wrist over the floor
    world, arm = make_world({"box#0": (0.47, 0.31, (0.08, 0.06, 0.06)), "box#1": (0.30, 0.31)})
    neighbour0 = world.pose_shelf("box#1")[:3, 3]
    result = arm.remove(_front_point(world, "box#0"), "box")
    assert result.ok, result.fault
    assert result.removed_count == 1
    assert result.contacts == []
    assert np.linalg.norm(world.pose_shelf("box#1")[:3, 3] - neighbour0) < 2e-3


def test_push_at_the_back_right_corner_comes_in_turned_and_pushes_along_the_command(make_world):
    # contact kept where commanded (no off-centre shift, which turns the box and stops early)
    world, arm = make_world({"box#0": (0.47, 0.31)}, SimArmConfig(push_offcentre_fraction=0.0))
    centre = world.pose_shelf("box#0")[:3, 3]
    result = arm.push(np.array([0.487, 0.28, 0.075]), np.array([0.0, 1.0, 0.0]), 0.02)
    assert result.ok, result.fault
    moved = world.pose_shelf("box#0")[:3, 3] - centre
    assert 0.01 < moved[1] < 0.025
    assert abs(moved[0]) < 3e-3


def test_push_whose_contact_point_lies_behind_the_face_still_pushes_the_target(make_world):
    # perception put the face 3 cm too deep: the cup meets the target early, that is no obstruction
    world, arm = make_world({"box#0": (0.30, 0.10)}, SimArmConfig(push_stop_turn_deg=None))
    centre = world.pose_shelf("box#0")[:3, 3]
    result = arm.push(centre + [0.0, -BOX_SIZE[1] / 2 + 0.03, 0.0], np.array([0.0, 1.0, 0.0]), 0.015)
    assert result.ok, result.fault
    assert world.pose_shelf("box#0")[1, 3] - centre[1] > 0.01


def test_contacts_leave_out_objects_already_in_the_drop_tray(make_world):
    # the second box is lowered onto the first one lying in the tray: not a collision in the shelf
    world, arm = make_world({"box#0": (0.20, 0.08), "box#1": (0.40, 0.08)}, SimArmConfig(clear_dropped=False))
    assert arm.remove(_front_point(world, "box#0"), "box").removed_count == 1
    assert not world.in_shelf("box#0")
    touched = []
    record = arm.motion.on_step

    def record_and_log(sim_time_s):
        record(sim_time_s)
        touched.extend(arm.contacts.touched)

    arm.motion.on_step = record_and_log
    result = arm.remove(_front_point(world, "box#1"), "box")
    assert result.ok, result.fault
    assert world.body_id("box#0") in touched  # it was touched, and left out on purpose
    assert "box#0" not in result.contacts


def test_push_on_an_object_behind_another_does_not_shove_the_front_one_unreported(make_world):
    # box#0's front face is at y = 0.255; box#1 stands in front of it, in the push's way
    world, arm = make_world({"box#0": (0.40, 0.285), "box#1": (0.41, 0.14)})
    back0, front0 = (world.pose_shelf(k)[:3, 3] for k in ("box#0", "box#1"))
    result = arm.push(np.array([0.407, 0.255, 0.05]), np.array([0.0, 1.0, 0.0]), 0.03)
    assert not result.ok
    assert result.fault.startswith("blocked:")
    assert "box#1" in result.contacts
    assert np.linalg.norm(world.pose_shelf("box#0")[:3, 3] - back0) < 1e-3
    assert np.linalg.norm(world.pose_shelf("box#1")[:3, 3] - front0) < 5e-3


def test_remove_reports_the_neighbour_in_its_way(make_world):
    # box#1 stands in front of box#0's right edge: the cup gets in, the box does not get out clean
    world, arm = make_world({"box#0": (0.20, 0.12), "box#1": (0.27, 0.01)})
    result = arm.remove(_front_point(world, "box#0"), "box")
    assert result.ok, result.fault
    assert "box#1" in result.contacts


def test_remove_of_an_object_behind_another_holds_neither(make_world):
    # box#1 stands right in front of box#0's face: the cup meets box#1 first and must not take it
    world, arm = make_world({"box#0": (0.40, 0.285), "box#1": (0.41, 0.14)})
    back0, front0 = (world.pose_shelf(k)[:3, 3] for k in ("box#0", "box#1"))
    result = arm.remove(_front_point(world, "box#0"), "box")
    assert not result.ok
    assert result.fault.startswith("blocked:")
    assert result.removed_count == 0
    assert "box#1" in result.contacts
    assert world.in_shelf("box#0") and world.in_shelf("box#1")
    assert np.linalg.norm(world.pose_shelf("box#0")[:3, 3] - back0) < 1e-3
    assert np.linalg.norm(world.pose_shelf("box#1")[:3, 3] - front0) < 5e-3


def test_remove_attaches_whatever_the_cup_touches(make_world):
    # perception puts box#0 at the wrong height of the same face: the cup still finds it
    world, arm = make_world({"box#0": (0.25, 0.10)})
    result = arm.remove(_front_point(world, "box#0") + [0.02, 0.0, 0.04], "box")
    assert result.ok and result.removed_count == 1


def test_clear_dropped_removes_the_body_from_the_world(make_world):
    world, arm = make_world({"box#0": (0.25, 0.10)})
    result = arm.remove(_front_point(world, "box#0"), "box")
    assert result.removed_count == 1
    assert world.instance_keys() == []


def test_push_turns_a_box_by_the_thesis_few_degrees_and_stops(make_world):
    world, arm = make_world({"box#0": (0.30, 0.10), "box#1": (0.45, 0.10)})
    yaw0 = world.yaw_deg("box#0")
    centre = world.pose_shelf("box#0")[:3, 3]
    contact = centre + [0.025, -BOX_SIZE[1] / 2, 0.0]  # off centre: the box turns
    result = arm.push(contact, np.array([0.0, 1.0, 0.0]), 0.05)
    assert result.ok, result.fault
    assert result.contacts == []
    turn = abs(world.yaw_deg("box#0") - yaw0)
    assert arm.config.push_stop_turn_deg - 0.5 < turn < arm.config.push_stop_turn_deg + 1.5
    moved = world.pose_shelf("box#0")[:3, 3] - centre
    assert moved[1] < 0.03  # stopped well before the 5 cm allowed


@pytest.mark.parametrize("fraction", [0.6, 0.0])
def test_push_at_the_face_centre_shifts_off_centre_and_turns_the_box(make_world, fraction):
    # a push at the middle of a face slides the box; shifted along the face it turns it
    world, arm = make_world({"box#0": (0.30, 0.10)}, SimArmConfig(push_offcentre_fraction=fraction))
    yaw0 = world.yaw_deg("box#0")
    centre = world.pose_shelf("box#0")[:3, 3]
    result = arm.push(centre + [0.0, -BOX_SIZE[1] / 2, 0.0], np.array([0.0, 1.0, 0.0]), 0.02)
    assert result.ok, result.fault
    turn = abs(world.yaw_deg("box#0") - yaw0)
    if fraction > 0:
        assert arm.config.push_stop_turn_deg - 0.5 < turn < arm.config.push_stop_turn_deg + 1.5
    else:
        assert turn < 1.0


def test_push_without_a_turn_limit_goes_the_full_distance(make_world):
    world, arm = make_world({"box#0": (0.30, 0.10)}, SimArmConfig(push_stop_turn_deg=None))
    centre = world.pose_shelf("box#0")[:3, 3]
    result = arm.push(centre + [0.0, -BOX_SIZE[1] / 2, 0.0], np.array([0.0, 1.0, 0.0]), 0.015)
    assert result.ok, result.fault
    moved = world.pose_shelf("box#0")[:3, 3] - centre
    assert 0.01 < moved[1] < 0.02
    assert abs(moved[0]) < 3e-3


def test_push_on_a_tall_narrow_carton_turns_it_without_tipping(make_world):
    # high friction: pushed at mid-height it would tip long before it slides
    world, arm = make_world({"carton#0": (0.30, 0.10, (0.07, 0.07, 0.235))}, friction=1.2)
    pose0 = world.pose_shelf("carton#0")
    contact = pose0[:3, 3] + [0.02, -0.035, 0.0]  # mid-height, as a segment would give it
    result = arm.push(contact, np.array([0.0, 1.0, 0.0]), 0.04)
    assert result.ok, result.fault
    pose1 = world.pose_shelf("carton#0")
    tilt_deg = math.degrees(math.acos(min(1.0, pose1[2, 2])))
    assert tilt_deg < 2.0
    assert abs(world.yaw_deg("carton#0") - math.degrees(math.atan2(pose0[1, 0], pose0[0, 0]))) > 1.0


def test_unreachable_remove_is_a_fault_and_the_arm_does_not_move(make_world):
    world, arm = make_world({"box#0": (0.25, 0.10)})
    q0 = arm.joint_positions()
    result = arm.remove(np.array([0.3, 1.6, 0.1]), "box")
    assert not result.ok
    assert result.fault.startswith("unreachable:")
    assert result.removed_count == 0
    np.testing.assert_allclose(arm.joint_positions(), q0, atol=1e-3)


def test_push_into_empty_space_is_a_no_contact_fault_and_the_arm_returns_home(make_world):
    world, arm = make_world({})
    result = arm.push(np.array([0.3, 0.05, 0.1]), np.array([0.0, 1.0, 0.0]), 0.01)
    assert not result.ok
    assert result.fault.startswith("no_contact:")
    np.testing.assert_allclose(arm.joint_positions(), arm.home_q, atol=2e-3)


@pytest.mark.parametrize(
    "direction, distance", [((0.0, 0.0, 0.0), 0.01), ((0.0, 1.0, 0.0), -0.01), ((0.0, 1.0, 0.0), float("nan"))]
)
def test_push_with_a_bad_command_is_refused(make_world, direction, distance):
    world, arm = make_world({})
    result = arm.push(np.array([0.3, 0.05, 0.1]), np.array(direction), distance)
    assert not result.ok
    assert result.fault.startswith("bad_command:")


def test_shelf2base_inverts_the_configured_mount(make_world):
    world, arm = make_world({}, SimArmConfig(base_xyz_shelf=(0.25, -0.7, -0.15)))
    base_in_shelf = np.linalg.inv(arm.shelf2base)[:3, 3]
    np.testing.assert_allclose(base_in_shelf, [0.25, -0.7, -0.15])
    pos = p.getLinkState(arm.body, 6, computeForwardKinematics=True, physicsClientId=world.client)[4]
    want = arm.shelf2world @ np.linalg.inv(arm.shelf2base) @ kinematics.fk_dh(arm.joint_positions())
    np.testing.assert_allclose(pos, want[:3, 3], atol=1e-6)


# --------------------------------------------------------------------------
# In the real simulated world
# --------------------------------------------------------------------------


def _world_front_point(world, key: str) -> np.ndarray:
    """The centre of a SimWorld object's front face, (3,) m, shelf frame."""
    depth = world.object_type(key).size_m[1]
    return world.pose_shelf(key)[:3, 3] - [0.0, depth / 2, 0.0]


def test_in_sim_world_remove_and_push_on_the_default_fridge():
    world_mod = pytest.importorskip("clutter_search.sim.world", reason="SimWorld not available")
    scenes = pytest.importorskip("clutter_search.sim.scenes", reason="scenes not available")
    with world_mod.SimWorld(scenes.scene_by_name("fridge-default")) as world:
        arm = SimArm.in_world(world)
        try:
            others = {k: world.pose_shelf(k)[:3, 3] for k in world.instance_keys() if k != "milk_carton#0"}
            result = arm.remove(_world_front_point(world, "milk_carton#0"), "milk_carton")
            assert result.ok and result.removed_count == 1, result
            assert result.contacts == []
            assert not world.in_shelf("milk_carton#0")  # cleared through SimWorld.remove
            for key, xyz in others.items():
                assert np.linalg.norm(world.pose_shelf(key)[:3, 3] - xyz) < 2e-3, key
            key = "juice_carton#0"
            yaw0 = math.degrees(math.atan2(world.pose_shelf(key)[1, 0], world.pose_shelf(key)[0, 0]))
            result = arm.push(_world_front_point(world, key) + [0.03, 0.0, 0.0], np.array([0.0, 1.0, 0.0]), 0.04)
            assert result.ok, result.fault
            yaw1 = math.degrees(math.atan2(world.pose_shelf(key)[1, 0], world.pose_shelf(key)[0, 0]))
            assert 2.0 < abs(yaw1 - yaw0) < 4.0
        finally:
            arm.close()


def test_stop_during_a_remove_aborts_it_with_a_stopped_fault(make_world):
    world, arm = make_world({"box#0": (0.25, 0.10)})
    steps = {"n": 0}
    record = arm.motion.on_step

    def record_then_stop(sim_time_s):  # what a Ctrl-C handler calling arm.stop() does mid-motion
        record(sim_time_s)
        steps["n"] += 1
        if steps["n"] == 100:
            arm.stop()

    arm.motion.on_step = record_then_stop
    result = arm.remove(_front_point(world, "box#0"), "box")
    assert not result.ok
    assert result.fault.startswith("stopped:")
    assert result.removed_count == 0
    arm.motion.on_step = record
    arm.home()
    np.testing.assert_allclose(arm.joint_positions(), arm.home_q, atol=2e-3)
