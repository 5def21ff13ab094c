"""``clutter-search run`` with real devices: their settings pass through, placeholders are refused.

The UR tests run the real ur_rtde client against the loopback emulator; the
Bumblebee2 is never opened here (its refusals come before the camera is).
"""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from clutter_search.cli import main
from clutter_search.episode_log import read_episode
from hardware import readiness
from hardware.bumblebee2 import BB2CaptureConfig
from hardware.ur_config import DEFAULT_HOME_Q, DEFAULT_SHELF2BASE, URArmConfig
from hardware.ur_emulator.process import EmulatorProcess
from hardware.ur_plan import check_remove

#: A measured shelf2base: the nominal one 4 mm off (what a real measurement gives).
MEASURED_SHELF2BASE = DEFAULT_SHELF2BASE + np.array([[0, 0, 0, 0.004], [0, 0, 0, -0.002], [0, 0, 0, 0.001],
                                                     [0, 0, 0, 0]])
#: A measured home pose (the simulated rig's home, beside the shelf, with the base turned 0.1 rad).
HOME_Q = [DEFAULT_HOME_Q[0] + 0.1, *DEFAULT_HOME_Q[1:]]
#: Where the complete config releases objects: that home turned 0.2 rad further (inside the workspace box).
DROP_Q = [DEFAULT_HOME_Q[0] + 0.3, *DEFAULT_HOME_Q[1:]]
MOTION = {"moveJ", "moveL", "moveUntilContact", "moveJ_IK", "moveL_FK", "speedL", "speedJ", "servoL", "servoJ"}


def _write_config(path, **fields):
    path.write_text(json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in fields.items()}))
    return path


def _run(host, out, *extra):
    return main(["run", "--camera", "sim", "--arm", f"ur:{host}", "--scene", "fridge-default", "--frames", "1",
                 "--no-images", "--no-report", "--out", str(out), *extra])


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess(time_scale=4.0) as emu:
        yield emu


@pytest.mark.hardware
def test_run_with_a_ur_arm_refuses_placeholders_before_anything_moves(emulator, tmp_path, capsys):
    """Fails on the code before issue 16: that ran a whole episode with the placeholder transform, no gripper."""
    emulator.admin.request("reset")
    assert _run(emulator.host, tmp_path / "runs") == 2
    err = capsys.readouterr().err
    for gap in (readiness.NO_ARM_CONFIG, readiness.PLACEHOLDER_SHELF2BASE, readiness.PLACEHOLDER_HOME_Q,
                readiness.NO_GRIPPER):
        assert gap in err
    partial = _write_config(tmp_path / "partial.json", gripper_output="standard:2")
    assert _run(emulator.host, tmp_path / "runs", "--arm-config", str(partial)) == 2
    err = capsys.readouterr().err
    assert readiness.PLACEHOLDER_SHELF2BASE in err and readiness.NO_DROP_Q in err
    assert "measure it (docs/hardware.md#measure-shelf2base)" in err and readiness.NO_GRIPPER not in err
    assert [c["name"] for c in emulator.admin.commands() if c["name"] in MOTION] == []
    assert not (tmp_path / "runs").exists()


