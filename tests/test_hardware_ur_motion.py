"""Interrupting UR moves against the loopback emulator: the watchdog, Ctrl-C, stop(), the bounded touch, push force.

The driver runs in a subprocess of its own (its own session, so a signal
reaches it and its ur_rtde child as Ctrl-C or a kill would) where the test
is about the process dying or being interrupted. Waits are bounded but
generous: the test machine is loaded.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import KNOWN_FREE_M, default_sigint, patient_config, start_slow_move

from clutter_search.interfaces import ArmFault
from hardware.ur_arm import URArm
from hardware.ur_plan import check_push, check_remove

pytestmark = pytest.mark.hardware

#: The driver in a process of its own: connect, print "moving", then a slow 0.25 m moveL down
#: (12.5 s at the emulator's 4x time scale); on Ctrl-C print the halt report.
DRIVER = """
import logging, sys
from hardware.ur_arm import URArm
from hardware.ur_config import URArmConfig
from hardware.ur_plan import Step
logging.basicConfig(level=logging.INFO, stream=sys.stderr)
arm = URArm(sys.argv[1], URArmConfig(stream_timeout_s=3.0, watchdog_min_frequency_hz=2.0))
target = arm.tcp_pose().copy()
target[2] -= 0.25
print("moving", arm._proc.pid, flush=True)
try:
    arm._run(Step("moveL", target, 0.005, 0.5, "slow move"))
except KeyboardInterrupt:
    print("interrupted", arm.halt_report, flush=True)
    raise
"""
SLOW_MOVE_M = 0.25


def _start_driver(host: str) -> tuple[subprocess.Popen, int]:
    """The driver subprocess, once its move has been sent; and its ur_rtde child's pid."""
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, host], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=default_sigint)
    line = proc.stdout.readline()
    if not line.startswith("moving"):
        proc.kill()
        raise AssertionError(f"driver did not start: {line!r} {proc.stderr.read()}")
    return proc, int(line.split()[1])


def _wait_until_still(admin, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        state = admin.request("state")
        if not state["moving"] or time.monotonic() > deadline:
            return state
        time.sleep(0.05)


def _travel_m(admin, state: dict) -> float:
    start = next(c for c in admin.commands() if c["name"] == "moveL")
    return float(start["target"][2] + SLOW_MOVE_M - state["pose"][2])


def _wait_moving(admin) -> None:
    deadline = time.monotonic() + 10.0
    while not admin.request("state")["moving"]:
        assert time.monotonic() < deadline, "the move never started"
        time.sleep(0.02)
    time.sleep(0.3)


def test_killed_driver_is_stopped_by_the_controller_watchdog(controller):
    host, admin = controller
    proc, _ = _start_driver(host)
    try:
        _wait_moving(admin)
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its ur_rtde child: nobody sends a stop
        proc.wait(timeout=10.0)
        state = _wait_until_still(admin, timeout_s=6.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not state["moving"] and state["runtime_state"] != 2
    expired = [c for c in admin.commands() if c["name"] == "watchdogExpired"]
    assert len(expired) == 1 and expired[0]["moving"]
    assert not [c for c in admin.commands() if c["name"] in ("stopL", "stopJ")]
    assert admin.request("commands")["dashboard"] == []
    # Far short of the move's end: the watchdog (0.5 s at 2 Hz), not the target, stopped it.
    assert _travel_m(admin, state) < SLOW_MOVE_M / 2


def test_ctrl_c_halts_the_arm_and_the_child_survives_until_the_halt_is_confirmed(controller):
    host, admin = controller
    proc, child_pid = _start_driver(host)
    try:
        _wait_moving(admin)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal reaches the whole process group
        out, err = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "KeyboardInterrupt" in err and "interrupted by the operator" in err
    assert "'confirmed': True" in out and "'child_alive': True" in out, out
    state = admin.request("state")
    assert not state["moving"] and state["runtime_state"] != 2
    # The child, alive after the signal, sent the stopL; then the driver's dashboard stop.
    stops = [c for c in admin.commands() if c["name"] == "stopL"]
    assert len(stops) == 1 and stops[0]["moving"]
    assert [d["command"] for d in admin.request("commands")["dashboard"]] == ["stop"]
    assert _travel_m(admin, state) < SLOW_MOVE_M / 2
    with pytest.raises(ProcessLookupError):
        os.kill(child_pid, 0)  # ended once the halt was confirmed


def test_stop_from_another_thread_interrupts_an_async_move(controller):
    host, admin = controller
    arm = URArm(host, patient_config())
    try:
        thread, outcome = start_slow_move(arm, SLOW_MOVE_M, 0.005)
        _wait_moving(admin)
        arm.stop()
        thread.join(timeout=10.0)
        assert not thread.is_alive()
    finally:
        arm.close()
    assert outcome["fault"].code == "stopped"
    # The stop() request's stopL ends the move; the halt that follows the fault sends another to the still arm.
    stops = [c for c in admin.commands() if c["name"] == "stopL"]
    assert stops[0]["moving"] and not any(c["moving"] for c in stops[1:])
    state = admin.request("state")
    assert not state["moving"] and _travel_m(admin, state) < SLOW_MOVE_M / 2


@pytest.mark.parametrize("free_to_m", [KNOWN_FREE_M, None], ids=["known-free", "no-map"])
@pytest.mark.parametrize("action", ["remove", "push"])
def test_touch_without_contact_never_travels_past_its_maximum(controller, action, free_to_m):
    host, admin = controller
    config = patient_config()
    admin.request("set", contact_distance_m=None)
    point, direction = (np.array([0.30, 0.20, 0.08]), None) if action == "remove" else (
        np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]))
    with URArm(host, config) as arm:
        with pytest.raises(ArmFault) as info:
            if action == "remove":
                arm.remove(point, "milk", free_to_m=free_to_m)
            else:
                arm.push(point, direction, 0.05, free_to_m=free_to_m)
        assert info.value.code == "no_contact"
    detect = next(i for i, c in enumerate(admin.commands()) if c["name"] == "startContactDetection")
    touch = admin.commands()[detect - 1]
    start = admin.commands()[detect - 3]  # the moveL to the touch's start (then zeroFtSensor, the touch)
    assert (touch["name"], start["name"]) == ("moveL", "moveL")
    # without a map the touch starts at the opening, with one at the pre-touch pose: either way it ends
    # max_touch_travel_m past the pre-touch pose, no further
    known = (check_remove(point, config, free_to_m=KNOWN_FREE_M).reach[1] if action == "remove"
             else check_push(point, direction, 0.05, config, free_to_m=KNOWN_FREE_M).reach[2])
    end = np.asarray(admin.request("state")["pose"][:3])
    along = float((end - known.target[:3]) @ touch_direction(touch, start))
    assert along <= config.envelope.max_touch_travel_m + 1e-4
    travel = np.linalg.norm(end - start["target"][:3])
    assert (travel > config.envelope.max_touch_travel_m + 0.05) == (free_to_m is None)


