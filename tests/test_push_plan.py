"""A push's route: in front of the shelf, in and out only through the opening along the push, home; one plan, both arms.

The real arm's plans (``hardware.ur_plan``) are read back into the shelf frame
from the UR poses they send; the simulated arm's are recorded from a real
pybullet push (the simulated ``move_line`` wrapped to note each goal).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_sim_arm import MiniWorld

from clutter_search.approach_plan import ApproachSettings, crossing_outside_opening, plan_push_waypoints
from clutter_search.interfaces import ArmFault, ShelfGeometry
from clutter_search.kinematics import fk_pose, matrix_from_pose
from clutter_search.sim.arm import SimArm
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.arm_motion import ArmMotion
from clutter_search.sim.camera import Bumblebee2Config
from hardware.ur_config import SafetyEnvelope, URArmConfig
from hardware.ur_plan import check_push, plan_push

SHELF = ShelfGeometry()
DISTANCE_M = 0.04

#: (contact (3,) m, push direction (3,)) the real arm must accept: straight, oblique, low and high contacts,
#: the four corners of the compartment floor's reachable part, pushes turned 45 degrees to either side.
ACCEPTED = [
    ((0.30, 0.10, 0.05), (0.0, 1.0, 0.0)),
    ((0.30, 0.20, 0.12), (0.0, 1.0, 0.0)),
    ((0.35, 0.15, 0.10), (0.6, 1.0, 0.0)),
    ((0.40, 0.25, 0.03), (-0.6, 1.0, 0.0)),
    ((0.30, 0.20, 0.10), (1.0, 1.0, 0.0)),
    ((0.30, 0.20, 0.10), (-1.0, 1.0, 0.0)),
    ((0.05, 0.05, 0.04), (0.0, 1.0, 0.0)),
    ((0.55, 0.05, 0.04), (0.0, 1.0, 0.0)),
    ((0.05, 0.30, 0.04), (0.0, 1.0, 0.0)),
    ((0.55, 0.30, 0.04), (0.0, 1.0, 0.0)),
]
#: sideways pushes whose straight approach would come through a side wall: the real arm refuses them
REFUSED = [
    ((0.10, 0.20, 0.04), (1.0, 0.2, 0.0)),
    ((0.50, 0.20, 0.04), (-1.0, 0.3, 0.0)),
    ((0.05, 0.30, 0.04), (1.0, 1.0, 0.0)),
    ((0.25, 0.15, 0.10), (1.0, 0.5, 0.0)),
    ((0.30, 0.10, 0.04), (1.0, 0.0, 0.0)),
]


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _route(plan, config: URArmConfig) -> list[np.ndarray]:
    """The tcp2shelf poses (4x4) the plan's steps reach in order, the touch stopping at the contact.

    The moveJ to home is left out (a joint move, not a straight line); the
    touch ends where the stroke starts, distance_m before the stroke's end.
    """
    base2shelf = np.linalg.inv(np.asarray(config.shelf2base))
    steps = plan.reach + plan.push
    stroke = next(s for s in steps if s.check_force)
    poses = []
    for step in steps:
        if step.kind == "moveL":
            poses.append(base2shelf @ matrix_from_pose(step.target))
        elif step.kind == "moveUntilContact":
            touch_end = stroke.target.copy()
            touch_end[:3] -= step.direction * DISTANCE_M
            poses.append(base2shelf @ matrix_from_pose(touch_end))
    return poses


def _inside(point: np.ndarray) -> bool:
    return bool(0.0 < point[1] and 0.0 <= point[0] <= SHELF.width_m and 0.0 <= point[2] <= SHELF.height_m)


def _assert_shelf_route(poses: list[np.ndarray], contact, direction, settings: ApproachSettings) -> None:
    """In front of the shelf first and last, through the opening only, inside only on the line along the push."""
    u = _unit(direction)
    points = np.array([t[:3, 3] for t in poses])
    assert points[0][1] == pytest.approx(settings.transit_y_m) and points[-1][1] == pytest.approx(settings.transit_y_m)
    assert crossing_outside_opening(points, SHELF) is None
    at = np.array([contact[0], contact[1], min(contact[2], settings.push_height_m)])
    for point in points:
        # every pose on the straight line through the (lowered) contact along the push
        off_line = (point - at) - u * float((point - at) @ u)
        assert np.linalg.norm(off_line) < 1e-6, f"{point} is off the approach line"
        if point[1] > 0.0:
            assert _inside(point)
    for t in poses:
        np.testing.assert_allclose(t[:3, 2], u, atol=1e-9)  # the cup's normal along the push
        assert t[2, 0] < 0.0  # the sim's roll: tool x as near straight down as the direction allows
    assert max(points[:, 2]) <= settings.push_height_m + 1e-9


@pytest.mark.parametrize(("contact", "direction"), ACCEPTED)
def test_real_push_goes_in_and_out_through_the_opening_along_the_push_and_ends_home(contact, direction):
    config = URArmConfig()
    plan = check_push(np.array(contact), np.array(direction), DISTANCE_M, config)
    _assert_shelf_route(_route(plan, config), contact, direction, config.approach)
    steps = plan.reach + plan.push
    assert steps[-1].kind == "moveJ" and np.allclose(steps[-1].target, config.home_q)
    assert [s.kind for s in steps[:-1]].count("moveJ") == 0


@pytest.mark.parametrize(("contact", "direction"), REFUSED)
def test_real_push_whose_straight_approach_misses_the_opening_is_refused(contact, direction):
    with pytest.raises(ArmFault) as info:
        check_push(np.array(contact), np.array(direction), DISTANCE_M, URArmConfig())
    assert info.value.code == "envelope"


@pytest.mark.parametrize("config", [SimArmConfig(), URArmConfig()], ids=["sim", "real"])
@pytest.mark.parametrize(("contact", "direction"), ACCEPTED + REFUSED[:4])
def test_shared_push_waypoints_stay_on_the_approach_line(config, contact, direction):
    way = plan_push_waypoints(np.array(contact), np.array(direction), DISTANCE_M, config.approach)
    a = way.approach
    poses = [a.transit, a.outside, a.near, a.at, way.stroke_end, *way.retreat]
    assert [p[1, 3] for p in poses[:3]] == sorted(p[1, 3] for p in poses[:3])  # in towards the contact
    points = np.array([p[:3, 3] for p in poses])
    u = _unit(direction)
    at = a.at[:3, 3]
    np.testing.assert_allclose(np.cross(points - at, u), 0.0, atol=1e-12)
    if (contact, direction) in ACCEPTED:
        _assert_shelf_route(poses, contact, direction, config.approach)
    else:  # sideways through a wall: the sim turns or refuses it, the real arm refuses it
        assert crossing_outside_opening(points, SHELF, 0.0) is not None


def test_both_arms_share_one_set_of_push_settings():
    assert SimArmConfig().approach == URArmConfig().approach == ApproachSettings()
    with pytest.raises(ValueError, match="transit_y_m <= outside_y_m"):
        ApproachSettings(transit_y_m=-0.05)


def _sim_rig(arm: SimArm) -> URArmConfig:
    """A URArmConfig for the simulated rig: its shelf2base and home, a workspace box around the shelf."""
    return URArmConfig(
        shelf2base=arm.shelf2base, home_q=tuple(arm.home_q),
        envelope=SafetyEnvelope(workspace_min_base=(-0.9, -0.9, 0.0), workspace_max_base=(0.9, 0.9, 0.9)),
    )


@pytest.fixture
def sim_push(monkeypatch):
    """Run one push of the simulated arm at a box; gives the config, the goals of its straight moves, the result."""
    goals: list[np.ndarray] = []
    move_line = ArmMotion.move_line

    def noting(self, goal, speed_mps, guard=None):
        goals.append(goal.copy())
        return move_line(self, goal, speed_mps, guard)

    monkeypatch.setattr(ArmMotion, "move_line", noting)
    world = MiniWorld({"box#0": (0.30, 0.15)})
    arm = SimArm.in_world(world, SimArmConfig(push_offcentre_fraction=0.0))

    def push(contact, direction):
        goals.clear()
        return arm.push(np.array(contact), np.array(direction), DISTANCE_M), goals

    yield arm, push
    arm.close()
    world.close()


@pytest.mark.parametrize("direction", [(0.0, 1.0, 0.0), (0.3, 1.0, 0.0)])
def test_real_and_simulated_arm_plan_the_same_waypoints(sim_push, direction):
    arm, push = sim_push
    contact = np.array([0.30, 0.12, 0.10])
    result, goals = push(contact, direction)
    assert result.ok, result.fault
    config = _sim_rig(arm)
    plan = check_push(contact, np.array(direction), DISTANCE_M, config)
    way = plan.waypoints
    # the simulated arm: outside, near, creep to far, the stroke, then near, outside, transit (and home by joints)
    sim_in, sim_out = goals[:3], goals[-3:]
    for sim, shared in zip(sim_in + sim_out, [way.approach.outside, way.approach.near, way.approach.far,
                                              *way.retreat]):
        np.testing.assert_array_equal(sim, shared)
    # the real arm sends the same shelf-frame poses, as UR poses in its base
    real = [plan.reach[1], plan.reach[2], *plan.push[1:4]]
    for step, shared in zip(real, [way.approach.outside, way.approach.near, *way.retreat]):
        np.testing.assert_allclose(np.linalg.inv(config.shelf2base) @ matrix_from_pose(step.target), shared,
                                   atol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(config.shelf2base) @ matrix_from_pose(plan.reach[0].target),
                               way.approach.transit, atol=1e-9)
    np.testing.assert_allclose(arm.joint_positions(), arm.home_q, atol=1e-3)  # the simulated arm is home too


def test_push_ends_home_out_of_the_shelf_and_the_cameras_view(sim_push):
    arm, _ = sim_push
    config = _sim_rig(arm)
    camera = Bumblebee2Config()
    shelf2cam = np.linalg.inv(camera.left2shelf())
    plan = check_push(np.array([0.30, 0.12, 0.10]), np.array([0.0, 1.0, 0.0]), DISTANCE_M, config)
    home = plan.push[-1]
    assert home.kind == "moveJ" and np.array_equal(home.target, np.asarray(config.home_q))
    # the flange at home and the cup's tip (the simulated home's tcp): not in the shelf, not in the image
    base2shelf = np.linalg.inv(config.shelf2base)
    for point in ((base2shelf @ matrix_from_pose(fk_pose(home.target)))[:3, 3],
                  np.asarray(SimArmConfig().home_tcp_shelf)):
        assert not _inside(point) and point[1] < config.approach.transit_y_m
        x, y, z = (shelf2cam @ [*point, 1.0])[:3]
        u, v = camera.K[0, 0] * x / z + camera.K[0, 2], camera.K[1, 1] * y / z + camera.K[1, 2]
        assert z <= 0 or not (0 <= u < camera.image_size[0] and 0 <= v < camera.image_size[1]), (u, v)
    # the way from home to the transit pose stays in front of the shelf
    start = (base2shelf @ matrix_from_pose(fk_pose(home.target)))[:3, 3]
    transit = (base2shelf @ matrix_from_pose(plan.reach[0].target))[:3, 3]
    assert max(start[1], transit[1]) < 0.0


def test_plan_push_refuses_directions_that_do_not_point_into_the_shelf():
    with pytest.raises(ArmFault, match="does not point into the shelf"):
        plan_push(np.array([0.3, 0.1, 0.05]), np.array([0.0, -1.0, 0.0]), DISTANCE_M, URArmConfig())
