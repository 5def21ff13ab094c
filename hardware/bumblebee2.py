"""Point Grey Bumblebee2 (BB2-08S2) capture through libdc1394 (ctypes) or PyCapture2.

The camera sends both sensors in one Format7 mode 3 frame: 1024x768 pixels
of 16 bits, each holding one byte of each sensor (RAW16 for colour heads).
In Point Grey's little-endian mode the low byte is the right sensor and the
high byte the left one (as in Point Grey's libdc1394 stereo examples). Each
sensor image is a Bayer mosaic; the tile pattern is read from the camera's
BAYER_TILE_MAPPING register (0x1040) unless configured.

``capture()`` returns the newest frame whose own stamp is later than the
call (``newest_frame``: the DMA ring is drained, then polled until such a
frame arrives or ``capture_timeout_s`` passes), so a step never sees the
scene from before the arm's last move.

Frames come out unrectified (``StereoFrame.rectified`` False): the stereo
step rectifies with the calibration (``clutter_search.stereo.StereoRectifier``);
``rectify_frame`` does the same here for recordings and checks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from clutter_search.bayer import BAYER_PATTERNS as COLOUR_PATTERNS
from clutter_search.bayer import demosaic
from clutter_search.calibration import calibration_from_yaml
from clutter_search.interfaces import CameraError, CameraTimeout, StereoCalibration, StereoFrame

logger = logging.getLogger(__name__)

WIDTH, HEIGHT = 1024, 768

#: Values of ``BB2CaptureConfig.bayer_pattern`` (YYYY: a monochrome head).
BAYER_PATTERNS = (*COLOUR_PATTERNS, "YYYY")

# libdc1394-2 constants (dc1394/types.h, video.h, capture.h)
_VIDEO_MODE_FORMAT7_3 = 91
_COLOR_CODING_MONO16, _COLOR_CODING_RAW16 = 357, 362
_ISO_SPEED_400 = 2
_USE_RECOMMENDED = -3
_CAPTURE_FLAGS_DEFAULT = 0x04
_CAPTURE_POLICY_POLL = 673
#: DMA ring buffers: a free-running camera fills them and then drops new frames until one is given back
RING_BUFFERS = 4
_ON, _OFF = 1, 0
# Point Grey registers
_BAYER_TILE_MAPPING = 0x1040
_IMAGE_DATA_FORMAT = 0x1048  # bit 0: 1 = big endian (IIDC), 0 = Point Grey little endian


class Bumblebee2Error(CameraError):
    """No usable camera: library missing, no camera found, or capture failed."""


class Bumblebee2Timeout(Bumblebee2Error, CameraTimeout):
    """No fresh frame within ``capture_timeout_s``: the loop retries the capture."""

    def __init__(self, reason: str) -> None:
        CameraTimeout.__init__(self, reason)


def deinterleave(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a stereo frame into (left, right) sensor images.

    raw: HxW uint16 (little-endian mode: low byte right, high byte left), or
    HxWx2 uint8 bytes in transmission order. Returns two HxW uint8 arrays.
    """
    raw = np.asarray(raw)
    if raw.dtype == np.uint16 and raw.ndim == 2:
        return (raw >> 8).astype(np.uint8), (raw & 0xFF).astype(np.uint8)
    if raw.dtype == np.uint8 and raw.ndim == 3 and raw.shape[2] == 2:
        return np.ascontiguousarray(raw[..., 1]), np.ascontiguousarray(raw[..., 0])
    raise ValueError(f"raw stereo frame: expected HxW uint16 or HxWx2 uint8, got {raw.shape} {raw.dtype}")


