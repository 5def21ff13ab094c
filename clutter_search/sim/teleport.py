"""An Arm that moves simulated objects directly (``--teleport``), for fast planner studies.

It implements :class:`clutter_search.interfaces.Arm` on a SimWorld without
any motion: ``remove`` teleports an object at the given point out of the
shelf, ``push`` turns the object at the contact point by a few degrees. Like
a real arm it acts on a place: of the in-shelf objects of the named type (any
type for ``UNKNOWN_OBJECT`` or a name no simulated type has, as a learned
``unknown_<n>``) it takes the one whose footprint is nearest the point, so a
wrong localisation makes a failed removal, as it would with the arm.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from clutter_search.interfaces import ActionResult
from clutter_search.sim.object_set import ALL_TYPES

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TeleportConfig:
    """How the teleporting arm picks its object, turns it, and what arm time it reports."""

    #: the arm's point must be within this distance (shelf x-y) of the object's footprint circle, m
    reach_m: float = 0.05
    #: how far a push turns the object about the vertical, deg
    push_yaw_deg: float = 3.0
    #: the arm time reported for a remove, s
    remove_time_s: float = 10.0
    #: the arm time reported for a push, s
    push_time_s: float = 8.0
    #: physics steps after each change, so what stood on or leaned against the object settles
    settle_steps: int = 60


class TeleportArm:
    """Removes and pushes by teleporting bodies in a SimWorld (an Arm)."""

    def __init__(self, world, config: TeleportConfig | None = None) -> None:
        self.world = world
        self.config = config or TeleportConfig()

    def _nearest(self, point_shelf: np.ndarray, name: str | None) -> str | None:
        """The in-shelf instance of type name (any for None) with its footprint nearest point_shelf, within reach_m."""
        best, best_d = None, self.config.reach_m
        for key in self.world.instance_keys():
            if not self.world.in_shelf(key):
                continue
            obj = self.world.object_type(key)
            if name is not None and obj.name != name:
                continue
            centre = self.world.pose_shelf(key)[:2, 3]
            d = float(np.hypot(*(np.asarray(point_shelf)[:2] - centre))) - obj.footprint_radius_m
            if d <= best_d:
                best, best_d = key, d
        return best

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult:
        """Teleport out the object of type name nearest point_shelf (3,) m, shelf frame (any type if UNKNOWN_OBJECT
        or a name no simulated type has: a thing the database learned during an episode, ``discovery``).

        free_to_m: ignored: nothing moves through the shelf, so nothing can be met on the way.
        """
        key = self._nearest(point_shelf, name if name in ALL_TYPES else None)
        if key is None:
            return ActionResult(ok=False, fault=f"no {name} at {np.round(point_shelf, 3).tolist()}")
        self.world.remove(key)
        self.world.settle(self.config.settle_steps)
        logger.debug("teleported %s (detected as %s) out of the shelf", key, name)
        return ActionResult(ok=True, removed_count=1, duration_s=self.config.remove_time_s)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
             free_to_m: float | None = None) -> ActionResult:
        """Turn the object nearest contact_shelf (3,) m by push_yaw_deg, the way a push there along
        direction_shelf (3,) would; free_to_m is ignored, as remove's."""
        key = self._nearest(contact_shelf, None)
        if key is None:
            return ActionResult(ok=False, fault=f"nothing to push at {np.round(contact_shelf, 3).tolist()}",
                                duration_s=self.config.push_time_s)
        pose = self.world.pose_shelf(key)
        lever = np.asarray(contact_shelf, dtype=float)[:2] - pose[:2, 3]
        d = np.asarray(direction_shelf, dtype=float)[:2]
        torque = lever[0] * d[1] - lever[1] * d[0]
        angle = math.radians(self.config.push_yaw_deg) * (1.0 if torque >= 0 else -1.0)
        c, s = math.cos(angle), math.sin(angle)
        turned = pose.copy()
        turned[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ pose[:3, :3]
        self.world.set_pose_shelf(key, turned)
        self.world.settle(self.config.settle_steps)
        logger.debug("turned %s by %.1f deg", key, math.degrees(angle))
        return ActionResult(ok=True, duration_s=self.config.push_time_s)

    def home(self) -> None:
        """Nothing to move."""

    def stop(self) -> None:
        """Nothing to stop."""
