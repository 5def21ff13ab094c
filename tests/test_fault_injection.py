"""Injected faults (``--inject``) on whole episodes: the episode ends or recovers as specified, every step
line is in the log, no traceback, and the arm is never commanded after a fault.

Two levels: the loop on the toy shelf of tests/test_search.py, for every fault kind at every step (fast),
and whole simulated episodes (pybullet, rendered stereo, real perception, teleport arm, half resolution,
one frame) through ``clutter-search simulate`` and ``evaluate``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from clutter_search import wiring
from clutter_search.cli import main
from clutter_search.episode_log import EpisodeLog, read_episode
from clutter_search.fault_injection import (
    ARM_FAULTS,
    CAMERA_FAULTS,
    FaultyArm,
    FaultyCamera,
    InjectSpec,
    parse_inject,
    parse_injects,
)
from clutter_search.frame_check import check_for, frame_problem
from clutter_search.interfaces import StereoCalibration, StereoFrame
from clutter_search.search import SearchConfig, run_episode
from test_search import ToyArm, ToyMapper, closest_first, fridge, make_perceive

BROKEN = [k for k in CAMERA_FAULTS if k != "timeout"]


# -- the spec parser --------------------------------------------------------------


def test_specs_parse_and_print_back():
    specs = parse_injects(["arm:protective_stop@step3,camera:timeout@frame4", "camera:corrupt@frame6-8",
                           "camera:black@frame2+"])
    assert specs == (InjectSpec("arm", "protective_stop", 3, 3), InjectSpec("camera", "timeout", 4, 4),
                     InjectSpec("camera", "corrupt", 6, 8), InjectSpec("camera", "black", 2, None))
    assert [str(s) for s in specs] == ["arm:protective_stop@step3", "camera:timeout@frame4",
                                       "camera:corrupt@frame6-8", "camera:black@frame2+"]
    assert [specs[3].fires(n) for n in (1, 2, 99)] == [False, True, True]


@pytest.mark.parametrize("text, message", [
    ("arm:protective_stop", "expected DEVICE:KIND@WHEN"),
    ("arm:protective_stop@3", "expected DEVICE:KIND@WHEN"),
    ("gripper:stuck@step1", "unknown fault gripper:stuck"),
    ("arm:melted@step1", "unknown fault arm:melted"),
    ("arm:protective_stop@frame3", "arm faults count steps, e.g. arm:protective_stop@step3"),
    ("camera:timeout@step3", "camera faults count frames, e.g. camera:timeout@frame3"),
    ("camera:timeout@frame0", "counts start at 1"),
    ("camera:timeout@frame5-2", "a range needs N <= M"),
    ("arm:lost_connection@step2+", "an arm fault latches; give one step"),
])
def test_bad_specs_say_what_is_valid(text, message):
    with pytest.raises(ValueError) as err:
        parse_inject(text)
    assert message in str(err.value)
    if "unknown fault" in message or "expected DEVICE" in message:
        assert "arm:protective_stop" in str(err.value) and "camera:corrupt" in str(err.value)
        assert "@stepN" in str(err.value) and "@frameN" in str(err.value)


def test_the_cli_refuses_a_bad_spec_and_real_devices(tmp_path, capsys):
    assert main(["simulate", "--teleport", "--inject", "arm:melted@step1", "--out", str(tmp_path)]) == 2
    assert "unknown fault arm:melted; expected DEVICE:KIND@WHEN" in capsys.readouterr().err
    spec = wiring.EpisodeSpec(camera="sim", arm="ur:127.0.0.1", inject=parse_inject("arm:protective_stop@step1"))
    with pytest.raises(ValueError, match="--inject is for simulated devices only, not arm 'ur:127.0.0.1'"):
        wiring.check_real_devices(spec)
    assert list(tmp_path.iterdir()) == []


# -- the loop on the toy shelf, every kind at every step -----------------------------

#: Toy images: textured, so that the frame check passes them.
_SIZE = (64, 48)
_CALIBRATION = StereoCalibration(np.eye(3), np.zeros(5), np.eye(3), np.zeros(5), np.eye(3),
                                 np.array([-0.12, 0.0, 0.0]), _SIZE)


class TexturedCamera:
    """The toy shelf's camera: seeded texture, the same in both views (a rectified pair at infinity)."""

    calibration = _CALIBRATION

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)

    def capture(self) -> StereoFrame:
        image = self.rng.integers(0, 256, (_SIZE[1], _SIZE[0], 3), dtype=np.uint8)
        return StereoFrame(image, image.copy(), 0.0, rectified=True)


