"""An Arm wrapper that describes each motion and asks before it (``clutter-search run --step``).

For the first episodes on a real arm: before ``home``, ``remove`` and
``push`` the wrapped arm's next motion is described in numbers (shelf frame,
and robot base when a ``shelf2base`` is known), drawn on the top view when a
``picture`` function is given (its file named in the description), and
``confirm(description)`` decides. A refusal raises KeyboardInterrupt, so the loop stops the arm and
ends the episode as ``interrupted`` with its log intact. ``stop`` is never
asked about.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from clutter_search.interfaces import ActionResult, Arm

logger = logging.getLogger(__name__)


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.3f}" for x in np.asarray(v, dtype=float)) + ")"


def _guarded(free_to_m: float | None) -> str:
    """How the way in goes, for the description: fast as far as the map knows it free, then at touch speed."""
    if free_to_m is None:
        return "; no map: the whole way into the shelf at touch speed"
    if math.isinf(free_to_m):
        return "; fast to the pre-touch pose (the whole way known free), then at touch speed"
    # the arm picks its approach after this is asked: one turned off the asked line (around an obstacle) was not
    # measured by the map, and goes at touch speed from the opening (approach_plan.guard_distance_m)
    return (f"; fast for {free_to_m * 100:.1f} cm into the shelf (known free along this line), then at touch speed"
            " (a turned approach: at touch speed from the opening)")


class ConfirmingArm:
    """Arm protocol implementation asking ``confirm(text) -> bool`` before each motion of ``arm``.

    shelf2base: 4x4 shelf -> robot base, to show targets in base too (None: shelf frame only).
    picture(number, label, path_shelf): draws motion ``number`` (its
    path, Nx3 metres in the shelf frame: from the shelf's front edge to the
    touch, and on along a push) and returns the file it wrote, or None.
    """

    def __init__(self, arm: Arm, confirm: Callable[[str], bool], shelf2base: np.ndarray | None = None, *,
                 picture: Callable[[int, str, np.ndarray], str | None] | None = None) -> None:
        self.arm = arm
        self.confirm = confirm
        self.shelf2base = None if shelf2base is None else np.asarray(shelf2base, dtype=float)
        self.picture = picture
        self.motions = 0

    def _where(self, point_shelf: np.ndarray) -> str:
        text = f"shelf {_fmt(point_shelf)} m"
        if self.shelf2base is not None:
            text += f" = base {_fmt(self.shelf2base[:3, :3] @ point_shelf + self.shelf2base[:3, 3])} m"
        return text

    def _ask(self, text: str, path_shelf: list | None = None) -> None:
        self.motions += 1
        description = f"next motion {self.motions}: {text}"
        if self.picture is not None and path_shelf is not None:
            drawn = self.picture(self.motions, f"{self.motions}: {text.split(' at ')[0]}",
                                 np.asarray(path_shelf, dtype=float))
            if drawn is not None:
                description += f"\n  top view: {drawn}"
        if not self.confirm(description):
            logger.warning("declined: %s", description)
            raise KeyboardInterrupt(f"declined: {description}")

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult:
        p = np.asarray(point_shelf, dtype=float)
        self._ask(f"remove {name} at {self._where(p)}{_guarded(free_to_m)}", [[p[0], 0.0, p[2]], p])
        return self.arm.remove(point_shelf, name, free_to_m=free_to_m)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
             free_to_m: float | None = None) -> ActionResult:
        c, u = np.asarray(contact_shelf, dtype=float), np.asarray(direction_shelf, dtype=float)
        self._ask(f"push {distance_m * 100:.1f} cm along {_fmt(u)} (shelf) from {self._where(c)}"
                  f"{_guarded(free_to_m)}", [[c[0], 0.0, c[2]], c, c + u * distance_m])
        return self.arm.push(contact_shelf, direction_shelf, distance_m, free_to_m=free_to_m)

    def home(self) -> None:
        self._ask("move home")
        self.arm.home()

    def stop(self) -> None:
        self.arm.stop()

    def __getattr__(self, name: str) -> Any:  # close, config, tcp_pose, ... of the wrapped arm
        return getattr(self.arm, name)
