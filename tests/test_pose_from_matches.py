"""Yaw and depth of a detection from its keypoint matches (issue 4): hand-made points and simulated objects."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.interfaces import DepthImage, Detection
from clutter_search.interfaces import StereoFrame
from clutter_search.localization import (
    LocalizationConfig,
    keypoint_depths,
    localise,
    yaw_from_surface,
)
from clutter_search.objectdb import load_db
from clutter_search.model_features import ModelFeatureCache, ModelImage
from clutter_search.model_geometry import ModelGeometry
from clutter_search.perception_cycle import PerceptionCycle
from clutter_search.recognition import Recognizer
from clutter_search.search_state import shelf_yaw_rad
from clutter_search.sim import Bumblebee2Config, ObjectPlacement, SceneSpec, SimWorld
from clutter_search.stereo import StereoRectifier

DB = Path(__file__).resolve().parent.parent / "object_db.xml"
CAMERA = Bumblebee2Config()
K = CAMERA.K
CAM2SHELF = CAMERA.left2shelf()


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def turn(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def project(points_obj: np.ndarray, xy_shelf: tuple[float, float], z_shelf: np.ndarray, yaw_rad: float,
            noise_m: float = 0.0, seed: int = 0) -> tuple[np.ndarray, DepthImage]:
    """Pixels (Nx2) of object-frame x-y points at heights z_shelf, and a depth image holding their depths."""
    rng = np.random.default_rng(seed)
    xy = points_obj @ turn(yaw_rad).T + np.asarray(xy_shelf)
    shelf = np.column_stack([xy, z_shelf, np.ones(len(xy))])
    cam = (np.linalg.inv(CAM2SHELF) @ shelf.T).T[:, :3]
    px = (cam @ K.T)[:, :2] / cam[:, 2:3]
    w, h = CAMERA.image_size
    z = np.full((h, w), np.nan, np.float32)
    for (u, v), depth in zip(np.rint(px).astype(int), cam[:, 2] + rng.normal(0, noise_m, len(cam))):
        z[v - 1:v + 2, u - 1:u + 2] = depth
    return px, DepthImage(z, np.isfinite(z), K)


def bearing_deg(xy_shelf: tuple[float, float]) -> float:
    dx, dy = np.asarray(xy_shelf) - CAM2SHELF[:2, 3]
    return math.degrees(math.atan2(dx, dy))


@pytest.mark.parametrize("yaw_deg", [-20.0, -7.0, 0.0, 12.0, 25.0])
def test_box_yaw_from_front_and_side_points(yaw_deg):
    rng = np.random.default_rng(1)
    width, depth = 0.12, 0.07
    front = np.column_stack([rng.uniform(-width / 2, width / 2, 30), np.full(30, -depth / 2)])
    side = np.column_stack([np.full(8, width / 2), rng.uniform(-depth / 2, depth / 2, 8)])
    pts = np.vstack([front, side])
    where = (0.40, 0.20)
    px, depth_img = project(pts, where, rng.uniform(0.02, 0.1, len(pts)), math.radians(yaw_deg), noise_m=0.002)
    yaw = yaw_from_surface(pts, px, depth_img, CAM2SHELF)
    # The view-angle convention: shelf yaw plus the bearing of the ray to the object.
    assert wrap_deg(yaw - (yaw_deg + bearing_deg(where))) == pytest.approx(0.0, abs=2.0)


def test_yaw_fit_ignores_points_with_wrong_depth():
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-0.06, 0.06, 40), np.full(40, -0.035)])
    where = (0.2, 0.3)
    px, depth_img = project(pts, where, np.full(40, 0.05), math.radians(10.0))
    for u, v in np.rint(px[:8]).astype(int):  # something nearer bleeds into a fifth of them
        depth_img.z_m[v - 1:v + 2, u - 1:u + 2] -= 0.15
    yaw = yaw_from_surface(pts, px, depth_img, CAM2SHELF)
    assert wrap_deg(yaw - (10.0 + bearing_deg(where))) == pytest.approx(0.0, abs=1.0)


def test_too_few_points_with_depth_give_no_yaw():
    pts = np.array([[-0.05, -0.03], [0.0, -0.03], [0.05, -0.03]])
    px, depth_img = project(pts, (0.3, 0.3), np.full(3, 0.05), 0.0)
    assert yaw_from_surface(pts, px, depth_img, CAM2SHELF, LocalizationConfig(yaw_min_points=4)) is None


def test_depth_beside_a_nearer_object_comes_from_the_keypoints():
    # A carton at 0.87 m whose centroid lies in the band the right camera cannot see past the box at 0.67 m
    # in front of it: a widened window reads the box, the carton's own keypoints read the carton.
    w, h = CAMERA.image_size
    z = np.full((h, w), 0.87, np.float32)
    z[:, 365:] = 0.674
    z[:, 330:365] = np.nan
    quad = np.array([[320.0, 200.0], [400.0, 200.0], [400.0, 430.0], [320.0, 430.0]])
    det = Detection("milk_carton", 0, 0.0, 5, quad, (350.0, 323.0))
    depth_img = DepthImage(z, np.isfinite(z), K)
    keypoints = np.array([[324.0, 250.0], [326.0, 300.0], [323.0, 380.0], [348.0, 330.0]])
    assert localise(det, depth_img, CAM2SHELF).point_cam[2] == pytest.approx(0.674, abs=1e-3)
    assert localise(det, depth_img, CAM2SHELF, keypoints_px=keypoints).point_cam[2] == pytest.approx(0.87, abs=1e-3)
    assert localise(det, depth_img, CAM2SHELF, keypoints_px=keypoints[3:]) is None  # no keypoint has depth


def test_keypoint_depths_are_polished_at_full_resolution():
    # A textured plane at 0.8 m: disparity f B / z = 122.9 px; the half-resolution depth is half a pixel off.
    rng = np.random.default_rng(4)
    h, w = 120, 400
    left = cv2.GaussianBlur(rng.integers(0, 255, (h, w)).astype(np.uint8), (0, 0), 1.5)
    fb = K[0, 0] * CAMERA.baseline_m
    disparity = fb / 0.8
    right = cv2.warpAffine(left, np.array([[1.0, 0.0, -disparity], [0.0, 1.0, 0.0]]), (w, h), flags=cv2.INTER_CUBIC)
    z_off = np.full((h, w), fb / (disparity + 0.5), np.float32)
    depth_img = DepthImage(z_off, np.ones((h, w), bool), K)
    px = np.array([[200.0, 40.0], [250.0, 60.0], [300.0, 80.0]])
    raw = keypoint_depths(depth_img, px)
    polished = keypoint_depths(depth_img, px, rectified=StereoFrame(left, right, 0.0, True),
                               baseline_m=CAMERA.baseline_m)
    np.testing.assert_allclose(raw, fb / (disparity + 0.5))
    np.testing.assert_allclose(polished, 0.8, atol=0.0005)


def test_surface_points_of_box_and_cylinder_views():
    box = np.full((100, 136, 3), 255, np.uint8)
    box[10:90, 8:128] = (40, 90, 120)  # the object: 120 px wide between 8 px margins
    rng = np.random.default_rng(3)
    box[10:90, 8:128] += rng.integers(0, 60, (80, 120, 3), dtype=np.uint8)
    models = [ModelImage("box", 0.0, box), ModelImage("box", 90.0, box), ModelImage("can", 0.0, box)]
    geometry = ModelGeometry(models, {"box": (0.12, 0.06, 0.08), "can": (0.066, 0.066, 0.12)},
                             {"box": "box", "can": "cylinder"})
    px = np.array([[8.0, 50.0], [68.0, 50.0], [128.0, 50.0]])
    front = geometry.surface_points_obj(0, px)
    np.testing.assert_allclose(front, [[-0.06, -0.03], [0.0, -0.03], [0.06, -0.03]], atol=1e-9)
    # Turned 90 deg counter-clockwise, the box shows the camera its -x side face, back edge on the left.
    side = geometry.surface_points_obj(1, px)
    np.testing.assert_allclose(side, [[-0.06, 0.03], [-0.06, 0.0], [-0.06, -0.03]], atol=1e-9)
    can = geometry.surface_points_obj(2, px)
    np.testing.assert_allclose(can, [[-0.033, 0.0], [0.0, -0.033], [0.033, 0.0]], atol=1e-9)
    geometry.object_shapes = {}
    assert geometry.surface_points_obj(0, px) is None


# --------------------------------------------------------------------------
# Simulated objects at known yaws, with the shipped database
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_recognizer(tmp_path_factory) -> Recognizer:
    db = load_db(DB)
    two = replace(db, objects=tuple(o for o in db.objects if o.name in ("tea_box", "soda_can")))
    return Recognizer.from_db(two, cache=ModelFeatureCache(tmp_path_factory.mktemp("c")))


# Seen 8-17 deg off the best view's angle (views every 30 deg), left and right of the camera. A box's
# faces are planes over which the stereo depth is good to 1-2 mm; a can's 3.3 cm radius makes the same
# depth error worth several degrees (with the true depth the fit is within 1.5 deg).
SIM_CASES = [("tea_box", 0.18, 12.0, 3.0), ("tea_box", 0.42, -14.0, 3.0), ("tea_box", 0.30, 20.0, 3.0),
             ("soda_can", 0.22, 12.0, 10.0), ("soda_can", 0.40, -15.0, 10.0)]


@pytest.mark.parametrize("name,x_m,yaw_deg,tolerance_deg", SIM_CASES)
def test_sim_yaw_against_ground_truth(sim_recognizer, name, x_m, yaw_deg, tolerance_deg):
    scene = SceneSpec("yaw", (ObjectPlacement(name, 0, x_m, 0.22, yaw_deg),))
    with SimWorld(scene, noise=True, settle_steps=0) as world:
        frame = world.camera.capture()
        rect = StereoRectifier(world.camera.calibration, source="sim")
        with PerceptionCycle(rect, sim_recognizer, world.cam2shelf) as perceive:
            result = perceive(frame)
        true_yaw = math.degrees(math.atan2(world.pose_shelf(f"{name}#0")[1, 0], world.pose_shelf(f"{name}#0")[0, 0]))
        camera_xy = world.cam2shelf[:2, 3]
    locations = [loc for loc in result.locations if loc.detection.object_name == name]
    assert len(locations) == 1
    estimate = math.degrees(shelf_yaw_rad(locations[0], camera_xy))
    assert abs(wrap_deg(estimate - true_yaw)) <= tolerance_deg
