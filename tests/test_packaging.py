"""A wheel built from the checkout works outside it: installed into a fresh venv, run from an empty folder.

The wheel is built from a copy of the sources (``pip wheel --no-deps``, not editable), installed into a new
virtual environment, and run with a fresh home and cache in an empty working directory, so nothing can come
from the checkout, the editable install or an earlier run's caches.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from clutter_search.objectdb import DB_ENV_VAR, load_db, relative_image_path

ROOT = Path(__file__).resolve().parent.parent
#: What a build never reads; left out of the copied sources (shipped_db: a stray in-place build's output).
NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "build", "runs", "*.egg-info", "__pycache__", ".pytest_cache",
                                     ".numba_cache", "shipped_db", "tests", "benchmarks", "docs")
#: Bounds on each child process, seconds: generous, since a long sweep may share the two cores.
BUILD_TIMEOUT_S = 600
RUN_TIMEOUT_S = 600


def _run(argv: list[str | Path], **kwargs) -> subprocess.CompletedProcess[str]:
    result = subprocess.run([str(a) for a in argv], capture_output=True, text=True, **kwargs)
    assert result.returncode == 0, f"{argv} exited {result.returncode}\n{result.stdout}\n{result.stderr}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, Path]:
    """The wheel, and a venv it is installed into: {"wheel", "venv", "site"} (site: the venv's site-packages)."""
    tmp = tmp_path_factory.mktemp("packaging")
    shutil.copytree(ROOT, tmp / "src", ignore=NOT_SOURCES)
    _run([sys.executable, "-m", "pip", "wheel", tmp / "src", "--no-deps", "-q", "-w", tmp / "wheels"],
         timeout=BUILD_TIMEOUT_S)
    (wheel,) = (tmp / "wheels").glob("clutter_search-*.whl")
    # the environment sits in some other project's git repository, as a .venv often does
    project = tmp / "project"
    project.mkdir()
    git = ["git", "-C", project, "-c", "user.name=t", "-c", "user.email=t@example.org"]
    _run([*git, "init", "-q"])
    _run([*git, "commit", "-q", "--allow-empty", "-m", "another project"])
    venv = project / ".venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], timeout=BUILD_TIMEOUT_S)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", "-q", wheel],
         timeout=BUILD_TIMEOUT_S)
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    # The dependencies come from this interpreter's site-packages: a full `pip install` of the wheel takes
    # about two minutes here (numpy, opencv, pybullet, ray, ...). A path line in a .pth file only extends
    # sys.path, so that folder's own .pth files (the editable install's finder for the checkout) never run;
    # test_the_wheel_is_what_gets_imported checks it.
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "zz_test_dependencies.pth").write_text("\n".join(sorted(deps)) + "\n")
    return {"wheel": wheel, "venv": venv, "site": site}


def _user_env(tmp: Path) -> dict[str, str]:
    """A new user's environment: no PYTHONPATH or database override, a fresh home and cache."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", DB_ENV_VAR, "CLUTTER_SEARCH_CACHE", "NUMBA_CACHE_DIR", "MPLCONFIGDIR")}
    env["HOME"] = str(tmp / "home")
    env["XDG_CACHE_HOME"] = str(tmp / "home" / ".cache")
    (tmp / "home").mkdir()
    return env


def test_the_wheel_carries_the_shipped_database(installed):
    shipped = load_db(ROOT / "object_db.xml")
    expected = {"object_db.xml"} | {relative_image_path(shipped.folder, f) for o in shipped for v in o.views
                                    for f in shipped.files(v)}
    prefix = "clutter_search/shipped_db/"
    with zipfile.ZipFile(installed["wheel"]) as wheel:
        carried = {n[len(prefix):] for n in wheel.namelist() if n.startswith(prefix)}
        assert wheel.read(prefix + "object_db.xml") == (ROOT / "object_db.xml").read_bytes()
    assert carried == expected and len(expected) == 1 + 18 * 12 + 4 * 12  # the file, the views, the masks


def test_the_wheel_is_what_gets_imported(installed, tmp_path):
    code = ("import clutter_search, planners, hardware\n"
            "from clutter_search.objectdb import default_db_path\n"
            "from clutter_search.evaluation.episode import code_version\n"
            "print(clutter_search.__file__, planners.__file__, hardware.__file__, default_db_path(), sep='\\n')\n"
            "print(code_version(), clutter_search.__version__)")
    out = _run([installed["venv"] / "bin" / "python", "-c", code], cwd=tmp_path, env=_user_env(tmp_path)).stdout
    *paths, versions = out.splitlines()
    package, planners, hardware, db = map(Path, paths)
    site = installed["site"]
    assert package == site / "clutter_search" / "__init__.py"
    assert planners.is_relative_to(site) and hardware.is_relative_to(site)
    assert db == site / "clutter_search" / "shipped_db" / "object_db.xml"
    # not the surrounding repository's commit: the sweep's rows would name the wrong code
    code_version, version = versions.split()
    assert code_version == version


def test_validate_and_an_episode_run_from_an_empty_folder(installed, tmp_path):
    env = _user_env(tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    cli = installed["venv"] / "bin" / "clutter-search"
    shipped = installed["site"] / "clutter_search" / "shipped_db" / "object_db.xml"
    out = _run([cli, "db", "validate"], cwd=work, env=env, timeout=RUN_TIMEOUT_S).stdout
    assert out.strip() == f"{shipped}: ok (18 objects, 216 model images)"

    # target mode on an object in plain view: the shortest episode that succeeds (exit 0) and still runs
    # the whole perception on the shipped views; sift is OpenCV's, so it does not wait for the native SURF's
    # numba compile (a minute here); `demo`, with the default SURF, has its own test below.
    _run([cli, "simulate", "--scene", "fridge-default", "--teleport", "--frames", "1", "--target", "cereal_box",
          "--feature", "sift", "--out", "runs"], cwd=work, env=env, timeout=RUN_TIMEOUT_S)
    (run,) = (work / "runs").iterdir()
    records = [json.loads(line) for line in (run / "episode.jsonl").read_text().splitlines()]
    start, end = records[0], records[-1]
    assert start["type"] == "start" and start["object_db"] == str(shipped)
    assert end["type"] == "end" and end["success"] and end["status"] == "target found"
    assert "cereal_box#0" in end["found"] and end["false_detections"] == 0
    assert (run / "report.html").is_file() and (run / "images" / "step001_grid.png").is_file()


def test_demo_succeeds_from_an_empty_folder(installed, tmp_path):
    """The issue's goal as a user meets it: the installed wheel's `demo` (native SURF, compiled on this first run;
    the simulated UR5e) in an empty folder, with nothing from the checkout."""
    env = _user_env(tmp_path)
    work = tmp_path / "empty"
    work.mkdir()
    result = _run([installed["venv"] / "bin" / "clutter-search", "demo", "--out", "runs"], cwd=work, env=env,
                  timeout=RUN_TIMEOUT_S)
    assert "SUCCESS (done)" in result.stdout, result.stdout
    (run,) = (work / "runs").iterdir()
    assert (run / "report.html").is_file() and (run / "episode.png").is_file()
