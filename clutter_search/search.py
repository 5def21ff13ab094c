"""The search loop: the thesis's main function (4.0.7), one episode.

Each step: capture k frames, perceive each (depth, recognition, localisation,
obstacle check), accumulate them in a fresh grid map, build the planner's
SearchState, ask the planner, command the arm, feed the result back. The
loop ends when the planner says Done (no known object remains and every
unknown segment was pushed, ``pushes_per_segment`` times, without revealing a
known object), when the
target is seen (target mode), when the step limit is hit, or on an arm fault.

Decisions come only from perception. Ground truth (``truth``), when given,
is only logged and used to score the episode at the end.

Everything is injected: the camera and arm are the Protocols of
``interfaces``, ``perceive`` maps a StereoFrame to an :class:`Observation`,
``mapper`` turns observations into a SearchState (the grid map, segments and
hidden regions live behind it), ``planner`` is a ``planners.PLANNERS`` value.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from clutter_search.episode_log import EpisodeLog
from clutter_search.interfaces import (
    UNKNOWN_OBJECT,
    Action,
    ActionResult,
    Arm,
    ArmFault,
    Clear,
    DepthImage,
    Done,
    ObjectLocation,
    Push,
    Remove,
    SearchState,
    Segment,
    ShelfGeometry,
    StereoCamera,
    StereoFrame,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SearchConfig:
    """Settings of one episode.

    frames: observation frames per step (the grid evidence accumulates over
    them). max_steps: actions before giving up. target: object name to find,
    or None to find all. push_distance_m: how far the arm pushes an unknown
    segment past the first touch (2 cm: an off-centre push turns a box some
    3-4 deg over it; the simulated arm stops at its push_stop_turn_deg).
    pushes_per_segment: pushes of one segment before it counts as pushed
    without result (the thesis pushed once; a second push turns the thing
    on: one push can turn a face into the lamp's reflection, or leave a small
    face just between two model views). track_radius_m: a detection within
    this distance (shelf x-y) of a tracked object of the same name is that
    object. pushed_radius_m, pushed_bearing_deg, pushed_depth_m,
    pushed_overlap_min: when a segment is an earlier pushed one again
    (``_times_handled``). max_remove_attempts: after this many failed removals of
    one object the planner is told it cannot be removed (blocked by
    ``UNREACHABLE``) instead of retrying forever. save_images: per-step PNGs
    (left image with detections, grid map). Truth matching and scoring: truth_radius_m,
    visible_fraction_min (an instance at least this visible counts as
    visible), known_names (names the DB knows; None: every truth instance).
    shelf: the compartment searched; detections located more than
    scope_margin_m outside it (the level above, a reflection behind the back
    wall) are logged and ignored. None: no such filter. clear_height_m:
    height above the floor at which the arm takes hold of an unknown thing it
    clears (its height is unknown; every packet stands taller than 4 cm).
    """

    frames: int = 3
    max_steps: int = 40
    target: str | None = None
    push_distance_m: float = 0.02
    pushes_per_segment: int = 2
    track_radius_m: float = 0.06
    pushed_radius_m: float = 0.05
    pushed_overlap_min: float = 0.3
    pushed_bearing_deg: float = 2.5
    pushed_depth_m: float = 0.10
    max_remove_attempts: int = 2
    save_images: bool = True
    truth_radius_m: float = 0.10
    visible_fraction_min: float = 0.05
    known_names: tuple[str, ...] | None = None
    shelf: ShelfGeometry | None = None
    scope_margin_m: float = 0.05
    clear_height_m: float = 0.03

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames must be at least 1, got {self.frames}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")
        if self.pushes_per_segment < 1:
            raise ValueError(f"pushes_per_segment must be at least 1, got {self.pushes_per_segment}")


@dataclass
class Observation:
    """What perception makes of one stereo frame.

    depth: metric depth in the rectified left camera (None if the frame had
    no usable disparity). locations: recognised instances, localised, with the
    obstacle check done; their instance numbers are per frame. cam2shelf: 4x4
    float64 used for localisation and the grid update. image: HxWx3 uint8 BGR
    rectified left image that the detections' pixel coordinates refer to.
    timings_s: seconds per perception stage.
    """

    depth: DepthImage | None
    locations: list[ObjectLocation]
    cam2shelf: np.ndarray
    image: np.ndarray | None = None
    timings_s: dict[str, float] = field(default_factory=dict)


Perceive = Callable[[StereoFrame], Observation]

#: Blocker key the loop adds to objects the arm failed to remove
#: ``max_remove_attempts`` times; no object has it, so planners never choose them.
UNREACHABLE = "arm#unreachable"
Planner = Callable[[SearchState], Action]


class Mapper(Protocol):
    """The grid map side of a step: accumulate frames, then build the planner's state."""

    def reset(self) -> None:
        """Start a fresh map for a new step."""

    def add(self, observation: Observation) -> None:
        """Add one frame's evidence."""

    def state(self, locations: Sequence[ObjectLocation], target: str | None) -> SearchState:
        """The SearchState for these (tracked) objects; ``pushed`` is left empty."""

    def stats(self) -> dict[str, Any]:
        """Map statistics for the log (cells observed, obstacle, hidden...)."""

    def image(self) -> np.ndarray | None:
        """HxWx3 uint8 BGR picture of the map, or None."""


