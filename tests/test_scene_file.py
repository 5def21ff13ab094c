"""``--scene-file``: a user's own arrangement, in the format a snapshot and every episode log carry."""

from __future__ import annotations

import json

import pytest

from clutter_search.cli import main
from clutter_search.episode_log import read_episode
from clutter_search.sim.scene_file import SceneFileError, scene_from_file, scene_record
from clutter_search.sim.scenes import fridge_default


def test_a_scene_written_and_read_back_is_the_same_scene(tmp_path):
    spec = fridge_default()
    path = tmp_path / "shelf.json"
    path.write_text(json.dumps(scene_record(spec)))
    assert scene_from_file(path) == spec


def test_a_snapshot_scene_json_is_a_scene_file(tmp_path):
    out = tmp_path / "snap"
    assert main(["sim", "snapshot", "--scene", "thesis-b", "--size", "160x120", "--out", str(out)]) == 0
    again = scene_from_file(out / "scene.json")
    from clutter_search.sim.scenes import thesis_b

    assert again.placements == thesis_b().placements and again.name == "thesis-b"


def test_simulate_runs_a_scene_file_and_its_log_reproduces_it(tmp_path, capsys):
    doc = {"name": "two-boxes", "placements": [{"type_name": "cereal_box", "x_m": 0.2, "y_m": 0.1},
                                               {"type_name": "tea_box", "x_m": 0.2, "y_m": 0.3, "yaw_deg": 5}]}
    path = tmp_path / "two.json"
    path.write_text(json.dumps(doc))
    code = main(["simulate", "--scene-file", str(path), "--teleport", "--resolution", "half", "--frames", "1",
                 "--no-images", "--no-report", "--out", str(tmp_path / "runs")])
    assert code == 0, capsys.readouterr().out
    (run_dir,) = (tmp_path / "runs").iterdir()
    start = read_episode(run_dir).start
    assert start["scene"]["name"] == "two-boxes"
    logged = tmp_path / "logged.json"
    logged.write_text(json.dumps(start["scene"]))  # the start record's scene is a scene file too
    assert scene_from_file(logged) == scene_from_file(path)


@pytest.mark.parametrize("placements, message", [
    ([{"type_name": "beer", "x_m": 0.2, "y_m": 0.1}], "unknown object type 'beer'; valid: butter_box"),
    ([{"type_name": "tea_box", "y_m": 0.1}], r"placements\[0\].x_m: expected a finite number, got None"),
    ([{"type_name": "tea_box", "x_m": 0.9, "y_m": 0.1}], "expected inside the compartment"),
    ([{"type_name": "tea_box", "x_m": 0.2, "y_m": 0.1}, {"type_name": "tea_box", "x_m": 0.4, "y_m": 0.1}],
     r"duplicate instance keys \['tea_box#0'"),
    ([{"type_name": "tea_box", "x_m": 0.2, "y_m": 0.1, "instance": -1}], "whole numbers >= 0"),
    ([], "field 'placements': expected a list"),
])
def test_a_bad_scene_file_names_the_file_and_field(tmp_path, placements, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"placements": placements}))
    with pytest.raises(SceneFileError, match=message) as info:
        scene_from_file(path)
    assert str(path) in str(info.value)


def test_scene_options_that_contradict_each_other_are_refused(tmp_path, capsys):
    assert main(["simulate", "--scene", "thesis-a", "--seed", "3", "--out", str(tmp_path)]) == 2
    assert "--seed makes a random scene; leave out --scene thesis-a" in capsys.readouterr().err
    (tmp_path / "x.json").write_text("{not json")
    assert main(["simulate", "--scene-file", str(tmp_path / "x.json"), "--out", str(tmp_path)]) == 2
    assert "x.json: not JSON" in capsys.readouterr().err
