"""Sensor noise of the simulated camera: Gaussian read noise added to 8-bit levels.

Model: each pixel and channel independently gets ``n ~ N(0, sigma^2)`` added
(in 8-bit levels, DN); the sum is clipped to [0, 255] and truncated to a
whole level (the conversion to uint8), so the noise the image shows has a
mean of -0.5 DN and a standard deviation of ``sqrt(sigma^2 + 1/12)`` DN
before clipping. These are exactly the draws and the arithmetic the camera
has always used (``img + rng.normal(0, sigma, img.shape)`` in float64), so a
seeded episode sees the same images as before; they are only computed with
less memory traffic: the standard normals are drawn into a kept buffer,
scaled, offset and clipped in place. docs/decisions.md says why a cheaper
generator with other draws was not taken.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GaussianNoise"]


class GaussianNoise:
    """Adds the module's Gaussian noise to uint8 images, drawing from a seeded generator.

    sigma_dn: standard deviation, 8-bit levels, at least 0 (0: no noise).
    seed: seeds the ``numpy.random.Generator``; the same seed gives the same
    noise sequence.
    """

    def __init__(self, sigma_dn: float, seed: int | None = 0) -> None:
        if not sigma_dn >= 0.0:
            raise ValueError(f"noise sigma must be at least 0 DN, got {sigma_dn}")
        self.sigma_dn = float(sigma_dn)
        self._rng = np.random.default_rng(seed)
        # the float64 work image of the last shape, reused: a fresh 19 MB buffer costs page faults each call
        self._work: np.ndarray | None = None

    @property
    def state(self) -> dict:
        """Where the noise stream stands: the generator's state, JSON-ready (a resumed episode sets it back)."""
        return self._rng.bit_generator.state

    @state.setter
    def state(self, value: dict) -> None:
        self._rng.bit_generator.state = value

    def __call__(self, img: np.ndarray) -> np.ndarray:
        """A noisy copy of img (any shape, uint8); img itself is not changed."""
        if img.dtype != np.uint8:
            raise ValueError(f"noise is defined on uint8 images, got {img.dtype}")
        if self.sigma_dn == 0.0:
            return img.copy()
        if self._work is None or self._work.shape != img.shape:
            self._work = np.empty(img.shape, np.float64)
        work = self._work
        # Generator.normal(0, s) is 0 + s * standard_normal(): the same draws, the same values.
        self._rng.standard_normal(out=work)
        work *= self.sigma_dn
        work += img
        np.clip(work, 0.0, 255.0, out=work)
        return work.astype(np.uint8)
