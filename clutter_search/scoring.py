"""Scoring an episode against simulator ground truth: logged and scored, never used to decide.

The loop is given ``truth`` only in simulation. Each step, every tracked
detection is matched to the ground-truth instance it is (same name, nearest in
the shelf's x-y plane); at the end the episode succeeds only if what the loop
believes it found is really there.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from typing import Any

import numpy as np

from clutter_search.interfaces import ActionResult, ObjectLocation

TruthFn = Callable[[], Sequence[Any]]
"""Returns InstanceTruth-like records: key, name, pose_shelf (4x4 or (3,)), visible_fraction."""


def truth_position(inst: Any) -> np.ndarray:
    """(3,) metres, shelf frame: the instance's position (from a 4x4 pose or a point)."""
    pose = np.asarray(inst.pose_shelf, dtype=np.float64)
    return pose[:3, 3] if pose.ndim == 2 else pose[:3]


def truth_yaw_deg(inst: Any) -> float | None:
    """The instance's yaw about the shelf's z axis, degrees, or None without a full pose."""
    pose = np.asarray(inst.pose_shelf, dtype=np.float64)
    if pose.ndim != 2:
        return None
    return float(np.degrees(np.arctan2(pose[1, 0], pose[0, 0])))


def match_truth(loc: ObjectLocation, truth: Sequence[Any], radius_m: float) -> str | None:
    """The ground-truth instance a detection is (same name, nearest in x-y within radius_m), or None."""
    best, best_d = None, radius_m
    point_xy = np.asarray(loc.point_shelf, dtype=np.float64)[:2]
    for inst in truth:
        if inst.name != loc.detection.object_name:
            continue
        d = float(np.linalg.norm(point_xy - truth_position(inst)[:2]))
        if d <= best_d:
            best, best_d = inst.key, d
    return best


def truth_record(truth: Sequence[Any], visible_min: float) -> dict[str, Any]:
    """The step record's ``truth``: every instance with its visibility, and which count as visible."""
    return {
        "instances": [
            {"key": t.key, "name": t.name, "visible_fraction": float(t.visible_fraction),
             "position_shelf": truth_position(t), "yaw_deg": truth_yaw_deg(t)}
            for t in truth
        ],
        "visible": sorted(t.key for t in truth if t.visible_fraction >= visible_min),
        "hidden": sorted(t.key for t in truth if t.visible_fraction < visible_min),
    }


class TruthScore:
    """What the loop found, checked against ground truth over one episode.

    truth: the simulator's instances now in the shelf. known_names: the names
    the database knows (None: every instance counts). radius_m: how far a
    detection may lie from its instance (shelf x-y). visible_min: the visible
    fraction from which an instance counts as visible in the step records.
    """

    def __init__(self, truth: TruthFn, known_names: Collection[str] | None, radius_m: float,
                 visible_min: float) -> None:
        self._truth = truth
        self.radius_m = radius_m
        self.visible_min = visible_min
        #: Instance keys the loop should find: every known instance in the shelf at the start.
        self.known = {t.key for t in truth() if known_names is None or t.name in known_names}
        self.found: set[str] = set()
        self.false_keys: set[str] = set()
        self.shelf_contact_free = 0
        self._in_shelf: set[str] = set()

    def observe(self, locations: Sequence[ObjectLocation]) -> tuple[dict[str, str | None], dict[str, Any]]:
        """Match this step's tracked locations; returns (tracked key -> truth key or None, truth record)."""
        now = list(self._truth())
        self._in_shelf = {t.key for t in now}
        keys: dict[str, str | None] = {}
        for loc in locations:
            key = match_truth(loc, now, self.radius_m)
            keys[loc.key] = key
            if key is None:
                self.false_keys.add(loc.key)
            else:
                self.found.add(key)
        return keys, truth_record(now, self.visible_min)

    def removed(self, result: ActionResult) -> None:
        """A removal succeeded: count it contact-free if it touched nothing standing in the shelf."""
        if not set(result.contacts) & self._in_shelf:
            self.shelf_contact_free += 1

    def found_name(self, name: str) -> bool:
        """Whether an instance of ``name`` was really found."""
        return any(k.split("#")[0] == name for k in self.found)

    def found_all(self) -> bool:
        """Whether every known instance was really found."""
        return self.known <= self.found
