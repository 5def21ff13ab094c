"""Property-based tests of the four file parsers: a mutated valid file raises only the parser's own error.

Object database (``load_db``: ObjectDBError), calibration (``calibration_from_yaml``, ``transform_from_file``:
CalibrationError), episode log (``read_episode``: EpisodeLogError), arm config (``arm_config_from_json``:
ValueError). Each input starts from a valid file of its kind, mutated as tests/fuzz_mutations.py describes.
Every input must be returned or raise that error with the file's path in the message, finish within
INPUT_TIMEOUT_S (a watchdog ends the process otherwise, with every thread's traceback), and leave the file
and its folder as they were. The inputs are the same on every run (derandomised);
``CLUTTER_SEARCH_FUZZ_INPUTS`` sets how many each parser gets (default 10,000).
"""

from __future__ import annotations

import faulthandler
import hashlib
import io
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import currently_in_test_context, given, note, settings

from clutter_search.calibration import (
    calibration_from_yaml,
    calibration_to_yaml,
    transform_from_file,
    transform_to_yaml,
)
from clutter_search.episode_log import LOG_NAME, Episode, EpisodeLog, EpisodeLogError, read_episode, to_jsonable
from clutter_search.interfaces import CalibrationError, StereoCalibration
from clutter_search.objectdb import ObjectDB, ObjectDBError, load_db
from hardware.ur_config import URArmConfig, arm_config_from_json
from fuzz_mutations import (
    FUZZ_SETTINGS,
    Choices,
    json_mutation,
    jsonl_mutation,
    mutate,
    programs,
    replace_number,
    xml_mutation,
    yaml_mutation,
)

#: Inputs each parser gets. Four per hypothesis example: hypothesis's own cost per example (0.6 ms of CPU here)
#: is as much as a parse, and the 40,000 inputs must fit in a minute.
FUZZ_INPUTS = int(os.environ.get("CLUTTER_SEARCH_FUZZ_INPUTS", "10000"))
INPUTS_PER_EXAMPLE = 4
#: Longest one input may take before the watchdog ends the run: a hang, not a slow machine.
INPUT_TIMEOUT_S = 60.0
DATA = Path(__file__).parent / "data"

#: Validators compare fuzzed 1e308s and NaNs (R @ R.T overflows) before refusing them; numpy's warnings
#: about that arithmetic are not what these tests look at.
pytestmark = pytest.mark.filterwarnings("ignore:.*encountered in:RuntimeWarning")

