"""Localisation, the obstacle check and the detect CLI: hand-made depth images and a simulator snapshot."""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.calibration import calibration_from_yaml, calibration_to_yaml
from clutter_search.cli import main as cli_main
from clutter_search.interfaces import DepthImage, Detection, StereoFrame
from clutter_search.localization import LocalizationConfig, localise, localise_all, point_from_pixel
from clutter_search.model_features import ModelFeatureCache
from clutter_search.perception_cycle import PerceptionCycle
from clutter_search.objectdb import ObjectDB, load_db, save_db
from clutter_search.recognition import RecognitionConfig, Recognizer
from clutter_search.stereo import StereoRectifier

H, W = 240, 320
K = np.array([[300.0, 0, 160.0], [0, 300.0, 120.0], [0, 0, 1]])


def depth_image(z: np.ndarray) -> DepthImage:
    z = z.astype(np.float32)
    return DepthImage(z_m=z, valid=np.isfinite(z), K=K)


def detection(u0=120, v0=80, u1=200, v1=180, centroid=(160.0, 130.0), name="tea", instance=0) -> Detection:
    quad = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)
    return Detection(name, instance, 30.0, 25, quad, centroid)


CAM2SHELF = np.array([[1.0, 0, 0, 0.3], [0, 0, 1, -0.5], [0, -1, 0, 0.2], [0, 0, 0, 1]])


def test_position_from_centroid_depth_in_cam_and_shelf_frames():
    z = np.full((H, W), 1.5)
    z[80:180, 120:200] = 0.9
    loc = localise(detection(), depth_image(z), CAM2SHELF)
    assert loc is not None
    expected = point_from_pixel(K, 160.0, 130.0, 0.9)
    np.testing.assert_allclose(loc.point_cam, expected, atol=1e-6)
    np.testing.assert_allclose(loc.point_shelf, [0.3 + expected[0], -0.5 + 0.9, 0.2 - expected[1]], atol=1e-6)
    assert not loc.blocked and loc.blocked_gap_m == 0.0
    assert loc.key == "tea#0"


def test_centroid_depth_is_robust_to_outliers_and_holes():
    rng = np.random.default_rng(0)
    z = np.full((H, W), 0.8) + rng.normal(0, 0.003, (H, W))
    spikes = rng.random((H, W)) < 0.15
    z[spikes] = 0.3
    z[125:136, 155:166] = np.nan  # a hole right at the centroid: the window widens
    loc = localise(detection(), depth_image(z), np.eye(4))
    assert loc.point_cam[2] == pytest.approx(0.8, abs=0.01)


def test_no_depth_near_the_centroid_gives_none():
    z = np.full((H, W), np.nan)
    assert localise(detection(), depth_image(z), np.eye(4)) is None
    assert localise_all([detection()], depth_image(z), np.eye(4)) == []


def test_something_in_front_blocks_and_reports_the_gap():
    z = np.full((H, W), 1.0)
    z[140:180, 120:200] = 0.85  # a box in front of the lower part of the object
    loc = localise(detection(centroid=(160.0, 110.0)), depth_image(z), np.eye(4))
    assert loc.blocked
    assert loc.blocked_gap_m == pytest.approx(0.15, abs=0.01)


def test_small_depth_relief_and_noise_do_not_block():
    rng = np.random.default_rng(1)
    z = np.full((H, W), 1.0) + rng.normal(0, 0.005, (H, W))
    z[80:180, 120:200] -= np.linspace(0, 0.03, 80)[None, :]  # a rotated face: 3 cm relief
    z[100:103, 130:133] = 0.5  # a few stereo outliers
    loc = localise(detection(), depth_image(z), np.eye(4))
    assert not loc.blocked


def test_margin_is_configurable():
    z = np.full((H, W), 1.0)
    z[150:180, 120:200] = 0.97
    det = detection(centroid=(160.0, 110.0))
    assert not localise(det, depth_image(z), np.eye(4)).blocked
    assert localise(det, depth_image(z), np.eye(4), LocalizationConfig(obstacle_margin_m=0.02)).blocked


# --------------------------------------------------------------------------
# The whole cycle on the simulator snapshot in tests/data/perception
# --------------------------------------------------------------------------

FIXTURE = Path(__file__).parent / "data" / "perception"


