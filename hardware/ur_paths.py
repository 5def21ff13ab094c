"""Whole-path checks of a UR plan: the arm's links against the shelf's keep-out boxes, joint travel, singularities.

``hardware.ur_plan.check_steps`` checks where each command ends (the TCP in
the workspace box, speeds within limits). A real arm also sweeps its links
between those ends: a ``moveJ`` (home, drop) moves on a straight line in
joint space, its wrist and elbow far from the TCP's line, and a ``moveL``
can pass a singularity or unwind a wrist. Here a plan is followed through
joint space from a start configuration (``moveJ`` to its target, ``moveL``
and the touch by damped-least-squares IK from the previous joints, as the
controller keeps its branch) and every sample is checked:

- sample points on the arm (the DH frame origins 1..6 with points between
  them, radius ``link_radius_m``, and the tool from flange to TCP, radius
  ``tool_radius_m``) stay out of every keep-out box;
- a ``moveJ`` never enters the compartment itself (only straight moves go in);
- no joint travels more than ``max_joint_travel_rad`` in one move (wrist 3
  turning a full circle winds up the vacuum hose);
- every ``moveL`` sample has an IK solution and the Jacobian's smallest
  singular value stays above ``min_singular_value``.

Frames: keep-out boxes are axis-aligned in ``shelf``; joints in radians;
points in ``base`` unless named ``_shelf``. Pure numpy: nothing here talks
to a robot. A refusal is ``ArmFault`` with code ``envelope``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from clutter_search.interfaces import ArmFault, ShelfGeometry
from clutter_search.kinematics import (
    fk_frames,
    ik_nearest,
    interpolate_rotation,
    jacobian,
    matrix_from_pose,
    transform_error,
)

if TYPE_CHECKING:  # ur_plan calls these checks
    from hardware.ur_plan import Step


@dataclass(frozen=True)
class KeepOutBox:
    """A box no part of the arm may enter: lo_shelf, hi_shelf (3,) corners in metres, shelf frame."""

    name: str
    lo_shelf: tuple[float, float, float]
    hi_shelf: tuple[float, float, float]

    def depth_inside(self, points_shelf: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
        """(n,) how far each sphere (points_shelf (n, 3), radius_m (n,)) reaches into the box, metres; <= 0 outside."""
        lo, hi = np.asarray(self.lo_shelf), np.asarray(self.hi_shelf)
        # signed distance of each centre to the box (negative inside): the outside part plus,
        # for a centre inside, its distance to the nearest face
        gap = np.maximum(lo - points_shelf, points_shelf - hi)
        distance = np.linalg.norm(np.maximum(gap, 0.0), axis=1) + np.minimum(gap.max(axis=1), 0.0)
        return radius_m - distance


@dataclass(frozen=True)
class PathLimits:
    """How the arm is sampled and what it must keep clear of (metres, radians)."""

    #: radius of the spheres along the arm's links (UR5e wrists are about 9 cm across), m
    link_radius_m: float = 0.045
    #: radius of the spheres along the tool, flange to TCP, m
    tool_radius_m: float = 0.02
    #: sample spheres per link between consecutive DH frame origins
    points_per_link: int = 4
    #: largest joint step between two samples of a moveJ, rad
    joint_step_rad: float = 0.05
    #: largest TCP step between two samples of a moveL, m
    line_step_m: float = 0.02
    #: no joint may travel more than this in one move, rad
    max_joint_travel_rad: float = math.pi
    #: a moveL sample whose Jacobian has a smaller singular value is too near a singularity
    min_singular_value: float = 0.02
    #: a joint turning more than this between two samples of a moveL passes a singularity, rad
    max_sample_jump_rad: float = 0.35


def shelf_keepout(shelf: ShelfGeometry, *, board_m: float = 0.02, surround_m: float = 0.25) -> tuple[KeepOutBox, ...]:
    """The shelf around one compartment as keep-out boxes, shelf frame.

    The compartment (x in [0, width], y in [0, depth], z in [0, height]) is
    open at the front (y = 0); everything else of the cabinet is solid: its
    side walls, the board below and above (with the compartments beyond,
    ``surround_m`` of them) and the back (``board_m``). The cabinet's front
    face is the plane y = 0.
    """
    w, d, h = shelf.width_m, shelf.depth_m, shelf.height_m
    s, b = surround_m, board_m
    return (
        KeepOutBox("left side", (-s, 0.0, -s), (0.0, d + b, h + s)),
        KeepOutBox("right side", (w, 0.0, -s), (w + s, d + b, h + s)),
        KeepOutBox("below the floor", (0.0, 0.0, -s), (w, d + b, 0.0)),
        KeepOutBox("above the top", (0.0, 0.0, h), (w, d + b, h + s)),
        KeepOutBox("back", (0.0, d, 0.0), (w, d + b, h)),
    )


def compartment_box(shelf: ShelfGeometry) -> KeepOutBox:
    """The compartment's inside: only straight moves (approach, touch, pull out) go in there."""
    return KeepOutBox("inside the compartment", (0.0, 0.0, 0.0), (shelf.width_m, shelf.depth_m, shelf.height_m))