TruthFn = Callable[[], Sequence[Any]]
"""Returns InstanceTruth-like records: key, name, pose_shelf (4x4 or (3,)), visible_fraction."""


@dataclass
class EpisodeResult:
    """Summary of one episode (also the ``end`` record).

    status: why it ended (done, target found, step limit, arm fault,
    camera ended, interrupted, error: ...). steps: actions executed (removals,
    pushes and clears, failed ones included). clears: unknown things taken
    out of the way (planners.common, rule 4). found: tracked keys of every object recognised.
    contact_free_removals: removals whose result lists no contact;
    shelf_contact_free_removals (with ground truth): removals that touched
    no object standing in the shelf (contacts with removed objects, e.g. in
    the drop zone, do not count).
    removal_sequence: tracked keys in removal order. With ground truth:
    truth_found / truth_missed instance keys, removal_sequence_truth.
    """

    success: bool
    status: str
    found: list[str]
    removal_sequence: list[str]
    steps: int
    removals: int
    pushes: int
    wall_time_s: float
    clears: int = 0
    target: str | None = None
    failed_actions: int = 0
    contact_free_removals: int = 0
    shelf_contact_free_removals: int | None = None
    removal_sequence_truth: list[str | None] | None = None
    truth_found: list[str] | None = None
    truth_missed: list[str] | None = None
    false_detections: int | None = None
    fault: str | None = None


# --------------------------------------------------------------------------
# Tracking objects across frames and steps
# --------------------------------------------------------------------------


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

    Recognition numbers instances per frame; after a removal the numbers
    shift. A detection is matched to the nearest live track of the same name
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


def _bearing_deg(seg: Segment) -> float:
    """Direction of the push (away from the camera) in the shelf's top view, degrees from +y."""
    d = np.asarray(seg.push_dir_shelf, dtype=np.float64)
    return float(np.degrees(np.arctan2(d[0], d[1])))


def _times_handled(seg: Segment, history: Sequence[Segment], config: SearchConfig) -> int:
    """How many segments of ``history`` (earlier pushes or clears) are ``seg`` again.

    The same thing: contact points within ``pushed_radius_m``, or at most
    ``pushed_bearing_deg`` apart as seen from the camera and ``pushed_depth_m``
    apart in depth (a washed-out face's segment starts wherever the valid
    depth below it ends, so its contact point wanders along the ray), or
    ``pushed_overlap_min`` of the cells shared.
    """
    cells = {tuple(c) for c in np.asarray(seg.cells).reshape(-1, 2).tolist()}
    times = 0
    for old in history:
        near = np.linalg.norm(_xy(seg.contact_shelf) - _xy(old.contact_shelf)) <= config.pushed_radius_m
        on_ray = (abs(_bearing_deg(seg) - _bearing_deg(old)) <= config.pushed_bearing_deg
                  and abs(float(seg.contact_shelf[1]) - float(old.contact_shelf[1])) <= config.pushed_depth_m)
        if near or on_ray:
            times += 1
        elif cells:
            old_cells = {tuple(c) for c in np.asarray(old.cells).reshape(-1, 2).tolist()}
            times += len(cells & old_cells) >= config.pushed_overlap_min * len(cells)
    return times


