"""A push's route: in front of the shelf, in and out only through the opening along the push, home; one plan, both arms.

The real arm's plans (``hardware.ur_plan``) are read back into the shelf frame
from the UR poses they send; the simulated arm's are recorded from a real
pybullet push (the simulated ``move_line`` wrapped to note each goal).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_sim_arm import MiniWorld

from clutter_search.approach_plan import ApproachSettings, crossing_outside_opening, plan_push_waypoints, tool_rotation
from clutter_search.interfaces import ArmFault, ShelfGeometry
from clutter_search.kinematics import fk_pose, matrix_from_pose
from clutter_search.sim.arm import SimArm
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.arm_motion import ArmMotion
from clutter_search.sim.camera import Bumblebee2Config
from hardware.ur_config import SafetyEnvelope, URArmConfig
from hardware.ur_plan import STRAIGHT, check_push, plan_push

SHELF = ShelfGeometry()
DISTANCE_M = 0.04

#: (contact (3,) m, push direction (3,)) the real arm must accept: straight, oblique, low and high contacts,
#: the four corners of the compartment floor's reachable part, pushes turned 45 degrees to either side.
#: Some need a tilted, turned or rolled approach (TILTED_OR_TURNED).
ACCEPTED = [
    ((0.30, 0.10, 0.05), (0.0, 1.0, 0.0)),
    ((0.30, 0.20, 0.12), (0.0, 1.0, 0.0)),
    ((0.35, 0.15, 0.10), (0.6, 1.0, 0.0)),
    ((0.20, 0.15, 0.03), (-0.6, 1.0, 0.0)),
    ((0.30, 0.20, 0.10), (1.0, 1.0, 0.0)),
    ((0.30, 0.20, 0.10), (-1.0, 1.0, 0.0)),
    ((0.05, 0.05, 0.04), (0.0, 1.0, 0.0)),
    ((0.55, 0.05, 0.04), (0.0, 1.0, 0.0)),
    ((0.05, 0.30, 0.04), (0.0, 1.0, 0.0)),
    ((0.55, 0.30, 0.04), (0.0, 1.0, 0.0)),
]
#: sideways pushes whose straight approach would come through a side wall and no candidate clears: refused
REFUSED = [
    ((0.10, 0.20, 0.04), (1.0, 0.2, 0.0)),
    ((0.50, 0.20, 0.04), (-1.0, 0.3, 0.0)),
    ((0.05, 0.30, 0.04), (1.0, 1.0, 0.0)),
    ((0.30, 0.10, 0.04), (1.0, 0.0, 0.0)),
]
#: pushes the straight approach cannot make (the wrist scrapes the floor board's front edge, a line near a
#: wrist singularity, a moveJ sweeping the TCP out of the workspace box, a side wall) but a candidate can
TILTED_OR_TURNED = [
    ((0.30, 0.20, 0.12), (0.0, 1.0, 0.0)),
    ((0.35, 0.15, 0.10), (0.6, 1.0, 0.0)),
    ((0.30, 0.20, 0.10), (1.0, 1.0, 0.0)),
    ((0.30, 0.20, 0.10), (-1.0, 1.0, 0.0)),
    ((0.05, 0.30, 0.04), (0.0, 1.0, 0.0)),
    ((0.55, 0.30, 0.04), (0.0, 1.0, 0.0)),
    ((0.25, 0.15, 0.10), (1.0, 0.5, 0.0)),
]
#: the real arm with only the straight candidate
STRAIGHT_ONLY = URArmConfig(approach=ApproachSettings(yaws_deg=(0.0,), pitches_deg=(0.0,)), approach_rolls_deg=(0.0,))


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _route(plan, config: URArmConfig) -> list[np.ndarray]:
    """The tcp2shelf poses (4x4) the plan's steps reach in order (the touch left out: it ends at the contact).

    The first moveJ's joints give the transit pose (its forward kinematics
    with the tool); the moveJ to home is left out.
    """
    base2shelf = np.linalg.inv(np.asarray(config.shelf2base))
    steps = plan.reach + plan.push
    assert steps[0].kind == "moveJ"
    poses = [base2shelf @ matrix_from_pose(fk_pose(steps[0].target, config.tcp2flange()))]
    poses += [base2shelf @ matrix_from_pose(step.target) for step in steps if step.kind == "moveL"]
    return poses


def _inside(point: np.ndarray) -> bool:
    return bool(0.0 < point[1] and 0.0 <= point[0] <= SHELF.width_m and 0.0 <= point[2] <= SHELF.height_m)


def _assert_shelf_route(poses: list[np.ndarray], contact, direction, settings: ApproachSettings, way,
                        roll_deg: float = 0.0) -> None:
    """In front of the shelf first and last, through the opening only, inside only on the approach line.

    way: the plan's waypoints (its approach direction: the push's, or turned
    or tilted by the candidate); roll_deg: the tool's roll about its axis.
    """
    u = _unit(direction)
    d = way.approach.direction
    # the approach keeps the push's heading unless turned, and only ever a tilt away from it
    assert d[1] > 0.1 and np.degrees(np.arccos(np.clip(_unit([*d[:2], 0.0]) @ _unit([*u[:2], 0.0]), -1, 1))) <= 30.1
    points = np.array([t[:3, 3] for t in poses])
    assert points[0][1] == pytest.approx(settings.transit_y_m) and points[-1][1] == pytest.approx(settings.transit_y_m)
    assert crossing_outside_opening(points, SHELF) is None
    at = np.array([contact[0], contact[1], min(contact[2], settings.push_height_m)])
    np.testing.assert_allclose(way.approach.at[:3, 3], at, atol=1e-12)  # the (lowered) contact
    stroke_end = at + way.stroke_direction * DISTANCE_M
    for point in points:
        # every pose on the straight line through the contact along the approach, but the stroke's end
        off_line = (point - at) - d * float((point - at) @ d)
        assert np.linalg.norm(off_line) < 1e-6 or np.allclose(point, stroke_end, atol=1e-9), f"{point} is off"
        if point[1] > 0.0:
            assert _inside(point)
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    rolled = tool_rotation(d) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    for t in poses:
        np.testing.assert_allclose(t[:3, :3], rolled, atol=1e-6)  # the cup's normal along the approach


@pytest.mark.parametrize(("contact", "direction"), ACCEPTED)
def test_real_push_goes_in_and_out_through_the_opening_along_the_push_and_ends_home(contact, direction):
    config = URArmConfig()
    plan = check_push(np.array(contact), np.array(direction), DISTANCE_M, config)
    _assert_shelf_route(_route(plan, config), contact, direction, config.approach, plan.waypoints,
                        plan.candidate.roll_deg)
    steps = plan.reach + plan.push
    assert steps[-1].kind == "moveJ" and np.allclose(steps[-1].target, config.home_q)
    # joint moves only from home to the transit pose in front of the shelf and back home
    assert [s.kind for s in steps].count("moveJ") == 2 and steps[0].kind == "moveJ"


@pytest.mark.parametrize(("contact", "direction"), TILTED_OR_TURNED)
def test_pushes_the_straight_approach_cannot_make_come_in_tilted_turned_or_rolled(contact, direction):
    with pytest.raises(ArmFault) as info:
        check_push(np.array(contact), np.array(direction), DISTANCE_M, STRAIGHT_ONLY)
    assert info.value.code == "envelope"
    plan = check_push(np.array(contact), np.array(direction), DISTANCE_M, URArmConfig())
    assert plan.candidate != STRAIGHT


@pytest.mark.parametrize(("contact", "direction"), REFUSED)
def test_real_push_whose_straight_approach_misses_the_opening_is_refused(contact, direction):
    with pytest.raises(ArmFault) as info:
        check_push(np.array(contact), np.array(direction), DISTANCE_M, URArmConfig())
    assert info.value.code == "envelope"


@pytest.mark.parametrize("config", [SimArmConfig(), URArmConfig()], ids=["sim", "real"])
@pytest.mark.parametrize(("contact", "direction"), ACCEPTED + REFUSED[:3])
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
        _assert_shelf_route(poses, contact, direction, config.approach, way)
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

    def push(contact, direction, free_to_m=1.0):
        goals.clear()
        return arm.push(np.array(contact), np.array(direction), DISTANCE_M, free_to_m=free_to_m), goals

    yield arm, push
    arm.close()
    world.close()


@pytest.mark.parametrize("free_to_m", [1.0, 0.03, None], ids=["known-free", "free-3cm", "no-map"])
@pytest.mark.parametrize("direction", [(0.0, 1.0, 0.0), (0.3, 1.0, 0.0)])
def test_real_and_simulated_arm_plan_the_same_waypoints(sim_push, direction, free_to_m):
    arm, push = sim_push
    contact = np.array([0.30, 0.12, 0.10])
    result, goals = push(contact, direction, free_to_m)
    assert result.ok, result.fault
    config = _sim_rig(arm)
    plan = check_push(contact, np.array(direction), DISTANCE_M, config, free_to_m=free_to_m)
    way = plan.waypoints
    # fast to near when the map knows the way free that far, else only to where the free way ends: free_to_m
    # into the shelf along the top view (the straight candidate, which both arms take here), the touch on from there
    start = matrix_from_pose(plan.reach[2].target)
    start_shelf = np.linalg.inv(config.shelf2base) @ start
    if free_to_m == 1.0:
        np.testing.assert_allclose(start_shelf, way.approach.near, atol=1e-9)
    else:
        u, at = np.array(direction) / np.linalg.norm(direction), way.approach.at[:3, 3]  # at: lowered to push height
        np.testing.assert_allclose(start_shelf[:3, 3], at - u * (at[1] / u[1] - (free_to_m or 0.0)), atol=1e-9)
    assert plan.reach[3].kind == "touch" and plan.reach[3].speed == config.touch_speed_mps
    # the simulated arm: outside, fast end, creep to far, the stroke, then near, outside, transit (home by joints)
    sim_in, sim_out = goals[:3], goals[-3:]
    for sim, shared in zip(sim_in + sim_out, [way.approach.outside, start_shelf, way.approach.far, *way.retreat]):
        np.testing.assert_allclose(sim, shared, atol=1e-9)
    # the real arm sends the same shelf-frame poses, as UR poses in its base
    real = [plan.reach[1], *plan.push[1:4]]
    for step, shared in zip(real, [way.approach.outside, *way.retreat]):
        np.testing.assert_allclose(np.linalg.inv(config.shelf2base) @ matrix_from_pose(step.target), shared,
                                   atol=1e-9)
    # the touch ends where it always did: max_touch_travel_m past near
    end = start[:3, 3] + plan.reach[3].target
    np.testing.assert_allclose(end, (config.shelf2base @ way.approach.near)[:3, 3]
                               + plan.reach[3].direction * config.envelope.max_touch_travel_m, atol=1e-9)
    # the moveJ from home reaches the same transit pose (its joints by IK)
    transit = matrix_from_pose(fk_pose(plan.reach[0].target, config.tcp2flange()))
    np.testing.assert_allclose(np.linalg.inv(config.shelf2base) @ transit, way.approach.transit, atol=1e-9)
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
    transit = (base2shelf @ matrix_from_pose(fk_pose(plan.reach[0].target, config.tcp2flange())))[:3, 3]
    assert max(start[1], transit[1]) < 0.0


def test_plan_push_refuses_directions_that_do_not_point_into_the_shelf():
    with pytest.raises(ArmFault, match="does not point into the shelf"):
        plan_push(np.array([0.3, 0.1, 0.05]), np.array([0.0, -1.0, 0.0]), DISTANCE_M, URArmConfig())