def arm_spheres(q: np.ndarray, tcp2flange: np.ndarray, limits: PathLimits) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Sample spheres on the arm at joints q (6,) rad: centres (n, 3) m in base, radii (n,) m, part names (n,)."""
    frames = fk_frames(np.asarray(q, dtype=float))
    origins = [f[:3, 3] for f in frames[1:]]
    tcp = (frames[-1] @ tcp2flange)[:3, 3]
    centres, radii, names = [], [], []
    k = limits.points_per_link
    for i in range(len(origins) - 1):
        for s in np.linspace(0.0, 1.0, k, endpoint=False):
            centres.append(origins[i] + s * (origins[i + 1] - origins[i]))
            radii.append(limits.link_radius_m)
            names.append(f"link {i + 1}-{i + 2}")
    for s in np.linspace(0.0, 1.0, k + 1):
        centres.append(origins[-1] + s * (tcp - origins[-1]))
        radii.append(limits.tool_radius_m)
        names.append("tool")
    return np.array(centres), np.array(radii), names


def check_clear(q: np.ndarray, tcp2flange: np.ndarray, base2shelf: np.ndarray, boxes: Sequence[KeepOutBox],
                limits: PathLimits, what: str) -> None:
    """Refuse joints q (6,) rad if a sphere on the arm reaches into one of boxes."""
    centres, radii, names = arm_spheres(q, tcp2flange, limits)
    centres_shelf = centres @ base2shelf[:3, :3].T + base2shelf[:3, 3]
    for box in boxes:
        depth = box.depth_inside(centres_shelf, radii)
        worst = int(np.argmax(depth))
        if depth[worst] > 0.0:
            raise ArmFault(f"{what}: the arm's {names[worst]} would reach {depth[worst] * 1e3:.0f} mm into the "
                           f"keep-out box '{box.name}' at shelf {np.round(centres_shelf[worst], 3).tolist()} m",
                           code="envelope")


def check_travel(q0: np.ndarray, q1: np.ndarray, limits: PathLimits, what: str) -> None:
    """Refuse a move from q0 to q1 (6,) rad in which a joint travels more than max_joint_travel_rad."""
    travel = np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))
    j = int(np.argmax(travel))
    if travel[j] > limits.max_joint_travel_rad:
        raise ArmFault(f"{what}: joint {j} would travel {math.degrees(travel[j]):.0f} deg (limit "
                       f"{math.degrees(limits.max_joint_travel_rad):.0f} deg)", code="envelope")


def joint_move_samples(q0: np.ndarray, q1: np.ndarray, limits: PathLimits) -> np.ndarray:
    """(n, 6) joints along a moveJ from q0 to q1 (6,) rad, both ends included (linear in joint space)."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    n = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / limits.joint_step_rad))
    return q0 + np.linspace(0.0, 1.0, n + 1)[:, None] * (q1 - q0)


