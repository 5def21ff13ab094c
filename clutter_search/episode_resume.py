"""Continuing an interrupted episode in its own log (``simulate --resume RUN``, ``run --resume RUN``).

An episode cut short (Ctrl-C, an arm or camera fault, an error, a killed
process) goes on in the same run directory: a ``resume`` record, steps
numbered on, and an ``end`` record that counts the whole episode. The loop's
memory (``episode_types.EpisodeState``: tracked objects, what was found, removed,
pushed and cleared, failed removals, the counters) is rebuilt from the step
records alone. What the devices need to go on as they would have is in the
steps' ``device_state`` (the simulated camera's noise stream), and the arm
commands of the logged steps can be sent again (:func:`replay`) to rebuild a
simulated world; a real shelf is as it is and perception starts afresh.

A step whose action met an arm fault did not act: it stays in the log and is
counted, but the world, the noise stream and the pushed/cleared history are
taken from the step before it, so the resumed step sees what the faulted one
saw. Refused, with the log untouched: a log that cannot be read, an episode
that finished, a run whose settings differ from the start record. A torn last
line (what a killed writer leaves) is dropped before the log goes on
(:func:`repair_torn_line`).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clutter_search.atomic_io import atomic_write
from clutter_search.episode_log import Episode, EpisodeLogError, read_episode, to_jsonable
from clutter_search.episode_types import EpisodeState, SearchConfig
from clutter_search.fault_injection import FaultyArm, FaultyCamera
from clutter_search.interfaces import UNKNOWN_OBJECT, ActionKind, ActionResult, Arm, Segment
from clutter_search.scoring import TruthScore, truth_position
from clutter_search.segments import clear_point
from clutter_search.tracking import ObjectTracker

logger = logging.getLogger(__name__)

#: End statuses of an episode cut short, which may go on (``error: ...`` statuses too).
RESUMABLE_STATUSES = ("interrupted", "arm fault", "camera timeout", "bad frames", "camera fault")
#: Start-record fields a resumed run must repeat exactly: what makes it the same episode.
SAME_EPISODE_FIELDS = ("scene", "planner", "config", "camera", "arm", "resolution", "noise", "object_db_digest",
                       "image_size", "known_names", "cam2shelf", "frame_check", "camera_effects", "learn_unknown")
#: Fields a start record holds only when set: absent from the log means off (compared when the run gives them).
_OFF_WHEN_ABSENT = ("learn_unknown",)
#: A rebuilt world whose objects stand further than this from the logged ground truth is reported (m).
REPLAY_TOLERANCE_M = 1e-3


class ResumeError(ValueError):
    """An episode that cannot be resumed: names the log and what is wrong."""


def resumable(status: str | None) -> bool:
    """Whether an episode that ended with ``status`` was cut short (None: it wrote no end record)."""
    return status is None or status in RESUMABLE_STATUSES or status.startswith("error:")


def read_for_resume(run: str | os.PathLike[str]) -> Episode:
    """The log of ``run`` (a run directory or its episode.jsonl) if it may go on; ResumeError otherwise."""
    try:
        episode = read_episode(run)
    except EpisodeLogError as exc:
        raise ResumeError(f"cannot resume: {exc}") from None
    status = episode.end.get("status") if episode.end is not None else None
    if episode.end is not None and not resumable(status):
        raise ResumeError(f"{episode.path}: the episode finished ({status!r}, end record after step "
                          f"{_last_step(episode)}); only an interrupted episode can be resumed")
    return episode


def check_same_episode(episode: Episode, start: Mapping[str, Any]) -> None:
    """ResumeError naming the first field of ``start`` (what this run's start record would hold; the
    SAME_EPISODE_FIELDS it has) that differs from the log's start record, the database and its names taken
    as the episode's learning (``--learn-unknown``) left them."""
    logged = dict(episode.start or {})
    for step in episode.steps:  # what --learn-unknown added since: the database the episode left
        learned = step.get("learned") or {}
        if learned.get("learned") and "db_digest" in learned:
            logged["object_db_digest"] = learned["db_digest"]
            logged["known_names"] = [*logged.get("known_names", []), learned["name"]]
    for name in SAME_EPISODE_FIELDS:
        if name not in start or (name not in logged and name not in _OFF_WHEN_ABSENT):
            continue
        logged.setdefault(name, False)
        mine, theirs = to_jsonable(start[name]), logged[name]
        if mine != theirs:
            raise ResumeError(f"{episode.path}: the start record's {name} is {_short(theirs)}, this run's is "
                              f"{_short(mine)}; resume with the settings the episode was started with")


