"""Sensor noise of the simulated camera: Gaussian read noise, rounded to 8-bit levels.

Model: each pixel and channel independently gets ``n ~ N(0, sigma^2)`` added
(in 8-bit levels, DN) and the result is rounded to the nearest level and
clipped to [0, 255]. A rendered image holds whole levels, so this is the
same as adding the integer ``k = round(n)``, whose distribution is the
discretised Gaussian ``P(k) = Phi((k + 1/2) / sigma) - Phi((k - 1/2) / sigma)``:
mean 0, standard deviation ``sqrt(sigma^2 + 1/12)`` DN before clipping.

Sampling: ``k`` comes from a 16-bit inverse-CDF table, so every probability
is exact to 2^-16 and levels rarer than that (beyond about 4.2 sigma) never
occur. The table is split in two bytes so most pixels need one random byte
and a 256-entry look-up (OpenCV's ``LUT``), and only the pixels whose first
byte falls where the CDF steps inside it (about 7% at sigma = 2) draw a
second byte; the sum is done in saturating uint8 arithmetic (add the
positive part, subtract the negative part). About 20 times cheaper than
float Gaussian noise on a 1024x768 colour image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["GaussianNoise"]

#: The largest sigma the tables support, DN (the offsets must fit a byte).
MAX_SIGMA_DN = 40.0


@dataclass(frozen=True)
class _Tables:
    #: (256,) uint8: positive / negative part of k for each first byte (0 where the second byte decides).
    pos1: np.ndarray
    neg1: np.ndarray
    #: (256,) uint8: 1 where the first byte alone does not decide k.
    ambiguous1: np.ndarray
    #: (65536,) uint8: positive / negative part of k for first byte * 256 + second byte.
    pos2: np.ndarray
    neg2: np.ndarray


def _tables(sigma_dn: float) -> _Tables:
    """The look-up tables of the discretised Gaussian with standard deviation sigma_dn (DN)."""
    k_max = int(math.ceil(6.0 * sigma_dn)) + 1
    ks = np.arange(-k_max, k_max + 1)
    cdf = np.array([0.5 * (1.0 + math.erf((k + 0.5) / (sigma_dn * math.sqrt(2.0)))) for k in ks])
    # k of each 16-bit value u: the first level whose CDF exceeds the centre of u's 2^-16 bin
    k16 = ks[np.minimum(np.searchsorted(cdf, (np.arange(1 << 16) + 0.5) / (1 << 16), side="right"), len(ks) - 1)]
    k2 = k16.reshape(256, 256)
    decided = k2[:, 0] == k2[:, -1]
    k1 = np.where(decided, k2[:, 0], 0)
    return _Tables(
        pos1=np.maximum(k1, 0).astype(np.uint8),
        neg1=np.maximum(-k1, 0).astype(np.uint8),
        ambiguous1=(~decided).astype(np.uint8),
        pos2=np.maximum(k16, 0).astype(np.uint8),
        neg2=np.maximum(-k16, 0).astype(np.uint8),
    )


class GaussianNoise:
    """Adds the module's rounded Gaussian noise to uint8 images, drawing from a seeded generator.

    sigma_dn: standard deviation of the Gaussian before rounding, 8-bit
    levels, in [0, MAX_SIGMA_DN] (0: no noise). seed: seeds the
    ``numpy.random.Generator``; the same seed gives the same noise sequence.
    """

    def __init__(self, sigma_dn: float, seed: int | None = 0) -> None:
        if not (0.0 <= sigma_dn <= MAX_SIGMA_DN):
            raise ValueError(f"noise sigma must be in [0, {MAX_SIGMA_DN}] DN, got {sigma_dn}")
        self.sigma_dn = float(sigma_dn)
        self._rng = np.random.default_rng(seed)
        self._tables = _tables(self.sigma_dn) if sigma_dn > 0.0 else None
        # work images of the last shape, reused: fresh multi-megabyte buffers cost page faults each call
        self._work: dict[str, np.ndarray] = {}

    def _buffer(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        buf = self._work.get(name)
        if buf is None or buf.shape != shape:
            buf = self._work[name] = np.empty(shape, np.uint8)
        return buf

    def _random_bytes(self, n: int) -> np.ndarray:
        """(n,) uint8 uniform: the generator's raw 64-bit words, 4x cheaper than integers(0, 256)."""
        return self._rng.bit_generator.random_raw(-(-n // 8)).view(np.uint8)[:n]

    def __call__(self, img: np.ndarray) -> np.ndarray:
        """A noisy copy of img (any shape, uint8); img itself is not changed."""
        if img.dtype != np.uint8:
            raise ValueError(f"noise is defined on uint8 images, got {img.dtype}")
        if self._tables is None:
            return img.copy()
        t = self._tables
        first = self._random_bytes(img.size).reshape(img.shape)
        pos = cv2.LUT(first, t.pos1, dst=self._buffer("pos", img.shape))
        neg = cv2.LUT(first, t.neg1, dst=self._buffer("neg", img.shape))
        ambiguous = cv2.LUT(first, t.ambiguous1, dst=self._buffer("ambiguous", img.shape))
        undecided = np.flatnonzero(ambiguous.view(bool))  # on bool, nonzero is 4x faster than on uint8
        if len(undecided):
            both = first.reshape(-1)[undecided].astype(np.intp) << 8 | self._random_bytes(len(undecided))
            pos.reshape(-1)[undecided] = np.take(t.pos2, both)
            neg.reshape(-1)[undecided] = np.take(t.neg2, both)
        out = cv2.add(img, pos)
        return cv2.subtract(out, neg, dst=out)