def line_move_samples(q0: np.ndarray, target_pose: np.ndarray, tcp2flange: np.ndarray, limits: PathLimits,
                      what: str) -> np.ndarray:
    """(n, 6) joints along a moveL from joints q0 (6,) rad to the UR pose target_pose (6,), by IK from q0.

    The TCP moves on the straight line and the orientation turns uniformly,
    as the controller's moveL does. Raises ArmFault if a sample has no IK
    solution or lies too near a singularity.
    """
    start = fk_frames(np.asarray(q0, dtype=float))[-1] @ tcp2flange
    goal = matrix_from_pose(np.asarray(target_pose, dtype=float))
    err = transform_error(start, goal)
    n = max(1, math.ceil(float(np.linalg.norm(err[:3])) / limits.line_step_m),
            math.ceil(float(np.linalg.norm(err[3:])) / (4 * limits.joint_step_rad)))
    qs = [np.asarray(q0, dtype=float)]
    for s in np.linspace(0.0, 1.0, n + 1)[1:]:
        pose = np.eye(4)
        pose[:3, :3] = interpolate_rotation(start[:3, :3], goal[:3, :3], float(s))
        pose[:3, 3] = start[:3, 3] + s * (goal[:3, 3] - start[:3, 3])
        q = ik_nearest(qs[-1], pose, tcp2flange=tcp2flange)
        if q is None:
            raise ArmFault(f"{what}: the line leaves the arm's reach at {np.round(pose[:3, 3], 3).tolist()} m",
                           code="envelope")
        jump = float(np.max(np.abs(q - qs[-1])))
        if jump > limits.max_sample_jump_rad:
            raise ArmFault(f"{what}: the joints jump {math.degrees(jump):.0f} deg between two samples of the line "
                           f"at {np.round(pose[:3, 3], 3).tolist()} m (it passes a singularity)", code="envelope")
        sigma = float(np.linalg.svd(jacobian(q, tcp2flange), compute_uv=False)[-1])
        if sigma < limits.min_singular_value:
            raise ArmFault(f"{what}: the line passes near a singularity at {np.round(pose[:3, 3], 3).tolist()} m "
                           f"(smallest singular value {sigma:.3f} < {limits.min_singular_value})", code="envelope")
        qs.append(q)
    return np.array(qs)


def check_plan_paths(steps: Sequence[Step], q_start: np.ndarray, *, tcp2flange: np.ndarray, shelf2base: np.ndarray,
                     shelf: ShelfGeometry, limits: PathLimits | None = None,
                     keepout: Sequence[KeepOutBox] | None = None,
                     workspace_base: tuple[Sequence[float], Sequence[float]] | None = None) -> np.ndarray:
    """Follow steps through joint space from q_start (6,) rad and refuse the plan if any sample is unsafe.

    moveJ samples stay out of the keep-out boxes (default: ``shelf_keepout``)
    and out of the compartment; moveL samples stay out of the boxes; no move
    turns a joint more than the travel limit. Other steps (the touch, the
    gripper) are skipped: a touch runs along the line between the moveL
    targets around it, which is sampled. tcp2flange: 4x4 tool offset;
    shelf2base: 4x4. workspace_base: (lower, upper) corners (3,) m in base of
    the box the TCP must stay in at every sample (the controller-side monitor
    faults a moveJ that sweeps the TCP out of it); None: not checked.
    Returns the joints (6,) at the end of the plan.
    """
    limits = limits or PathLimits()
    boxes = tuple(keepout) if keepout is not None else shelf_keepout(shelf)
    base2shelf = np.linalg.inv(np.asarray(shelf2base, dtype=float))
    q = np.asarray(q_start, dtype=float)
    for step in steps:
        what = f"{step.kind} ({step.note})"
        if step.kind == "moveJ":
            check_travel(q, step.target, limits, what)
            samples = joint_move_samples(q, step.target, limits)
            checked = (*boxes, compartment_box(shelf))
        elif step.kind == "moveL":
            samples = line_move_samples(q, step.target, tcp2flange, limits, what)
            check_travel(q, samples[-1], limits, what)
            checked = boxes
        else:
            continue
        for qs in samples:
            check_clear(qs, tcp2flange, base2shelf, checked, limits, what)
            if workspace_base is not None:
                tcp = (fk_frames(qs)[-1] @ tcp2flange)[:3, 3]
                if np.any(tcp < workspace_base[0]) or np.any(tcp > workspace_base[1]):
                    raise ArmFault(f"{what}: the TCP would pass {np.round(tcp, 3).tolist()} m (base), outside the "
                                   "workspace box", code="envelope")
        q = samples[-1]
    return q
