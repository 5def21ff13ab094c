"""Bayer colour filter mosaics: what a one-chip colour sensor records, and demosaicing it back to BGR.

The real Bumblebee2 (``hardware.bumblebee2``) and the simulated one
(``clutter_search.sim.camera_effects``) both go through these functions, so the
simulated camera's colour pipeline is the hardware's. A pattern names the
sensor's top-left 2x2 tile, row by row: ``RGGB`` reads R G / G B.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["BAYER_PATTERNS", "demosaic", "mosaic_from_bgr"]

# cv2 names a Bayer pattern by the second row's second and third pixels, so a
# sensor whose top-left 2x2 tile reads R G / G B is cv2's "BayerBG".
_CV2_BAYER = {
    "RGGB": cv2.COLOR_BayerBG2BGR,
    "BGGR": cv2.COLOR_BayerRG2BGR,
    "GRBG": cv2.COLOR_BayerGB2BGR,
    "GBRG": cv2.COLOR_BayerGR2BGR,
}

#: The colour tiles :func:`demosaic` and :func:`mosaic_from_bgr` know.
BAYER_PATTERNS = tuple(sorted(_CV2_BAYER))

_CHANNEL = {"B": 0, "G": 1, "R": 2}


def _checked(pattern: str) -> str:
    pattern = pattern.upper()
    if pattern not in _CV2_BAYER:
        raise ValueError(f"Bayer pattern {pattern!r}: expected one of {list(BAYER_PATTERNS)}")
    return pattern


def demosaic(mosaic: np.ndarray, pattern: str) -> np.ndarray:
    """HxWx3 uint8 BGR image of an HxW uint8 Bayer mosaic with top-left tile ``pattern`` (OpenCV bilinear)."""
    return cv2.cvtColor(mosaic, _CV2_BAYER[_checked(pattern)])


def mosaic_from_bgr(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """HxW uint8 Bayer mosaic that a sensor with tile ``pattern`` records of HxWx3 uint8 BGR (H, W even)."""
    pattern = _checked(pattern)
    out = np.empty(bgr.shape[:2], np.uint8)
    for k, colour in enumerate(pattern):
        r, c = divmod(k, 2)
        out[r::2, c::2] = bgr[r::2, c::2, _CHANNEL[colour]]
    return out
