"""Bumblebee2 capture returns the newest frame taken after the request, or fails within the timeout.

libdc1394 and a FireWire camera cannot run here, so ``_FakeDC1394`` stands in
for the library (a mock, the only one): it implements the dc1394 calls the
driver makes, through ctypes pointers as the real library would, and models a
free-running camera on a fake clock. The camera takes a frame every
``period_s``; a frame goes into a free buffer of the 4-buffer DMA ring or, with
the ring full, is dropped, so an untouched ring holds the oldest frames (what
``dc1394_capture_dequeue(POLICY_WAIT)`` used to return: from before the arm's
last move). Each frame's pixels hold its number.
"""

from __future__ import annotations

import ctypes
from collections import deque

import numpy as np
import pytest

from hardware import bumblebee2
from hardware.bumblebee2 import RING_BUFFERS, BB2CaptureConfig, Bumblebee2, Bumblebee2Error

W, H = 1024, 768


class _Fn:
    """A callable that accepts ``argtypes``/``restype`` like a ctypes function."""

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, *args):
        return self.fn(*args)


class _FakeDC1394:
    """libdc1394-2 with one free-running Bumblebee2 on a fake clock (see the module docstring)."""

    def __init__(self, period_s: float = 1 / 15, stop_at_s: float = float("inf")) -> None:
        self.now_s = 1000.0
        self.period_s, self.stop_at_s = period_s, stop_at_s
        self._next_frame, self._next_at_s = 0, self.now_s
        self._buffers = [bumblebee2._Frame() for _ in range(RING_BUFFERS)]
        self._pixels = [np.zeros((H, W), np.uint16) for _ in range(RING_BUFFERS)]
        for f, px in zip(self._buffers, self._pixels):
            f.image = px.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte))
            f.size[0], f.size[1] = W, H
        self._free = deque(range(RING_BUFFERS))
        self._filled: deque[int] = deque()
        self._ids = (bumblebee2._CameraId * 1)(bumblebee2._CameraId(0, 0xB2))
        self._list = bumblebee2._CameraList(1, ctypes.cast(self._ids, ctypes.POINTER(bumblebee2._CameraId)))
        self.calls: list[str] = []
        self.taken: list[tuple[int, float]] = []  # (frame number, stamp) of every frame the camera took

    # -- the camera, on the fake clock
    def clock(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.now_s += seconds
        self._run_camera()

    def run_for(self, seconds: float) -> None:
        self.sleep(seconds)

    def _run_camera(self) -> None:
        while self._next_at_s <= min(self.now_s, self.stop_at_s):
            stamp = self._next_at_s
            self.taken.append((self._next_frame, stamp))
            if self._free:  # a full ring drops the new frame
                k = self._free.popleft()
                self._pixels[k][:] = (self._next_frame % 256) * 257  # both sensor bytes
                self._buffers[k].timestamp = round(stamp * 1e6)
                self._filled.append(k)
            self._next_frame += 1
            self._next_at_s += self.period_s

    # -- the library
    def __getattr__(self, name: str):
        if not name.startswith("dc1394_"):
            raise AttributeError(name)
        impl = getattr(type(self), "_" + name, None)
        fn = _Fn((lambda *a: impl(self, *a)) if impl else (lambda *a: self.calls.append(name) or 0))
        setattr(self, name, fn)
        return fn

    def _dc1394_new(self):
        return 1

    def _dc1394_camera_enumerate(self, ctx, out):
        out._obj.contents = self._list
        return 0

    def _dc1394_camera_new(self, ctx, guid):
        return 2

    def _dc1394_capture_dequeue(self, cam, policy, out):
        self.calls.append(f"dequeue {policy}")
        self._run_camera()
        if policy == bumblebee2._CAPTURE_POLICY_POLL and not self._filled:
            return 0  # leaves the frame pointer NULL
        while not self._filled:  # POLICY_WAIT blocks until the camera fills a buffer
            if self.now_s > self.stop_at_s:
                raise RuntimeError("fake camera stopped: POLICY_WAIT would block forever")
            self.sleep(self.period_s / 4)
        out._obj.contents = self._buffers[self._filled[0]]
        return 0

    def _dc1394_capture_enqueue(self, cam, frame):
        k = next(i for i, f in enumerate(self._buffers) if ctypes.addressof(f) == ctypes.addressof(frame.contents))
        assert k == self._filled[0], "buffers are given back in the order they were dequeued"
        self._free.append(self._filled.popleft())
        return 0


@pytest.fixture
def camera(monkeypatch):
    def open_camera(fake: _FakeDC1394, **config) -> Bumblebee2:
        monkeypatch.setattr(bumblebee2, "_load_libdc1394", lambda: fake)
        monkeypatch.setattr(bumblebee2._DC1394Camera, "clock", staticmethod(fake.clock))
        monkeypatch.setattr(bumblebee2._DC1394Camera, "sleep", staticmethod(fake.sleep))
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

