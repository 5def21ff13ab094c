"""Bumblebee2 frame decoding, replay recordings and checkerboard stereo calibration."""

from __future__ import annotations


import cv2
import numpy as np
import pytest

from clutter_search.bayer import demosaic, mosaic_from_bgr
from clutter_search.interfaces import CalibrationError, StereoCalibration, StereoCamera, StereoFrame
from hardware import bumblebee2
from hardware.bumblebee2 import (
    BB2CaptureConfig,
    Bumblebee2,
    Bumblebee2Error,
    deinterleave,
    interleave,
)
from hardware.calibrate import board_points, calibrate_stereo, image_pairs, parse_board, render_board_view
from hardware.replay import ReplayCamera, ReplayEnd, ReplayError, record


def _smooth_bgr(rng: np.random.Generator, h: int = 96, w: int = 128) -> np.ndarray:
    """A smooth colour image (demosaicing is exact only away from edges)."""
    small = rng.integers(30, 225, size=(h // 16, w // 16, 3)).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), 3)


def test_deinterleave_splits_high_byte_left_low_byte_right():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (768, 1024), dtype=np.uint8)
    right = rng.integers(0, 256, (768, 1024), dtype=np.uint8)
    raw = interleave(left, right)
    assert raw.dtype == np.uint16 and raw.shape == (768, 1024)
    l2, r2 = deinterleave(raw)
    np.testing.assert_array_equal(l2, left)
    np.testing.assert_array_equal(r2, right)
    # The same frame as transmitted bytes (little endian: right byte first).
    l3, r3 = deinterleave(raw.view(np.uint8).reshape(768, 1024, 2))
    np.testing.assert_array_equal(l3, left)
    np.testing.assert_array_equal(r3, right)


def test_deinterleave_rejects_other_layouts():
    with pytest.raises(ValueError, match="HxW uint16"):
        deinterleave(np.zeros((4, 4), np.uint8))


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_raw_frame_round_trip_recovers_both_colour_images(pattern):
    rng = np.random.default_rng(1)
    left_bgr, right_bgr = _smooth_bgr(rng), _smooth_bgr(rng)
    raw = interleave(mosaic_from_bgr(left_bgr, pattern), mosaic_from_bgr(right_bgr, pattern))
    left, right = (demosaic(m, pattern) for m in deinterleave(raw))
    inner = (slice(4, -4), slice(4, -4))
    for got, want in ((left, left_bgr), (right, right_bgr)):
        err = np.abs(got[inner].astype(int) - want[inner].astype(int))
        assert err.mean() < 2.0 and np.percentile(err, 99) < 8
    # The wrong pattern swaps colours: the check above is not vacuous.
    wrong = {"RGGB": "BGGR", "BGGR": "RGGB", "GRBG": "GBRG", "GBRG": "GRBG"}[pattern]
    bad = demosaic(deinterleave(raw)[0], wrong)
    assert np.abs(bad[inner].astype(int) - left_bgr[inner].astype(int)).mean() > 10


def test_unknown_bayer_pattern_is_refused():
    with pytest.raises(ValueError, match="Bayer pattern"):
        demosaic(np.zeros((4, 4), np.uint8), "RGBG")


def test_missing_library_gives_clear_error(monkeypatch):
    monkeypatch.setattr(bumblebee2.ctypes.util, "find_library", lambda name: None)

    def no_lib(name, *args, **kwargs):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(bumblebee2.ctypes, "CDLL", no_lib)
    with pytest.raises(Bumblebee2Error, match="libdc1394 not found"):
        Bumblebee2(BB2CaptureConfig(backend="libdc1394"))


def test_no_camera_gives_clear_error(monkeypatch):
    class FakeLib:
        """libdc1394 with no camera on the bus."""

        def __getattr__(self, name):
            fn = lambda *args: 0  # noqa: E731
            return type("F", (), {"__call__": staticmethod(fn), "argtypes": None, "restype": None})()

    lib = FakeLib()
    lib.dc1394_new = lambda: 1234
    lib.dc1394_camera_enumerate = lambda ctx, out: 0  # leaves the list NULL
    monkeypatch.setattr(bumblebee2, "_load_libdc1394", lambda: lib)
    with pytest.raises(Bumblebee2Error, match="no FireWire camera found"):
        Bumblebee2(BB2CaptureConfig(backend="libdc1394"))


def _calibration(size=(640, 480)) -> StereoCalibration:
    k = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
    return StereoCalibration(k, np.zeros(5), k.copy(), np.zeros(5), np.eye(3), np.array([-0.12, 0, 0]), size)


class _FakeCamera:
    def __init__(self, rng):
        self.rng = rng
        self.calibration = _calibration((128, 96))
        self.n = 0

    def capture(self) -> StereoFrame:
        self.n += 1
        return StereoFrame(_smooth_bgr(self.rng), _smooth_bgr(self.rng), 100.0 + self.n)


def test_record_then_replay_returns_the_same_frames(tmp_path):
    cam = _FakeCamera(np.random.default_rng(2))
    frames = []
    orig = cam.capture
    cam.capture = lambda: frames.append(orig()) or frames[-1]
    record(cam, 3, tmp_path / "rec")
    replay = ReplayCamera(tmp_path / "rec")
    assert isinstance(replay, StereoCamera)
    np.testing.assert_allclose(replay.calibration.K1, cam.calibration.K1)
    for want in frames:
        got = replay.capture()
        np.testing.assert_array_equal(got.left, want.left)
        np.testing.assert_array_equal(got.right, want.right)
        assert got.stamp_s == want.stamp_s
    with pytest.raises(ReplayEnd):
        replay.capture()
    looping = ReplayCamera(tmp_path / "rec", loop=True)
    for _ in range(4):
        last = looping.capture()
    np.testing.assert_array_equal(last.left, frames[0].left)


def test_replay_refuses_broken_directories(tmp_path):
    record(_FakeCamera(np.random.default_rng(3)), 2, tmp_path / "rec")
    (tmp_path / "rec" / "right_000001.png").unlink()
    with pytest.raises(ReplayError, match="right images missing"):
        ReplayCamera(tmp_path / "rec")
    with pytest.raises(ReplayError, match="no such recording"):
        ReplayCamera(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CalibrationError):
        ReplayCamera(tmp_path / "empty")


def _board2cam(rng: np.random.Generator, board, square_m) -> np.ndarray:
    cols, rows = board
    centre = np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0])
    rvec = rng.uniform(-0.5, 0.5, 3)
    r, _ = cv2.Rodrigues(rvec)
    t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.45, 0.7)]) - r @ centre
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = r, t
    return pose


