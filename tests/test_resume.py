"""Resumed episodes (``simulate --resume RUN``, ``run --resume RUN``): real pybullet, real perception.

An episode is cut short (an injected arm fault, Ctrl-C, a killed writer) and resumed; the final removal
sequence must be the uninterrupted run's on the same scene, the steps numbered on in one log with one
``resume`` record, the end counting the whole episode. Teleport arm (the arm is not the point), one frame
per step, full resolution (half loses the far objects).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from clutter_search.cli import main
from clutter_search.episode_log import EpisodeLog, read_episode
from clutter_search.episode_resume import ResumeError, repair_torn_line
from clutter_search.fault_injection import parse_inject
from clutter_search.objectdb import default_db_path, load_db
from clutter_search.perception_cycle import build_recognizer
from clutter_search.report import removal_table, write_report
from clutter_search.search import SearchConfig
from clutter_search.sim.scene_file import scene_record
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.wiring import EpisodeSpec, run_spec
from conftest import unknown_can_in_front

#: Three known objects, two of them behind another: three removals, each step a different view.
SCENE = SceneSpec("resume-3", (
    ObjectPlacement("cereal_box", 0, 0.30, 0.09),
    ObjectPlacement("tea_box", 0, 0.30, 0.30),
    ObjectPlacement("coffee_can", 0, 0.12, 0.12),
))
CONFIG = SearchConfig(frames=1, max_steps=8, save_images=False)
SPEC = EpisodeSpec(scene=SCENE, arm="teleport", config=CONFIG)


def _digest(path: Path) -> str:
    return hashlib.sha256((path / "episode.jsonl").read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def parts():
    db = load_db(default_db_path())
    return {"db": db, "recognizer": build_recognizer(db, None)}


@pytest.fixture(scope="module")
def uninterrupted(parts, tmp_path_factory):
    result, run_dir = run_spec(SPEC, tmp_path_factory.mktemp("whole"), run_id="whole", **parts)
    assert result.status == "done" and len(result.removal_sequence) >= 3, result
    return result, run_dir


def _cut_by_fault(parts, out: Path, step: int) -> Path:
    spec = dataclasses.replace(SPEC, inject=parse_inject(f"arm:protective_stop@step{step}"))
    result, run_dir = run_spec(spec, out, run_id="cut", **parts)
    assert result.status == "arm fault"
    return run_dir


def test_an_episode_cut_by_an_arm_fault_resumes_to_the_uninterrupted_sequence(parts, uninterrupted, tmp_path):
    whole, whole_dir = uninterrupted
    run_dir = _cut_by_fault(parts, tmp_path, 2)
    # the user repeats the command line, fault and all: the episode's second action is behind it, so it
    # does not come again
    again = dataclasses.replace(SPEC, inject=parse_inject("arm:protective_stop@step2"))
    result, resumed_dir = run_spec(again, resume=run_dir, **parts)
    assert resumed_dir == run_dir
    assert result.removal_sequence == whole.removal_sequence
    assert result.removal_sequence_truth == whole.removal_sequence_truth
    assert result.status == "done" and result.success
    ep = read_episode(run_dir)
    assert [s["step"] for s in ep.steps] == list(range(1, len(ep.steps) + 1))
    assert len(ep.resumes) == 1 and ep.resumes[0]["after_step"] == 2 and ep.resumes[0]["next_step"] == 3
    assert ep.resumes[0]["interrupted"] == "arm fault"
    assert ep.resumes[0]["world"]["rebuilt"] and ep.resumes[0]["world"]["max_deviation_m"] == 0.0
    assert [e["status"] for e in ep.interrupted_ends] == ["arm fault"]
    # the end counts the whole episode: the faulted action too
    assert ep.end["removals"] == whole.removals and ep.end["steps"] == whole.steps + 1
    assert ep.end["removal_sequence"] == whole.removal_sequence
    assert ep.end["truth_missed"] == [] and ep.end["found"] == whole.found
    # the resumed step saw what the faulted one saw (world and noise as they were): the same detections
    whole_steps = read_episode(whole_dir).steps
    assert ep.steps[2]["detections"] == whole_steps[1]["detections"]
    table = removal_table(ep)
    assert table.count("\n") > len(ep.steps) and "resumed after step 2 (arm fault)" in table
    assert " -> ".join(whole.removal_sequence) in table
    assert "resumed after step 2" in write_report(run_dir).read_text()


def test_a_half_written_last_line_is_dropped_and_the_episode_resumed(parts, uninterrupted, tmp_path, caplog):
    """What a killed writer leaves: no end record, the step in flight cut off mid-line."""
    whole, _ = uninterrupted
    run_dir = _cut_by_fault(parts, tmp_path, 2)
    log = run_dir / "episode.jsonl"
    lines = log.read_bytes().split(b"\n")
    assert json.loads(lines[-2])["type"] == "end"
    torn = b"\n".join(lines[:-3]) + b"\n" + lines[-3][:57]  # start, step 1, half of step 2
    log.write_bytes(torn)
    with caplog.at_level(logging.WARNING, logger="clutter_search.episode_resume"):
        result, _ = run_spec(SPEC, resume=run_dir, **parts)
    assert f"dropped a half-written line 3 of {log}" in caplog.text
    assert log.read_bytes().startswith(b"\n".join(lines[:-3]) + b"\n")
    assert result.removal_sequence == whole.removal_sequence
    ep = read_episode(run_dir)
    assert not ep.truncated and ep.resumes[0]["dropped_torn_line"] == 3
    assert ep.resumes[0]["interrupted"] == "no end record" and ep.resumes[0]["next_step"] == 2
    assert [s["step"] for s in ep.steps] == list(range(1, len(ep.steps) + 1))


def test_repair_keeps_a_whole_last_record_that_lost_only_its_newline(tmp_path):
    log = tmp_path / "episode.jsonl"
    log.write_bytes(b'{"type":"start"}\n{"type":"step","step":1}')
    assert repair_torn_line(log) is None
    assert log.read_bytes() == b'{"type":"start"}\n{"type":"step","step":1}\n'


def test_ctrl_c_then_simulate_resume_gives_the_uninterrupted_sequence(uninterrupted, tmp_path):
    from conftest import default_sigint

    whole, _ = uninterrupted
    scene_file = tmp_path / "scene.json"
    scene_file.write_text(json.dumps(scene_record(SCENE)))
    argv = ["simulate", "--teleport", "--scene-file", str(scene_file), "--frames", "1", "--max-steps", "8",
            "--no-images", "--no-report", "--out", str(tmp_path / "runs")]
    proc = subprocess.Popen([sys.executable, "-m", "clutter_search.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        logs = list((tmp_path / "runs").glob("*/episode.jsonl"))
        if logs and logs[0].read_text().count('"type":"step"') >= 1:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    (run_dir,) = (tmp_path / "runs").iterdir()
    cut = read_episode(run_dir)
    assert cut.end["status"] == "interrupted" and len(cut.steps) < len(whole.removal_sequence)
    assert main(["simulate", "--resume", str(run_dir), "--no-report"]) == 0
    ep = read_episode(run_dir)
    assert ep.end["removal_sequence"] == whole.removal_sequence
    assert [s["step"] for s in ep.steps] == list(range(1, len(ep.steps) + 1))
    assert len(ep.resumes) == 1 and ep.resumes[0]["interrupted"] == "interrupted"
    assert ep.end["steps"] == whole.steps and ep.end["removals"] == whole.removals


@pytest.mark.parametrize("options, message", [
    (["--planner", "utility"], "the start record's planner is \"closest-first\", this run's is \"utility\""),
    (["--frames", "2"], "the start record's config is"),
    (["--scene", "thesis-a"], "the start record's scene is"),
    (["--no-noise"], "the start record's noise is true, this run's is false"),
])
def test_a_resume_with_other_settings_is_refused_and_the_log_untouched(parts, tmp_path, capsys, options, message):
    run_dir = _cut_by_fault(parts, tmp_path, 1)
    before = _digest(run_dir)
    assert main(["simulate", "--resume", str(run_dir), *options]) == 2
    err = capsys.readouterr().err
    assert str(run_dir / "episode.jsonl") in err and message in err
    assert _digest(run_dir) == before


def test_a_finished_episode_is_not_resumed(uninterrupted, capsys):
    _, run_dir = uninterrupted
    before = _digest(run_dir)
    assert main(["simulate", "--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert f"{run_dir / 'episode.jsonl'}: the episode finished ('done'" in err
    assert _digest(run_dir) == before


def test_a_missing_or_unreadable_log_is_not_resumed(tmp_path, capsys):
    assert main(["simulate", "--resume", str(tmp_path / "nothing")]) == 2
    assert f"cannot resume: {tmp_path / 'nothing'}: no episode log here" in capsys.readouterr().err
    run_dir = tmp_path / "broken"
    run_dir.mkdir()
    (run_dir / "episode.jsonl").write_bytes(b'{"type":"start"}\n{"type":"step", "st\n{"type":"step","step":2}\n')
    before = _digest(run_dir)
    assert main(["simulate", "--resume", str(run_dir)]) == 2
    assert f"{run_dir / 'episode.jsonl'}: line 2: not a JSON record" in capsys.readouterr().err
    assert _digest(run_dir) == before


def test_the_reader_takes_a_resumed_log_as_one_episode(tmp_path):
    with EpisodeLog(tmp_path) as log:
        log.start(config=CONFIG)
        log.step({"step": 1})
        log.end({"status": "interrupted"})
        log.resume({"after_step": 1, "next_step": 2})
        log.step({"step": 2})
        log.end({"status": "done"})
    ep = read_episode(tmp_path)
    assert [s["step"] for s in ep.steps] == [1, 2] and ep.end["status"] == "done"
    assert [e["status"] for e in ep.interrupted_ends] == ["interrupted"] and len(ep.resumes) == 1
    with pytest.raises(ResumeError, match="the episode finished"):
        from clutter_search.episode_resume import read_for_resume

        read_for_resume(tmp_path)


def test_run_resume_goes_on_with_the_shelf_as_it_is(tmp_path):
    """``run`` with a replayed camera and the dry-run arm (the path real devices take): nothing is rebuilt,
    perception starts afresh, the steps go on in the same log."""
    from clutter_search.sim import SimWorld
    from hardware.replay import record

    scene = SceneSpec("one-box", (ObjectPlacement("cereal_box", 0, 0.30, 0.09),))
    with SimWorld(scene) as world:
        record(world.camera, 3, tmp_path / "rec")
        np.save(tmp_path / "cam2shelf.npy", world.cam2shelf)
    devices = ["--camera", f"replay:{tmp_path / 'rec'}", "--arm", "dry-run", "--cam2shelf",
               str(tmp_path / "cam2shelf.npy"), "--frames", "1", "--no-images", "--no-report"]
    assert main(["run", *devices, "--out", str(tmp_path / "runs"), "--inject", "arm:lost_connection@step1"]) == 1
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert main(["run", *devices, "--resume", str(run_dir)]) in (0, 1)
    ep = read_episode(run_dir)
    assert ep.resumes[0]["world"]["rebuilt"] is False and ep.resumes[0]["next_step"] == 2
    assert [s["step"] for s in ep.steps] == list(range(1, len(ep.steps) + 1)) and len(ep.steps) >= 2
    assert ep.steps[0]["result"]["arm_fault"] == "lost_connection"
    # perception afresh: the replayed recording from its first frame; the whole episode's actions counted
    assert ep.steps[1]["detections"][0]["object"] == "cereal_box"
    assert ep.end["steps"] == sum(s["action"]["kind"] != "done" for s in ep.steps)


def test_the_simulated_ur5e_resumes_after_its_pushes_to_the_same_sequence(tmp_path):
    """The simulated UR5e, an unknown coffee can pushed twice, then cleared, in front of the known objects
    (test_search_e2e): the writer killed after the two pushes, the world rebuilt by pushing again."""
    db, scene = unknown_can_in_front()
    spec = EpisodeSpec(scene=scene, config=SearchConfig(frames=1, max_steps=8, save_images=False))
    parts = {"db": db, "recognizer": build_recognizer(db, None)}
    whole, whole_dir = run_spec(spec, tmp_path, run_id="whole", **parts)
    kinds = [s["action"]["kind"] for s in read_episode(whole_dir).steps]
    assert kinds[:2] == ["push", "push"] and "clear" in kinds, kinds
    lines = (whole_dir / "episode.jsonl").read_bytes().split(b"\n")
    run_dir = tmp_path / "killed"
    run_dir.mkdir()
    (run_dir / "episode.jsonl").write_bytes(b"\n".join(lines[:3]) + b"\n" + lines[3][:100])
    result, _ = run_spec(spec, resume=run_dir, **parts)
    ep = read_episode(run_dir)
    assert result.removal_sequence_truth == whole.removal_sequence_truth == ["cereal_box#0", "tea_box#0"]
    assert [s["action"]["kind"] for s in ep.steps] == kinds
    assert ep.resumes[0]["world"]["replayed_actions"] == 2
    assert ep.resumes[0]["world"]["results_differing_at_steps"] == []
    assert ep.resumes[0]["world"]["max_deviation_m"] == 0.0  # pybullet: the same commands, the same world
    assert ep.end["pushes"] == whole.pushes and ep.end["clears"] == whole.clears == 1


def test_a_step_without_what_a_resume_needs_is_refused_not_a_traceback(parts, tmp_path, capsys):
    # the removal of step 1 names a detection the step no longer lists (a log from other code, or edited)
    run_dir = _cut_by_fault(parts, tmp_path, 2)
    lines = (run_dir / "episode.jsonl").read_text().splitlines()
    step1 = json.loads(lines[1])
    assert step1["type"] == "step" and step1["action"]["kind"] == "remove"
    step1["detections"] = [d for d in step1["detections"] if d["key"] != step1["action"]["key"]]
    lines[1] = json.dumps(step1)
    (run_dir / "episode.jsonl").write_text("\n".join(lines) + "\n")
    before = _digest(run_dir)
    assert main(["simulate", "--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"cannot resume {run_dir / 'episode.jsonl'}: step 1 lacks" in err, err
    assert _digest(run_dir) == before


def test_resume_names_its_run_directory_by_the_folder_or_its_log(tmp_path):
    from clutter_search.cli.search import resumed_run_dir

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "episode.jsonl").write_text("")
    # an interrupted resume reports on this folder, whether --resume named it or its episode.jsonl
    assert resumed_run_dir(run_dir) == run_dir
    assert resumed_run_dir(run_dir / "episode.jsonl") == run_dir
    assert resumed_run_dir(None) is None
