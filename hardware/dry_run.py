"""An arm that checks and logs the UR commands it would send, and moves nothing.

Same plans and the same envelope checks as ``URArm`` (``check_remove``,
``check_push`` from ``hardware.ur_plan``), so a dry run refuses exactly what
the real arm would refuse (a refused action is a failed result,
``unreachable: ...``, as the real arm's; only the controller's own pre-check
is missing). A touch is assumed to find contact where it is expected: at the
grasp pose for a remove (never ``blocked``), at the requested contact point
for a push.
"""

from __future__ import annotations

import logging

import numpy as np

from clutter_search.interfaces import ActionResult, ArmFault
from hardware.ur_config import URArmConfig
from hardware.ur_plan import Step, check_push, check_remove, check_steps, refused

logger = logging.getLogger(__name__)


class DryRunArm:
    """Arm protocol implementation that records ``Step``s in ``self.sent`` instead of moving."""

    def __init__(self, config: URArmConfig | None = None) -> None:
        self.config = config or URArmConfig()
        self.sent: list[Step] = []

    def _send(self, steps: list[Step]) -> None:
        check_steps(steps, self.config)
        for step in steps:
            logger.info("dry run: %s (%s) target=%s speed=%.3f accel=%.3f", step.kind, step.note,
                        np.round(step.target, 4).tolist(), step.speed, step.accel)
            self.sent.append(step)

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult:
        """The remove of the object at point_shelf (3,) m, shelf frame; name and free_to_m as for ``URArm.remove``."""
        try:
            plan = check_remove(point_shelf, self.config, free_to_m=free_to_m)
        except ArmFault as exc:
            return refused(exc)
        self._send(plan.reach + plan.take)
        return ActionResult(ok=True, removed_count=1)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
             free_to_m: float | None = None) -> ActionResult:
        """The push at contact_shelf (3,) m along direction_shelf (3,), shelf frame: ``URArm.push``'s whole plan
        (free_to_m as its)."""
        try:
            plan = check_push(contact_shelf, direction_shelf, distance_m, self.config, free_to_m=free_to_m)
        except ArmFault as exc:
            return refused(exc)
        self._send(plan.reach + plan.push)
        return ActionResult(ok=True)

    def home(self) -> None:
        c = self.config
        self._send([Step("moveJ", np.asarray(c.home_q), c.joint_speed_rps, c.joint_accel_rps2, "home")])

    def stop(self) -> None:
        logger.info("dry run: stopL")

    def close(self) -> None:
        """Nothing to disconnect."""
