"""Identity across frames and steps: stable object keys, a step's frames merged, segments seen again.

Recognition numbers instances per frame, and after a removal the numbers
shift; the grid map gives each step's unknown segments fresh ids. The loop
needs one name per physical thing over the whole episode, for the removal
sequence, the failed-removal count and the pushes already tried.
All points are in the shelf frame, metres; distances are taken in the x-y
(top-view) plane.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from clutter_search.interfaces import ObjectLocation, Segment, ShelfGeometry


def _xy(point: np.ndarray) -> np.ndarray:
    return np.asarray(point, dtype=np.float64)[:2]


def _rekey(location: ObjectLocation, instance: int) -> ObjectLocation:
    det = dataclasses.replace(location.detection, instance=instance)
    return dataclasses.replace(location, detection=det)


@dataclass
class _Track:
    name: str
    instance: int
    point_shelf: np.ndarray
    first_step: int
    removed: bool = False

    @property
    def key(self) -> str:
        return f"{self.name}#{self.instance}"


class ObjectTracker:
    """Gives each physical object a stable ``name#instance`` across frames and steps.

    A detection is matched to the nearest live track of the same name
    within ``radius_m`` in the shelf x-y plane (greedy, nearest pairs first);
    otherwise it opens a new track with the next unused instance number.
    """

    def __init__(self, radius_m: float) -> None:
        self.radius_m = radius_m
        self.tracks: dict[str, _Track] = {}
        self._next_instance: dict[str, int] = {}

    def assign(self, locations: Sequence[ObjectLocation], step: int) -> list[ObjectLocation]:
        """Re-key ``locations`` with stable instance numbers (and update the tracks)."""
        out: list[ObjectLocation | None] = [None] * len(locations)
        by_name: dict[str, list[int]] = {}
        for i, loc in enumerate(locations):
            by_name.setdefault(loc.detection.object_name, []).append(i)
        for name, idxs in by_name.items():
            live = [t for t in self.tracks.values() if t.name == name and not t.removed]
            pairs = sorted(
                (float(np.linalg.norm(_xy(locations[i].point_shelf) - _xy(t.point_shelf))), i, j)
                for i in idxs
                for j, t in enumerate(live)
            )
            used_det: set[int] = set()
            used_track: set[int] = set()
            for dist, i, j in pairs:
                if dist > self.radius_m or i in used_det or j in used_track:
                    continue
                used_det.add(i)
                used_track.add(j)
                track = live[j]
                track.point_shelf = np.asarray(locations[i].point_shelf, dtype=np.float64)
                out[i] = _rekey(locations[i], track.instance)
            for i in idxs:
                if i in used_det:
                    continue
                instance = self._next_instance.get(name, 0)
                self._next_instance[name] = instance + 1
                track = _Track(name, instance, np.asarray(locations[i].point_shelf, dtype=np.float64), step)
                self.tracks[track.key] = track
                out[i] = _rekey(locations[i], instance)
        return [loc for loc in out if loc is not None]

    def restore(self, name: str, instance: int, point_shelf: np.ndarray, step: int) -> None:
        """Set the track ``name#instance`` to ``point_shelf`` as ``assign`` did, opening it if new (a resumed
        episode's tracks from its log; opened in the order assign opened them, they break ties alike)."""
        key = f"{name}#{instance}"
        point = np.asarray(point_shelf, dtype=np.float64)
        if key not in self.tracks:
            self.tracks[key] = _Track(name, instance, point, step)
            self._next_instance[name] = max(self._next_instance.get(name, 0), instance + 1)
        self.tracks[key].point_shelf = point

    def retire(self, key: str) -> None:
        """The object ``key`` was removed from the shelf."""
        if key in self.tracks:
            self.tracks[key].removed = True


def merge_frames(per_frame: Sequence[Sequence[ObjectLocation]], radius_m: float) -> list[ObjectLocation]:
    """One location per physical object seen in any of a step's frames.

    Detections of the same name within ``radius_m`` (shelf x-y) are one
    object; the one with the most inliers is kept.
    """
    merged: list[ObjectLocation] = []
    for locations in per_frame:
        for loc in locations:
            for k, kept in enumerate(merged):
                same = kept.detection.object_name == loc.detection.object_name
                if same and np.linalg.norm(_xy(kept.point_shelf) - _xy(loc.point_shelf)) <= radius_m:
                    if loc.detection.inliers > kept.detection.inliers:
                        merged[k] = loc
                    break
            else:
                merged.append(loc)
    return merged


def in_compartment(location: ObjectLocation, shelf: ShelfGeometry, margin_m: float) -> bool:
    """Whether a located point lies in the compartment, give or take ``margin_m`` (shelf frame)."""
    x, y, z = np.asarray(location.point_shelf, dtype=np.float64)[:3]
    if not np.all(np.isfinite([x, y, z])):
        return False
    return (-margin_m <= x <= shelf.width_m + margin_m and -margin_m <= y <= shelf.depth_m + margin_m
            and -margin_m <= z <= shelf.height_m + margin_m)


@dataclass(frozen=True)
class SegmentMatch:
    """When a segment of this step is one handled before (pushed or cleared).

    The same thing: contact points within ``radius_m``, or at most
    ``bearing_deg`` apart as seen from the camera and ``depth_m`` apart in
    depth (a washed-out face's segment starts wherever the valid depth below
    it ends, so its contact point wanders along the viewing ray), or at least
    ``overlap_min`` of its cells shared.
    """

    radius_m: float
    bearing_deg: float
    depth_m: float
    overlap_min: float


def _bearing_deg(seg: Segment) -> float:
    """Direction of the push (away from the camera) in the shelf's top view, degrees from +y."""
    d = np.asarray(seg.push_dir_shelf, dtype=np.float64)
    return float(np.degrees(np.arctan2(d[0], d[1])))


def times_handled(seg: Segment, history: Sequence[Segment], match: SegmentMatch) -> int:
    """How many segments of ``history`` (earlier pushes or clears) are ``seg`` again."""
    cells = {tuple(c) for c in np.asarray(seg.cells).reshape(-1, 2).tolist()}
    times = 0
    for old in history:
        near = np.linalg.norm(_xy(seg.contact_shelf) - _xy(old.contact_shelf)) <= match.radius_m
        on_ray = (abs(_bearing_deg(seg) - _bearing_deg(old)) <= match.bearing_deg
                  and abs(float(seg.contact_shelf[1]) - float(old.contact_shelf[1])) <= match.depth_m)
        if near or on_ray:
            times += 1
        elif cells:
            old_cells = {tuple(c) for c in np.asarray(old.cells).reshape(-1, 2).tolist()}
            times += len(cells & old_cells) >= match.overlap_min * len(cells)
    return times