@pytest.fixture(scope="module")
def sim_result(tmp_path_factory):
    truth = json.loads((FIXTURE / "truth.json").read_text())
    rect = StereoRectifier(calibration_from_yaml(FIXTURE / "calib.yml"))
    rec = Recognizer.from_db(load_db(FIXTURE / "object_db.xml"), RecognitionConfig(feature="sift"),
                             cache=ModelFeatureCache(tmp_path_factory.mktemp("c")))
    frame = StereoFrame(cv2.imread(str(FIXTURE / "left.png")), cv2.imread(str(FIXTURE / "right.png")), 0.0)
    with PerceptionCycle(rect, rec, np.array(truth["cam2shelf"])) as perceive:
        result = perceive(frame)
    return result, {t["key"]: t for t in truth["instances"]}


def test_sim_positions_match_ground_truth(sim_result):
    result, truth = sim_result
    assert sorted(loc.key for loc in result.locations) == ["juice_carton#0", "milk_carton#0", "milk_carton#1"]
    for loc in result.locations:
        t = truth[loc.key]
        # The front surface: the truth's median depth over the visible pixels, within 2 cm.
        assert loc.point_cam[2] == pytest.approx(t["median_z_m"], abs=0.02)
        centre_shelf = np.array(t["pose_shelf"])[:3, 3]
        assert np.linalg.norm(loc.point_shelf[:2] - centre_shelf[:2]) < 0.06
        assert 0.0 < loc.point_shelf[2] < 0.3  # on the compartment floor, below its ceiling


def test_sim_obstacle_check_flags_the_carton_behind_the_yogurt(sim_result):
    result, truth = sim_result
    blocked = {loc.key: loc for loc in result.locations}
    assert blocked["juice_carton#0"].blocked
    gap = truth["juice_carton#0"]["median_z_m"] - truth["yogurt_cup#0"]["median_z_m"]
    assert blocked["juice_carton#0"].blocked_gap_m == pytest.approx(gap, abs=0.04)
    assert not blocked["milk_carton#0"].blocked and not blocked["milk_carton#1"].blocked
    assert set(result.timings_s) >= {"rectify_s", "disparity_s", "recognise_s", "localise_s", "total_s"}


