"""Failure causes of a sweep's episodes (evaluation/failures.py), from rows and episode logs as they are written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clutter_search.episode_log import read_episode
from clutter_search.evaluation.failures import failure_cause, failure_lines


def _log(path: Path, steps: list[dict], end: dict) -> Path:
    path.mkdir(parents=True)
    records = [{"type": "start", "planner": "optimal"}]
    records += [{"type": "step", "step": i + 1, **s} for i, s in enumerate(steps)]
    records.append({"type": "end", **end})
    (path / "episode.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return path / "episode.jsonl"


def _end(**fields) -> dict:
    return {"success": False, "status": "done", "removal_sequence": [], "removal_sequence_truth": [],
            "truth_missed": [], **fields}


@pytest.mark.parametrize("reason, cause", [("error: RuntimeError: boom", "error"),
                                           ("arm fault: protective_stop", "arm fault"),
                                           ("camera timeout", "camera fault"), ("bad frames", "camera fault"),
                                           ("step limit", "step limit")])
def test_a_device_or_the_loop_ending_the_episode_is_its_cause(tmp_path, reason, cause):
    episode = read_episode(_log(tmp_path / "r", [], _end(status=reason)))
    assert failure_cause({"reason": reason}, episode) == cause
    assert failure_cause({"reason": reason}, None) == cause


def test_a_removal_of_another_type_than_tracked_is_a_false_positive_acted_on(tmp_path):
    end = _end(removal_sequence=["tea_box#0", "cheese_pack#0"], removal_sequence_truth=["tea_box#0", "butter_box#0"],
               truth_missed=["cheese_pack#0"])
    episode = read_episode(_log(tmp_path / "r", [], end))
    assert failure_cause({"reason": "done"}, episode) == "false positive acted on"


def test_a_failed_removal_of_a_detection_with_no_truth_is_a_false_positive_acted_on(tmp_path):
    detections = [{"key": "cereal_box#0", "truth_key": None}, {"key": "tea_box#0", "truth_key": "tea_box#0"}]
    steps = [{"truth": {"instances": ["tea_box#0", "milk_carton#0"], "visible": ["tea_box#0"],
                        "hidden": ["milk_carton#0"]},
              "detections": detections,
              "action": {"kind": "remove", "key": "cereal_box#0"}, "result": {"ok": False}}]
    episode = read_episode(_log(tmp_path / "r", steps, _end(truth_missed=["milk_carton#0"])))
    assert failure_cause({"reason": "done"}, episode) == "false positive acted on"
    steps[0]["action"]["key"] = "tea_box#0"  # acting on a true detection is no false positive
    episode = read_episode(_log(tmp_path / "s", steps, _end(truth_missed=["milk_carton#0"])))
    assert failure_cause({"reason": "done"}, episode) == "known object left hidden"
    del steps[0]["truth"]  # a log without ground truth tells nothing about false detections
    steps[0]["action"]["key"] = "cereal_box#0"
    episode = read_episode(_log(tmp_path / "t", steps, _end(truth_missed=["milk_carton#0"])))
    assert failure_cause({"reason": "done"}, episode) == "known object left hidden"


def test_a_missed_object_is_never_recognised_when_it_was_in_view_and_left_hidden_when_not(tmp_path):
    steps = [{"truth": {"instances": ["a#0", "b#0"], "visible": ["a#0"], "hidden": ["b#0"]}},
             {"truth": {"instances": ["a#0", "b#0"], "visible": ["a#0"], "hidden": ["b#0"]}}]
    seen = read_episode(_log(tmp_path / "seen", steps, _end(truth_missed=["a#0"])))
    hidden = read_episode(_log(tmp_path / "hidden", steps, _end(truth_missed=["b#0"])))
    assert failure_cause({"reason": "done"}, seen) == "known object never recognised"
    assert failure_cause({"reason": "done"}, hidden) == "known object left hidden"
    assert failure_cause({"reason": "done"}, None) == "other"


def test_failure_table_counts_per_planner_and_cause(tmp_path):
    runs = tmp_path / "runs"
    _log(runs / "r1", [{"truth": {"visible": ["a#0"]}}], _end(truth_missed=["a#0"]))
    _log(runs / "r2", [], _end(status="step limit"))
    rows = [{"run_id": "r1", "planner": "optimal", "success": 0, "reason": "done"},
            {"run_id": "r2", "planner": "optimal", "success": 0, "reason": "step limit"},
            {"run_id": "r3", "planner": "utility", "success": 1, "reason": "done"}]
    lines = failure_lines(rows, runs)
    assert lines[2] == "| planner | failed | step limit | known object never recognised |"
    assert lines[4] == "| optimal | 2 | 1 | 1 |"
    assert failure_lines(rows[2:], runs) == []
