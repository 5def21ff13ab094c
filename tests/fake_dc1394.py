"""A fake libdc1394-2 with one free-running Bumblebee2 on a fake clock (libdc1394 cannot run here).

It implements the dc1394 calls the driver makes, through ctypes pointers as
the real library would. The camera takes a frame every ``period_s``; a frame
goes into a free buffer of the 4-buffer DMA ring or, with the ring full, is
dropped, so an untouched ring holds the oldest frames. Each frame's pixels
hold its number (mod 256) in both sensor bytes.
"""

from __future__ import annotations

import ctypes
from collections import deque

import numpy as np

from hardware import bumblebee2
from hardware.bumblebee2 import RING_BUFFERS

W, H = 1024, 768


class _Fn:
    """A callable that accepts ``argtypes``/``restype`` like a ctypes function."""

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, *args):
        return self.fn(*args)


class FakeDC1394:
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

    def _dc1394_get_control_register(self, cam, register, out):
        if register.value == bumblebee2._BAYER_TILE_MAPPING:
            out._obj.value = int.from_bytes(b"RGGB", "big")
        return 0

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