def touch_direction(touch: dict, start: dict) -> np.ndarray:
    """(3,) unit vector in base along which the recorded touch moved from the moveL target before it."""
    way = np.subtract(touch["target"][:3], start["target"][:3])
    return way / np.linalg.norm(way)


def test_push_force_is_zeroed_before_the_touch_and_checked_along_the_push(controller):
    host, admin = controller
    config = patient_config()
    # A sensor offset of 25 N and 40 N across the push: only 10 N resist along it.
    admin.request("set", ft_bias=[0.0, 0.0, 25.0, 0.0, 0.0, 0.0], push_lateral_n=40.0, push_force_n=10.0)
    with URArm(host, config) as arm:
        result = arm.push(np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]), 0.04, free_to_m=KNOWN_FREE_M)
    assert result.ok, result.fault
    zeroed = [c for c in admin.commands() if c["name"] == "zeroFtSensor"]
    assert len(zeroed) == 1 and zeroed[0]["reading"][2] == pytest.approx(25.0)


def test_jammed_push_stops_and_returns_blocked(controller):
    host, admin = controller
    config = patient_config()
    # The object does not give: the force grows 2 N per mm pushed, past the 30 N limit after 10 mm.
    admin.request("set", push_force_n=10.0, jam_stiffness_n_per_m=2000.0)
    with URArm(host, config) as arm:
        result = arm.push(np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]), 0.08, free_to_m=KNOWN_FREE_M)
        assert not result.ok and result.fault.startswith("blocked: the push met"), result.fault
        # Not a fault: the arm backed out to the approach pose and takes the next command.
        admin.request("set", jam_stiffness_n_per_m=0.0)
        assert arm.push(np.array([0.30, 0.10, 0.05]), np.array([0.0, 1.0, 0.0]), 0.04, free_to_m=KNOWN_FREE_M).ok
    stops = [c for c in admin.commands() if c["name"] == "stopL"]
    assert len(stops) == 1 and stops[0]["moving"]
    moves = [c for c in admin.commands() if c["name"] in ("moveL", "moveJ")]
    # transit (by joints from home), outside, near, touch, stroke (stopped); back near, outside, transit, home:
    # then the second push
    assert [c["name"] for c in moves] == 2 * (["moveJ"] + ["moveL"] * 7 + ["moveJ"])
    stroke = moves[4]
    np.testing.assert_allclose(moves[5]["target"], moves[2]["target"], atol=1e-12)
    # Stopped within a few mm of where the force passed the limit (10 mm into the stroke).
    pushed = 0.08 - np.linalg.norm(np.subtract(stops[0]["pose"][:3], stroke["target"][:3]))
    # 30 N is reached 10 mm in; the stop comes a little after (later on a loaded machine, when the child's
    # force check is starved), but always far short of the 80 mm stroke
    assert 0.004 <= pushed <= 0.025, pushed
    assert admin.request("commands")["dashboard"] == []