@pytest.mark.hardware
def test_run_with_a_complete_ur_config_uses_it(emulator, tmp_path, capsys):
    emulator.admin.request("reset")
    # the arm stands at the measured home, the rod already the installation's TCP
    emulator.admin.request("set", tcp_offset=list(URArmConfig().tcp_pose_flange), q=HOME_Q)
    config = _write_config(tmp_path / "arm.json", shelf2base=MEASURED_SHELF2BASE, gripper_output="standard:2",
                           gripper_settle_s=0.05, drop_q=DROP_Q, home_q=HOME_Q, stream_timeout_s=3.0,
                           watchdog_min_frequency_hz=2.0)  # patient on a loaded machine, as conftest's
    code = _run(emulator.host, tmp_path / "runs", "--arm-config", str(config), "--max-steps", "1")
    assert code in (0, 1), capsys.readouterr().err  # 1: the step limit, not a refusal (2)
    (run_dir,) = (tmp_path / "runs").iterdir()
    ep = read_episode(run_dir)
    assert ep.steps[0]["action"]["kind"] == "remove" and ep.steps[0]["result"]["ok"]
    moves = [c for c in emulator.admin.commands() if c["name"] in MOTION]
    drops = [c for c in moves if c["name"] == "moveJ" and np.allclose(c["target"], DROP_Q)]
    assert len(drops) == 1  # the configured drop pose, not "released after the pull-out"
    # The remove approached the detected face through the measured shelf2base, not the placeholder.
    key = ep.steps[0]["action"]["key"]
    point = np.asarray(next(d["point_shelf"] for d in ep.steps[0]["detections"] if d["key"] == key))
    # (the first moveL: the pre-touch pose; the moveJ before it reaches the pose in front of the shelf)
    approach = next(c for c in moves if c["name"] == "moveL")
    measured = check_remove(point, URArmConfig(shelf2base=MEASURED_SHELF2BASE, home_q=tuple(HOME_Q))).reach
    placeholder = check_remove(point, URArmConfig(home_q=tuple(HOME_Q))).reach[1].target
    np.testing.assert_allclose(moves[moves.index(approach) - 1]["target"], measured[0].target, atol=1e-6)
    np.testing.assert_allclose(approach["target"], measured[1].target, atol=1e-6)
    assert np.linalg.norm(measured[1].target[:3] - placeholder[:3]) > 0.004


