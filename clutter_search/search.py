"""The search loop: the thesis's main function (4.0.7), one episode.

Each step: capture k frames, perceive each (depth, recognition, localisation,
obstacle check), accumulate them in a fresh grid map, build the planner's
SearchState, ask the planner, command the arm, log the step. The loop ends
when the planner says Done (no known object remains and every unknown segment
was pushed ``pushes_per_segment`` times without revealing a known object),
when the target is seen (target mode), when the step limit is hit, on an
arm fault, or when the camera gives no usable frame (``frame_check``: each
frame is checked, timeouts and refused frames are retaken
``camera_retries`` times).

Each remove, clear and push is handed how far the step's map knows its way
in free (``Mapper.free_to_m``, logged as the step's ``approach_free_m``):
the arm moves fast only that far and covers the rest at touch speed.

Decisions come only from perception. Ground truth, when given, is only
logged and scored (``scoring``). Everything is injected: the camera and arm
are the Protocols of ``interfaces``, ``perceive`` maps a StereoFrame to an
Observation, ``mapper`` turns a step's observations into a SearchState,
``planner`` maps that to an Action. Identity across steps is ``tracking``'s,
the step records are ``episode_records``'; the settings and the result are
``episode_types``' (re-exported here).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from clutter_search.approach_plan import REMOVE_DIRECTION
from clutter_search.episode_log import EpisodeLog
from clutter_search.episode_types import CAMERA_STATUS, EpisodeResult, EpisodeState, SearchConfig, StepView
from clutter_search.frame_check import FrameCheck
from clutter_search.step_frames import StepFrames, observe
from clutter_search.top_view import describe, motion_path
from clutter_search.episode_records import (
    TARGET_ABSENT,
    action_record,
    describe_action,
    describe_result,
    handled_segment_record,
    ignored_record,
    location_record,
    result_record,
    segment_record,
)
from clutter_search.interfaces import (
    UNKNOWN_OBJECT,
    Action,
    ActionResult,
    Arm,
    ArmFault,
    CameraError,
    Clear,
    Done,
    Mapper,
    ObjectLocation,
    Perceive,
    Planner,
    Push,
    Remove,
    SearchState,
    ShelfGeometry,
    StereoCamera,
)
from clutter_search.scoring import TruthFn, TruthScore
from clutter_search.segments import clear_point
from clutter_search.tracking import ObjectTracker, in_compartment, merge_frames, times_handled

if TYPE_CHECKING:
    from clutter_search.discovery import Discovery
    from clutter_search.episode_resume import Resumed

logger = logging.getLogger(__name__)

#: Blocker key the loop adds to objects the arm failed to remove
#: ``max_remove_attempts`` times; no object has it, so planners never choose them.
UNREACHABLE = "arm#unreachable"

#: Draws a step's tracked locations on its left image (HxWx3 uint8 BGR in and out).
Draw = Callable[[np.ndarray, Sequence[ObjectLocation]], np.ndarray]


# --------------------------------------------------------------------------
# One episode's state and context
# --------------------------------------------------------------------------


@dataclass
class _Episode:
    """The fixed parts of one episode, so the steps below take one argument for them."""

    camera: StereoCamera
    arm: Arm
    perceive: Perceive
    mapper: Mapper
    planner: Planner
    config: SearchConfig
    log: EpisodeLog
    shelf: ShelfGeometry | None
    score: TruthScore | None
    draw: Draw | None
    t_start: float
    explain: Callable[[SearchState], dict[str, Any]] | None = None
    check_frame: FrameCheck | None = None
    viewer: Callable[[StepView], None] | None = None
    progress: Callable[[str], None] | None = None
    device_state: Callable[[], dict[str, Any]] | None = None
    discovery: Discovery | None = None


@dataclass
class _Step:
    """One step in the making: its record and what later parts of the step read."""

    number: int
    record: dict[str, Any]
    timings: dict[str, float]
    frames: StepFrames
    locations: list[ObjectLocation] = field(default_factory=list)
    truth_keys: dict[str, str | None] = field(default_factory=dict)
    state: SearchState | None = None
    action: Action | None = None
    result: ActionResult | None = None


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
    shelf: ShelfGeometry | None = None,
    known_names: Sequence[str] | None = None,
    truth: TruthFn | None = None,
    draw: Draw | None = None,
    explain: Callable[[SearchState], dict[str, Any]] | None = None,
    check_frame: FrameCheck | None = None,
    viewer: Callable[[StepView], None] | None = None,
    progress: Callable[[str], None] | None = None,
    device_state: Callable[[], dict[str, Any]] | None = None,
    resume: Resumed | None = None,
    discovery: Discovery | None = None,
) -> EpisodeResult:
    """Run one search episode; log every step; return its summary.

    camera, arm: the devices (real, simulated, replayed; for ``--teleport``
    an arm that moves objects directly). perceive: frame -> Observation.
    mapper: grid map and SearchState builder. planner: SearchState -> Action.
    shelf: the compartment searched; detections located more than
    ``config.scope_margin_m`` outside it are logged and ignored (None: no such
    filter). known_names: the names the database knows (scoring; None: every
    truth instance). truth: in simulation, returns the InstanceTruth list
    (logged and scored, never used to decide). explain: SearchState -> the
    planner's reasoning, logged as each step's ``plan`` (``planners.explain``;
    None: not logged). viewer: shown each step's StepView before the arm acts
    (a live view; ``clutter_search.viewer``). progress: told one line after
    each step (step, action, result, found so far of the known objects with
    ground truth, elapsed). draw: image, locations ->
    annotated image for the per-step pictures (default: drawing.draw_detections).
    check_frame: frame -> what makes it unusable, or None (``frame_check``;
    None: every frame is used). device_state: logged with each step (the simulated camera's noise stream).
    resume: an interrupted episode's memory (``episode_resume``): its steps go on, its summary is the whole's.
    discovery: learns each unknown thing the loop clears into the object database (``discovery``; the step
    record's ``learned``); None: nothing is learned.

    An arm fault or a camera that gives up stops the arm and ends the episode
    with its status. A KeyboardInterrupt or any other exception stops the arm,
    writes an ``end`` record with the status, and is re-raised; every written
    step stays intact.
    """
    if not log.started:
        log.start(config=config)
    if draw is None and (config.save_images or viewer is not None):
        from clutter_search.drawing import draw_detections

        draw = draw_detections
    t_start = time.monotonic() - (resume.wall_time_s if resume is not None else 0.0)
    ep = _Episode(camera, arm, perceive, mapper, planner, config, log, shelf, None, draw, t_start, explain,
                  check_frame, viewer, progress, device_state, discovery)
    state = resume.state if resume is not None else EpisodeState(ObjectTracker(config.track_radius_m))
    try:
        arm.home()
        # After home(): a simulated home steps the physics, so the truth asked before it would need a render
        # of its own; the instances in the shelf are the same either way.
        if truth is not None:
            ep.score = TruthScore(truth, known_names, config.truth_radius_m, config.visible_fraction_min)
            if resume is not None:
                resume.restore_score(ep.score)
        for number in range(resume.next_step if resume is not None else 1, config.max_steps + 2):
            step = _observe(ep, state, number)
            _plan(ep, state, step)
            _act(ep, state, step)
            _log_step(ep, state, step)
            if state.fault is not None:
                state.status = "arm fault"
                _stop(arm, state.status)
                break
            if isinstance(step.action, Done):
                break
    except EOFError as exc:
        # A replayed recording ran out of frames: a normal end of the episode.
        logger.warning("camera has no more frames (%s); ending the episode", exc)
        _stop(arm, "camera ended")
        state.status = "camera ended"
    except CameraError as exc:
        state.status = CAMERA_STATUS.get(exc.code, "camera fault")
        state.fault, state.fault_code = f"{exc.code}: {exc.reason}", exc.code
        logger.warning("camera: %s; ending the episode", exc.reason)
        _stop(arm, state.status)
    except BaseException as exc:
        state.status = "interrupted" if isinstance(exc, KeyboardInterrupt) else f"error: {type(exc).__name__}: {exc}"
        _stop(arm, type(exc).__name__)
        log.end(dataclasses.asdict(dataclasses.replace(_summary(ep, state), success=False)))
        raise
    summary = _summary(ep, state)
    log.end(dataclasses.asdict(summary))
    logger.info("episode %s (%s): %d steps, %d removals, %d pushes, found %s",
                "succeeded" if summary.success else "failed", summary.status, summary.steps,
                summary.removals, summary.pushes, ", ".join(summary.found) or "nothing")
    return summary


def _stop(arm: Arm, why: str) -> None:
    """Stop the arm at the end of an episode; a failing stop is logged (the reason to stop matters more)."""
    try:
        arm.stop()
    except Exception:
        logger.exception("arm.stop() failed while handling %s", why)


def _observe(ep: _Episode, state: EpisodeState, number: int) -> _Step:
    """Observe k frames into a fresh map; track what was recognised; score it against truth."""
    t0 = time.monotonic()
    frames = observe(ep.camera, ep.perceive, ep.mapper, ep.config.frames, check=ep.check_frame,
                     retries=ep.config.camera_retries)
    step = _Step(number, {"step": number}, dict(frames.timings_s), frames)
    if frames.camera_events:
        step.record["camera_retakes"] = frames.camera_events
    merged = merge_frames(frames.per_frame, ep.config.track_radius_m)
    if ep.shelf is not None:
        outside = [loc for loc in merged if not in_compartment(loc, ep.shelf, ep.config.scope_margin_m)]
        if outside:
            step.record["ignored_detections"] = [ignored_record(loc) for loc in outside]
            merged = [loc for loc in merged if not any(loc is o for o in outside)]
    step.locations = state.tracker.assign(merged, number)
    for loc in step.locations:
        state.found.setdefault(loc.key, number)
    step.timings["observe_s"] = time.monotonic() - t0
    step.record["frames"] = ep.config.frames
    step.record["perception_timings_s"] = frames.perception_timings_s
    if ep.score is not None:
        step.truth_keys, step.record["truth"] = ep.score.observe(step.locations)
    step.record["detections"] = [location_record(loc, step.truth_keys.get(loc.key)) for loc in step.locations]
    if ep.config.target is not None and any(
        loc.detection.object_name == ep.config.target for loc in step.locations
    ):
        state.target_seen = True
    return step


def _plan(ep: _Episode, state: EpisodeState, step: _Step) -> None:
    """Build the SearchState (with what was pushed, cleared and failed before) and choose the action."""
    config = ep.config
    t0 = time.monotonic()
    perceived = ep.mapper.state(step.locations, config.target)
    match = config.segment_match
    pushed_ids, cleared_ids = (frozenset(
        s.segment_id for s in perceived.segments
        if times_handled(s, history, match) >= enough
    ) for history, enough in ((state.pushed, config.pushes_per_segment), (state.cleared, 1)))
    unreachable = {k for k, n in state.remove_failures.items() if n >= config.max_remove_attempts}
    objects = tuple(
        dataclasses.replace(o, blocked_by=o.blocked_by | {UNREACHABLE}) if o.key in unreachable else o
        for o in perceived.objects
    )
    step.state = dataclasses.replace(perceived, objects=objects, pushed=pushed_ids, cleared=cleared_ids,
                                     target_found=state.target_seen)
    step.timings["state_s"] = time.monotonic() - t0
    step.record["map"] = ep.mapper.stats()
    step.record["segments"] = [segment_record(s, s.segment_id in pushed_ids) for s in step.state.segments]
    step.record["objects"] = [
        {"key": o.key, "distance_m": o.distance_m, "blocked_by": o.blocked_by, "remove_time_s": o.remove_time_s}
        for o in step.state.objects
    ]
    t0 = time.monotonic()
    if state.target_seen:
        step.action = Done(reason=f"target {config.target} found")
    else:
        step.action = ep.planner(step.state)
        if step.number > config.max_steps and not isinstance(step.action, Done):
            # Only observe after the last allowed action, never act again.
            step.action = Done(reason="step limit")
    step.timings["plan_s"] = time.monotonic() - t0
    if ep.explain is not None and not state.target_seen:
        t0 = time.monotonic()
        step.record["plan"] = ep.explain(step.state)
        step.timings["explain_s"] = time.monotonic() - t0
    step.record["action"] = action_record(step.action)
    if config.save_images or ep.viewer is not None:
        _pictures(ep, step)


def _act(ep: _Episode, state: EpisodeState, step: _Step) -> None:
    """Execute the chosen action: one function per kind."""
    t0 = time.monotonic()
    match step.action:
        case Done():
            if state.target_seen:
                state.status = "target found"
            elif step.action.reason == "step limit":
                state.status = "step limit"
            elif ep.config.target is not None:
                # Nothing hidden remains and the target was never seen: the loop's own conclusion.
                state.status = TARGET_ABSENT
            else:
                state.status = "done"
        case Remove():
            _remove(ep, state, step, step.action)
        case Push() | Clear():
            _push_or_clear(ep, state, step, step.action)
        case _:
            raise TypeError(f"planner returned {step.action!r}, expected Remove, Push, Clear or Done")
    step.timings["act_s"] = time.monotonic() - t0
    if step.result is not None:
        step.record["result"] = result_record(step.result)


def _command(state: EpisodeState, step: _Step, command: Callable[[], ActionResult]) -> ActionResult | None:
    """Run one arm command; an ArmFault is recorded (the loop then stops the arm) and gives None."""
    state.steps += 1
    try:
        return command()
    except ArmFault as exc:
        state.fault, state.fault_code = f"{exc.code}: {exc.reason}", exc.code
        step.record["result"] = {"ok": False, "fault": state.fault, "arm_fault": exc.code}
        return None


def _remove(ep: _Episode, state: EpisodeState, step: _Step, action: Remove) -> None:
    """Remove a recognised object; count it, or count the failure (twice failed: unreachable)."""
    by_key = {loc.key: loc for loc in step.locations}
    if action.key not in by_key:
        raise ValueError(f"planner chose Remove({action.key!r}), which is not among the recognised "
                         f"objects {sorted(by_key)}")
    loc = by_key[action.key]
    free_m = _free_to_m(ep, step, loc.point_shelf, REMOVE_DIRECTION)
    step.result = result = _command(state, step, lambda: ep.arm.remove(loc.point_shelf, loc.detection.object_name,
                                                                        free_to_m=free_m))
    if result is None:
        return
    if not result.ok:
        state.failed += 1
        state.remove_failures[action.key] = state.remove_failures.get(action.key, 0) + 1
        return
    state.tracker.retire(action.key)
    state.removals += 1
    state.removal_sequence.append(action.key)
    state.removal_sequence_truth.append(step.truth_keys.get(action.key))
    state.contact_free += not result.contacts
    if ep.score is not None:
        ep.score.removed(result)
    if result.removed_count not in (0, 1):
        logger.warning("step %d: arm reports %d objects removed for %s", step.number, result.removed_count,
                       action.key)


def _push_or_clear(ep: _Episode, state: EpisodeState, step: _Step, action: Push | Clear) -> None:
    """Push an unknown segment, or take the unknown thing out (at its face, ``clear_height_m`` up)."""
    assert step.state is not None
    by_id = {s.segment_id: s for s in step.state.segments}
    if action.segment_id not in by_id:
        raise ValueError(f"planner chose {action!r}, which is not among the segments {sorted(by_id)}")
    seg = by_id[action.segment_id]
    step.record["segment"] = handled_segment_record(seg)
    if ep.discovery is not None:  # the thing as this step saw it, before the arm moves it
        ep.discovery.see(step.number, seg, step.frames.last)
    if isinstance(action, Push):
        contact, direction = np.asarray(seg.contact_shelf), np.asarray(seg.push_dir_shelf)
        free_m = _free_to_m(ep, step, contact, direction)
        step.result = _command(state, step, lambda: ep.arm.push(contact, direction, ep.config.push_distance_m,
                                                                free_to_m=free_m))
        state.pushed.append(seg)
    else:
        point = clear_point(seg, ep.config.clear_height_m)
        free_m = _free_to_m(ep, step, point, REMOVE_DIRECTION)
        step.result = _command(state, step, lambda: ep.arm.remove(point, UNKNOWN_OBJECT, free_to_m=free_m))
        state.cleared.append(seg)
    if step.result is None:
        return
    if not step.result.ok:
        state.failed += 1
    elif isinstance(action, Push):
        state.pushes += 1
    else:
        state.clears += 1
        if ep.discovery is not None:
            step.record["learned"] = ep.discovery.learn(seg)


def _free_to_m(ep: _Episode, step: _Step, point_shelf: np.ndarray, direction_shelf) -> float | None:
    """How far the step's map knows the straight way in to point_shelf free (``Mapper.free_to_m``), logged as
    the step's ``approach_free_m``: the arm moves fast only that far, guarded beyond."""
    free_m = ep.mapper.free_to_m(np.asarray(point_shelf, dtype=float), np.asarray(direction_shelf, dtype=float))
    # not rounded: a resumed episode sends the logged value again, and the same value gives the same motion
    step.record["approach_free_m"] = None if free_m is None else float(free_m)
    return free_m


def _pictures(ep: _Episode, step: _Step) -> None:
    """The step's left image with its detections drawn and its top view: saved (``save_images``), and shown
    to the viewer."""
    image = step.frames.last.image if step.frames.last.image is not None else step.frames.last_frame.left
    left = ep.draw(image, step.locations) if ep.draw is not None and image is not None else None
    motion = motion_path(step.action, step.locations, step.state.segments if step.state else (),
                         push_distance_m=ep.config.push_distance_m,
                         clear_point=lambda seg: clear_point(seg, ep.config.clear_height_m))
    title = f"step {step.number}: {describe(step.action)}"
    plan = step.record.get("plan") or {}
    order = plan.get("order") or ([step.action.key] if isinstance(step.action, Remove) else [])
    grid = ep.mapper.picture(title, step.locations, motion, step.state.segments if step.state else (), order)
    if ep.config.save_images:
        images = step.record["images"] = {}
        if left is not None:
            images["left"] = ep.log.save_image(step.number, "left", left, "png")
        if grid is not None:
            images["grid"] = ep.log.save_image(step.number, "grid", grid, "png")
    if ep.viewer is not None:
        depth = step.frames.last.depth
        tcp2shelf = getattr(ep.arm, "tcp2shelf", None)
        ep.viewer(StepView(step.number, title, left, None if depth is None else depth.z_m, grid, step.locations,
                           None if tcp2shelf is None else np.asarray(tcp2shelf())[:3, 3]))


def _log_step(ep: _Episode, state: EpisodeState, step: _Step) -> None:
    """Write the step record (flushed to disk) and one log line."""
    step.record["timings_s"] = step.timings
    step.record["found_so_far"] = sorted(state.found)
    if ep.device_state is not None:
        step.record["device_state"] = ep.device_state()
    ep.log.step(step.record)
    logger.info("step %d: %s -> %s; found %d so far: %s", step.number, describe_action(step.record["action"]),
                describe_result(step.result, state.fault), len(state.found), ", ".join(sorted(state.found)) or "none")
    if ep.progress is not None:
        of = f" of {len(ep.score.known)}" if ep.score is not None else ""
        ep.progress(f"step {step.number}: {describe_action(step.record['action'])} -> "
                    f"{describe_result(step.result, state.fault)} | found {len(state.found)}{of} | "
                    f"{time.monotonic() - ep.t_start:.0f} s")


def _summary(ep: _Episode, state: EpisodeState) -> EpisodeResult:
    """The episode's result; with ground truth, success needs what was found to be really there."""
    score = ep.score
    if ep.config.target is not None:
        success = state.target_seen and (score is None or score.found_name(ep.config.target))
    else:
        success = state.status == "done" and (score is None or score.found_all())
    result = EpisodeResult(
        success=success,
        status=state.status,
        found=sorted(state.found),
        removal_sequence=list(state.removal_sequence),
        steps=state.steps,
        removals=state.removals,
        pushes=state.pushes,
        wall_time_s=time.monotonic() - ep.t_start,
        clears=state.clears,
        target=ep.config.target,
        failed_actions=state.failed,
        contact_free_removals=state.contact_free,
        fault=state.fault,
        fault_code=state.fault_code,
    )
    if score is not None:
        result.shelf_contact_free_removals = score.shelf_contact_free
        result.removal_sequence_truth = list(state.removal_sequence_truth)
        result.truth_found = sorted(score.found)
        result.truth_missed = sorted(score.known - score.found)
        result.false_detections = len(score.false_keys)
    return result