def run_detect(monkeypatch, tmp_path, **overrides) -> tuple[int, str, str]:
    """Run ``clutter-search detect`` on the fixture; returns (exit code, stdout, stderr)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    files = {"left": FIXTURE / "left.png", "right": FIXTURE / "right.png", "calib": FIXTURE / "calib.yml",
             "db": FIXTURE / "object_db.xml", "cam2shelf": FIXTURE / "cam2shelf.txt", **overrides}
    args = ["detect", "--feature", "sift"]
    for key, value in files.items():
        args += [f"--{key}", str(value)]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main(args + ["--json"])
    return code, out.getvalue(), err.getvalue()


def test_detect_cli_prints_json_and_draws(monkeypatch, tmp_path):
    show = tmp_path / "show.png"
    code, out, _ = run_detect(monkeypatch, tmp_path, show=show)
    assert code == 0
    rows = json.loads(out)["detections"]
    assert sorted(r["key"] for r in rows) == ["juice_carton#0", "milk_carton#0", "milk_carton#1"]
    juice = next(r for r in rows if r["key"] == "juice_carton#0")
    assert juice["blocked"] is True and len(juice["position_shelf_m"]) == 3
    assert cv2.imread(str(show)).shape == (384, 512, 3)


def test_detect_cli_calibration_size_mismatch(monkeypatch, tmp_path):
    calib = replace(calibration_from_yaml(FIXTURE / "calib.yml"), image_size=(1024, 768))
    bad = calibration_to_yaml(calib, tmp_path / "big.yml")
    code, _, err = run_detect(monkeypatch, tmp_path, calib=bad)
    assert code == 2
    assert "left.png" in err and "512x384" in err and "big.yml is for 1024x768" in err


def test_detect_cli_unrectifiable_calibration(monkeypatch, tmp_path):
    calib = calibration_from_yaml(FIXTURE / "calib.yml")
    bad = calibration_to_yaml(replace(calib, T=np.array([0.0, -0.12, 0.0])), tmp_path / "vertical.yml")
    code, _, err = run_detect(monkeypatch, tmp_path, calib=bad)
    assert code == 2 and "vertical.yml" in err and "vertically" in err


def test_detect_cli_empty_database(monkeypatch, tmp_path):
    empty = save_db(ObjectDB(tmp_path / "empty.xml", ()), tmp_path / "empty.xml")
    code, _, err = run_detect(monkeypatch, tmp_path, db=empty)
    assert code == 2 and "empty.xml" in err and "no objects" in err


def test_detect_cli_left_right_size_differ(monkeypatch, tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.imread(str(FIXTURE / "right.png"))[:300, :400])
    code, _, err = run_detect(monkeypatch, tmp_path, right=small)
    assert code == 2 and "512x384" in err and "small.png is 400x300" in err


def test_detection_with_implausible_metric_size_is_dropped():
    z = np.full((H, W), 1.0)
    det = detection()  # quad 100 px tall at 1 m with f = 300 px: 0.33 m
    assert len(localise_all([det], depth_image(z), np.eye(4), object_sizes_m={"tea": (0.1, 0.1, 0.3)})) == 1
    assert localise_all([det], depth_image(z), np.eye(4), object_sizes_m={"tea": (0.1, 0.1, 0.1)}) == []
    assert len(localise_all([det], depth_image(z), np.eye(4))) == 1


def test_quad_whose_size_disagrees_with_its_depth_is_dropped():
    z = np.full((H, W), 1.0)
    # quad 80 x 100 px; with f = 300 px a model view 0.28 x 0.35 m wide puts the centre at 1.05 m
    weak = replace(detection(), inliers=6)
    sizes = {"tea": (0.1, 0.1, 0.3)}
    cfg = LocalizationConfig(scale_depth_tolerance=0.05, scale_check_max_inliers=10)

    def kept(extent, det=weak) -> int:
        return len(localise_all([det], depth_image(z), np.eye(4), cfg, sizes, view_extents_m=[extent]))

    # Surface at 1 m: within the footprint's radius (7 cm) of the centre at 1.05 m, give or take 5 %.
    assert kept((0.28, 0.35)) == 1
    # From a model view spanning 12 % less the centre would be at 0.924 m, nearer than the surface ...
    assert kept((0.2464, 0.308)) == 0
    # ... and from one spanning 20 % more at 1.26 m, the surface in front of the object.
    assert kept((0.336, 0.42)) == 0
    assert kept(None) == 1
    # With many inliers the matches are evidence enough.
    assert kept((0.336, 0.42), replace(weak, inliers=10)) == 1


# --------------------------------------------------------------------------
# Objects the database does not know, in a rendered frame
# --------------------------------------------------------------------------

SHIPPED_DB = Path(__file__).resolve().parent.parent / "object_db.xml"


def test_unknown_box_in_front_of_a_cereal_box_is_not_taken_for_the_cheese_pack(tmp_path):
    """random-1010-4 with the types of benchmarks/recognition.py --unknown 4 left out of the database: the
    butter box's label panel corners and colour bands (a layout every box shares) match the cheese pack's and
    place a cheese pack whose quad's size puts it 8 % nearer than its surface."""
    from clutter_search.sim import SimWorld, random_scene

    unknown = ("butter_box", "coffee_can", "juice_carton", "soda_can")
    db = load_db(SHIPPED_DB)
    rec = Recognizer.from_db(ObjectDB(db.path, tuple(o for o in db.objects if o.name not in unknown)),
                             cache=ModelFeatureCache(tmp_path))
    with SimWorld(random_scene(1010, 4), noise=True) as world:
        frame = world.camera.capture()
        seg = world.segmentation()
        known = {k for k in world.instance_keys() if k.split("#")[0] not in unknown}
        rect = StereoRectifier(world.camera.calibration, source="sim")
        with PerceptionCycle(rect, rec, world.cam2shelf) as perceive:
            result = perceive(frame)
        raw = rec.detect(rect.rectify(frame).left)

        def on(det) -> str | None:
            u, v = (int(round(c)) for c in det.centroid_px)
            return world.key_of_body(int(seg[v, u]))

    # The recogniser alone takes the butter box for the cheese pack; localisation drops it.
    assert [d.object_name for d in raw if on(d) == "butter_box#0"] == ["cheese_pack"]
    assert all(on(d) != "butter_box#0" for d in result.detections)
    assert all(on(loc.detection) != "butter_box#0" for loc in result.locations)
    # The known objects are still found, each where it is.
    assert sorted(on(d) for d in result.detections) == sorted(known)
    assert all(on(d).split("#")[0] == d.object_name for d in result.detections)


