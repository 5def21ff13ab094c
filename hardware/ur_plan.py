"""The commands a UR arm sends for a remove or a push: pure plans and their envelope checks.

``URArm`` and ``DryRunArm`` execute the same plans: ``check_remove`` /
``check_push`` before anything is sent, then the parts of the plan that
follow the touch, computed again from where the touch stopped
(``plan_remove(..., touch_depth_m=...)``, ``plan_push(..., touch_base=...)``).
A push follows the simulated arm's waypoints (``clutter_search.approach_plan``).
Neither moves blind: the moveL at move speed ends where the loop's map stops
knowing the way free (``free_to_m``, ``approach_plan.guard_distance_m``) if
that comes before the pre-touch pose, and the touch starts there.
Like the simulated arm, the checks try turned and tilted approaches (the
shared ``ApproachSettings.yaws_deg`` / ``pitches_deg``, in the same order)
and, on the real arm only, the tool turned about its own axis
(``URArmConfig.approach_rolls_deg``): the first :class:`Candidate` that
passes every check is planned. ``check_remove`` / ``check_push`` take a
``TargetCheck`` too: the real arm's asks the controller about every place a
candidate's plan commands (``plan_targets``), so a candidate the controller
refuses is passed over like one the envelope refuses.
Poses are UR poses ``[x, y, z, rx, ry, rz]`` of the TCP in ``base`` (metres,
axis-angle); points in ``shelf`` (metres).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from clutter_search.approach_plan import (
    REMOVE_DIRECTION,
    PushWaypoints,
    approach_candidates,
    crossing_outside_opening,
    guard_distance_m,
    plan_push_waypoints,
    tcp_pose,
    turned,
)
from clutter_search.interfaces import UNREACHABLE_FAULT, ActionResult, ArmFault
from clutter_search.kinematics import ik_nearest, matrix_from_pose, pose_from_matrix
from hardware.ur_config import URArmConfig
from hardware.ur_paths import check_plan_paths
from hardware.ur_targets import TargetCheck, plan_targets

logger = logging.getLogger(__name__)

_Plan = TypeVar("_Plan")


@dataclass(frozen=True)
class Candidate:
    """One way in: the approach turned yaw_deg about shelf z, tilted pitch_deg, the tool rolled roll_deg (deg).

    yaw and pitch are ``approach_plan.turned``'s (the simulated arm's
    candidates); roll turns the tool about its own z axis, the suction rod's,
    which moves only the wrist.
    """

    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0


#: the straight, level approach with the tool as configured
STRAIGHT = Candidate()
#: ``free_to_m`` of the plans the whole-path checks follow: ``ur_paths`` samples moveL moves, not touches, and a
#: touch from where the known-free way ends runs along the same straight line as the moveL to the pre-touch
#: pose would, so the paths are followed on that line, sampled as a moveL to the pre-touch pose
ALONG_THE_LINE = math.inf


def candidates(config: URArmConfig, *, pitch: bool) -> list[Candidate]:
    """The candidates in the order they are tried: the simulated arm's (yaw, pitch), each with every roll."""
    return [Candidate(yaw, tilt, roll) for yaw, tilt in approach_candidates(config.approach, pitch=pitch)
            for roll in config.approach_rolls_deg]


def _first_passing(options: list[Candidate], check: Callable[[Candidate], _Plan], what: str) -> _Plan:
    """check(candidate) for the first of options that passes; ArmFault with the first one's reason if none does."""
    first = None
    for candidate in options:
        try:
            plan = check(candidate)
        except ArmFault as exc:
            first = first or exc
            continue
        if candidate != options[0]:
            logger.info("%s: the first approach is refused (%s); taking %s", what, first.reason, candidate)
        return plan
    if len(options) == 1:
        raise first
    raise ArmFault(f"{first.reason} (and the other {len(options) - 1} approach candidates are refused too)",
                   code=first.code)


def refused(fault: ArmFault, duration_s: float = 0.0) -> ActionResult:
    """The failed result of an action whose checks refused it before anything moved (``unreachable: ...``)."""
    logger.warning("refused before any motion (%s): %s", fault.code, fault.reason)
    return ActionResult(ok=False, fault=f"{UNREACHABLE_FAULT}: {fault.reason} ({fault.code})", duration_s=duration_s)