def test_stereo_calibration_recovers_synthetic_rig(tmp_path):
    rng = np.random.default_rng(4)
    board, square = parse_board("9x6"), 0.025
    truth = _calibration()
    left2right = np.eye(4)
    left2right[:3, 3] = truth.T
    for i in range(10):
        b2l = _board2cam(rng, board, square)
        for side, k, b2c in (("left", truth.K1, b2l), ("right", truth.K2, left2right @ b2l)):
            image = render_board_view(k, b2c, board, square, truth.image_size)
            cv2.imwrite(str(tmp_path / f"{side}_{i:06d}.png"), image)
    result = calibrate_stereo(image_pairs(tmp_path), board, square)
    assert len(result.used) == 10
    assert result.rms_px < 0.3
    calib = result.calibration
    np.testing.assert_allclose(calib.K1[[0, 1, 0, 1], [0, 1, 2, 2]], [600, 600, 320, 240], rtol=0.01)
    np.testing.assert_allclose(calib.T, truth.T, atol=0.002)
    np.testing.assert_allclose(calib.R, np.eye(3), atol=0.005)


def test_calibration_needs_enough_boards():
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(CalibrationError, match="found in only 0 pairs"):
        calibrate_stereo([(blank, blank)] * 5, (9, 6), 0.025)
    with pytest.raises(ValueError, match="COLSxROWS"):
        parse_board("9-6")
    assert board_points((3, 2), 0.01).shape == (6, 3)
