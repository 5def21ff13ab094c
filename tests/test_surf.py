"""Tests for the feature registry and the native SURF."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.features import FEATURES, create_feature, opencv_has_surf
from clutter_search.features.evaluation import (
    OPENCV_SURF_INVARIANCE,
    angle_diff_deg,
    compare_with_reference,
    detector_rotation,
    invariance_summary,
    keypoint_rows,
)
from clutter_search.features.surf import SURF_create


@pytest.mark.parametrize("name", ["sift", "orb", "surf"])
def test_create_feature_detects_on_noise(name):
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (5, 5), 1.5)
    extractor, norm = create_feature(name)
    kps, desc = extractor.detectAndCompute(img, None)
    assert len(kps) > 0 and desc.shape[0] == len(kps)
    assert norm == (cv2.NORM_HAMMING if name == "orb" else cv2.NORM_L2)
    assert desc.dtype == (np.uint8 if name == "orb" else np.float32)


def test_create_feature_unknown_name():
    with pytest.raises(ValueError, match="unknown feature"):
        create_feature("brisk-ish")
    assert set(FEATURES) == {"surf", "surf-opencv", "sift", "orb"}


def test_surf_opencv_clear_error_without_nonfree():
    if opencv_has_surf():
        assert create_feature("surf-opencv").norm == cv2.NORM_L2
    else:
        with pytest.raises(RuntimeError, match="nonfree"):
            create_feature("surf-opencv")


# --------------------------------------------------------------------------
# Native SURF against OpenCV's nonfree SURF (fixtures in tests/data/surf)
# --------------------------------------------------------------------------

DATA = Path(__file__).parent / "data" / "surf"
PHOTO_SETS = {
    "default": dict(hessianThreshold=100, nOctaves=4, nOctaveLayers=3, extended=False, upright=False),
    "h400_ext": dict(hessianThreshold=400, nOctaves=4, nOctaveLayers=3, extended=True, upright=False),
    "h400_upright": dict(hessianThreshold=400, nOctaves=4, nOctaveLayers=3, extended=False, upright=True),
}


@pytest.mark.parametrize("case", ["cross_java_detector", "cross_java_descriptor_ext", "cross_regression"])
def test_synthetic_crosses_match_opencv_exactly(case):
    ref = np.load(DATA / f"{case}.npz")
    thr, n_oct, n_lay, ext, upr = ref["params"]
    surf = SURF_create(thr, int(n_oct), int(n_lay), bool(ext), bool(upr))
    kps, desc = surf.detectAndCompute(ref["image"], None)
    ours, want = keypoint_rows(kps), ref["kp"]
    assert ours.shape == want.shape
    # Same order as OpenCV (sorted by KeypointGreater), so rows compare directly.
    np.testing.assert_allclose(ours[:, :2], want[:, :2], atol=1e-3)
    np.testing.assert_array_equal(ours[:, 2], want[:, 2])
    np.testing.assert_array_equal(ours[:, 5:], want[:, 5:])
    assert angle_diff_deg(ours[:, 3], want[:, 3]).max() < 0.01
    np.testing.assert_allclose(ours[:, 4], want[:, 4], rtol=1e-3)
    assert desc.dtype == np.float32 and desc.shape == ref["desc"].shape
    np.testing.assert_allclose(desc, ref["desc"], atol=1e-4)


@pytest.mark.parametrize("param_set", sorted(PHOTO_SETS))
@pytest.mark.parametrize("photo", ["camera", "astronaut"])
def test_photos_reproduce_opencv(photo, param_set):
    ref = np.load(DATA / f"{photo}.npz")
    want = ref[f"{param_set}_kp"].astype(np.float64)
    want_desc = ref[f"{param_set}_desc"].astype(np.float32)
    surf = SURF_create(**PHOTO_SETS[param_set])
    kps, desc = surf.detectAndCompute(ref["image"], None)
    ours = keypoint_rows(kps)
    agreement, _ = compare_with_reference(ours, desc, want, want_desc)
    assert agreement.reproduced >= 0.99, f"{photo}/{param_set}: {agreement}"
    assert agreement.descriptors_close >= 0.99, f"{photo}/{param_set}: {agreement}"
    assert agreement.extra <= 0.01 * len(want), f"{photo}/{param_set}: {agreement}"
    assert desc.shape == (len(kps), 128 if PHOTO_SETS[param_set]["extended"] else 64)
    # Beyond the criteria: the same keypoints, bit for bit and in OpenCV's
    # order, and descriptors within the fixture's float16 rounding.
    np.testing.assert_array_equal(ours.astype(np.float32), want.astype(np.float32))
    np.testing.assert_allclose(desc, want_desc, atol=5e-4)


def test_detect_then_compute_equals_detect_and_compute():
    ref = np.load(DATA / "camera.npz")
    surf = SURF_create(400)
    kps_a, desc_a = surf.detectAndCompute(ref["image"], None)
    kps_b = surf.detect(ref["image"])
    kps_c, desc_c = surf.compute(ref["image"], kps_b)
    np.testing.assert_array_equal(keypoint_rows(kps_a), keypoint_rows(kps_b))
    np.testing.assert_array_equal(keypoint_rows(kps_a), keypoint_rows(kps_c))
    np.testing.assert_array_equal(desc_a, desc_c)


def test_bgr_input_equals_grey_and_mask_restricts():
    ref = np.load(DATA / "camera.npz")
    grey = ref["image"]
    surf = SURF_create(400)
    kps_grey = surf.detect(grey)
    kps_bgr = surf.detect(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    np.testing.assert_array_equal(keypoint_rows(kps_grey), keypoint_rows(kps_bgr))
    mask = np.zeros_like(grey)
    mask[:, : grey.shape[1] // 2] = 255
    kps_masked = surf.detect(grey, mask)
    xs = np.array([k.pt[0] for k in kps_masked])
    assert 0 < len(kps_masked) < len(kps_grey) and (xs < grey.shape[1] // 2 + 0.5).all()


def test_compute_drops_keypoints_it_cannot_describe():
    img = np.random.default_rng(3).integers(0, 256, (64, 64), dtype=np.uint8)
    surf = SURF_create()
    # A wavelet of 4s = 2*round(2*1.2*400/9) = 214 px does not fit in a 65 px integral image,
    # size 0.5 has none; size 5 gives a 9 px window, enlarged to the 21 px patch.
    kps = [cv2.KeyPoint(30.0, 30.0, 15.0), cv2.KeyPoint(30.0, 30.0, 400.0), cv2.KeyPoint(20.0, 40.0, 5.0),
           cv2.KeyPoint(20.0, 20.0, 0.5)]
    out, desc = surf.compute(img, kps)
    assert [k.size for k in out] == [15.0, 5.0] and desc.shape == (2, 64)
    assert all(0.0 <= k.angle < 360.0 for k in out)
    np.testing.assert_allclose(np.linalg.norm(desc, axis=1), 1.0, rtol=1e-5)


def test_upright_angle_and_getters_setters():
    surf = SURF_create(300, 3, 2, True, True)
    assert (surf.getHessianThreshold(), surf.getNOctaves(), surf.getNOctaveLayers()) == (300, 3, 2)
    assert surf.getExtended() and surf.getUpright() and surf.descriptorSize() == 128
    surf.setExtended(False)
    surf.setHessianThreshold(400)
    assert surf.descriptorSize() == 64 and surf.defaultNorm() == cv2.NORM_L2
    kps = surf.detect(np.load(DATA / "camera.npz")["image"])
    assert kps and all(k.angle == 270.0 for k in kps)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((0, 10), np.uint8), "empty"),
    (np.zeros((40, 40), np.float32), "uint8"),
    (np.zeros((40, 40, 2), np.uint8), "channel"),
    (np.zeros((40, 40, 3, 1), np.uint8), "channel"),
    (None, "None"),
])
def test_bad_images_raise_value_error(bad, message):
    with pytest.raises(ValueError, match=message):
        SURF_create().detectAndCompute(bad, None)


@pytest.mark.parametrize("mask, message", [
    (np.ones((30, 40), np.uint8), "shape"),
    (np.ones((40, 40), np.float32), "uint8"),
])
def test_bad_masks_raise_value_error(mask, message):
    with pytest.raises(ValueError, match=message):
        SURF_create().detect(np.zeros((40, 40), np.uint8), mask)


def test_bad_parameters_raise_value_error():
    with pytest.raises(ValueError, match="hessianThreshold"):
        SURF_create(-1)
    with pytest.raises(ValueError, match="nOctaves"):
        SURF_create(nOctaves=0)
    with pytest.raises(ValueError, match="nOctaveLayers"):
        SURF_create(nOctaveLayers=0)


@pytest.mark.parametrize("shape", [(1, 1), (8, 8), (20, 3), (8, 12, 3)])
def test_tiny_images_give_no_keypoints(shape):
    img = np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8)
    kps, desc = SURF_create(0).detectAndCompute(img, None)
    assert kps == () and desc.shape == (0, 64) and desc.dtype == np.float32


# On the camera photo the reference SURF itself misses some of OpenCV's thresholds. Our
# keypoints and descriptors equal the reference's bit for bit on the unrotated photo
# (tests above), so there the floors are the figures measured here (worst angle / scale)
# less ~0.03: 0.688, 0.587, 0.666, 0.833, 0.824, 0.610.
CAMERA_FLOORS = dict(det_rot=0.40, det_rot_angle=0.55, desc_rot=0.63, det_scale=0.64, det_scale_size=0.79,
                     desc_scale=0.58)


@pytest.mark.parametrize("photo, floors", [("astronaut", OPENCV_SURF_INVARIANCE), ("camera", CAMERA_FLOORS)])
def test_rotation_and_scale_invariance_protocol(photo, floors):
    """OpenCV's protocol: 15-degree rotations, downscaling by 1.5, 2 and 2.5, worst cases."""
    img = np.load(DATA / f"{photo}.npz")["image"]
    surf = SURF_create()
    worst = invariance_summary(surf, img)
    assert all(worst[k] >= floors[k] for k in floors), (worst, floors)
    # Quarter turns resample the image almost losslessly.
    assert all(r >= 0.9 and a >= 0.9 for angle, r, a in detector_rotation(surf, img, step=90))


