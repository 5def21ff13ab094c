"""An Arm wrapper that describes each motion and asks before it (``clutter-search run --step``).

For the first episodes on a real arm: before ``home``, ``remove`` and
``push`` the wrapped arm's next motion is described in numbers (shelf frame,
and robot base when a ``shelf2base`` is known) and ``confirm(description)``
decides. A refusal raises KeyboardInterrupt, so the loop stops the arm and
ends the episode as ``interrupted`` with its log intact. ``stop`` is never
asked about.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from clutter_search.interfaces import ActionResult, Arm

logger = logging.getLogger(__name__)


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.3f}" for x in np.asarray(v, dtype=float)) + ")"


class ConfirmingArm:
    """Arm protocol implementation asking ``confirm(text) -> bool`` before each motion of ``arm``.

    shelf2base: 4x4 shelf -> robot base, to show targets in base too (None: shelf frame only).
    """

    def __init__(self, arm: Arm, confirm: Callable[[str], bool], shelf2base: np.ndarray | None = None) -> None:
        self.arm = arm
        self.confirm = confirm
        self.shelf2base = None if shelf2base is None else np.asarray(shelf2base, dtype=float)
        self.motions = 0

    def _where(self, point_shelf: np.ndarray) -> str:
        text = f"shelf {_fmt(point_shelf)} m"
        if self.shelf2base is not None:
            text += f" = base {_fmt(self.shelf2base[:3, :3] @ point_shelf + self.shelf2base[:3, 3])} m"
        return text

    def _ask(self, text: str) -> None:
        self.motions += 1
        description = f"next motion {self.motions}: {text}"
        if not self.confirm(description):
            logger.warning("declined: %s", description)
            raise KeyboardInterrupt(f"declined: {description}")

    def remove(self, point_shelf: np.ndarray, name: str) -> ActionResult:
        self._ask(f"remove {name} at {self._where(point_shelf)}")
        return self.arm.remove(point_shelf, name)

    def push(self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float) -> ActionResult:
        self._ask(f"push {distance_m * 100:.1f} cm along {_fmt(direction_shelf)} (shelf) from "
                  f"{self._where(contact_shelf)}")
        return self.arm.push(contact_shelf, direction_shelf, distance_m)

    def home(self) -> None:
        self._ask("move home")
        self.arm.home()

    def stop(self) -> None:
        self.arm.stop()

    def __getattr__(self, name: str) -> Any:  # close, config, tcp_pose, ... of the wrapped arm
        return getattr(self.arm, name)
