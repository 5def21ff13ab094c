"""Getting a UR controller back to a state an episode can start from: power on, brake release, stop recovery.

Operator commands, not the loop's: every step that changes what the robot
can do asks ``confirm`` first (a protective stop is unlocked only after the
operator says its cause was inspected), and nothing here moves the arm. The
calls go over the dashboard server (port 29999) with ur_rtde's
``DashboardClient``; the control script is uploaded again by the next
``URArm`` connection.

Robot modes and safety statuses as the dashboard names them (``Robotmode:
RUNNING``, ``Safetystatus: PROTECTIVE_STOP``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from hardware.ur_safety import polyscope_version, remote_query_supported

logger = logging.getLogger(__name__)

#: Asked before a step that changes the robot's state; True to go on.
Confirm = Callable[[str], bool]


class RecoveryError(RuntimeError):
    """The controller cannot be brought back from here; the message says what the operator must do."""


@dataclass(frozen=True)
class ControllerStatus:
    """What the dashboard reports: robot mode and safety status names, remote control, program state."""

    robot_mode: str
    safety_status: str
    #: None: PolyScope before 5.6 cannot say (``is in remote control`` is from 5.6)
    remote: bool | None
    program_state: str

    @property
    def ready(self) -> bool:
        """Powered, brakes released, safety normal and in remote control (or unknown): an episode may start."""
        return self.robot_mode == "RUNNING" and self.safety_status == "NORMAL" and self.remote is not False


def _name(reply: str) -> str:
    """``"Robotmode: RUNNING"`` -> ``"RUNNING"``."""
    return reply.split(":")[-1].strip().upper()


def read_status(dash) -> ControllerStatus:
    """The status of the controller behind a connected DashboardClient."""
    remote = None
    if remote_query_supported(polyscope_version(dash.polyscopeVersion())):
        remote = bool(dash.isInRemoteControl())
    else:
        logger.warning("PolyScope before 5.6: remote control cannot be checked; make sure the pendant is in Remote")
    return ControllerStatus(robot_mode=_name(dash.robotmode()), safety_status=_name(dash.safetystatus()),
                            remote=remote, program_state=dash.programState().strip())


def connect_dashboard(host: str, timeout_s: float = 2.0):
    """A connected ur_rtde DashboardClient for host; RecoveryError if the controller does not answer."""
    import dashboard_client

    dash = dashboard_client.DashboardClient(host)
    try:
        dash.connect(int(timeout_s * 1000))
    except RuntimeError as exc:
        raise RecoveryError(f"no dashboard server at {host}:29999 ({exc}); is the controller on and on the "
                            "network?") from None
    return dash


def _wait(dash, done: Callable[[ControllerStatus], bool], what: str, timeout_s: float, poll_s: float,
          retry: Callable[[], None] | None = None) -> ControllerStatus:
    """Poll the status until done(status), calling retry before each poll; RecoveryError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        if retry is not None:
            retry()
        status = read_status(dash)
        if done(status):
            return status
        if time.monotonic() > deadline:
            raise RecoveryError(f"{what}: still {status.robot_mode} / {status.safety_status} after {timeout_s:.0f} s")
        time.sleep(poll_s)


def _ask(confirm: Confirm, question: str) -> None:
    if not confirm(question):
        raise RecoveryError(f"stopped by the operator at: {question}")


def power_on(host: str, confirm: Confirm, *, timeout_s: float = 60.0, poll_s: float = 0.25) -> ControllerStatus:
    """Power the arm on and release its brakes (the arm may jerk slightly as they release).

    Requires remote control and a normal safety status; returns the final
    status (RUNNING). Does nothing if the arm already runs.
    """
    dash = connect_dashboard(host)
    try:
        status = read_status(dash)
        if status.robot_mode == "RUNNING":
            return status
        if status.remote is False:
            raise RecoveryError("the controller is not in remote control: switch it to Remote on the teach pendant")
        if status.safety_status != "NORMAL":
            raise RecoveryError(f"safety status is {status.safety_status}: run `clutter-search arm recover` first")
        if status.robot_mode == "POWER_OFF":
            _ask(confirm, f"power on the arm at {host}?")
            dash.powerOn()
            status = _wait(dash, lambda s: s.robot_mode in ("IDLE", "RUNNING"), "power on", timeout_s, poll_s)
        if status.robot_mode == "IDLE":
            _ask(confirm, "release the brakes? (the joints may move a few degrees; keep clear of the arm)")
            dash.brakeRelease()
            status = _wait(dash, lambda s: s.robot_mode == "RUNNING", "brake release", timeout_s, poll_s)
        logger.info("arm at %s: %s", host, status)
        return status
    finally:
        dash.disconnect()


def recover(host: str, confirm: Confirm, *, timeout_s: float = 30.0, poll_s: float = 0.25) -> ControllerStatus:
    """Bring the controller back after a stop: close the safety pop-up, unlock a protective stop, restart
    safety after a violation, then power on and release the brakes as ``power_on`` does.

    An emergency stop cannot be undone from software: RecoveryError until the
    operator turns the button back. A protective stop can be unlocked 5 s
    after it happened; the unlock is retried until then. Returns the final
    status (ready for an episode).
    """
    dash = connect_dashboard(host)
    try:
        status = read_status(dash)
        logger.info("arm at %s before recovery: %s", host, status)
        if status.remote is False:
            raise RecoveryError("the controller is not in remote control: switch it to Remote on the teach pendant")
        safety = status.safety_status
        if "EMERGENCY" in safety:
            raise RecoveryError(f"{safety}: find why it was pressed, turn the emergency-stop button back, "
                                "then run `clutter-search arm recover` again")
        if safety == "PROTECTIVE_STOP":
            _ask(confirm, "the arm is in a protective stop: has its cause been inspected and removed? "
                          "(unlocking lets the arm move again)")
            dash.closeSafetyPopup()

            def unlock() -> None:
                try:
                    dash.unlockProtectiveStop()
                except RuntimeError as exc:  # refused within 5 s of the stop: try again
                    logger.debug("unlock refused: %s", exc)

            _wait(dash, lambda s: s.safety_status == "NORMAL", "unlock protective stop", timeout_s, poll_s, unlock)
        elif safety in ("VIOLATION", "FAULT"):
            _ask(confirm, f"safety {safety}: restart the safety system? (the arm powers off)")
            dash.closeSafetyPopup()
            dash.restartSafety()
            _wait(dash, lambda s: s.safety_status == "NORMAL", "restart safety", timeout_s, poll_s)
        elif safety != "NORMAL":
            raise RecoveryError(f"safety status {safety}: clear it on the teach pendant (a safeguard stop needs its "
                                "safeguard input reset)")
    finally:
        dash.disconnect()
    return power_on(host, confirm, timeout_s=timeout_s, poll_s=poll_s)
