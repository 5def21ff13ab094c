"""Fixtures shared by several test files: the loopback UR controller emulator, scenes, the fixture database."""

from __future__ import annotations

import shutil
import signal
import threading
from pathlib import Path

import pytest

from hardware.ur_emulator.process import EmulatorProcess
from clutter_search.interfaces import ArmFault
from hardware.ur_config import DEFAULT_HOME_Q, URArmConfig
from hardware.ur_plan import Step

#: Stream watchdog for the tests that are not about it: an emulator process starved of CPU on a loaded
#: test machine must not turn the fault under test into ``stream_stopped`` (the default is 0.5 s).
PATIENT_STREAM_S = 3.0
#: ``free_to_m`` of the tests about the touch itself: the map knows the whole way in free, so the moveL at move
#: speed goes to the pre-touch pose and the touch starts there (their faces are placed relative to it)
KNOWN_FREE_M = 1.0


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    """A private copy of the fixture database tests/data/objectdb (2 objects, 5 tiny PNG views)."""
    shutil.copytree(Path(__file__).parent / "data" / "objectdb", tmp_path / "db")
    return tmp_path / "db" / "object_db.xml"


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


def start_slow_move(arm, down_m: float, speed_mps: float) -> tuple[threading.Thread, dict]:
    """A moveL down_m metres straight down at speed_mps, run by arm on a thread of its own.

    Returns the thread and a dict that gets ``result`` ("finished") or ``fault`` (the ArmFault).
    """
    target = arm.tcp_pose().copy()
    target[2] -= down_m
    outcome: dict = {}

    def move() -> None:
        try:
            arm._run(Step("moveL", target, speed_mps, 0.5, "slow move"))
            outcome["result"] = "finished"
        except ArmFault as exc:
            outcome["fault"] = exc

    thread = threading.Thread(target=move)
    thread.start()
    return thread, outcome


def default_sigint() -> None:
    """``preexec_fn`` for a subprocess a test sends Ctrl-C to: SIGINT back to its default action.

    A job started in the background of a non-interactive shell (CI may run the suite so) inherits SIGINT
    ignored, and Python then never raises KeyboardInterrupt; a process in a terminal's foreground has it.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def hidden_behind_unknown_pack():
    """(shipped database, scene): `cereal_honey` (no database knows it) in front of a tea box it hides
    wholly: nothing known is in view once the juice carton beside it is gone (tests/test_search_e2e.py)."""
    from clutter_search.objectdb import default_db_path, load_db
    from clutter_search.sim.scenes import ObjectPlacement, SceneSpec

    scene = SceneSpec("hidden-behind-unknown", (
        ObjectPlacement("cereal_honey", 0, 0.30, 0.12),
        ObjectPlacement("tea_box", 0, 0.30, 0.30),
        ObjectPlacement("juice_carton", 0, 0.12, 0.15),
    ))
    return load_db(default_db_path()), scene


def unknown_can_in_front():
    """(database without the coffee can, scene): an unknown coffee can in front of a cereal box that hides a
    tea box (the loop pushes the can twice, then clears it; tests/test_search_e2e.py, tests/test_resume.py)."""
    from clutter_search.objectdb import ObjectDB, default_db_path, load_db
    from clutter_search.sim.scenes import ObjectPlacement, SceneSpec

    full = load_db(default_db_path())
    db = ObjectDB(full.path, tuple(e for e in full if e.name != "coffee_can"))
    scene = SceneSpec("unknown-in-front", (
        ObjectPlacement("cereal_box", 0, 0.30, 0.25),
        ObjectPlacement("coffee_can", 0, 0.30, 0.10),
        ObjectPlacement("tea_box", 0, 0.30, 0.35),
    ))
    return db, scene
