"""``clutter-search sim snapshot`` writes the documented formats."""

from __future__ import annotations

import json

import cv2
import numpy as np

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
    assert main(["sim", "snapshot", "--scene", "random", "--seed", "4", "--objects", "5", "--noise",
                 "--size", "256x192", "--out", str(out)]) == 0
    doc = json.loads((out / "scene.json").read_text())
    assert doc["seed"] == 4 and len(doc["objects"]) == 5
    assert main(["sim", "snapshot", "--scene", "nope", "--out", str(tmp_path / "x")]) == 2
