"""Fixtures shared by the tests against the loopback UR controller emulator."""

from __future__ import annotations

import pytest

from hardware.ur_emulator.process import EmulatorProcess
from hardware.ur_config import DEFAULT_HOME_Q, URArmConfig

#: Stream watchdog for the tests that are not about it: an emulator process starved of CPU on a loaded
#: test machine must not turn the fault under test into ``stream_stopped`` (the default is 0.5 s).
PATIENT_STREAM_S = 3.0


def patient_config(**fields) -> URArmConfig:
    """URArmConfig for a loaded test machine: a patient stream check and a 2 Hz controller watchdog."""
    return URArmConfig(stream_timeout_s=PATIENT_STREAM_S, watchdog_min_frequency_hz=2.0, **fields)


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess(time_scale=4.0) as emu:
        yield emu.host, emu.admin


@pytest.fixture
def controller(emulator):
    host, admin = emulator
    admin.request("reset")
    # The arm starts at the config's home with the rod already the installation's TCP: at that home the bare
    # flange stands 9 cm from the base's axis, outside the workspace box the TCP is checked against.
    admin.request("set", contact_distance_m=0.03, push_force_n=10.0, tcp_offset=list(URArmConfig().tcp_pose_flange),
                  q=list(DEFAULT_HOME_Q))
    return host, admin