@dataclass
class StepObservation:
    """A step's k frames: per-frame locations, the last frame and observation, timings."""

    per_frame: list[list[ObjectLocation]]
    last: Observation
    last_frame: StereoFrame
    timings_s: dict[str, float]
    perception_timings_s: dict[str, float]


def observe(camera: StereoCamera, perceive: Perceive, mapper: Mapper, frames: int) -> StepObservation:
    """Capture and perceive ``frames`` frames into a freshly reset map (the evidence accumulates)."""
    mapper.reset()
    per_frame: list[list[ObjectLocation]] = []
    timings = {"capture_s": 0.0, "perceive_s": 0.0, "map_s": 0.0}
    perception_timings: dict[str, float] = {}
    obs = frame = None
    for _ in range(frames):
        t = time.monotonic()
        frame = camera.capture()
        timings["capture_s"] += time.monotonic() - t
        t = time.monotonic()
        obs = perceive(frame)
        timings["perceive_s"] += time.monotonic() - t
        for k, v in obs.timings_s.items():
            perception_timings[k] = perception_timings.get(k, 0.0) + v
        t = time.monotonic()
        mapper.add(obs)
        timings["map_s"] += time.monotonic() - t
        per_frame.append(list(obs.locations))
    if obs is None or frame is None:
        raise ValueError(f"frames must be at least 1, got {frames}")
    return StepObservation(per_frame, obs, frame, timings, perception_timings)


# --------------------------------------------------------------------------
# Log records
# --------------------------------------------------------------------------


def action_record(action: Action) -> dict[str, Any]:
    if isinstance(action, Remove):
        return {"kind": "remove", "key": action.key}
    if isinstance(action, Push):
        return {"kind": "push", "segment_id": action.segment_id}
    if isinstance(action, Clear):
        return {"kind": "clear", "segment_id": action.segment_id}
    if isinstance(action, Done):
        return {"kind": "done", "reason": action.reason}
    raise TypeError(f"planner returned {action!r}, expected Remove, Push, Clear or Done")


def _location_record(loc: ObjectLocation, truth_key: str | None) -> dict[str, Any]:
    det = loc.detection
    return {
        "key": loc.key,
        "object": det.object_name,
        "instance": det.instance,
        "view_angle_deg": det.view_angle_deg,
        "inliers": det.inliers,
        "point_shelf": loc.point_shelf,
        "point_cam": loc.point_cam,
        "blocked": loc.blocked,
        "blocked_gap_m": loc.blocked_gap_m,
        "centroid_px": det.centroid_px,
        "quad_px": det.quad_px,
        "truth_key": truth_key,
    }


def clear_point(seg: Segment, height_m: float) -> np.ndarray:
    """Where ``Arm.remove`` meets the thing of a Clear: the segment's face (its contact point if unknown) at height_m.

    Returns (3,) float64 metres in the shelf frame.
    """
    face = np.asarray(seg.face_shelf if seg.face_shelf is not None else seg.contact_shelf, dtype=np.float64)
    return np.array([face[0], face[1], height_m])


def _segment_record(seg: Segment, pushed: bool) -> dict[str, Any]:
    cells = np.asarray(seg.cells).reshape(-1, 2)
    bbox = [cells.min(axis=0), cells.max(axis=0)] if len(cells) else None
    return {
        "segment_id": seg.segment_id,
        "cells": int(len(cells)),
        "bbox_cells": bbox,
        "area_m2": seg.area_m2,
        "contact_shelf": seg.contact_shelf,
        "push_dir_shelf": seg.push_dir_shelf,
        "pushed": pushed,
    }


def _result_record(result: ActionResult | None) -> dict[str, Any] | None:
    if result is None:
        return None
    return dataclasses.asdict(result)


def _match_truth(loc: ObjectLocation, truth: Sequence[Any], radius_m: float) -> str | None:
    """The ground-truth instance a detection is (same name, nearest in x-y), or None."""
    best, best_d = None, radius_m
    for inst in truth:
        if inst.name != loc.detection.object_name:
            continue
        d = float(np.linalg.norm(_xy(loc.point_shelf) - _xy(_truth_position(inst))))
        if d <= best_d:
            best, best_d = inst.key, d
    return best