def _truth_by_position(rows, truth):
    """Each detection row with the ground-truth instance nearest its surface point (instance numbers differ)."""
    out = []
    for r in rows:
        t = min(truth["instances"], key=lambda t: np.linalg.norm(np.array(t["pose_shelf"])[:2, 3]
                                                                 - np.array(r["position_shelf_m"][:2])))
        out.append((r, t))
    return out


def test_detect_json_gives_the_footprint_centre_and_yaw_in_the_shelf_frame(monkeypatch, tmp_path):
    code, out, _ = run_detect(monkeypatch, tmp_path)
    assert code == 0
    doc = json.loads(out)
    assert set(doc["frames"]) >= {"position_shelf_m", "centre_shelf_m", "yaw_shelf_deg", "position_cam_m"}
    truth = json.loads((FIXTURE / "truth.json").read_text())
    for row, t in _truth_by_position(doc["detections"], truth):
        pose = np.array(t["pose_shelf"])
        # the centre lies behind the visible surface, within 2 cm of the true centre
        assert np.linalg.norm(np.array(row["centre_shelf_m"]) - pose[:2, 3]) < 0.02, row["key"]
        assert row["centre_shelf_m"][1] > row["position_shelf_m"][1]
        true_yaw = np.degrees(np.arctan2(pose[1, 0], pose[0, 0]))
        assert -180.0 < row["yaw_shelf_deg"] <= 180.0
        assert abs(row["yaw_shelf_deg"] - true_yaw) < 10.0, (row["key"], row["yaw_shelf_deg"], true_yaw)


def test_detect_without_cam2shelf_says_positions_are_in_the_camera_frame(monkeypatch, tmp_path):
    bare = calibration_to_yaml(calibration_from_yaml(FIXTURE / "calib.yml"), tmp_path / "bare.yml")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main(["detect", "--feature", "sift", "--left", str(FIXTURE / "left.png"), "--right",
                         str(FIXTURE / "right.png"), "--calib", str(bare), "--db", str(FIXTURE / "object_db.xml"),
                         "--json"])
    assert code == 0
    doc = json.loads(out.getvalue())
    assert "no cam2shelf known" in doc["frames"]["note"] and "position_shelf_m" not in doc["frames"]
    for row in doc["detections"]:
        assert row["position_shelf_m"] is None and row["centre_shelf_m"] is None and row["yaw_shelf_deg"] is None
        assert len(row["position_cam_m"]) == 3 and row["position_cam_m"][2] > 0.5


def test_detect_on_one_photo_recognises_without_positions(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    show = tmp_path / "photo_shown.jpg"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = cli_main(["detect", "--feature", "sift", "--image", str(FIXTURE / "left.png"), "--db",
                         str(FIXTURE / "object_db.xml"), "--json", "--show", str(show)])
    assert code == 0
    doc = json.loads(out.getvalue())
    rows = doc["detections"]
    assert sorted(r["key"] for r in rows) == ["juice_carton#0", "milk_carton#0", "milk_carton#1"]
    truth = {t["key"]: t for t in json.loads((FIXTURE / "truth.json").read_text())["instances"]}
    for r in rows:
        assert "position_shelf_m" not in r and np.array(r["quad_px"]).shape == (4, 2)
        assert any(t["name"] == r["object"] and t["bbox_px"][0] <= r["centroid_px"][0] <= t["bbox_px"][2]
                   and t["bbox_px"][1] <= r["centroid_px"][1] <= t["bbox_px"][3] for t in truth.values())
    assert cv2.imread(str(show)).shape == (384, 512, 3)


@pytest.mark.parametrize("args, message", [
    (["--show", "{tmp}/x.jpgg"], "expected an image file name OpenCV can write"),
    (["--show", "{tmp}/missing_dir/x.png"], "no such directory"),
    (["--feature", "surf-opencv"], "needs cv2.xfeatures2d.SURF_create"),
    (["--left", "{fixture}/left.png"], "either --image PHOTO, or --left, --right and --calib"),
])
def test_detect_bad_options_are_refused_with_a_message(monkeypatch, tmp_path, capsys, args, message):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    args = [a.format(tmp=tmp_path, fixture=FIXTURE) for a in args]
    feature = [] if "--feature" in args else ["--feature", "sift"]
    code = cli_main(["detect", *feature, "--image", str(FIXTURE / "left.png"), "--db", str(FIXTURE / "object_db.xml"),
                     *args])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("x.*"))