fuzz = settings(FUZZ_SETTINGS, max_examples=max(1, FUZZ_INPUTS // INPUTS_PER_EXAMPLE))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """mktemp(name) -> a new folder: in memory (/dev/shm) where the machine has it, else under pytest's tmp.

    Every input is a file written, parsed and read back: on a disk folder that file traffic was a sixth of
    the 40,000 inputs' minute (58 s against 49 s in memory, quiet machine).
    """
    shm = Path("/dev/shm")
    if not (shm.is_dir() and os.access(shm, os.W_OK)):
        yield tmp_path_factory.mktemp
        return
    root = Path(tempfile.mkdtemp(prefix="clutter-search-fuzz-", dir=shm))
    try:
        yield lambda name: Path(tempfile.mkdtemp(prefix=f"{name}-", dir=root))
    finally:
        shutil.rmtree(root, ignore_errors=True)


def check_parse(path: Path, blob: bytes, parse: Callable[[Path], object], error: type[Exception]) -> object:
    """Write ``blob`` to ``path``, parse it; only ``error`` naming the path may escape; the folder is unchanged.

    Returns what the parser returned, or the error it raised.
    """
    if currently_in_test_context():
        note(f"input {path.name} ({len(blob)} bytes): {blob[:3000]!r}")
    # A new file, not one truncated in place: ext4 flushes a file truncated and rewritten at its close (4 ms)
    path.unlink(missing_ok=True)
    path.write_bytes(blob)
    digest = hashlib.sha256(blob).hexdigest()
    listing = sorted(os.listdir(path.parent))
    faulthandler.dump_traceback_later(INPUT_TIMEOUT_S, exit=True)
    try:
        result = parse(path)
    except error as exc:
        assert str(path) in str(exc), f"the message does not name the file: {exc}"
        result = exc
    finally:
        faulthandler.cancel_dump_traceback_later()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest, "the parser changed the file"
    assert sorted(os.listdir(path.parent)) == listing, "the parser left files behind"
    return result


# ---------------------------------------------------------------- object database


@pytest.fixture(scope="module")
def db_dir(scratch) -> Path:
    folder = scratch("fuzz-db")
    shutil.copytree(DATA / "objectdb" / "models", folder / "models")
    # the texture-less fixture's views and masks beside them (models/tub/)
    shutil.copytree(DATA / "objectdb_plain" / "models", folder / "models", dirs_exist_ok=True)
    return folder


VALID_DB = (DATA / "objectdb" / "object_db.xml").read_bytes()
#: A texture-less entry: colour, and a silhouette mask per view (checked when images are).
VALID_PLAIN_DB = (DATA / "objectdb_plain" / "object_db.xml").read_bytes()


@fuzz
@pytest.mark.parametrize("valid", [VALID_DB, VALID_PLAIN_DB], ids=["textured", "textureless"])
@given(program=programs)
def test_load_db_raises_only_objectdberror(db_dir, valid, program):
    choose = Choices(program)
    for _ in range(INPUTS_PER_EXAMPLE):
        blob = mutate(choose, valid, xml_mutation)
        check_images = bool(choose.below(2))
        result = check_parse(db_dir / "object_db.xml", blob, lambda p: load_db(p, check_images=check_images),
                             ObjectDBError)
        assert isinstance(result, (ObjectDB, ObjectDBError))


# ---------------------------------------------------------------- calibration


def _calibration() -> StereoCalibration:
    k = np.array([[409.75, 0.0, 255.5], [0.0, 409.75, 191.5], [0.0, 0.0, 1.0]])
    return StereoCalibration(K1=k, D1=np.array([0.01, -0.02, 0.0, 0.0, 0.001]), K2=k.copy(), D2=np.zeros(5),
                             R=np.eye(3), T=np.array([-0.12, 0.0, 0.0]), image_size=(512, 384))


def _cam2shelf() -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (0.30, -0.60, 0.25)
    return m


@pytest.fixture(scope="module")
def calib_files(scratch) -> dict[str, bytes]:
    """The valid bytes of a calibration and of a cam2shelf transform in each format transform_from_file reads."""
    folder = scratch("fuzz-calib-valid")
    calibration_to_yaml(_calibration(), folder / "calib.yml", cam2shelf=_cam2shelf())
    transform_to_yaml(folder / "cam2shelf.yml", "cam2shelf", _cam2shelf(), reprojection_rms_px=0.4)
    np.savetxt(folder / "cam2shelf.txt", _cam2shelf())
    npy = io.BytesIO()
    np.save(npy, _cam2shelf())
    valid = {name: (folder / name).read_bytes() for name in ("calib.yml", "cam2shelf.yml", "cam2shelf.txt")}
    valid["cam2shelf.npy"] = npy.getvalue()
    return valid


@pytest.fixture(scope="module")
def fuzz_dir(scratch) -> Path:
    return scratch("fuzz")


#: The calibration loader's files: the calibration (half the inputs) and a transform in each format it reads.
CALIBRATION_FILES = ("calib.yml", "calib.yml", "calib.yml", "cam2shelf.yml", "cam2shelf.txt", "cam2shelf.npy")


def _read_calibration_file(path: Path) -> StereoCalibration | np.ndarray:
    return calibration_from_yaml(path) if path.name == "calib.yml" else transform_from_file(path)


@fuzz
@given(program=programs)
def test_calibration_loader_raises_only_calibrationerror(calib_files, fuzz_dir, program):
    choose = Choices(program)
    for _ in range(INPUTS_PER_EXAMPLE):
        name = choose.pick(CALIBRATION_FILES)
        blob = mutate(choose, calib_files[name], yaml_mutation if name.endswith(".yml") else replace_number)
        result = check_parse(fuzz_dir / name, blob, _read_calibration_file, CalibrationError)
        if isinstance(result, np.ndarray):
            assert result.shape == (4, 4) and np.all(np.isfinite(result))
        else:
            assert isinstance(result, (StereoCalibration, CalibrationError))


# ---------------------------------------------------------------- episode log


@pytest.fixture(scope="module")
def valid_episode(scratch) -> bytes:
    """An episode.jsonl as the loop writes it: start, three steps (a remove, a push, a failed remove), end."""
    run = scratch("fuzz-episode-valid")
    with EpisodeLog(run) as log:
        log.start(config={"frames": 3, "max_steps": 40, "push_distance_m": 0.02}, seed=7,
                  scene={"name": "fridge-default", "placements": [
                      {"type_name": "tea_box", "instance": 0, "x_m": 0.19, "y_m": 0.3, "yaw_deg": 5.0}]},
                  db_digest="sha256:" + "0" * 64, planner="closest-first", image_size=[1024, 768])
        for step, kind in enumerate(("remove", "push", "remove"), start=1):
            log.step({"step": step, "frames": 3, "action": {"kind": kind, "target": "tea_box#0",
                                                            "point_shelf": np.array([0.19, 0.3, 0.04])},
                      "result": {"success": step != 3, "fault": None if step != 3 else "no_contact"},
                      "perception_timings_s": {"total_s": 2.19}, "hidden_area_m2": 0.0123 * step})
        log.end({"success": True, "status": "done", "found": ["tea_box#0"], "removal_sequence": ["tea_box#0"],
                 "steps": 3, "removals": 1, "pushes": 1, "wall_time_s": 25.6, "fault": None})
    return (run / LOG_NAME).read_bytes()


@fuzz
@given(program=programs)
def test_read_episode_raises_only_episodelogerror(valid_episode, fuzz_dir, program, caplog):
    caplog.set_level(logging.ERROR, logger="clutter_search.episode_log")  # not 10,000 "truncated line" warnings
    choose = Choices(program)
    for _ in range(INPUTS_PER_EXAMPLE):
        result = check_parse(fuzz_dir / LOG_NAME, mutate(choose, valid_episode, jsonl_mutation), read_episode,
                             EpisodeLogError)
        assert isinstance(result, (Episode, EpisodeLogError))


# ---------------------------------------------------------------- arm config


#: Every URArmConfig field, as a rig's arm.json would hold it.
VALID_ARM_CONFIG = json.dumps(to_jsonable(URArmConfig(gripper_output="standard:0", vacuum_digital_in=8,
                                                      drop_q=(-2.1, -2.0, 2.7, -0.65, 0.7, -1.57))),
                              indent=1).encode()


@fuzz
@given(program=programs)
def test_arm_config_from_json_raises_only_valueerror(fuzz_dir, program):
    choose = Choices(program)
    for _ in range(INPUTS_PER_EXAMPLE):
        result = check_parse(fuzz_dir / "arm.json", mutate(choose, VALID_ARM_CONFIG, json_mutation),
                             lambda p: arm_config_from_json(str(p)), ValueError)
        assert isinstance(result, (URArmConfig, ValueError))


def test_the_valid_files_parse(db_dir, calib_files, valid_episode, fuzz_dir):
    """The starting points are valid, so the mutations, not the fixtures, make the errors."""
    assert len(check_parse(db_dir / "object_db.xml", VALID_DB, load_db, ObjectDBError)) == 2
    assert isinstance(check_parse(fuzz_dir / "calib.yml", calib_files["calib.yml"], calibration_from_yaml,
                                  CalibrationError), StereoCalibration)
    for name in ("cam2shelf.yml", "cam2shelf.txt", "cam2shelf.npy"):
        np.testing.assert_allclose(check_parse(fuzz_dir / name, calib_files[name], transform_from_file,
                                               CalibrationError), _cam2shelf())
    assert len(check_parse(fuzz_dir / LOG_NAME, valid_episode, read_episode, EpisodeLogError).steps) == 3
    config = check_parse(fuzz_dir / "arm.json", VALID_ARM_CONFIG, lambda p: arm_config_from_json(str(p)),
                         ValueError)
    assert isinstance(config, URArmConfig) and config.vacuum_digital_in == 8


# ---------------------------------------------------------------- inputs the fuzzing found, kept as plain cases


def _arm_config_with(**fields) -> bytes:
    config = json.loads(VALID_ARM_CONFIG)
    for key, value in fields.items():
        part, _, name = key.rpartition("__")
        (config[part] if part else config)[name] = value
    return json.dumps(config).encode()


def _npy_header(shape: str) -> bytes:
    npy = io.BytesIO()
    np.save(npy, _cam2shelf())
    return npy.getvalue().replace(b"(4, 4)", shape.encode(), 1)


#: name -> (file name, its bytes from the valid files). Each raised something other than the parser's error
#: before the fix, except the two "of_a_billion" sizes, kept to show a huge count is refused before it is
#: allocated.
FOUND = {
    "db_count_of_5000_digits": ("object_db.xml", lambda v: v["db"].replace(b">2</obj_count>", b">" + b"1" * 5000
                                                                           + b"</obj_count>")),
    "db_image_name_too_long": ("object_db.xml", lambda v: v["db"].replace(b"view_000", b"view_" + b"0" * 5000, 1)),
    "calib_no_top_level_map": ("calib.yml", lambda v: b"%YAML 1.2\n--"),
    "calib_rows_of_a_billion": ("calib.yml", lambda v: v["calib.yml"].replace(b"rows: 3", b"rows: 1000000000", 1)),
    "npy_empty": ("cam2shelf.npy", lambda v: b""),
    "npy_header_syntax": ("cam2shelf.npy", lambda v: _npy_header("(4, 4")),
    "npy_shape_of_a_billion": ("cam2shelf.npy", lambda v: _npy_header("(1000000000, 4)")),
    "episode_number_of_5000_digits": (LOG_NAME, lambda v: v["episode"].replace(b'"step":1', b'"step":' + b"1" * 5000)),
    "episode_nested_past_recursion_limit": (LOG_NAME, lambda v: v["episode"].replace(
        b'"step":1', b'"step":' + b"[" * 20_000 + b"]" * 20_000)),
    "arm_home_q_a_string": ("arm.json", lambda v: _arm_config_with(home_q="abc")),
    "arm_shelf2base_an_object": ("arm.json", lambda v: _arm_config_with(shelf2base={})),
    "arm_shelf2base_ragged": ("arm.json", lambda v: _arm_config_with(shelf2base=[[1, 0, 0, 0], [0, 1, 0]])),
    "arm_not_utf8": ("arm.json", lambda v: b"\xff" + VALID_ARM_CONFIG),
    "arm_shelf_of_400_digits": ("arm.json", lambda v: _arm_config_with(shelf__width_m=10**400,
                                                                       shelf__height_m=10**400)),
}

#: The parser and its error for each file name.
PARSERS = {
    "object_db.xml": (load_db, ObjectDBError),
    "calib.yml": (calibration_from_yaml, CalibrationError),
    "cam2shelf.npy": (transform_from_file, CalibrationError),
    LOG_NAME: (read_episode, EpisodeLogError),
    "arm.json": (lambda p: arm_config_from_json(str(p)), ValueError),
}


@pytest.mark.parametrize("case", sorted(FOUND))
def test_inputs_the_fuzzing_found_raise_the_parsers_error(case, db_dir, calib_files, valid_episode, fuzz_dir):
    name, make = FOUND[case]
    blob = make({"db": VALID_DB, "episode": valid_episode, **calib_files})
    parse, error = PARSERS[name]
    folder = db_dir if name == "object_db.xml" else fuzz_dir
    assert isinstance(check_parse(folder / name, blob, parse, error), error)


def test_a_matrix_without_cols_leaves_the_process_intact(calib_files, fuzz_dir):
    """OpenCV's FileNode.mat() on such a matrix wrote past its buffer: the process aborted in malloc a few
    reads later. A child process reads it 200 times and must exit normally."""
    path = fuzz_dir / "no_cols.yml"
    path.write_bytes(calib_files["calib.yml"].replace(b"   cols: 3\n", b"", 1))
    code = ("import sys\nfrom clutter_search.calibration import calibration_from_yaml\n"
            "from clutter_search.interfaces import CalibrationError\n"
            "for _ in range(200):\n"
            "    try:\n        calibration_from_yaml(sys.argv[1])\n"
            "    except CalibrationError as exc:\n        message = str(exc)\n"
            "print(message)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}  # the clutter_search this test imports
    child = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, env=env,
                           timeout=300)
    assert child.returncode == 0, child.stderr[-2000:]
    assert "field 'K1': opencv-matrix cols must be an integer" in child.stdout
