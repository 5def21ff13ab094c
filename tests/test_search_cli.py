"""``simulate``/``run``/``replay``/``report`` on bad input, and replay of an interrupted log."""

from __future__ import annotations

from pathlib import Path

import pytest

from clutter_search.cli import main
from clutter_search.episode_log import EpisodeLog


@pytest.mark.parametrize(
    "argv, message",
    [
        (["simulate", "--scene", "fridge-nope"], "unknown scene 'fridge-nope'; valid: fridge-default, thesis-a"),
        (["simulate", "--planner", "greedy"], "unknown planner 'greedy'; valid: closest-first, optimal, utility"),
        (["simulate", "--target", "beer"], "unknown target 'beer'; valid: tea_box, cereal_box"),
        (["simulate", "--resolution", "quarter"], "unknown resolution 'quarter'; valid: full, half"),
        (["simulate", "--frames", "0"], "frames must be at least 1"),
        (["run", "--camera", "webcam", "--arm", "dry-run"], "camera spec 'webcam'"),
    ],
)
def test_bad_names_list_the_valid_ones(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_replay_of_an_interrupted_log(tmp_path, capsys):
    with EpisodeLog(tmp_path) as log:
        log.start(config={"frames": 1})
        log.step({"step": 1, "action": {"kind": "remove", "key": "tea_box#0"},
                  "result": {"ok": True, "duration_s": 7.0, "contacts": []},
                  "detections": [{"key": "tea_box#0", "truth_key": "tea_box#0"}], "found_so_far": ["tea_box#0"]})
    with open(tmp_path / "episode.jsonl", "a") as fh:
        fh.write('{"type": "step", "step": 2, "act')
    assert main(["replay", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "tea_box#0" in out and "no end record" in out
    assert main(["report", str(tmp_path)]) == 0
    assert (tmp_path / "report.html").is_file()


def test_replay_of_a_missing_run_fails_cleanly(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nothing")]) == 2
    assert "no episode log here" in capsys.readouterr().err


def test_run_with_a_replayed_camera_and_a_dry_run_arm(tmp_path, capsys):
    """Real devices' code paths: a recorded camera, the dry-run UR arm; the recording ends the episode."""
    import numpy as np

    from clutter_search.episode_log import read_episode
    from clutter_search.sim import SimWorld
    from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
    from hardware.replay import record

    scene = SceneSpec("one-box", (ObjectPlacement("cereal_box", 0, 0.30, 0.09),))
    with SimWorld(scene) as world:
        record(world.camera, 1, tmp_path / "rec")
        np.save(tmp_path / "cam2shelf.npy", world.cam2shelf)
    code = main(["run", "--camera", f"replay:{tmp_path / 'rec'}", "--arm", "dry-run",
                 "--cam2shelf", str(tmp_path / "cam2shelf.npy"), "--frames", "1", "--no-images",
                 "--out", str(tmp_path / "runs")])
    assert code == 1  # the recording ran out before the search could finish
    out = capsys.readouterr().out
    assert "remove  cereal_box#0" in out and "(camera ended)" in out
    (run_dir,) = (tmp_path / "runs").iterdir()
    ep = read_episode(run_dir)
    assert ep.start["camera"].startswith("replay:") and ep.start["arm"] == "dry-run"
    assert ep.end["status"] == "camera ended" and ep.end["removal_sequence"] == ["cereal_box#0"]


def test_bad_cam2shelf_file(tmp_path, capsys):
    bad = tmp_path / "m.txt"
    bad.write_text("1 2 3")
    assert main(["run", "--camera", "replay:/nonexistent", "--arm", "dry-run", "--cam2shelf", str(bad),
                 "--out", str(tmp_path)]) == 2
    assert "expected 16 finite numbers (a 4x4 cam2shelf), got 3" in capsys.readouterr().err


def test_a_target_not_on_the_shelf_has_its_own_outcome_and_exit_status(tmp_path, capsys):
    from clutter_search.cli.search import EXIT_TARGET_ABSENT

    code = main(["simulate", "--scene", "thesis-a", "--teleport", "--resolution", "half", "--frames", "1",
                 "--target", "coffee_can", "--no-images", "--no-report", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == EXIT_TARGET_ABSENT == 3
    assert "NOT ON THE SHELF (target not on the shelf)" in out
    assert "arm times are the teleport arm's constants" in out and "missed" not in out


def test_ctrl_c_keeps_the_log_and_writes_the_report(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from conftest import default_sigint

    script = Path(sys.executable).with_name("clutter-search")
    proc = subprocess.Popen([str(script), "simulate", "--scene", "fridge-default", "--teleport", "--resolution",
                             "half", "--frames", "1", "--out", str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        logs = list(tmp_path.glob("*/episode.jsonl"))
        if logs and len(logs[0].read_text().splitlines()) >= 2:  # the start record and a step
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the episode ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert f"interrupted; log: {run_dir / 'episode.jsonl'}" in err
    assert (run_dir / "report.html").is_file() and f"report: {run_dir / 'report.html'}" in err


def test_the_progress_line_is_rewritten_and_log_lines_print_above_it(monkeypatch):
    import io
    import logging
    import sys

    from clutter_search.cli.search import _ProgressLine

    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    handler = logging.StreamHandler(stream)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        progress = _ProgressLine()
        progress("step 1: remove tea#0 -> ok | found 3 of 5 | 4 s")
        logging.getLogger("clutter_search.test").warning("a log line")
        progress("step 2: done -> - | found 5 of 5 | 9 s")
        progress.close()
        logging.getLogger("clutter_search.test").warning("after")
    finally:
        root.removeHandler(handler)
    text = stream.getvalue()
    clear = "\r\033[K"
    assert text == (f"{clear}step 1: remove tea#0 -> ok | found 3 of 5 | 4 s"
                    f"{clear}a log line\nstep 1: remove tea#0 -> ok | found 3 of 5 | 4 s"
                    f"{clear}step 2: done -> - | found 5 of 5 | 9 s\nafter\n")
