"""``clutter-search sim snapshot`` writes the documented formats."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from clutter_search.calibration import calibration_from_yaml
from clutter_search.cli import main


def test_snapshot_writes_images_depth_seg_calib_and_scene(tmp_path, capsys):
    out = tmp_path / "snap"
    assert main(["sim", "snapshot", "--scene", "fridge-default", "--size", "320x240", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fridge-default" in printed and "hidden" in printed
    left = cv2.imread(str(out / "left.png"), cv2.IMREAD_UNCHANGED)
    right = cv2.imread(str(out / "right.png"), cv2.IMREAD_UNCHANGED)
    assert left.shape == right.shape == (240, 320, 3) and left.dtype == np.uint8
    depth = np.load(out / "depth.npy")
    assert depth.dtype == np.float32 and depth.shape == (240, 320)
    assert 0.5 < float(np.median(depth)) < 3.0
    seg = cv2.imread(str(out / "seg.png"), cv2.IMREAD_UNCHANGED)
    assert seg.shape == (240, 320) and seg.dtype == np.uint16
    calib = calibration_from_yaml(out / "calib.yml")
    assert calib.image_size == (320, 240) and calib.K1[0, 0] == 819.5 * 320 / 1024
    doc = json.loads((out / "scene.json").read_text())
    assert np.array(doc["cam2shelf"]).shape == (4, 4)
    # calib.yml carries cam2shelf, so `detect` on the snapshot gives shelf-frame positions without --cam2shelf
    fs = cv2.FileStorage(str(out / "calib.yml"), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("cam2shelf").mat(), doc["cam2shelf"], atol=1e-9)
    fs.release()
    objects = doc["objects"]
    assert len(objects) == 6 and sum(o["visible_fraction"] == 0 for o in objects) == 2
    for o in objects:
        assert set(o) >= {"key", "name", "instance", "pose_shelf", "bbox_px", "visible_fraction", "seg_label"}
        assert o["key"] == f"{o['name']}#{o['instance']}"
        n_px = int((seg == o["seg_label"]).sum())
        assert (n_px == 0) == (o["bbox_px"] is None)


def test_snapshot_random_scene_and_bad_scene(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["sim", "snapshot", "--scene", "random", "--seed", "4", "--objects", "5", "--no-noise",
                 "--size", "256x192", "--out", str(out)]) == 0
    doc = json.loads((out / "scene.json").read_text())
    assert doc["seed"] == 4 and len(doc["objects"]) == 5
    noisy = tmp_path / "noisy"  # noise is on by default, as in simulate: the same scene differs pixel by pixel
    assert main(["sim", "snapshot", "--scene", "random", "--seed", "4", "--objects", "5", "--size", "256x192",
                 "--out", str(noisy)]) == 0
    clean, rough = (cv2.imread(str(d / "left.png")).astype(int) for d in (out, noisy))
    assert 0.5 < np.abs(clean - rough).mean() < 5.0
    assert main(["sim", "snapshot", "--scene", "nope", "--out", str(tmp_path / "x")]) == 2


@pytest.mark.parametrize("command", [["simulate", "--teleport"], ["demo"], ["sim", "snapshot"]])
def test_an_out_that_is_a_file_is_refused_with_a_message(tmp_path, capsys, caplog, command):
    target = tmp_path / "a_file"
    target.write_text("keep me")
    assert main([*command, "--out", str(target)]) == 2
    said = capsys.readouterr().err + caplog.text
    assert str(target) in said and "file" in said
    assert target.read_text() == "keep me"


def test_snapshot_refuses_a_folder_that_is_not_empty(tmp_path, caplog):
    (tmp_path / "old.txt").write_text("keep me")
    assert main(["sim", "snapshot", "--out", str(tmp_path)]) == 2
    assert "is not empty" in caplog.text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]


def test_snapshot_of_a_hard_scene_holds_unknown_and_textureless_objects(tmp_path, capsys):
    from clutter_search.sim import DISTRACTOR_TYPES, TEXTURELESS_TYPES
    from clutter_search.evaluation.plan import object_count

    out = tmp_path / "hard"
    assert main(["sim", "snapshot", "--seed", "5", "--difficulty", "hard", "--no-noise", "--size", "256x192",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "scene.json").read_text())
    n = object_count(5, 8, 14)  # as `evaluate --difficulty hard` draws scene 5's count
    assert doc["scene"] == f"random-5-{n}-u2-t2" and len(doc["objects"]) == n
    names = [o["name"] for o in doc["objects"]]
    assert sum(n in DISTRACTOR_TYPES for n in names) == 2 and sum(n in TEXTURELESS_TYPES for n in names) == 2
    # the options given override the preset's
    out = tmp_path / "mixed"
    assert main(["sim", "snapshot", "--seed", "5", "--objects", "6", "--unknown", "1", "--textureless", "3",
                 "--no-noise", "--size", "256x192", "--out", str(out)]) == 0
    names = [o["name"] for o in json.loads((out / "scene.json").read_text())["objects"]]
    assert len(names) == 6 and sum(n in DISTRACTOR_TYPES for n in names) == 1
    assert sum(n in TEXTURELESS_TYPES for n in names) == 3


@pytest.mark.parametrize("argv, message", [
    (["--seed", "1", "--unknown", "9"], "unknown=9: the object set has 6 .*cereal_honey"),
    (["--seed", "1", "--textureless", "5"], "textureless=5: the object set has 4 .*egg_carton"),
    (["--seed", "1", "--objects", "3", "--difficulty", "hard"], "do not fit among 3"),
    (["--difficulty", "hard"], "make a random scene: give --seed N"),
    (["--scene", "thesis-a", "--unknown", "1"], "make a random scene: give --seed N"),
])
def test_snapshot_refuses_what_the_set_cannot_give(tmp_path, caplog, argv, message):
    assert main(["sim", "snapshot", *argv, "--out", str(tmp_path / "x")]) == 2
    assert re.search(message, caplog.text), caplog.text


def test_simulate_options_reach_the_scene():
    """simulate parses the same options into the scene it runs (parsed here, not run)."""
    import argparse

    from clutter_search.cli import search
    from clutter_search.cli.arguments import scene_from_args

    parser = argparse.ArgumentParser()
    search.register(parser.add_subparsers())
    args = parser.parse_args(["simulate", "--seed", "8", "--objects", "9", "--unknown", "2", "--textureless", "1"])
    assert scene_from_args(args).name == "random-8-9-u2-t1"
    args = parser.parse_args(["simulate", "--seed", "8"])
    assert scene_from_args(args).name == "random-8-6"  # the default scene of before
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "--seed", "8", "--difficulty", "extreme"])