def interleave(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The HxW uint16 frame a Bumblebee2 sends for sensor images left, right (HxW uint8)."""
    if left.shape != right.shape or left.dtype != np.uint8 or left.ndim != 2:
        raise ValueError(f"interleave: expected two HxW uint8 images, got {left.shape} and {right.shape}")
    return (left.astype(np.uint16) << 8) | right.astype(np.uint16)


def rectify_frame(frame: StereoFrame, calib: StereoCalibration) -> StereoFrame:
    """The frame rectified with calib (cv2.stereoRectify, as the stereo step does)."""
    from clutter_search.stereo import StereoRectifier

    return StereoRectifier(calib).rectify(frame)


@dataclass(frozen=True)
class BB2CaptureConfig:
    """How to open the camera."""

    #: which camera, by its FireWire GUID; None: the first found
    guid: int | None = None
    #: top-left Bayer tile of the sensors (RGGB, GBRG, ...; YYYY: monochrome); None: read it from the camera
    bayer_pattern: str | None = None
    #: calib.yml for the ``calibration`` property; None: capture only
    calibration_path: str | None = None
    #: seconds ``capture`` waits for a frame taken after it was called before it fails (Bumblebee2Error)
    capture_timeout_s: float = 2.0
    #: a frame's stamp marks the end of its transfer; it must be this much later than the capture request so
    #: that its exposure began after it (1024x768x2 bytes take ~32 ms at 400 Mbit/s, plus the exposure), seconds
    transfer_margin_s: float = 0.05
    #: capture library: ``auto`` (PyCapture2 where importable, else libdc1394), ``libdc1394`` or ``pycapture2``
    backend: str = "auto"

    def __post_init__(self) -> None:
        if not self.capture_timeout_s > 0:
            raise ValueError(f"BB2CaptureConfig.capture_timeout_s: expected > 0 s, got {self.capture_timeout_s}")
        if not 0 <= self.transfer_margin_s < self.capture_timeout_s:
            raise ValueError(f"BB2CaptureConfig.transfer_margin_s: expected in [0, capture_timeout_s) s, "
                             f"got {self.transfer_margin_s}")
        if self.bayer_pattern is not None and self.bayer_pattern not in BAYER_PATTERNS:
            raise ValueError(f"BB2CaptureConfig.bayer_pattern {self.bayer_pattern!r}: expected one of "
                             f"{', '.join(BAYER_PATTERNS)} (or None: read from the camera)")


class _Frame(ctypes.Structure):
    # Leading fields of dc1394video_frame_t (libdc1394-2, dc1394/video.h), up to the frame's timestamp.
    _fields_ = [
        ("image", ctypes.POINTER(ctypes.c_ubyte)),
        ("size", ctypes.c_uint32 * 2),
        ("position", ctypes.c_uint32 * 2),
        ("color_coding", ctypes.c_int),
        ("color_filter", ctypes.c_int),
        ("yuv_byte_order", ctypes.c_uint32),
        ("data_depth", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("video_mode", ctypes.c_int),
        ("total_bytes", ctypes.c_uint64),
        ("image_bytes", ctypes.c_uint32),
        ("padding_bytes", ctypes.c_uint32),
        ("packet_size", ctypes.c_uint32),
        ("packets_per_frame", ctypes.c_uint32),
        # unix time in microseconds at which the frame was captured in the DMA ring
        ("timestamp", ctypes.c_uint64),
        ("frames_behind", ctypes.c_uint32),
    ]


class _CameraId(ctypes.Structure):
    _fields_ = [("unit", ctypes.c_uint16), ("guid", ctypes.c_uint64)]


class _CameraList(ctypes.Structure):
    _fields_ = [("num", ctypes.c_uint32), ("ids", ctypes.POINTER(_CameraId))]


def newest_frame(
    poll: Callable[[], tuple[np.ndarray, float] | None],
    timeout_s: float,
    *,
    after_s: float = 0.0,
    clock: Callable[[], float] = time.time,
    sleep: Callable[[float], None] = time.sleep,
    poll_interval_s: float = 0.002,
) -> tuple[np.ndarray, float]:
    """The newest frame ``poll`` yields that was taken after this call: (raw frame, its stamp in clock's seconds).

    A free-running camera fills its DMA ring and then drops new frames until
    a buffer is given back, so the ring holds the oldest frames, from before
    the arm's last move. Every waiting frame is dequeued (poll: the oldest
    waiting frame, or None); the newest is kept if its own stamp is more than
    ``after_s`` later than the moment of the call, otherwise the ring is
    polled again until such a frame arrives, or ``timeout_s`` passes
    (Bumblebee2Timeout).
    """
    called_s = clock()
    requested_s, deadline = called_s + after_s, called_s + timeout_s
    newest = None
    stale = 0
    while True:
        while (frame := poll()) is not None:
            if newest is not None:
                stale += 1
            newest = frame
        if newest is not None and newest[1] > requested_s:
            if stale:
                logger.debug("dropped %d older frames for one stamped %.3f s after the request", stale,
                             newest[1] - called_s)
            return newest
        remaining = deadline - clock()
        if remaining <= 0:
            latest = ("no frame at all" if newest is None
                      else f"the newest is stamped {newest[1] - called_s:+.3f} s from the request, "
                           f"more than +{after_s} s needed")
            raise Bumblebee2Timeout(f"no frame taken after the capture request within capture_timeout_s = "
                                    f"{timeout_s} s ({latest}); is the camera transmitting?")
        sleep(min(poll_interval_s, remaining))


def _load_libdc1394() -> ctypes.CDLL:
    names = [ctypes.util.find_library("dc1394"), "libdc1394.so.25", "libdc1394.so.22", "libdc1394.so"]
    errors = []
    for name in filter(None, names):
        try:
            return ctypes.CDLL(name)
        except OSError as exc:
            errors.append(str(exc))
    raise Bumblebee2Error("libdc1394 not found (install Debian's libdc1394-25, or Point Grey's PyCapture2): "
                          + "; ".join(errors or ["no candidates"]))


class _DC1394Camera:
    """A Bumblebee2 opened through libdc1394-2; ``grab()`` returns the raw HxW uint16 frame."""

    #: host clock of the frames' stamps (libdc1394 stamps them in unix time) and the poll loop's sleep
    clock = staticmethod(time.time)
    sleep = staticmethod(time.sleep)

    def __init__(self, config: BB2CaptureConfig) -> None:
        lib = self._lib = _load_libdc1394()
        lib.dc1394_new.restype = ctypes.c_void_p
        lib.dc1394_camera_new.restype = ctypes.c_void_p
        lib.dc1394_camera_new.argtypes = [ctypes.c_void_p, ctypes.c_uint64]
        camera_only = ("dc1394_capture_stop", "dc1394_camera_free")
        for fn in ("dc1394_video_set_iso_speed", "dc1394_video_set_mode", "dc1394_video_set_transmission",
                   "dc1394_memory_load", *camera_only):
            getattr(lib, fn).argtypes = [ctypes.c_void_p] + ([ctypes.c_int] if fn not in camera_only else [])
        self._ctx = lib.dc1394_new()
        if not self._ctx:
            raise Bumblebee2Error("libdc1394: dc1394_new failed (no FireWire driver /dev/fw*?)")
        cams = ctypes.POINTER(_CameraList)()
        found = lib.dc1394_camera_enumerate(ctypes.c_void_p(self._ctx), ctypes.byref(cams)) == 0
        if not found or not cams or cams.contents.num == 0:
            lib.dc1394_free(ctypes.c_void_p(self._ctx))
            raise Bumblebee2Error("libdc1394: no FireWire camera found (is the Bumblebee2 plugged in and powered?)")
        guids = [cams.contents.ids[i].guid for i in range(cams.contents.num)]
        lib.dc1394_camera_free_list(cams)
        guid = config.guid if config.guid is not None else guids[0]
        if guid not in guids:
            raise Bumblebee2Error(f"libdc1394: camera guid {guid:#x} not found; present: {[hex(g) for g in guids]}")
        self._cam = lib.dc1394_camera_new(ctypes.c_void_p(self._ctx), guid)
        if not self._cam:
            raise Bumblebee2Error(f"libdc1394: cannot open camera {guid:#x}")
        cam = ctypes.c_void_p(self._cam)
        self.bayer_pattern = config.bayer_pattern or self._read_bayer_pattern()
        coding = _COLOR_CODING_MONO16 if self.bayer_pattern == "YYYY" else _COLOR_CODING_RAW16
        steps = [
            ("memory_load", lambda: lib.dc1394_memory_load(cam, 0)),
            ("little-endian mode", lambda: lib.dc1394_set_control_register(
                cam, ctypes.c_uint64(_IMAGE_DATA_FORMAT), ctypes.c_uint32(0x80000000))),
            ("iso speed", lambda: lib.dc1394_video_set_iso_speed(cam, _ISO_SPEED_400)),
            ("Format7 mode 3", lambda: lib.dc1394_video_set_mode(cam, _VIDEO_MODE_FORMAT7_3)),
            ("Format7 ROI", lambda: lib.dc1394_format7_set_roi(
                cam, _VIDEO_MODE_FORMAT7_3, coding, _USE_RECOMMENDED, 0, 0, WIDTH, HEIGHT)),
            ("capture setup", lambda: lib.dc1394_capture_setup(cam, RING_BUFFERS, _CAPTURE_FLAGS_DEFAULT)),
            ("transmission", lambda: lib.dc1394_video_set_transmission(cam, _ON)),
        ]
        for what, call in steps:
            err = call()
            if err != 0:
                self.close()
                raise Bumblebee2Error(f"libdc1394: {what} failed (error {err})")
        logger.info("Bumblebee2 %#x open: Format7 mode 3, %dx%d, Bayer %s", guid, WIDTH, HEIGHT, self.bayer_pattern)

    def _read_bayer_pattern(self) -> str:
        value = ctypes.c_uint32()
        err = self._lib.dc1394_get_control_register(
            ctypes.c_void_p(self._cam), ctypes.c_uint64(_BAYER_TILE_MAPPING), ctypes.byref(value))
        if err != 0:
            raise Bumblebee2Error("libdc1394: cannot read BAYER_TILE_MAPPING; set bayer_pattern in the config")
        return value.value.to_bytes(4, "big").decode("ascii", errors="replace")

    def poll(self) -> tuple[np.ndarray, float] | None:
        """The oldest frame waiting in the DMA ring (copied, its buffer given back) and its stamp, or None.

        Returns (HxW uint16 raw frame, the frame's own capture time in unix seconds).
        """
        frame = ctypes.POINTER(_Frame)()
        err = self._lib.dc1394_capture_dequeue(ctypes.c_void_p(self._cam), _CAPTURE_POLICY_POLL, ctypes.byref(frame))
        if err != 0:
            raise Bumblebee2Error(f"libdc1394: capture failed (error {err})")
        if not frame:
            return None
        try:
            f = frame.contents
            w, h = int(f.size[0]), int(f.size[1])
            data = np.ctypeslib.as_array(f.image, shape=(h * w * 2,)).copy()
            stamp_s = f.timestamp * 1e-6
        finally:
            self._lib.dc1394_capture_enqueue(ctypes.c_void_p(self._cam), frame)
        return data.view("<u2").reshape(h, w), stamp_s

    def close(self) -> None:
        if getattr(self, "_cam", None):
            cam = ctypes.c_void_p(self._cam)
            self._lib.dc1394_video_set_transmission(cam, _OFF)
            self._lib.dc1394_capture_stop(cam)
            self._lib.dc1394_camera_free(cam)
            self._cam = None
        if getattr(self, "_ctx", None):
            self._lib.dc1394_free(ctypes.c_void_p(self._ctx))
            self._ctx = None


class _PyCapture2Camera:
    """A Bumblebee2 through Point Grey's PyCapture2 (FlyCapture2) where installed."""

    def __init__(self, config: BB2CaptureConfig) -> None:
        import PyCapture2  # noqa: N813 - vendor module name

        bus = PyCapture2.BusManager()
        if bus.getNumOfCameras() == 0:
            raise Bumblebee2Error("PyCapture2: no camera found")
        self._cam = PyCapture2.Camera()
        self._cam.connect(bus.getCameraFromIndex(0))
        settings = PyCapture2.Format7ImageSettings(3, 0, 0, WIDTH, HEIGHT, PyCapture2.PIXEL_FORMAT.RAW16)
        info, ok = self._cam.validateFormat7Settings(settings)
        if not ok:
            raise Bumblebee2Error("PyCapture2: Format7 mode 3 RAW16 1024x768 not accepted")
        self._cam.setFormat7ConfigurationPacket(info.recommendedBytesPerPacket, settings)
        self._cam.writeRegister(_IMAGE_DATA_FORMAT, 0x80000000)
        self.bayer_pattern = (config.bayer_pattern
                              or self._cam.readRegister(_BAYER_TILE_MAPPING).to_bytes(4, "big").decode())
        # Keep only the newest image, and let retrieveBuffer return at once (an Fc2error) when none is waiting:
        # the wait for a fresh frame is newest_frame's, bounded by capture_timeout_s.
        self._cam.setConfiguration(numBuffers=RING_BUFFERS, grabMode=PyCapture2.GRAB_MODE.DROP_FRAMES,
                                   grabTimeout=0)
        self._no_image = PyCapture2.Fc2error
        self._cam.startCapture()

    #: FlyCapture2 stamps images with the host's unix time
    clock = staticmethod(time.time)
    sleep = staticmethod(time.sleep)

    def poll(self) -> tuple[np.ndarray, float] | None:
        """The newest frame not yet retrieved and its stamp (unix seconds), or None (as ``_DC1394Camera.poll``)."""
        try:
            image = self._cam.retrieveBuffer()
        except self._no_image:
            return None
        stamp = image.getTimeStamp()
        data = np.array(image.getData(), dtype=np.uint8)
        return data.view("<u2").reshape(image.getRows(), image.getCols()), stamp.seconds + stamp.microSeconds * 1e-6

    def close(self) -> None:
        self._cam.stopCapture()
        self._cam.disconnect()


class Bumblebee2:
    """The real stereo head: a :class:`clutter_search.interfaces.StereoCamera`."""

    def __init__(self, config: BB2CaptureConfig | None = None) -> None:
        self.config = config or BB2CaptureConfig()
        path = self.config.calibration_path
        self._calibration = calibration_from_yaml(path) if path else None
        self._device = self._open(self.config)

    @staticmethod
    def _open(config: BB2CaptureConfig):
        if config.backend in ("auto", "pycapture2"):
            try:
                return _PyCapture2Camera(config)
            except ImportError:
                if config.backend == "pycapture2":
                    raise Bumblebee2Error("PyCapture2 is not installed") from None
        if config.backend not in ("auto", "libdc1394"):
            raise Bumblebee2Error(f"backend {config.backend!r}: expected auto, libdc1394 or pycapture2")
        return _DC1394Camera(config)

    @property
    def calibration(self) -> StereoCalibration:
        if self._calibration is None:
            raise Bumblebee2Error("no calibration: set BB2CaptureConfig.calibration_path (clutter-search calibrate)")
        return self._calibration

    def capture_raw(self) -> tuple[np.ndarray, float]:
        """The newest raw HxW uint16 stereo frame taken after this call, and its stamp (unix seconds).

        Bumblebee2Error when none arrives within ``capture_timeout_s``. The
        loop captures only after the arm's action has returned, so the frame
        shows the scene after the last move.
        """
        d = self._device
        return newest_frame(d.poll, self.config.capture_timeout_s, after_s=self.config.transfer_margin_s,
                            clock=d.clock, sleep=d.sleep)

    def capture(self) -> StereoFrame:
        raw, stamp = self.capture_raw()
        left, right = deinterleave(raw)
        pattern = self._device.bayer_pattern
        if pattern == "YYYY":
            return StereoFrame(left, right, stamp)
        return StereoFrame(demosaic(left, pattern), demosaic(right, pattern), stamp)

    def close(self) -> None:
        """Stop the transmission and free the camera; a second call does nothing."""
        if self._device is not None:
            self._device.close()
            self._device = None

    def __enter__(self) -> Bumblebee2:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

