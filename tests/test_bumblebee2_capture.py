"""Bumblebee2 capture returns the newest frame taken after the request, or fails within the timeout.

libdc1394 and a FireWire camera cannot run here, so ``fake_dc1394.FakeDC1394``
stands in for the library (a mock, the only one): it implements the dc1394
calls the driver makes, through ctypes pointers as the real library would, and
models a free-running camera with a 4-buffer DMA ring on a fake clock. A full
ring drops new frames, so it holds the oldest ones: what
``dc1394_capture_dequeue(POLICY_WAIT)`` used to return, from before the arm's
last move. Each frame's pixels hold its number.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from fake_dc1394 import H, W, FakeDC1394 as _FakeDC1394
from clutter_search.cli import main
from hardware import bumblebee2
from hardware.bumblebee2 import RING_BUFFERS, BB2CaptureConfig, Bumblebee2, Bumblebee2Error


def _install(monkeypatch, fake: _FakeDC1394) -> None:
    monkeypatch.setattr(bumblebee2, "_load_libdc1394", lambda: fake)
    monkeypatch.setattr(bumblebee2._DC1394Camera, "clock", staticmethod(fake.clock))
    monkeypatch.setattr(bumblebee2._DC1394Camera, "sleep", staticmethod(fake.sleep))


@pytest.fixture
def camera(monkeypatch):
    def open_camera(fake: _FakeDC1394, **config) -> Bumblebee2:
        _install(monkeypatch, fake)
        return Bumblebee2(BB2CaptureConfig(backend="libdc1394", bayer_pattern="YYYY", **config))

    return open_camera


def test_capture_skips_the_stale_ring_and_returns_a_frame_taken_after_the_request(camera):
    fake = _FakeDC1394()
    cam = camera(fake, transfer_margin_s=0.0)
    fake.run_for(1.01)  # the arm moved for a second: the ring holds frames 0..3, the camera dropped 4..15
    requested_s = fake.now_s
    frame = cam.capture()
    number = int(frame.left[0, 0])
    stamp = dict(fake.taken)[number]
    assert frame.stamp_s == pytest.approx(stamp, abs=1e-6)  # the frame's own stamp, not the dequeue time
    assert stamp > requested_s
    first_fresh = min(n for n, t in fake.taken if t > requested_s)
    assert number == first_fresh and number > RING_BUFFERS
    assert all(c == f"dequeue {bumblebee2._CAPTURE_POLICY_POLL}" for c in fake.calls if c.startswith("dequeue"))


def test_the_newest_of_several_fresh_frames_is_used(camera, monkeypatch):
    fake = _FakeDC1394(period_s=0.01)
    cam = camera(fake, transfer_margin_s=0.0)
    fake.run_for(1.0)
    # a slow poll loop: by the second look three fresh frames wait in the ring
    real = bumblebee2.newest_frame
    monkeypatch.setattr(bumblebee2, "newest_frame", lambda *a, **k: real(*a, **{**k, "poll_interval_s": 0.035}))
    requested_s = fake.now_s
    frame = cam.capture()
    fresh = [n for n, t in fake.taken if t > requested_s]
    assert len(fresh) >= 3 and int(frame.left[0, 0]) == fresh[-1]


def test_the_transfer_margin_refuses_frames_exposed_before_the_request(camera):
    fake = _FakeDC1394()
    cam = camera(fake, transfer_margin_s=0.05)
    fake.run_for(1.0 + 1 / 15 - 0.01)  # the next frame arrives 10 ms after the request: exposed before it
    requested_s = fake.now_s
    frame = cam.capture()
    stamp = dict(fake.taken)[int(frame.left[0, 0])]
    assert frame.stamp_s == pytest.approx(stamp, abs=1e-6) and stamp > requested_s + 0.05


def test_a_camera_that_stopped_fails_within_the_timeout_instead_of_returning_a_stale_frame(camera):
    fake = _FakeDC1394(stop_at_s=1000.5)  # the ring filled with frames 0..3 (the last at 1000.2), then silence
    cam = camera(fake, capture_timeout_s=2.0)
    fake.run_for(1.0)
    requested_s = fake.now_s
    with pytest.raises(Bumblebee2Error, match=r"capture_timeout_s = 2.0 s \(the newest is stamped -0\.800 s"):
        cam.capture()
    assert requested_s + 2.0 <= fake.now_s <= requested_s + 2.0 + 0.01
    fake_silent = _FakeDC1394(stop_at_s=0.0)
    with pytest.raises(Bumblebee2Error, match="no frame at all"):
        camera(fake_silent, capture_timeout_s=0.5).capture()


def test_the_old_wait_policy_returned_the_oldest_frame():
    """What the driver did before issue 16, on the same fake: the frame from before the move."""
    fake = _FakeDC1394()
    fake.run_for(1.0)
    frame = ctypes.POINTER(bumblebee2._Frame)()
    fake.dc1394_capture_dequeue(None, 672, ctypes.byref(frame))
    assert frame.contents.timestamp * 1e-6 < fake.now_s - 0.7


def test_close_stops_the_camera_once(camera):
    fake = _FakeDC1394()
    with camera(fake) as cam:
        raw, _ = cam.capture_raw()
        assert raw.shape == (H, W) and raw.dtype == np.uint16
    assert fake.calls.count("dc1394_capture_stop") == 1 and fake.calls.count("dc1394_camera_free") == 1
    cam.close()
    assert fake.calls.count("dc1394_capture_stop") == 1



def test_record_without_calibration_writes_raw_pairs_for_calibrate(monkeypatch, tmp_path, capsys):
    fake = _FakeDC1394()
    _install(monkeypatch, fake)
    monkeypatch.setitem(__import__("sys").modules, "PyCapture2", None)  # the auto backend falls back to libdc1394
    out = tmp_path / "pairs"
    assert main(["record", "--camera", "bumblebee2", "--frames", "2", "--out", str(out)]) == 0
    assert "raw (no calib.yml: for calibrate)" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["frames.json", "left_000000.png", "left_000001.png",
                                                     "right_000000.png", "right_000001.png"]
    assert fake.calls.count("dc1394_capture_stop") == 1  # closed after recording