def _short(value: Any) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 160 else text[:157] + "..."


def repair_torn_line(path: Path) -> int | None:
    """Drop a half-written last line of the log at ``path`` (atomically); its 1-based number, or None.

    A last record whose newline alone is missing is kept and given one, so
    the next record starts on a line of its own.
    """
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return None
    head, newline, tail = data.rpartition(b"\n")
    number = data.count(b"\n") + 1
    try:
        json.loads(tail.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        atomic_write(path, head + newline)
        logger.warning("dropped a half-written line %d of %s (%d bytes)", number, path, len(tail))
        return number
    atomic_write(path, data + b"\n")
    return None


# --------------------------------------------------------------------------
# The loop's memory from the step records
# --------------------------------------------------------------------------


def _faulted(rec: Mapping[str, Any]) -> bool:
    """Whether the step's action met an arm fault (and so did not act)."""
    result = rec.get("result") or {}
    return "arm_fault" in result or (result.get("fault") is not None and "duration_s" not in result)


def _last_step(episode: Episode) -> int:
    return int(episode.steps[-1]["step"]) if episode.steps else 0


def _segment(rec: Mapping[str, Any]) -> Segment:
    seg = rec["segment"]
    face = seg.get("face_shelf")
    return Segment(int(seg["segment_id"]), np.asarray(seg["cells"], dtype=np.int64).reshape(-1, 2),
                   np.asarray(seg["contact_shelf"], dtype=np.float64), np.asarray(seg["push_dir_shelf"], np.float64),
                   float(seg["area_m2"]), face_shelf=None if face is None else np.asarray(face, dtype=np.float64))


def _track(tracker: ObjectTracker, detections: Sequence[Mapping[str, Any]], number: int) -> None:
    """What ``ObjectTracker.assign`` did with a step's tracked detections, from their records (new tracks
    opened by name, in the order the names first appear, as assign opens them)."""
    for name in dict.fromkeys(d["object"] for d in detections):
        for det in (d for d in detections if d["object"] == name):
            tracker.restore(name, int(det["instance"]), np.asarray(det["point_shelf"], dtype=np.float64), number)


def _restore_step(state: EpisodeState, rec: Mapping[str, Any], target: str | None) -> None:
    """One step record into the loop's memory, as the loop's own steps would have left it."""
    number = int(rec["step"])
    detections = rec.get("detections") or []
    _track(state.tracker, detections, number)
    by_key = {d["key"]: d for d in detections}
    for det in detections:
        state.found.setdefault(det["key"], number)
        state.target_seen |= target is not None and det["object"] == target
    action = rec.get("action") or {}
    kind = action.get("kind")
    if kind == ActionKind.DONE:
        return
    state.steps += 1
    if _faulted(rec):
        return
    result = rec.get("result") or {}
    if kind == ActionKind.REMOVE:
        key = action["key"]
        if not result.get("ok"):
            state.failed += 1
            state.remove_failures[key] = state.remove_failures.get(key, 0) + 1
            return
        state.tracker.retire(key)
        state.removals += 1
        state.removal_sequence.append(key)
        state.removal_sequence_truth.append(by_key.get(key, {}).get("truth_key"))
        state.contact_free += not result.get("contacts")
        return
    (state.pushed if kind == ActionKind.PUSH else state.cleared).append(_segment(rec))
    if not result.get("ok"):
        state.failed += 1
    elif kind == ActionKind.PUSH:
        state.pushes += 1
    else:
        state.clears += 1


@dataclass(frozen=True)
class ArmCommand:
    """One logged arm command, to send again: ``remove(point, name)`` or ``push(point, direction, distance)``.

    point, direction: (3,) metres / unit vector, shelf frame. step: the step that sent it; ok: what it gave.
    """

    step: int
    kind: str
    point: np.ndarray
    name: str = UNKNOWN_OBJECT
    direction: np.ndarray | None = None
    distance_m: float = 0.0
    ok: bool = True
    #: how far the step's map knew the way in free (the step's ``approach_free_m``), m; None: no map
    free_to_m: float | None = None

    def send(self, arm: Arm) -> ActionResult:
        if self.kind == "push":
            return arm.push(self.point, self.direction, self.distance_m, free_to_m=self.free_to_m)
        return arm.remove(self.point, self.name, free_to_m=self.free_to_m)


def _command(rec: Mapping[str, Any], config: SearchConfig) -> ArmCommand | None:
    """The arm command a step sent, as the loop built it (None: a Done, or an action an arm fault refused)."""
    action = rec.get("action") or {}
    kind, number = action.get("kind"), int(rec["step"])
    if kind == ActionKind.DONE or _faulted(rec):
        return None
    ok = bool((rec.get("result") or {}).get("ok"))
    free_m = rec.get("approach_free_m")
    if kind == ActionKind.REMOVE:
        det = next(d for d in rec.get("detections") or [] if d["key"] == action["key"])
        return ArmCommand(number, "remove", np.asarray(det["point_shelf"], dtype=np.float64), det["object"], ok=ok,
                          free_to_m=free_m)
    seg = _segment(rec)
    if kind == ActionKind.PUSH:
        return ArmCommand(number, "push", seg.contact_shelf, direction=seg.push_dir_shelf,
                          distance_m=config.push_distance_m, ok=ok, free_to_m=free_m)
    return ArmCommand(number, "remove", clear_point(seg, config.clear_height_m), ok=ok, free_to_m=free_m)


@dataclass
class Resumed:
    """An interrupted episode's memory, for ``search.run_episode(resume=...)``.

    next_step: the number of the first step to run. wall_time_s: the episode's wall time so far, s.
    commands: the arm commands of the logged steps, in order (:func:`replay`). device_state: the devices'
    state after the last step that acted (the simulated camera's ``noise_state``), or None. record: the
    ``resume`` record to write.
    """

    state: EpisodeState
    next_step: int
    wall_time_s: float
    commands: list[ArmCommand]
    device_state: dict[str, Any] | None
    record: dict[str, Any]
    #: the steps' records, for the ground-truth score and the check of a rebuilt world
    steps: list[dict[str, Any]] = field(default_factory=list)
    known_names: Collection[str] | None = None
    #: the captures the logged steps took (retakes included), for ``--inject camera:...@frameN``
    captures: int = 0

    def restore_score(self, score: TruthScore) -> None:
        """Set ``score`` to what the logged steps scored (it was made from the world as it is now)."""
        scored = [rec for rec in self.steps if "truth" in rec]
        if not scored:
            return
        score.known = {t["key"] for t in scored[0]["truth"]["instances"]
                       if self.known_names is None or t["name"] in self.known_names}
        for rec in scored:
            for det in rec.get("detections") or []:
                if det.get("truth_key") is None:
                    score.false_keys.add(det["key"])
                else:
                    score.found.add(det["truth_key"])
            action, result = rec.get("action") or {}, rec.get("result") or {}
            if action.get("kind") == ActionKind.REMOVE and result.get("ok") and not _faulted(rec):
                in_shelf = {t["key"] for t in rec["truth"]["instances"]}
                score.shelf_contact_free += not set(result.get("contacts") or []) & in_shelf


#: The parts of a step's ``timings_s`` that together are its time.
_STEP_PARTS = ("observe_s", "state_s", "plan_s", "explain_s", "act_s")


def _wall_time_s(episode: Episode) -> float:
    """The episode's wall time so far: each part's end record, or its steps' timings where it wrote none."""
    ends = episode.interrupted_ends + ([episode.end] if episode.end is not None else [])
    total = sum(float(e.get("wall_time_s") or 0.0) for e in ends)
    if episode.end is None:
        first = int(episode.resumes[-1]["next_step"]) if episode.resumes else 1
        total += sum(float((rec.get("timings_s") or {}).get(part) or 0.0) for rec in episode.steps
                     if int(rec["step"]) >= first for part in _STEP_PARTS)
    return total


def restore(episode: Episode, config: SearchConfig, known_names: Collection[str] | None = None,
            repaired_line: int | None = None) -> Resumed:
    """The loop's memory at the end of ``episode``'s logged steps, and its resume record.

    ResumeError, naming the log and the step, when a step record lacks what a resume needs (e.g. a push
    logged before steps recorded their segment, or a removal whose detection is missing).
    """
    state = EpisodeState(ObjectTracker(config.track_radius_m))
    commands = []
    for rec in episode.steps:
        try:
            _restore_step(state, rec, config.target)
            command = _command(rec, config)
        except (KeyError, StopIteration, TypeError, ValueError) as exc:
            raise ResumeError(f"cannot resume {episode.path}: step {rec.get('step', '?')} lacks what a resume "
                              f"needs ({type(exc).__name__}: {exc or 'a detection of the removed object'})") from None
        if command is not None:
            commands.append(command)
    acted = [rec for rec in episode.steps if not _faulted(rec)]
    device_state = next((rec["device_state"] for rec in reversed(acted) if "device_state" in rec), None)
    record = {
        "time_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(),
        "after_step": _last_step(episode),
        "next_step": _last_step(episode) + 1,
        "interrupted": episode.end.get("status") if episode.end is not None else "no end record",
        "dropped_torn_line": repaired_line,
    }
    captures = sum(int(rec.get("frames") or 0) + len(rec.get("camera_retakes") or []) for rec in episode.steps)
    return Resumed(state, record["next_step"], _wall_time_s(episode), commands, device_state, record,
                   list(episode.steps), known_names, captures)


def continue_fault_counts(camera: Any, arm: Any, resumed: Resumed) -> None:
    """Injected faults (``--inject``) count the whole episode's actions and captures, not the resumed part's:
    a fault the interrupted part met does not come again."""
    if isinstance(arm, FaultyArm):
        arm.actions = resumed.state.steps
    if isinstance(camera, FaultyCamera):
        camera.captures = resumed.captures


def replay(resumed: Resumed, arm: Arm, truth: Callable[[], Sequence[Any]] | None = None) -> None:
    """Send the logged arm commands again to ``arm`` (a simulated one, in a world just built from the scene).

    truth: the world's in-shelf instances now; with it, each rebuilt state is checked against the ground
    truth the next step logged. What the replay found goes into the resume record.
    """
    logged_truth = {int(rec["step"]): rec["truth"]["instances"] for rec in resumed.steps if "truth" in rec}
    arm.home()
    worst, differing = 0.0, []
    for command in resumed.commands:
        result = command.send(arm)
        if result.ok != command.ok:
            differing.append(command.step)
            logger.warning("replaying step %d: the %s gave ok=%s, the log says ok=%s", command.step, command.kind,
                           result.ok, command.ok)
        expected = logged_truth.get(command.step + 1)
        if truth is not None and expected is not None:
            worst = max(worst, _deviation_m(truth(), expected))
    resumed.record["world"] = {"rebuilt": True, "replayed_actions": len(resumed.commands),
                               "results_differing_at_steps": differing}
    if truth is not None:
        resumed.record["world"]["max_deviation_m"] = worst
        if worst > REPLAY_TOLERANCE_M:
            logger.warning("the rebuilt world stands up to %.1f mm from the logged ground truth", worst * 1e3)


def _deviation_m(now: Sequence[Any], logged: Sequence[Mapping[str, Any]]) -> float:
    """Largest distance between an instance now and where the log had it (inf: one is missing)."""
    where = {t.key: truth_position(t) for t in now}
    if set(where) != {t["key"] for t in logged}:
        return float("inf")
    return max((float(np.linalg.norm(where[t["key"]] - np.asarray(t["position_shelf"]))) for t in logged),
               default=0.0)
