"""Operator recovery (hardware.ur_recovery) with ur_rtde's DashboardClient against the loopback UR emulator."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from hardware.ur_emulator.process import EmulatorProcess, free_loopback_host
from hardware.ur_emulator.robot import PROTECTIVE_UNLOCK_DELAY_S
from hardware.ur_recovery import RecoveryError, connect_dashboard, power_on, read_status, recover

TIME_SCALE = 4.0


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess(time_scale=TIME_SCALE) as emu:
        yield emu.host, emu.admin


@pytest.fixture
def controller(emulator):
    host, admin = emulator
    admin.request("reset")
    return host, admin


class Operator:
    """Answers every question with answer and keeps the questions asked."""

    def __init__(self, answer: bool = True) -> None:
        self.answer = answer
        self.questions: list[str] = []

    def __call__(self, question: str) -> bool:
        self.questions.append(question)
        return self.answer


def _status(host: str):
    dash = connect_dashboard(host)
    try:
        return read_status(dash)
    finally:
        dash.disconnect()


def test_a_protective_stop_is_unlocked_after_the_operator_confirms_and_the_controller_allows(controller):
    host, admin = controller
    admin.request("fault", fault="protective_stop")
    t0 = time.monotonic()
    operator = Operator()
    status = recover(host, operator)
    waited = time.monotonic() - t0
    assert status.ready
    assert len(operator.questions) == 1 and "inspected" in operator.questions[0]
    # the controller refuses an unlock sooner than 5 s (emulator time) after the stop: recovery waited for it
    assert waited >= PROTECTIVE_UNLOCK_DELAY_S / TIME_SCALE - 0.1
    assert admin.request("state")["safety_mode"] == 1


def test_nothing_is_unlocked_when_the_operator_says_no(controller):
    host, admin = controller
    admin.request("fault", fault="protective_stop")
    with pytest.raises(RecoveryError, match="stopped by the operator"):
        recover(host, Operator(answer=False))
    assert _status(host).safety_status == "PROTECTIVE_STOP"


def test_an_emergency_stop_needs_the_button_turned_back_then_powers_on(controller):
    host, admin = controller
    admin.request("fault", fault="emergency_stop")
    operator = Operator()
    with pytest.raises(RecoveryError, match="emergency-stop button"):
        recover(host, operator)
    assert operator.questions == [] and _status(host).robot_mode == "POWER_OFF"
    admin.request("release_estop")
    status = recover(host, operator)
    assert status.ready
    assert [q.split()[0] for q in operator.questions] == ["power", "release"]


def test_a_safety_violation_restarts_safety_then_powers_on(controller):
    host, admin = controller
    admin.request("fault", fault="violation")
    operator = Operator()
    assert recover(host, operator).ready
    assert "restart the safety system" in operator.questions[0] and len(operator.questions) == 3


def test_power_on_from_power_off_and_nothing_to_do_when_running(controller):
    host, _ = controller
    dash = connect_dashboard(host)
    dash.powerOff()
    dash.disconnect()
    assert _status(host).robot_mode == "POWER_OFF"
    operator = Operator()
    assert power_on(host, operator).robot_mode == "RUNNING"
    assert len(operator.questions) == 2
    again = Operator()
    assert power_on(host, again).ready and again.questions == []


def test_power_on_below_polyscope_5_6_goes_on_without_the_remote_query(controller, caplog):
    """Fails on the code before: ur_rtde's isInRemoteControl() answers False there, read as out of remote control."""
    host, admin = controller
    admin.request("set", polyscope_version="URSoftware 5.4.2.76197 (Jun 09 2019)")
    dash = connect_dashboard(host)
    dash.powerOff()
    dash.disconnect()
    status = power_on(host, Operator())
    assert status.robot_mode == "RUNNING" and status.remote is None and status.ready
    assert any("remote control cannot be checked" in r.getMessage() for r in caplog.records)


def test_recovery_out_of_remote_control_says_how_to_get_it(controller):
    host, admin = controller
    admin.request("fault", fault="no_remote")
    with pytest.raises(RecoveryError, match="Remote on the teach pendant"):
        recover(host, Operator())


def test_no_controller_is_a_clear_error():
    with pytest.raises(RecoveryError, match="no dashboard server"):
        connect_dashboard(free_loopback_host(), timeout_s=0.5)  # an address nothing listens on


def _cli(*args: str, answers: str = "") -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clutter_search.cli", "arm", *args], input=answers,
                          capture_output=True, text=True, timeout=120)


def test_arm_recover_command_asks_and_recovers(controller):
    host, admin = controller
    admin.request("fault", fault="protective_stop")
    refused = _cli("recover", f"ur:{host}", answers="n\n")
    assert refused.returncode == 1 and "stopped by the operator" in refused.stderr
    assert _status(host).safety_status == "PROTECTIVE_STOP"
    done = _cli("recover", f"ur:{host}", answers="y\n")
    assert done.returncode == 0, done.stderr
    assert "ready" in done.stdout and _status(host).ready


def test_arm_power_on_command_with_yes(controller):
    host, admin = controller
    admin.request("fault", fault="violation")
    assert _cli("power-on", f"ur:{host}", "--yes").returncode == 1  # safety first: power-on refuses
    result = _cli("recover", f"ur:{host}", "--yes")
    assert result.returncode == 0, result.stderr
    assert _status(host).robot_mode == "RUNNING"
    assert _cli("power-on", "127.0.0.1").returncode == 2  # not a ur: spec
