"""An arm that checks and logs the UR commands it would send, and moves nothing.

Same plans (``plan_remove``, ``plan_push``) and the same safety envelope as
``URArm`` (``check_remove`` for a remove), so a dry run refuses exactly what
the real arm would refuse. A touch is assumed to find contact where it is
expected: at the grasp pose for a remove (never ``blocked``), at the
requested contact point for a push.
"""

from __future__ import annotations

import logging

import numpy as np

from clutter_search.interfaces import ActionResult, ObjectLocation
from hardware.ur_arm import Step, URArmConfig, _pose_base, check_remove, check_steps, plan_push

logger = logging.getLogger(__name__)


class DryRunArm:
    """Arm protocol implementation that records ``Step``s in ``self.sent`` instead of moving."""

    def __init__(self, config: URArmConfig | None = None) -> None:
        self.config = config or URArmConfig()
        self.sent: list[Step] = []

    def _send(self, steps: list[Step]) -> None:
        check_steps(steps, self.config.envelope)
        for step in steps:
            logger.info("dry run: %s (%s) target=%s speed=%.3f accel=%.3f", step.kind, step.note,
                        np.round(step.target, 4).tolist(), step.speed, step.accel)  # fmt: skip
            self.sent.append(step)

    def remove(self, location: ObjectLocation) -> ActionResult:
        plan = check_remove(location.point_shelf, self.config)
        self._send(plan.reach + plan.take)
        return ActionResult(ok=True, removed_count=1)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float) -> ActionResult:
        env = self.config.envelope
        env.check_push(distance_m)
        steps, d_base = plan_push(contact_shelf, direction_shelf, self.config)
        contact = _pose_base(np.asarray(contact_shelf, dtype=float), self.config)
        end = contact.copy()
        end[:3] += d_base * distance_m
        v, a = self.config.push_speed_mps, self.config.move_accel_mps2
        steps += [
            Step("moveL", end, v, a, "push"),
            Step("moveL", steps[0].target, self.config.move_speed_mps, a, "retract"),
        ]
        self._send(steps)
        return ActionResult(ok=True)

    def home(self) -> None:
        c = self.config
        self._send([Step("moveJ", np.asarray(c.home_q), c.joint_speed_rps, c.joint_accel_rps2, "home")])

    def stop(self) -> None:
        logger.info("dry run: stopL")

    def close(self) -> None:
        """Nothing to disconnect."""