def test_run_with_a_bumblebee2_needs_calibration_and_cam2shelf(tmp_path, capsys):
    assert main(["run", "--camera", "bumblebee2", "--arm", "dry-run", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert readiness.NO_CALIBRATION in err and readiness.NO_CAM2SHELF in err


@pytest.mark.parametrize("argv, message", [
    (["--camera", "sim", "--arm", "sim", "--arm-config", "arm.json"], "--arm-config applies to ur:HOST and dry-run"),
    (["--camera", "sim", "--arm", "sim", "--calib", "calib.yml"], "--calib and --bayer apply to --camera bumblebee2"),
    (["--camera", "bumblebee2", "--arm", "dry-run", "--bayer", "rgbg"], "bayer_pattern 'RGBG': expected one of"),
])
def test_run_refuses_misplaced_device_options(argv, message, tmp_path, capsys):
    assert main(["run", *argv, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_a_complete_config_has_no_gaps():
    assert readiness.ur_arm_gaps(URArmConfig(shelf2base=MEASURED_SHELF2BASE, gripper_output="standard:0",
                                             drop_q=tuple(DROP_Q), home_q=tuple(HOME_Q))) == []
    assert readiness.bumblebee2_gaps(BB2CaptureConfig(calibration_path="calib.yml")) == []
    assert readiness.bumblebee2_gaps(None) == [readiness.NO_CALIBRATION]


def test_the_episode_closes_a_real_camera(tmp_path, monkeypatch):
    from clutter_search import wiring
    from clutter_search.search import SearchConfig
    from clutter_search.sim import SimWorld
    from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
    from hardware.replay import ReplayCamera, record

    scene = SceneSpec("one-box", (ObjectPlacement("cereal_box", 0, 0.30, 0.09),))
    with SimWorld(scene) as world:
        record(world.camera, 1, tmp_path / "rec")
        cam2shelf = world.cam2shelf
    closed = []

    class ClosingReplay(ReplayCamera):
        def close(self) -> None:
            closed.append(self.directory)

    monkeypatch.setattr(wiring.hardware, "make_camera", lambda spec, config=None: ClosingReplay(spec[7:]))
    spec = wiring.EpisodeSpec(camera=f"replay:{tmp_path / 'rec'}", arm="dry-run", cam2shelf=cam2shelf,
                              config=SearchConfig(frames=1, save_images=False))
    wiring.run_spec(spec, tmp_path / "runs")
    assert closed == [tmp_path / "rec"]


@pytest.mark.hardware
def test_arm_check_prints_what_it_uses_and_asks_before_it_moves(emulator, tmp_path, capsys, monkeypatch):
    emulator.admin.request("reset")
    config = _write_config(tmp_path / "arm.json", shelf2base=MEASURED_SHELF2BASE, gripper_output="standard:2",
                           drop_q=DROP_Q, home_q=HOME_Q, envelope={"max_push_force_n": 12.0})
    argv = ["arm", "check", f"ur:{emulator.host}", "--arm-config", str(config)]

    def move_js():
        return [c for c in emulator.admin.commands() if c["name"] == "moveJ"]

    assert main([*argv, "--no-move"]) == 0
    out = capsys.readouterr().out
    assert "envelope.max_push_force_n        12.0" in out and "shelf2base" in out and "joints" in out
    assert "would refuse" not in out  # a complete config
    assert main(argv) == 1  # no terminal and no --yes: nothing moves
    assert "pass --yes" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin.isatty", lambda: True)
    monkeypatch.setattr("builtins.input", lambda prompt: "n")
    assert main(argv) == 1
    assert move_js() == []
    monkeypatch.setattr("builtins.input", lambda prompt: "yes")
    assert main(argv) == 0
    assert len(move_js()) == 1


def test_step_shows_each_motion_and_a_refusal_ends_the_episode(tmp_path, capsys, monkeypatch):
    from clutter_search.sim import SimWorld
    from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
    from clutter_search.top_view import MOTION_COLOUR
    from hardware.replay import record

    scene = SceneSpec("one-box", (ObjectPlacement("cereal_box", 0, 0.30, 0.09),))
    with SimWorld(scene) as world:
        record(world.camera, 2, tmp_path / "rec")
        np.save(tmp_path / "cam2shelf.npy", world.cam2shelf)
    answers = iter(["", "q"])  # go home, then decline the remove
    monkeypatch.setattr("builtins.input", lambda prompt: next(answers))
    code = main(["run", "--camera", f"replay:{tmp_path / 'rec'}", "--arm", "dry-run", "--step",
                 "--cam2shelf", str(tmp_path / "cam2shelf.npy"), "--frames", "1", "--no-images", "--no-report",
                 "--out", str(tmp_path / "runs")])
    assert code == 130
    err = capsys.readouterr().err
    assert "next motion 1: move home" in err
    found = re.search(r"next motion 2: remove cereal_box at shelf \((\+0\.\d+), ([+-]0\.\d+), \+0\.\d+\) m = base \(",
                      err)
    assert found
    # how the way in goes: fast only as far as the map knows this line free, and a turned approach guarded
    assert re.search(r"fast for \d+\.\d cm into the shelf \(known free along this line\), then at touch speed "
                     r"\(a turned approach: at touch speed from the opening\)", err)
    (run_dir,) = (tmp_path / "runs").iterdir()
    # the remove drawn on the top view: the approach from the shelf's front edge to the face, ringed there
    assert "next motion 1: move home\n" in err  # no path to draw for home
    assert f"top view: {run_dir / 'images' / 'motion002.png'}" in err
    picture = cv2.imread(str(run_dir / "images" / "motion002.png"))
    # the motion drawn in its colour (top_view.MOTION_COLOUR, BGR here), the map's colours around it
    motion_bgr = [int(MOTION_COLOUR[i:i + 2], 16) for i in (5, 3, 1)]
    assert np.count_nonzero(np.all(np.abs(picture.astype(int) - motion_bgr) < 40, axis=2)) > 50
    assert float(found.group(1)) > 0 and picture.shape[0] > 500
    ep = read_episode(run_dir)
    assert ep.end["status"] == "interrupted" and ep.end["removals"] == 0
