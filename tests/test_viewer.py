"""--viewer rerun:FILE: a whole episode streamed into a Rerun recording, read back with rerun's own reader."""

from __future__ import annotations

import sys

import pytest

from clutter_search.cli import main
from clutter_search.episode_log import read_episode


def test_an_episode_streams_every_step_into_a_rerun_recording(tmp_path, capsys):
    import rerun as rr

    recording = tmp_path / "episode.rrd"
    code = main(["simulate", "--scene", "thesis-a", "--teleport", "--resolution", "half", "--frames", "1",
                 "--no-images", "--no-report", "--viewer", f"rerun:{recording}", "--out", str(tmp_path / "runs")])
    assert code in (0, 1), capsys.readouterr().err
    (run_dir,) = (tmp_path / "runs").iterdir()
    steps = len(read_episode(run_dir).steps)
    rows = {}
    for line in rr.chunk.RrdReader(str(recording)).store().summary().splitlines():
        entity, fields = line.split(maxsplit=1)
        rows[entity] = rows.get(entity, 0) + int(fields.split("rows=")[1].split()[0])
    # every step, before its action: the drawn left image, the depth, the top view, a log line
    for entity in ("/camera/left", "/camera/depth", "/map/top_view", "/log"):
        assert rows.get(entity) == steps, (entity, rows)
    assert rows.get("/shelf/objects", 0) >= 1


@pytest.mark.parametrize("spec, message", [("rviz", "expected one of rerun, rerun:FILE.rrd"),
                                           ("rerun:out.mp4", "ending in .rrd"),
                                           ("rerun:missing_dir/x.rrd", "no such directory")])
def test_a_bad_viewer_is_refused_before_the_episode(tmp_path, capsys, monkeypatch, spec, message):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--teleport", "--viewer", spec, "--out", str(tmp_path / "runs")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_without_rerun_installed_the_viewer_says_which_install_brings_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now raises ImportError
    code = main(["simulate", "--scene", "thesis-a", "--teleport", "--resolution", "half", "--frames", "1",
                 "--viewer", f"rerun:{tmp_path / 'x.rrd'}", "--out", str(tmp_path / "runs")])
    assert code == 2
    assert "pip install 'clutter-search[viewer]'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # refused before the episode started
