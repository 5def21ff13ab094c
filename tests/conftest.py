"""Fixtures shared by the tests against the loopback UR controller emulator."""

from __future__ import annotations

import pytest

from clutter_search.kinematics import UR5E_HOME_Q
from hardware.ur_emulator.process import EmulatorProcess
from hardware.ur_config import DEFAULT_SHELF2BASE, URArmConfig

#: Stream watchdog for the tests that are not about it: an emulator process starved of CPU on a loaded
#: test machine must not turn the fault under test into ``stream_stopped`` (the default is 0.5 s).
PATIENT_STREAM_S = 3.0


def patient_config(**fields) -> URArmConfig:
    """URArmConfig for a loaded test machine: a patient stream check and a 2 Hz controller watchdog."""
    return URArmConfig(stream_timeout_s=PATIENT_STREAM_S, watchdog_min_frequency_hz=2.0, **fields)


#: The placeholder shelf 10 cm farther from the base, for pushes: with the 20 cm rod the push plan's transit
#: pose in front of the default shelf puts the flange 8 cm from the base's z axis (the shoulder singularity),
#: where the emulator's IK wanders and its moveJ home sweeps the tip out of the workspace.
PUSH_SHELF2BASE = DEFAULT_SHELF2BASE + [[0, 0, 0, -0.10], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]


@pytest.fixture(scope="module")
def emulator():
    with EmulatorProcess(time_scale=4.0) as emu:
        yield emu.host, emu.admin


@pytest.fixture
def controller(emulator):
    host, admin = emulator
    admin.request("reset")
    admin.request("set", contact_distance_m=0.03, push_force_n=10.0, q=list(UR5E_HOME_Q))
    return host, admin