def toy_episode(tmp_path, specs, frames=2, retries=2):
    world = fridge()
    toy_arm = ToyArm(world)
    arm, camera = FaultyArm(toy_arm, specs), FaultyCamera(TexturedCamera(), specs)
    config = SearchConfig(frames=frames, save_images=False, camera_retries=retries)
    with EpisodeLog(tmp_path / "run") as log:
        result = run_episode(camera, arm, make_perceive(world), closest_first, config, log,
                             mapper=ToyMapper(world), truth=world.truth, check_frame=check_for(_CALIBRATION))
    return result, read_episode(tmp_path / "run"), arm, toy_arm, camera


@pytest.fixture(scope="module")
def clean_toy(tmp_path_factory):
    result, ep, arm, *_ = toy_episode(tmp_path_factory.mktemp("clean"), ())
    assert result.status == "done" and arm.sent[-1] != "stop"
    return result, ep


def _assert_complete_log(run_dir, steps: int) -> None:
    """Every line is whole JSON: the start record, ``steps`` step records numbered 1..steps, the end."""
    lines = (run_dir / "episode.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert [r["type"] for r in records] == ["start", *["step"] * steps, "end"]
    assert [r["step"] for r in records[1:-1]] == list(range(1, steps + 1))


@pytest.mark.parametrize("kind", sorted(ARM_FAULTS))
def test_an_arm_fault_at_any_step_ends_the_episode_and_nothing_moves_after(tmp_path, clean_toy, kind, caplog):
    actions = clean_toy[0].steps
    for step in range(1, actions + 1):
        result, ep, arm, toy_arm, _ = toy_episode(tmp_path / str(step), parse_inject(f"arm:{kind}@step{step}"))
        assert result.status == "arm fault" and not result.success
        assert result.fault_code == kind and ep.end["fault_code"] == kind
        assert ep.end["fault"].startswith(f"{kind}: ") and f"at step {step}" in ep.end["fault"]
        _assert_complete_log(tmp_path / str(step) / "run", step)
        assert ep.steps[-1]["result"] == {"ok": False, "fault": ep.end["fault"], "arm_fault": kind}
        # home, the actions before the fault, then only the stop; nothing refused because nothing was commanded
        assert arm.sent == ["home", *[c.split()[0] for c in toy_arm.calls[1:]], "stop"]
        assert len(toy_arm.calls) == step and toy_arm.stopped and arm.refused == []
        assert result.removal_sequence == clean_toy[0].removal_sequence[: result.removals]
    assert not [r for r in caplog.records if r.exc_info]


def test_a_motion_after_the_fault_raises_it_again_and_is_not_sent(tmp_path):
    world = fridge()
    toy_arm = ToyArm(world)
    arm = FaultyArm(toy_arm, parse_inject("arm:lost_connection@step1"))
    arm.home()
    with pytest.raises(Exception) as first:
        arm.remove(np.zeros(3), "milk")
    for call in (lambda: arm.push(np.zeros(3), np.array([0.0, 1.0, 0.0]), 0.02), arm.home):
        with pytest.raises(type(first.value)) as again:
            call()
        assert again.value is first.value and again.value.code == "lost_connection"
    assert toy_arm.calls == ["home"] and arm.refused == ["push", "home"]


@pytest.mark.parametrize("kind", sorted(CAMERA_FAULTS))
def test_a_single_camera_fault_at_any_frame_is_retaken_and_the_episode_recovers(tmp_path, clean_toy, kind):
    clean, clean_ep = clean_toy
    captures = 2 * len(clean_ep.steps)
    for frame in range(1, captures + 1):
        result, ep, arm, _, camera = toy_episode(tmp_path / str(frame), parse_inject(f"camera:{kind}@frame{frame}"))
        assert (result.status, result.removal_sequence, result.pushes) == (
            clean.status, clean.removal_sequence, clean.pushes)
        step = ep.steps[(frame - 1) // 2]
        [retake] = step["camera_retakes"]
        assert retake["try"] == 1 and ("timeout" if kind == "timeout" else "refused") in retake
        assert sum("camera_retakes" in s for s in ep.steps) == 1
        assert camera.captures == captures + 1 and "stop" not in arm.sent


@pytest.mark.parametrize("kind, status", [("timeout", "camera timeout"), *((k, "bad frames") for k in BROKEN)])
def test_a_camera_that_keeps_failing_ends_the_episode_cleanly_after_its_retries(tmp_path, kind, status, caplog):
    for frame in (1, 4):
        result, ep, arm, _, camera = toy_episode(tmp_path / str(frame), parse_inject(f"camera:{kind}@frame{frame}+"))
        assert result.status == status and not result.success
        code = "timeout" if kind == "timeout" else "bad_frame"
        assert ep.end["fault_code"] == code and ep.end["fault"].startswith(f"{code}: no usable frame in 3 tries")
        # frames 2 per step: the step whose capture failed is not logged, every earlier one is
        _assert_complete_log(tmp_path / str(frame) / "run", (frame - 1) // 2)
        assert camera.captures == frame + 2 and arm.sent[-1] == "stop"
    assert not [r for r in caplog.records if r.exc_info]
    assert sum("(try 3 of 3)" in r.getMessage() for r in caplog.records) == 2


def test_no_retries_ends_on_the_first_bad_frame(tmp_path):
    result, ep, _, _, camera = toy_episode(tmp_path, parse_inject("camera:black@frame3"), retries=0)
    assert result.status == "bad frames" and camera.captures == 3 and len(ep.steps) == 1


# -- the frame check -------------------------------------------------------------------


@pytest.mark.parametrize("kind, problem", [
    ("corrupt", "left view is 64x24 px, the calibration is for 64x48 px"),
    ("black", "left view is blank (grey levels vary by 0.0"),
    ("mismatch", "right view is shifted 4 px vertically against the left"),
])
def test_each_broken_frame_is_named(kind, problem):
    from clutter_search.fault_injection import broken_frame

    frame = TexturedCamera().capture()
    assert frame_problem(frame, _CALIBRATION) is None
    assert frame_problem(broken_frame(frame, kind), _CALIBRATION).startswith(problem)


# -- whole simulated episodes -------------------------------------------------------------

_TINY_EPISODE = ["simulate", "--scene", "thesis-a", "--teleport", "--resolution", "half", "--frames", "1",
                 "--no-images", "--no-report"]


@pytest.fixture
def devices(monkeypatch):
    """The (camera, arm) each episode ran with: ``wiring.wrap_devices`` recorded as it returns them."""
    made = []

    def spy(camera, arm, specs):
        made.append(real(camera, arm, specs))
        return made[-1]

    real = wiring.wrap_devices
    monkeypatch.setattr(wiring, "wrap_devices", spy)
    return made


def _simulate(tmp_path, capsys, *inject):
    code = main([*_TINY_EPISODE, "--out", str(tmp_path), *(a for spec in inject for a in ("--inject", spec))])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    [run_dir] = tmp_path.iterdir()
    return code, out, read_episode(run_dir), run_dir


@pytest.mark.parametrize("kind, step", [("protective_stop", 3), ("lost_connection", 1)])
def test_simulated_arm_fault_ends_the_episode_with_its_status_and_exit_code(tmp_path, capsys, devices, kind, step):
    code, out, ep, run_dir = _simulate(tmp_path, capsys, f"arm:{kind}@step{step}")
    assert code == 1 and f"FAILURE (arm fault): {step} steps" in out
    assert ep.start["inject"] == [f"arm:{kind}@step{step}"]
    _assert_complete_log(run_dir, step)
    assert ep.steps[-1]["result"]["fault"] == f"{kind}: {ARM_FAULTS[kind]} at step {step}"
    assert (ep.end["status"], ep.end["fault_code"], ep.end["steps"]) == ("arm fault", kind, step)
    [(_, arm)] = devices
    assert arm.sent == ["home", *["remove"] * (step - 1), "stop"] and arm.refused == []


def test_simulated_camera_faults_are_retaken_and_the_episode_goes_on(tmp_path, capsys, devices):
    code, out, ep, run_dir = _simulate(tmp_path, capsys, "camera:timeout@frame1,camera:black@frame3",
                                       "camera:mismatch@frame4", "camera:corrupt@frame6")
    assert code == 0 and "SUCCESS (done)" in out, out
    retakes = {s["step"]: [sorted(r) for r in s["camera_retakes"]] for s in ep.steps if "camera_retakes" in s}
    # captures: 1 timeout, 2 step 1; 3 black, 4 mismatch, 5 step 2; 6 corrupt, 7 step 3
    assert retakes == {1: [["timeout", "try"]], 2: [["refused", "try"]] * 2, 3: [["refused", "try"]]}
    refusals = [r["refused"] for s in ep.steps for r in s.get("camera_retakes", []) if "refused" in r]
    assert [r.split(" px")[0].split(" (")[0] for r in refusals] == [
        "left view is blank", "right view is shifted 38", "left view is 512x192"]
    _assert_complete_log(run_dir, len(ep.steps))
    [(camera, _)] = devices
    assert camera.injected == ["timeout@frame1", "black@frame3", "mismatch@frame4", "corrupt@frame6"]


@pytest.mark.parametrize("inject, status", [("camera:timeout@frame3+", "camera timeout"),
                                            ("camera:mismatch@frame2+", "bad frames")])
def test_a_simulated_camera_that_keeps_failing_ends_cleanly(tmp_path, capsys, inject, status):
    code, out, ep, run_dir = _simulate(tmp_path, capsys, inject)
    steps = int(inject.split("frame")[1].rstrip("+")) - 1
    assert code == 1 and f"FAILURE ({status}): {steps} steps" in out
    _assert_complete_log(run_dir, steps)
    assert ep.end["status"] == status and "no usable frame in 3 tries" in ep.end["fault"]


# -- evaluate ---------------------------------------------------------------------------------


def test_the_inject_specs_are_part_of_the_sweep_configuration():
    from clutter_search.evaluation.plan import EvaluationConfig

    clean = EvaluationConfig()
    assert "inject" not in clean.as_dict()  # sweeps without faults keep the digest they had
    injected = EvaluationConfig(inject=("arm:protective_stop@step2",))
    assert injected.as_dict()["inject"] == ("arm:protective_stop@step2",) and injected.digest() != clean.digest()
    assert "injected: arm:protective_stop@step2" in injected.describe()
    with pytest.raises(ValueError, match="unknown fault arm:melted"):
        EvaluationConfig(inject=("arm:melted@step1",))


def test_evaluate_records_the_fault_as_the_reason_and_goes_on(tmp_path, capsys):
    from test_evaluation import TINY, _check_rows_against_logs, _rows

    out = tmp_path / "sweep"
    argv = ["evaluate", "--scenes", "2", "--planners", "closest-first", *TINY, "--workers", "1", "--out", str(out)]
    assert main([*argv, "--inject", "arm:protective_stop@step2"]) == 0
    err = capsys.readouterr().err
    assert "2 episode(s) run" in err and "Traceback" not in err
    rows = _rows(out)
    assert [(r["seed"], r["reason"], r["steps"], r["success"]) for r in rows] == [
        (0, "arm fault: protective_stop", 2, 0), (1, "arm fault: protective_stop", 2, 0)]
    _check_rows_against_logs(out, rows)
    # the same folder without the fault is another configuration: clean and injected rows never mix
    assert main(argv) == 2
    assert "written by another configuration" in capsys.readouterr().err
    assert _rows(out) == rows


def test_a_spec_the_episode_never_reaches_is_warned_about(tmp_path, capsys, caplog):
    # thesis-a ends after a few steps: a fault at step 40 never fires, and the user is told so;
    # the fault at step 1 fired and is not named
    with caplog.at_level("WARNING", logger="clutter_search.wiring"):
        code, out, ep, _ = _simulate(tmp_path, capsys, "camera:black@frame1,arm:protective_stop@step40")
    assert code == 0 and ep.end["steps"] < 40
    warned = [r.getMessage() for r in caplog.records if "never fired" in r.getMessage()]
    assert warned == [f"--inject arm:protective_stop@step40 never fired: the episode ended after "
                      f"{ep.end['steps']} steps (done) first"]


def test_an_arm_fault_with_the_simulated_ur5e_halts_it_and_nothing_moves_after(tmp_path, capsys, devices):
    # as above with the simulated UR5e (pybullet) instead of the teleporting arm: one real removal,
    # then the protective stop instead of the second; the arm is stopped and never commanded again
    tiny = [a for a in _TINY_EPISODE if a != "--teleport"]
    code = main([*tiny, "--out", str(tmp_path), "--inject", "arm:protective_stop@step2"])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    [run_dir] = tmp_path.iterdir()
    ep = read_episode(run_dir)
    assert code == 1 and "FAILURE (arm fault): 2 steps" in out, out
    assert ep.start["arm"] == "sim"
    _assert_complete_log(run_dir, 2)
    assert ep.steps[0]["result"]["ok"] and ep.steps[0]["action"]["kind"] == "remove"
    assert ep.steps[1]["result"]["arm_fault"] == "protective_stop" and ep.end["removals"] == 1
    [(_, arm)] = devices
    assert type(arm.arm).__name__ == "SimArm"
    assert arm.sent == ["home", "remove", "stop"] and arm.refused == []


def test_a_nearly_empty_shelf_is_not_refused_for_a_shift_it_does_not_have():
    # One glossy cookie box alone on the shelf (what was left of random scene 30030 after five removals): the
    # walls at several depths give the phase correlation no peak, and the shift read from it was 15-19 px,
    # over the 3% limit; the clean pair was refused. Without a peak no shift is read.
    from clutter_search.frame_check import row_shift_px
    from clutter_search.sim import Bumblebee2Config, SimWorld
    from clutter_search.sim.scenes import ObjectPlacement, SceneSpec

    scene = SceneSpec("cookie-alone", (ObjectPlacement("cookie_box", 0, 0.4549, 0.3091, -16.49),))
    with SimWorld(scene, camera_config=Bumblebee2Config().at_resolution(512, 384), noise=True) as world:
        calibration = world.camera.calibration
        for _ in range(3):
            frame = world.camera.capture()
            shift, peak = row_shift_px(frame.left, frame.right)
            assert shift > 0.03 * 384 and peak < 0.05  # the case: a large shift read from no peak
            assert frame_problem(frame, calibration) is None
    # (a shifted pair of a textured shelf is still refused: test_simulated_camera_faults_are_retaken_...)