def _truth_position(inst: Any) -> np.ndarray:
    pose = np.asarray(inst.pose_shelf, dtype=np.float64)
    return pose[:3, 3] if pose.ndim == 2 else pose[:3]


def _truth_yaw_deg(inst: Any) -> float | None:
    pose = np.asarray(inst.pose_shelf, dtype=np.float64)
    if pose.ndim != 2:
        return None
    return float(np.degrees(np.arctan2(pose[1, 0], pose[0, 0])))


def _truth_record(truth: Sequence[Any], visible_min: float) -> dict[str, Any]:
    return {
        "instances": [
            {"key": t.key, "name": t.name, "visible_fraction": float(t.visible_fraction),
             "position_shelf": _truth_position(t), "yaw_deg": _truth_yaw_deg(t)}
            for t in truth
        ],
        "visible": sorted(t.key for t in truth if t.visible_fraction >= visible_min),
        "hidden": sorted(t.key for t in truth if t.visible_fraction < visible_min),
    }


# --------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------


def run_episode(
    camera: StereoCamera,
    arm: Arm,
    perceive: Perceive,
    planner: Planner,
    config: SearchConfig,
    log: EpisodeLog,
    *,
    mapper: Mapper,
    truth: TruthFn | None = None,
    draw: Callable[[np.ndarray, Sequence[ObjectLocation]], np.ndarray] | None = None,
) -> EpisodeResult:
    """Run one search episode; log every step; return its summary.

    camera, arm: the devices (real, simulated, replayed; for ``--teleport``
    an arm that moves objects directly). perceive: frame -> Observation.
    mapper: grid map and SearchState builder. planner: SearchState -> Action.
    truth: in simulation, returns the InstanceTruth list (logged and scored,
    never used to decide). draw: image, locations -> annotated image for the
    per-step pictures (default: report.draw_detections).

    A KeyboardInterrupt or any exception stops the arm, writes an ``end``
    record with the status, and is re-raised; every written step stays intact.
    """
    t_start = time.monotonic()
    if not log.started:
        log.start(config=config)
    if draw is None and config.save_images:
        from clutter_search.report import draw_detections

        draw = draw_detections

    tracker = ObjectTracker(config.track_radius_m)
    pushed_history: list[Segment] = []
    cleared_history: list[Segment] = []
    found: dict[str, int] = {}
    removal_sequence: list[str] = []
    removal_sequence_truth: list[str | None] = []
    truth_found: set[str] = set()
    false_keys: set[str] = set()
    truth_known: set[str] | None = None
    remove_failures: dict[str, int] = {}
    counts = {"steps": 0, "removals": 0, "pushes": 0, "clears": 0, "failed": 0, "contact_free": 0,
              "shelf_contact_free": 0}
    status = "step limit"
    fault: str | None = None
    target_seen = False

    def is_known(name: str) -> bool:
        return config.known_names is None or name in config.known_names

    if truth is not None:
        truth_known = {t.key for t in truth() if is_known(t.name)}

    def finish(status: str, fault: str | None) -> EpisodeResult:
        if config.target is not None:
            success = target_seen
            if truth is not None:
                success = success and any(k.split("#")[0] == config.target for k in truth_found)
        else:
            success = status == "done"
            if truth_known is not None:
                success = success and truth_known <= truth_found
        result = EpisodeResult(
            success=success,
            status=status,
            found=sorted(found),
            removal_sequence=list(removal_sequence),
            steps=counts["steps"],
            removals=counts["removals"],
            pushes=counts["pushes"],
            wall_time_s=time.monotonic() - t_start,
            clears=counts["clears"],
            target=config.target,
            failed_actions=counts["failed"],
            contact_free_removals=counts["contact_free"],
            fault=fault,
        )
        if truth_known is not None:
            result.shelf_contact_free_removals = counts["shelf_contact_free"]
            result.removal_sequence_truth = list(removal_sequence_truth)
            result.truth_found = sorted(truth_found)
            result.truth_missed = sorted(truth_known - truth_found)
            result.false_detections = len(false_keys)
        return result

    try:
        arm.home()
        for step in range(1, config.max_steps + 2):
            record: dict[str, Any] = {"step": step}
            timings: dict[str, float] = {}

            # --- observe: k frames into a fresh map -------------------------
            t0 = time.monotonic()
            seen = observe(camera, perceive, mapper, config.frames)
            timings.update(seen.timings_s)
            merged = merge_frames(seen.per_frame, config.track_radius_m)
            if config.shelf is not None:
                outside = [loc for loc in merged if not in_compartment(loc, config.shelf, config.scope_margin_m)]
                if outside:
                    record["ignored_detections"] = [
                        {"object": loc.detection.object_name, "point_shelf": loc.point_shelf,
                         "inliers": loc.detection.inliers} for loc in outside]
                    merged = [loc for loc in merged if not any(loc is o for o in outside)]
            locations = tracker.assign(merged, step)
            for loc in locations:
                found.setdefault(loc.key, step)
            timings["observe_s"] = time.monotonic() - t0
            record["frames"] = config.frames
            record["perception_timings_s"] = seen.perception_timings_s

            # --- ground truth: logged and scored only -----------------------
            truth_keys: dict[str, str | None] = {}
            in_shelf_keys: set[str] = set()
            if truth is not None:
                truth_now = list(truth())
                in_shelf_keys = {t.key for t in truth_now}
                for loc in locations:
                    tk = _match_truth(loc, truth_now, config.truth_radius_m)
                    truth_keys[loc.key] = tk
                    if tk is None:
                        false_keys.add(loc.key)
                    else:
                        truth_found.add(tk)
                record["truth"] = _truth_record(truth_now, config.visible_fraction_min)
            record["detections"] = [_location_record(loc, truth_keys.get(loc.key)) for loc in locations]

            # --- target mode: stop as soon as the target is seen ------------
            if config.target is not None and any(
                loc.detection.object_name == config.target for loc in locations
            ):
                target_seen = True

            # --- plan --------------------------------------------------------
            tp = time.monotonic()
            state = mapper.state(locations, config.target)
            pushed_ids, cleared_ids = (frozenset(
                s.segment_id
                for s in state.segments
                if _times_handled(s, history, config) >= enough
            ) for history, enough in ((pushed_history, config.pushes_per_segment), (cleared_history, 1)))
            unreachable = {k for k, n in remove_failures.items() if n >= config.max_remove_attempts}
            objects = tuple(
                dataclasses.replace(o, blocked_by=o.blocked_by | {UNREACHABLE}) if o.key in unreachable else o
                for o in state.objects
            )
            state = dataclasses.replace(state, objects=objects, pushed=pushed_ids, cleared=cleared_ids,
                                        target_found=target_seen)
            timings["state_s"] = time.monotonic() - tp
            record["map"] = mapper.stats()
            record["segments"] = [_segment_record(s, s.segment_id in pushed_ids) for s in state.segments]
            record["objects"] = [
                {"key": o.key, "distance_m": o.distance_m, "blocked_by": o.blocked_by,
                 "remove_time_s": o.remove_time_s}
                for o in state.objects
            ]
            tq = time.monotonic()
            if target_seen:
                action: Action = Done(reason=f"target {config.target} found")
            else:
                action = planner(state)
                if step > config.max_steps and not isinstance(action, Done):
                    # Only observe after the last allowed action, never act again.
                    action = Done(reason="step limit")
            timings["plan_s"] = time.monotonic() - tq
            record["action"] = action_record(action)

            if config.save_images:
                image = seen.last.image if seen.last.image is not None else seen.last_frame.left
                record["images"] = {}
                if draw is not None and image is not None:
                    record["images"]["left"] = log.save_image(step, "left", draw(image, locations), "png")
                grid_img = mapper.image()
                if grid_img is not None:
                    record["images"]["grid"] = log.save_image(step, "grid", grid_img, "png")

            # --- act ---------------------------------------------------------
            result: ActionResult | None = None
            ta = time.monotonic()
            if isinstance(action, Done):
                if target_seen:
                    status = "target found"
                elif action.reason == "step limit":
                    status = "step limit"
                else:
                    status = "done"
            elif isinstance(action, Remove):
                loc_by_key = {loc.key: loc for loc in locations}
                if action.key not in loc_by_key:
                    raise ValueError(
                        f"planner chose Remove({action.key!r}), which is not among the recognised "
                        f"objects {sorted(loc_by_key)}"
                    )
                counts["steps"] += 1
                loc = loc_by_key[action.key]
                try:
                    result = arm.remove(loc.point_shelf, loc.detection.object_name)
                except ArmFault as exc:
                    fault = f"{exc.code}: {exc.reason}"
                    record["result"] = {"ok": False, "fault": fault}
                if result is not None and result.ok:
                    tracker.retire(action.key)
                    counts["removals"] += 1
                    removal_sequence.append(action.key)
                    removal_sequence_truth.append(truth_keys.get(action.key))
                    if not result.contacts:
                        counts["contact_free"] += 1
                    if not set(result.contacts) & in_shelf_keys:
                        counts["shelf_contact_free"] += 1
                    if result.removed_count not in (0, 1):
                        logger.warning("step %d: arm reports %d objects removed for %s",
                                       step, result.removed_count, action.key)
                elif result is not None:
                    counts["failed"] += 1
                    remove_failures[action.key] = remove_failures.get(action.key, 0) + 1
            elif isinstance(action, (Push, Clear)):
                seg_by_id = {s.segment_id: s for s in state.segments}
                if action.segment_id not in seg_by_id:
                    raise ValueError(
                        f"planner chose {action!r}, which is not among the segments {sorted(seg_by_id)}"
                    )
                seg = seg_by_id[action.segment_id]
                counts["steps"] += 1
                try:
                    if isinstance(action, Push):
                        result = arm.push(np.asarray(seg.contact_shelf), np.asarray(seg.push_dir_shelf),
                                          config.push_distance_m)
                    else:
                        result = arm.remove(clear_point(seg, config.clear_height_m), UNKNOWN_OBJECT)
                except ArmFault as exc:
                    fault = f"{exc.code}: {exc.reason}"
                    record["result"] = {"ok": False, "fault": fault}
                (pushed_history if isinstance(action, Push) else cleared_history).append(seg)
                if result is not None and result.ok:
                    counts["pushes" if isinstance(action, Push) else "clears"] += 1
                elif result is not None:
                    counts["failed"] += 1
            else:
                raise TypeError(f"planner returned {action!r}, expected Remove, Push, Clear or Done")
            timings["act_s"] = time.monotonic() - ta
            if result is not None:
                record["result"] = _result_record(result)
            record["timings_s"] = timings
            record["found_so_far"] = sorted(found)
            log.step(record)

            logger.info(
                "step %d: %s -> %s; found %d so far: %s",
                step, _describe(action), _describe_result(result, fault), len(found),
                ", ".join(sorted(found)) or "none",
            )
            if fault is not None:
                status = "arm fault"
                arm.stop()
                break
            if isinstance(action, Done):
                break
    except EOFError as exc:
        # A replayed recording ran out of frames: a normal end of the episode.
        logger.warning("camera has no more frames (%s); ending the episode", exc)
        arm.stop()
        status = "camera ended"
    except BaseException as exc:
        status = "interrupted" if isinstance(exc, KeyboardInterrupt) else f"error: {type(exc).__name__}: {exc}"
        try:
            arm.stop()
        except Exception:  # the original error matters more than a failing stop
            logger.exception("arm.stop() failed while handling %s", type(exc).__name__)
        result_summary = finish(status, fault)
        result_summary.success = False
        log.end(dataclasses.asdict(result_summary))
        raise
    summary = finish(status, fault)
    log.end(dataclasses.asdict(summary))
    logger.info(
        "episode %s (%s): %d steps, %d removals, %d pushes, found %s",
        "succeeded" if summary.success else "failed", status, summary.steps, summary.removals,
        summary.pushes, ", ".join(summary.found) or "nothing",
    )
    return summary


def _describe(action: Action) -> str:
    if isinstance(action, Remove):
        return f"remove {action.key}"
    if isinstance(action, Push):
        return f"push segment {action.segment_id}"
    if isinstance(action, Clear):
        return f"clear segment {action.segment_id} (an unknown thing in the way)"
    return f"done ({action.reason})"


def _describe_result(result: ActionResult | None, fault: str | None) -> str:
    if fault is not None:
        return f"ARM FAULT {fault}"
    if result is None:
        return "stop"
    if not result.ok:
        return f"failed ({result.fault})"
    extra = f", touched {', '.join(result.contacts)}" if result.contacts else ""
    return f"ok in {result.duration_s:.1f}s{extra}"