def _rot_z(deg: float) -> np.ndarray:
    """3x3 rotation by deg about z."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rolled(tcp2shelf: np.ndarray, roll_deg: float) -> np.ndarray:
    """A copy of the 4x4 pose tcp2shelf turned roll_deg about its own z axis (the tool's)."""
    t = tcp2shelf.copy()
    if roll_deg:
        t[:3, :3] = t[:3, :3] @ _rot_z(roll_deg)
    return t


@dataclass(frozen=True)
class Step:
    """One planned robot command: ``moveL`` / ``moveJ`` / ``touch`` / ``gripper``.

    target: (6,) UR pose for moveL, joints for moveJ, (1,) 1.0 close / 0.0
    open for gripper; for a touch, (3,) metres in base from where the touch
    starts to its farthest point (``direction`` times the envelope's
    ``max_touch_travel_m``): a moveL there with contact detection, so no
    touch can go further. direction: (3,) unit vector in base (touch).
    check_force: the TCP force along the move is watched against the
    envelope's limit while the move runs (the push stroke).
    """

    kind: str
    target: np.ndarray
    speed: float
    accel: float
    note: str
    direction: np.ndarray | None = None
    check_force: bool = False


def pose_in_base(point_shelf: np.ndarray, rotation: np.ndarray, config: URArmConfig) -> np.ndarray:
    """UR pose (6,) in base of the TCP at point_shelf (3,) with the 3x3 tool2shelf rotation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = point_shelf
    return pose_from_matrix(np.asarray(config.shelf2base) @ t)


def _touch(direction_base: np.ndarray, config: URArmConfig, note: str, guarded_m: float = 0.0) -> Step:
    """A touch along direction_base (3,) unit vector in base at touch speed, under contact detection.

    It starts guarded_m (m) before the pre-touch pose, where the way known
    free ends (``approach_plan.guard_distance_m``), and ends
    max_touch_travel_m past the pre-touch pose, contact or not.
    """
    d = np.asarray(direction_base, dtype=float)
    travel = d * (guarded_m + config.envelope.max_touch_travel_m)
    return Step("touch", travel, config.touch_speed_mps, config.move_accel_mps2, note, direction=d)


def joint_move_to(pose_base: np.ndarray, config: URArmConfig, note: str) -> Step:
    """moveJ from home to the joints reaching the UR pose pose_base (6,): the closed-form IK nearest home_q.

    The arm leaves home for the shelf in joint space (a moveL from home would turn the wrist through the
    tool's whole reorientation along the line, near singular poses); ``ur_paths`` checks where the links go.
    """
    q = ik_nearest(np.asarray(config.home_q), matrix_from_pose(pose_base), tcp2flange=config.tcp2flange())
    if q is None:
        raise ArmFault(f"{note}: the pose {np.round(pose_base[:3], 3).tolist()} m (base) is out of the arm's reach",
                       code="envelope")
    return Step("moveJ", q, config.joint_speed_rps, config.joint_accel_rps2, note)


def check_paths(steps: list[Step], q_start: np.ndarray, config: URArmConfig, *, keepout=None) -> np.ndarray:
    """Follow steps from joints q_start (6,) rad through joint space (``hardware.ur_paths``) with config's tool,
    shelf and workspace box; ArmFault on the first unsafe sample. keepout: boxes instead of the cabinet's.
    Returns the joints at the end."""
    return check_plan_paths(steps, np.asarray(q_start, dtype=float), tcp2flange=config.tcp2flange(),
                            shelf2base=np.asarray(config.shelf2base), shelf=config.shelf, keepout=keepout,
                            workspace_base=(config.envelope.workspace_min_base, config.envelope.workspace_max_base))


def _check_paths(plans: list[list[Step]], config: URArmConfig) -> None:
    """Follow each step list from home (plans start there); ArmFault on the first unsafe one."""
    for steps in plans:
        check_paths(steps, np.asarray(config.home_q), config)


def check_steps(steps: list[Step], config: URArmConfig) -> None:
    """Refuse the whole sequence if any step lies outside config's envelope (moveJ checked at config's TCP)."""
    envelope = config.envelope
    for step in steps:
        what = f"{step.kind} ({step.note})"
        if step.kind == "moveL":
            envelope.check_linear(step.speed, step.accel, what)
            envelope.check_pose(step.target, what)
        elif step.kind == "moveJ":
            envelope.check_joint(step.target, step.speed, step.accel, what, config.tcp2flange())
        elif step.kind == "touch":
            envelope.check_linear(step.speed, step.accel, what)


@dataclass(frozen=True)
class RemovePlan:
    """The commands of a guarded remove, in three parts.

    reach: in front of the shelf, to the pre-touch pose, (with a gripper:
    suction on, so the cup seals as it meets the face), then the touch along
    the approach. take (sent when the touch stopped at the face): with a
    gripper the press ``grasp_press_m`` further and the vacuum check
    (``check_vacuum``), then lift, pull out, drop, release, home. retreat
    (sent when the touch stopped short, ``blocked``, or no vacuum came,
    ``grasp_failed``): suction off, back to where the touch started (the
    pre-touch pose, or where the way known free ended), out in front of the
    shelf, home.
    touch_base: (6,) UR pose in base where the touch should stop, the grasp
    pose (``grasp_standoff_m`` before the object's point). direction_base:
    (3,) unit approach direction in base. candidate: the way in (yaw and
    roll; a remove is never tilted), for the plans after the touch.
    """

    reach: list[Step]
    take: list[Step]
    retreat: list[Step]
    touch_base: np.ndarray
    direction_base: np.ndarray
    candidate: Candidate = STRAIGHT


def plan_remove(point_shelf: np.ndarray, config: URArmConfig, touch_depth_m: float = 0.0,
                candidate: Candidate = STRAIGHT, free_to_m: float | None = None) -> RemovePlan:
    """Commands that take the object whose face is at point_shelf (3,) metres out of the shelf, then go home.

    touch_depth_m: where the touch stopped, metres along the approach past the
    expected grasp pose (negative: before it); the grasp and lift happen there.
    candidate: the approach along shelf +y turned by its yaw_deg (the tool
    with it), the tool rolled by its roll_deg; its pitch_deg is ignored.
    free_to_m: as ``Arm.remove``'s: the moveL at move speed ends at the
    pre-touch pose or, where the way is not known free that far, earlier
    (``approach_plan.guard_distance_m``); the touch starts there.
    """
    p = np.asarray(point_shelf, dtype=float)
    way_in = np.array(REMOVE_DIRECTION)
    d = turned(way_in, candidate.yaw_deg, 0.0)  # the way in, shelf frame
    rotation = _rot_z(candidate.yaw_deg) @ np.asarray(config.tool2shelf) @ _rot_z(candidate.roll_deg)

    def on_line(y: float) -> np.ndarray:
        """The point of the approach line through p at shelf y."""
        return p + d * (y - p[1]) / d[1]

    front_point = on_line(-config.approach_clearance_m)
    grasp = p + d * (touch_depth_m - config.grasp_standoff_m)
    v, a = config.move_speed_mps, config.move_accel_mps2
    qv, qa = config.joint_speed_rps, config.joint_accel_rps2
    grip = config.gripper_output is not None
    d_base = np.asarray(config.shelf2base)[:3, :3] @ d
    front_pose = pose_in_base(front_point, rotation, config)
    front = joint_move_to(front_pose, config, "approach in front of the shelf")
    gap_m = config.grasp_standoff_m + config.remove_touch_start_m  # the pre-touch pose before the point
    guard_m = guard_distance_m(p, d, way_in, gap_m, free_to_m)
    fast = "approach the object's face" if guard_m == gap_m else "approach as far as the way is known free"
    pre = Step("moveL", pose_in_base(p - d * guard_m, rotation, config), v, a, fast)
    touch = _touch(d_base, config, "touch the object's face", guard_m - gap_m)
    home = Step("moveJ", np.asarray(config.home_q), qv, qa, "home")
    # With a gripper the cup presses on past the contact to seal, and lifts from there.
    held = grasp + d * config.grasp_press_m if grip else grasp
    grasp_steps = [
        Step("moveL", pose_in_base(held, rotation, config), config.touch_speed_mps, a, "press the cup on"),
        Step("check_vacuum", np.zeros(1), 0.0, 0.0, "vacuum switch"),
    ]
    take = [
        *(grasp_steps if grip else []),
        Step("moveL", pose_in_base(held + [0.0, 0.0, config.lift_m], rotation, config), v, a, "lift"),
        Step("moveL", pose_in_base(front_point + [0.0, 0.0, config.lift_m], rotation, config), v, a, "pull out"),
        *([Step("moveJ", np.asarray(config.drop_q), qv, qa, "drop")] if config.drop_q is not None else []),
        *([Step("gripper", np.array([0.0]), 0.0, 0.0, "release")] if grip else []),
        home,
    ]
    retreat = [
        *([Step("gripper", np.array([0.0]), 0.0, 0.0, "suction off")] if grip else []),
        # back to where the touch started: behind wherever it stopped, on the way known free
        Step("moveL", pre.target, v, a, "retreat from the obstruction"),
        Step("moveL", front_pose, v, a, "retreat out of the shelf"),
        home,
    ]
    touch_base = pose_in_base(p - d * config.grasp_standoff_m, rotation, config)
    suction_on = [Step("gripper", np.array([1.0]), 0.0, 0.0, "suction on before the touch")] if grip else []
    return RemovePlan([front, pre, *suction_on, touch], take, retreat, touch_base, d_base, candidate)


def check_remove(point_shelf: np.ndarray, config: URArmConfig, target_check: TargetCheck | None = None, *,
                 free_to_m: float | None = None) -> RemovePlan:
    """The remove plan for point_shelf (3,) m, after checking every pose any touch outcome can command.

    The touch stops between where it starts (the pre-touch pose, or before
    it where the way is not known free: free_to_m, as ``plan_remove``'s) and
    max_touch_travel_m past the pre-touch pose; a stop more than
    remove_obstruction_m before the grasp pose only retreats, to the touch's
    start. The workspace box is convex, so checking the plans for the touch
    stopping at the pre-touch pose and at its farthest point (and that
    point) covers every stop in between. The plan is then
    followed through joint space (``hardware.ur_paths``). Candidates
    (``candidates``, level: the simulated remove is never tilted) are tried in
    order and the first passing everything is returned; if none does, the
    first one's reason is raised (ArmFault ``envelope``, or target_check's).
    target_check: asked last, with every target of both ends' plans.
    """
    return _first_passing(candidates(config, pitch=False),
                          lambda c: _check_remove_candidate(point_shelf, config, c, target_check, free_to_m),
                          f"remove at {np.round(point_shelf, 3).tolist()}")


def _check_remove_candidate(point_shelf: np.ndarray, config: URArmConfig, candidate: Candidate,
                            target_check: TargetCheck | None, free_to_m: float | None) -> RemovePlan:
    """check_remove for one candidate."""
    env = config.envelope
    nearest, farthest = -config.remove_touch_start_m, env.max_touch_travel_m - config.remove_touch_start_m
    steps: list[Step] = []
    for depth_m in (nearest, farthest):
        plan = plan_remove(point_shelf, config, touch_depth_m=depth_m, candidate=candidate, free_to_m=free_to_m)
        check_steps(plan.reach + plan.take + plan.retreat, config)
        steps += plan.reach + plan.take + plan.retreat
    far = plan.touch_base.copy()
    far[:3] += plan.direction_base * farthest
    env.check_pose(far, "touch (remove, farthest point)")
    plan = plan_remove(point_shelf, config, candidate=candidate, free_to_m=free_to_m)
    line = plan_remove(point_shelf, config, candidate=candidate, free_to_m=ALONG_THE_LINE)
    _check_paths([line.reach + line.take, line.reach[:2] + line.retreat], config)
    if target_check is not None:
        target_check(plan_targets(steps))
    return plan


@dataclass(frozen=True)
class PushPlan:
    """The commands of a push, in two parts, from the simulated arm's waypoints (``waypoints``, shelf frame).

    reach: moveJ to the transit pose in front of the shelf, to the opening,
    to ``approach.push_standoff_m`` before the contact, or only as far as
    the way is known free (one straight line through the contact, the tool's
    z axis along the approach), then the touch along it. push (sent when the
    touch stopped at the contact): the stroke, moveL ``distance_m`` further
    at ``push_speed_mps`` watching the TCP force, then back before the
    contact, out of the shelf, to the transit pose (moveL) and home (moveJ).
    retreat (sent when the touch stopped more than ``push_obstruction_m``
    before the contact, ``blocked``): back to where the touch started at
    touch speed, out of the shelf, to the transit pose, home.
    direction_base: (3,) unit push direction in base, the stroke's (the
    touch goes along the approach, the same unless the candidate turns it).
    candidate: the approach's turn, tilt and the tool's roll, for the plan
    after the touch.
    """

    reach: list[Step]
    push: list[Step]
    retreat: list[Step]
    waypoints: PushWaypoints
    direction_base: np.ndarray
    candidate: Candidate = STRAIGHT


def plan_push(
    contact_shelf: np.ndarray,
    direction_shelf: np.ndarray,
    distance_m: float,
    config: URArmConfig,
    touch_base: np.ndarray | None = None,
    candidate: Candidate = STRAIGHT,
    free_to_m: float | None = None,
) -> PushPlan:
    """Commands that push distance_m metres at contact_shelf (3,) m along direction_shelf (3,), shelf frame.

    The waypoints are ``approach_plan.plan_push_waypoints``'s, the simulated
    arm's for the same candidate's yaw and pitch: the contact lowered to
    ``push_height_m``, the tool facing along the approach, in and out through
    the opening; the real arm may also roll the tool about its axis
    (``candidate.roll_deg``). Unlike the simulated arm, the real one does not
    shift off the body's centre after the touch (that needs the body's
    extent; the loop already picks an off-centre contact) and cannot stop at
    a turn of ``push_stop_turn_deg`` (nothing senses the object's pose): the
    stroke runs the full distance_m unless the force limit stops it.
    touch_base: (6,) UR pose in base where the touch stopped, the stroke's
    start; None: at the contact point. free_to_m: as ``Arm.push``'s: the
    moveL at move speed ends at ``near`` or, where the way is not known free
    that far, earlier (``approach_plan.guard_distance_m``); the touch starts
    there. A zero direction, or an approach not pointing into the shelf, is
    refused with ``ArmFault`` (``envelope``).
    """
    try:
        way = plan_push_waypoints(contact_shelf, direction_shelf, distance_m, config.approach,
                                  candidate.yaw_deg, candidate.pitch_deg)
    except ValueError as exc:
        raise ArmFault(f"push: {exc}", code="envelope") from None
    shelf2base = np.asarray(config.shelf2base)
    d_base = shelf2base[:3, :3] @ way.stroke_direction
    v, a = config.move_speed_mps, config.move_accel_mps2

    def base(tcp2shelf: np.ndarray) -> np.ndarray:
        return pose_from_matrix(shelf2base @ _rolled(tcp2shelf, candidate.roll_deg))

    approach = way.approach
    point, along = approach.at[:3, 3], approach.direction
    gap_m = config.approach.push_standoff_m
    guard_m = guard_distance_m(point, along, np.asarray(direction_shelf, dtype=float), gap_m, free_to_m)
    start = base(tcp_pose(point - along * guard_m, along))
    reach = [
        joint_move_to(base(approach.transit), config, "in front of the shelf"),
        Step("moveL", base(approach.outside), v, a, "at the opening"),
        Step("moveL", start, v, a, "before the contact" if guard_m == gap_m else "as far as the way is known free"),
        # along the (maybe turned) approach, as the simulated creep; the stroke keeps the push's heading
        _touch(shelf2base[:3, :3] @ along, config, "touch", guard_m - gap_m),
    ]
    if touch_base is None:
        end = base(way.stroke_end)
    else:
        end = np.array(touch_base, dtype=float)
        end[:3] += d_base * distance_m
    near, outside, transit = (base(pose) for pose in way.retreat)
    push = [
        Step("moveL", end, config.push_speed_mps, a, "push", check_force=True),
        # off the pushed object as gently as the touch came in
        Step("moveL", near, config.touch_speed_mps, a, "back before the contact"),
        Step("moveL", outside, v, a, "out of the shelf"),
        Step("moveL", transit, v, a, "in front of the shelf"),
        Step("moveJ", np.asarray(config.home_q), config.joint_speed_rps, config.joint_accel_rps2, "home"),
    ]
    # off the obstruction as gently as the touch met it, to where the touch started (behind it, known free)
    retreat = [Step("moveL", start, config.touch_speed_mps, a, "back off the obstruction"), *push[2:]]
    return PushPlan(reach, push, retreat, way, d_base, candidate)


def check_push(contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float,
               config: URArmConfig, target_check: TargetCheck | None = None, *,
               free_to_m: float | None = None) -> PushPlan:
    """The push plan (contact where expected), after checking the distance, the route and every pose it can reach.

    The touch stops between where it starts (``near``, or before it where
    the way is not known free: free_to_m, as ``plan_push``'s) and
    max_touch_travel_m past ``near``, and the stroke goes distance_m beyond;
    the workspace box is convex, so the plans for the touch stopping at once and at its farthest point
    (and that point) cover every stop in between. The tool's route from the
    transit pose in and back out must cross the shelf front (y = 0) inside
    the opening, ``opening_margin_m`` clear of its edges. The whole plan is
    followed through joint space from ``home_q`` (``hardware.ur_paths``):
    links clear of the cabinet, no moveJ into the compartment, no joint
    turning more than half a turn, no singular line. Candidates
    (``candidates``: the simulated arm's turns and tilts, each with every
    roll) are tried in order and the first passing everything is returned;
    if none does, the first one's reason is raised (ArmFault ``envelope``, or
    target_check's). target_check: asked last, with every target of the
    plans for both touch ends. A push whose straight approach does not point
    into the shelf is refused at once, as the simulated arm refuses it.
    """
    config.envelope.check_push(distance_m)
    try:
        plan_push_waypoints(contact_shelf, direction_shelf, distance_m, config.approach)
    except ValueError as exc:
        raise ArmFault(f"push: {exc}", code="envelope") from None
    return _first_passing(candidates(config, pitch=True),
                          lambda c: _check_push_candidate(contact_shelf, direction_shelf, distance_m, config, c,
                                                          target_check, free_to_m),
                          f"push at {np.round(contact_shelf, 3).tolist()}")


def _check_push_candidate(contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float,
                          config: URArmConfig, candidate: Candidate, target_check: TargetCheck | None,
                          free_to_m: float | None) -> PushPlan:
    """check_push for one candidate, the cheap checks first."""
    env = config.envelope
    plan = plan_push(contact_shelf, direction_shelf, distance_m, config, candidate=candidate, free_to_m=free_to_m)
    way = plan.waypoints
    a = way.approach
    deepest = a.near[:3, 3] + a.direction * env.max_touch_travel_m + way.stroke_direction * distance_m
    route = np.array([a.transit[:3, 3], a.outside[:3, 3], a.near[:3, 3], deepest, *(w[:3, 3] for w in way.retreat)])
    crossing = crossing_outside_opening(route, config.shelf, config.opening_margin_m)
    if crossing is not None:
        raise ArmFault(f"push: the approach ({candidate}) crosses the shelf front at x = {crossing[0]:.3f}, "
                       f"z = {crossing[2]:.3f} m (shelf), not inside the opening {config.opening_margin_m} m clear "
                       "of its edges", code="envelope")
    check_steps(plan.reach + plan.push + plan.retreat, config)
    start = plan.reach[2].target
    far = start.copy()
    far[:3] += plan.reach[3].target
    env.check_pose(far, "touch (farthest point)")
    steps = plan.reach + plan.push + plan.retreat
    for touch_base in (start, far):
        stroke = plan_push(contact_shelf, direction_shelf, distance_m, config, touch_base, candidate, free_to_m).push
        check_steps(stroke, config)
        steps += stroke
    line = plan_push(contact_shelf, direction_shelf, distance_m, config, candidate=candidate, free_to_m=ALONG_THE_LINE)
    _check_paths([line.reach + line.push, line.reach[:3] + line.retreat], config)
    if target_check is not None:
        target_check(plan_targets(steps))
    return plan
