"""Why the episodes of a sweep failed: one cause per failed episode, from its row and its episode log.

The causes, in the order they are given (the first that applies):

- ``error``: the episode raised (the row's reason is ``error: ...``);
- ``arm fault``, ``camera fault``: a device ended it;
- ``step limit``: the loop ran out of steps;
- ``false positive acted on``: the arm removed, or tried to remove, an
  object the loop had taken for another type or that was not there (the
  step's tracked detection has no ground-truth instance, or one of another
  type; or a logged removal's ground-truth instance is of another type);
- ``known object never recognised``: a known object the episode missed was
  in view at some step (the step's ground truth lists it visible) and never
  recognised;
- ``known object left hidden``: a missed known object was never in view,
  so the loop stopped with it still behind something (blocked: what hid it
  was not removed);
- ``other``: none of these (e.g. a log without an end record).

Ground truth comes from the simulator's per-step ``truth`` records and the
end record (``truth_missed``, ``removal_sequence_truth``); the episode itself
never saw it.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from clutter_search.episode_log import Episode, EpisodeLogError, read_episode

logger = logging.getLogger(__name__)

__all__ = ["CAUSES", "failure_cause", "failure_lines"]

CAUSES = ("error", "arm fault", "camera fault", "step limit", "false positive acted on",
          "known object never recognised", "known object left hidden", "other")

Row = Mapping[str, Any]


def _type_of(key: str) -> str:
    return key.split("#", 1)[0]


def failure_cause(row: Row, episode: Episode | None) -> str:
    """The cause (one of CAUSES) of a failed episode's row, its log read back (None: no log)."""
    reason = str(row.get("reason") or "")
    if reason.startswith("error:"):
        return "error"
    if reason.startswith("arm fault"):
        return "arm fault"
    if reason.startswith("camera") or reason == "bad frames":
        return "camera fault"
    if reason == "step limit":
        return "step limit"
    end = episode.end if episode is not None else None
    if end is None:
        return "other"
    acted = end.get("removal_sequence") or []
    truth = end.get("removal_sequence_truth") or []
    if any(t is not None and _type_of(t) != _type_of(k) for k, t in zip(acted, truth)) or any(
            _acts_on_false_detection(step) for step in episode.steps):
        return "false positive acted on"
    missed = set(end.get("truth_missed") or [])
    if not missed:
        return "other"
    seen = {key for step in episode.steps for key in ((step.get("truth") or {}).get("visible") or [])}
    return "known object never recognised" if missed & seen else "known object left hidden"


def _acts_on_false_detection(step: Mapping[str, Any]) -> bool:
    """The step's action is on a tracked object whose ground truth is no instance or one of another type
    (steps without a ground-truth record never count)."""
    key = (step.get("action") or {}).get("key")
    if key is None or step.get("truth") is None:  # no ground truth in this log: nothing to tell
        return False
    for det in step.get("detections") or []:
        if det.get("key") == key and "truth_key" in det:
            truth = det["truth_key"]
            return truth is None or _type_of(truth) != _type_of(key)
    return False


def failure_lines(rows: Sequence[Row], runs_dir: Path) -> list[str]:
    """Markdown lines of summary.md's failure table: per planner, failed episodes by cause (empty: none failed)."""
    failed = [r for r in rows if not int(r.get("success") or 0)]
    if not failed:
        return []
    counts: dict[str, dict[str, int]] = {}
    for row in failed:
        path = runs_dir / str(row["run_id"]) / "episode.jsonl"
        try:
            episode = read_episode(path) if path.exists() else None
        except EpisodeLogError as exc:
            logger.warning("failure cause of %s: %s", row["run_id"], exc)
            episode = None
        cause = failure_cause(row, episode)
        counts.setdefault(str(row["planner"]), {}).setdefault(cause, 0)
        counts[str(row["planner"])][cause] += 1
    used = [c for c in CAUSES if any(c in by_cause for by_cause in counts.values())]
    lines = ["Failures by cause (episodes; docs/evaluation.md says how each is told):", "",
             "| planner | failed | " + " | ".join(used) + " |", "|---|---:|" + "---:|" * len(used)]
    for planner in sorted(counts):
        by_cause = counts[planner]
        lines.append(f"| {planner} | {sum(by_cause.values())} | "
                     + " | ".join(str(by_cause.get(c, 0)) for c in used) + " |")
    return lines
