"""Where a plan sends the arm, as the controller is asked about it before anything moves.

``plan_targets`` lists the places of a ``hardware.ur_plan.Step`` list (TCP
poses in base, joints); a ``TargetCheck`` (the real arm's, over ur_rtde's
getInverseKinematicsHasSolution, isPoseWithinSafetyLimits and
isJointsWithinSafetyLimits) refuses a plan with one the controller refuses.
Poses are UR poses ``[x, y, z, rx, ry, rz]`` of the TCP in ``base`` (metres,
axis-angle), joints radians.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hardware.ur_plan import Step


@dataclass(frozen=True)
class Target:
    """A place a plan commands the arm to: kind ``pose``, value a UR pose (6,) of the TCP in base, or kind
    ``joints``, value (6,) rad; note: the step's."""

    kind: str
    value: np.ndarray
    note: str


#: asks about a plan's targets (the controller's IK and safety limits), ArmFault if one is refused
TargetCheck = Callable[[list[Target]], None]


def plan_targets(steps: list[Step]) -> list[Target]:
    """Where steps send the arm, each place once in order: moveL targets and touch ends (their farthest point,
    from the moveL target before them) as poses, moveJ targets as joints."""
    targets: list[Target] = []
    pose = None
    for step in steps:
        if step.kind == "moveL":
            pose = np.asarray(step.target, dtype=float)
            targets.append(Target("pose", pose, step.note))
        elif step.kind == "touch":
            if pose is None:
                raise ValueError(f"touch ({step.note}) without a moveL before it: its start pose is unknown")
            end = pose.copy()
            end[:3] += step.target
            targets.append(Target("pose", end, f"{step.note} (farthest point)"))
        elif step.kind == "moveJ":
            pose = None
            targets.append(Target("joints", np.asarray(step.target, dtype=float), step.note))
    return _unique(targets)


def _unique(targets: list[Target]) -> list[Target]:
    """targets without repeats (same kind, values within a micrometre / microradian), the first of each kept."""
    kept: list[Target] = []
    for t in targets:
        if not any(k.kind == t.kind and np.allclose(k.value, t.value, atol=1e-6) for k in kept):
            kept.append(t)
    return kept