def test_results_do_not_depend_on_thread_count():
    from clutter_search.features import surf as native

    img = np.load(DATA / "astronaut.npz")["image"]
    before = native.get_num_threads()
    try:
        native.set_num_threads(1)
        kps1, desc1 = SURF_create(400, extended=True).detectAndCompute(img, None)
        native.set_num_threads(3)
        kps3, desc3 = SURF_create(400, extended=True).detectAndCompute(img, None)
    finally:
        native.set_num_threads(before)
    np.testing.assert_array_equal(keypoint_rows(kps1), keypoint_rows(kps3))
    np.testing.assert_array_equal(desc1, desc3)
    with pytest.raises(ValueError, match="thread count"):
        native.set_num_threads(0)


def _window_masks(shape):
    """Masks of many shapes: the detector's search window must not change what they keep."""
    h, w = shape
    rng = np.random.default_rng(3)
    masks = {"middle": np.zeros(shape, np.uint8), "corner": np.zeros(shape, np.uint8),
             "far_corner": np.zeros(shape, np.uint8), "strip": np.zeros(shape, np.uint8),
             "pixel": np.zeros(shape, np.uint8), "empty": np.zeros(shape, np.uint8),
             "speckle": (rng.random(shape) > 0.97).astype(np.uint8)}
    masks["middle"][h // 5: 3 * h // 5, w // 4: 4 * w // 5] = 255
    masks["corner"][: h // 3, : w // 3] = 1
    masks["far_corner"][2 * h // 3:, 3 * w // 4:] = 1
    masks["strip"][:, w // 2 - 3: w // 2 + 3] = 1
    masks["pixel"][h // 2, w // 2] = 1
    blob = np.zeros(shape, np.uint8)
    cv2.circle(blob, (int(w * 0.6), int(h * 0.4)), h // 4, 1, -1)
    masks["blob"] = blob
    return masks


def test_search_window_of_a_mask_keeps_the_whole_image_keypoints():
    # With a mask the determinants are computed only around the mask's bounding box; the keypoints
    # (position, size, response, octave, sign) must be exactly those of the whole-image computation.
    from clutter_search.features.surf import _fast_hessian, _integral, _mask_bbox

    for image in (np.load(DATA / "camera.npz")["image"],
                  cv2.imread(str(Path(__file__).parent / "data" / "perception" / "left.png"), cv2.IMREAD_GRAYSCALE)):
        sums = _integral(image)
        for name, mask in _window_masks(image.shape).items():
            msum = _integral(np.minimum(mask, 1))
            whole = _fast_hessian(sums, msum, 4, 3, 100.0)
            windowed = _fast_hessian(sums, msum, 4, 3, 100.0, _mask_bbox(mask) or (0, -1, 0, -1))
            np.testing.assert_array_equal(windowed, whole, err_msg=f"mask {name}")
            if name in ("middle", "corner", "blob"):
                assert len(whole) > 10, f"mask {name}: too few keypoints for the comparison to mean much"


def test_masked_detect_and_compute_is_the_masked_whole_image_result():
    ref = np.load(DATA / "camera.npz")
    grey = ref["image"]
    surf = SURF_create(400)
    mask = _window_masks(grey.shape)["blob"]
    kps, desc = surf.detectAndCompute(grey, mask)
    all_kps, all_desc = surf.detectAndCompute(grey, None)
    rows, all_rows = keypoint_rows(kps), keypoint_rows(all_kps)
    assert 0 < len(rows) < len(all_rows)
    # every masked keypoint is one of the whole image's, with the same descriptor
    index = {tuple(r): i for i, r in enumerate(all_rows.tolist())}
    picked = [index[tuple(r)] for r in rows.tolist()]
    np.testing.assert_array_equal(desc, all_desc[picked])
