"""Real-camera effects of the simulated Bumblebee2, each a documented post-process with its own switch.

The ideal simulated camera (every effect off, the default) renders an exact
pinhole image, adds Gaussian read noise and nothing else; its images are the
ones every seeded episode has always seen. A real Bumblebee2 in a fridge
differs in five ways, each modelled here:

- **lamp** (per scene): the fridge lamp's brightness differs from the light the
  database was taken in. TinyRenderer's diffuse coefficient is scaled by a
  factor drawn uniformly from ``[1 - lamp_spread, 1 + lamp_spread]``, seeded by
  the scene's name, so one scene always gets the same lamp.
- **defocus** (per view): a Gaussian blur of ``defocus_sigma_px`` (pixels at
  1024 px image width; scaled with the width), the lens focused at another
  distance.
- **vignetting** (per view): brightness falls off toward the corners as
  ``1 - vignetting * (r / r_corner)^2`` (r from the image centre).
- **exposure** (per frame): the auto exposure and gain drift from frame to
  frame; both views of a frame (one shutter, one gain setting) are scaled by a
  factor drawn uniformly from ``[1 - exposure_drift, 1 + exposure_drift]``.
- **bayer** (per frame): each sensor records one colour per photosite through
  an RGGB filter; the read noise falls on those photosites, and the image is
  demosaiced by :func:`clutter_search.bayer.demosaic`, the function the real
  camera's driver uses.

Order, as the light goes: lamp (render) -> defocus -> vignetting (optics, kept
with the render) -> exposure gain -> Bayer mosaic -> read noise -> demosaic.
The database stays as it was built: model views are rendered without effects,
as a real database is taken in other light than the episode.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np

from clutter_search.bayer import demosaic, mosaic_from_bgr

if TYPE_CHECKING:
    from clutter_search.sim.camera import LightConfig

__all__ = ["EFFECT_NAMES", "CameraEffects"]

#: The switches, as ``--camera-effects`` names them.
EFFECT_NAMES = ("lamp", "defocus", "vignetting", "exposure", "bayer")

#: The filter tile of the simulated sensors.
BAYER_TILE = "RGGB"

#: Image width the defocus sigma is given at, pixels.
_DEFOCUS_REFERENCE_WIDTH_PX = 1024


@dataclass(frozen=True)
class CameraEffects:
    """Which real-camera effects the simulated Bumblebee2 shows, and how strongly (all off by default)."""

    #: Lamp brightness per scene: diffuse light scaled by a factor uniform in [1 - s, 1 + s]; 0: off.
    lamp_spread: float = 0.0
    #: Defocus blur, Gaussian standard deviation in pixels at 1024 px width; 0: off.
    defocus_sigma_px: float = 0.0
    #: Relative brightness lost in the image corners (quadratic in the radius); 0: off.
    vignetting: float = 0.0
    #: Per-frame exposure/gain drift: both views scaled by a factor uniform in [1 - d, 1 + d]; 0: off.
    exposure_drift: float = 0.0
    #: Record through an RGGB Bayer mosaic (read noise on the photosites) and demosaic as the hardware does.
    bayer: bool = False
    #: Seeds the exposure draws (the lamp draw is seeded by the scene's name, and this).
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("lamp_spread", "exposure_drift", "vignetting"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"CameraEffects.{name}: expected a fraction in [0, 1), got {value}")
        if not self.defocus_sigma_px >= 0.0:
            raise ValueError(f"CameraEffects.defocus_sigma_px: expected at least 0 pixels, got {self.defocus_sigma_px}")

    @classmethod
    def realistic(cls, names: tuple[str, ...] = EFFECT_NAMES, seed: int = 0) -> CameraEffects:
        """The named effects at the strengths of a real head in a fridge; the others off.

        Lamp +-25%, defocus 0.7 px, vignetting 25% in the corners, exposure +-20% per frame, Bayer RGGB.
        """
        unknown = sorted(set(names) - set(EFFECT_NAMES))
        if unknown:
            raise ValueError(f"camera effects {unknown}: expected some of {', '.join(EFFECT_NAMES)} (or all, none)")
        strengths = {"lamp": ("lamp_spread", 0.25), "defocus": ("defocus_sigma_px", 0.7),
                     "vignetting": ("vignetting", 0.25), "exposure": ("exposure_drift", 0.2),
                     "bayer": ("bayer", True)}
        return cls(seed=seed, **dict(strengths[n] for n in names))

    @classmethod
    def parse(cls, text: str, seed: int = 0) -> CameraEffects:
        """The effects of a ``--camera-effects`` value: ``all``, ``none``, or names joined by commas."""
        text = text.strip().lower()
        if text == "none":
            return cls(seed=seed)
        if text == "all":
            return cls.realistic(seed=seed)
        return cls.realistic(tuple(n.strip() for n in text.split(",") if n.strip()), seed)

    @property
    def names(self) -> tuple[str, ...]:
        """The switched-on effects, by name (empty: the ideal camera)."""
        on = {"lamp": self.lamp_spread > 0, "defocus": self.defocus_sigma_px > 0, "vignetting": self.vignetting > 0,
              "exposure": self.exposure_drift > 0, "bayer": self.bayer}
        return tuple(n for n in EFFECT_NAMES if on[n])

    def as_dict(self) -> dict:
        """JSON-ready fields (for run records)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    # -- the lamp: per scene ------------------------------------------------

    def lamp_factor(self, scene_name: str) -> float:
        """The scene's lamp brightness relative to the database's light (1.0 with the lamp effect off)."""
        if self.lamp_spread == 0.0:
            return 1.0
        rng = np.random.default_rng([zlib.crc32(scene_name.encode()), self.seed])
        return float(rng.uniform(1.0 - self.lamp_spread, 1.0 + self.lamp_spread))

    def scene_light(self, light: LightConfig, scene_name: str) -> LightConfig:
        """light with the scene's lamp brightness (the same object with the lamp effect off)."""
        if self.lamp_spread == 0.0:
            return light
        return replace(light, diffuse=light.diffuse * self.lamp_factor(scene_name))

    # -- the optics: per view, kept with the render -------------------------

    @property
    def changes_optics(self) -> bool:
        return self.defocus_sigma_px > 0.0 or self.vignetting > 0.0

    def optics(self, bgr: np.ndarray) -> np.ndarray:
        """HxWx3 uint8 view after defocus and vignetting (a new array; bgr is not changed)."""
        h, w = bgr.shape[:2]
        out = bgr
        if self.defocus_sigma_px > 0.0:
            sigma = self.defocus_sigma_px * w / _DEFOCUS_REFERENCE_WIDTH_PX
            out = cv2.GaussianBlur(out, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        if self.vignetting > 0.0:
            gain = _vignetting_gain(h, w, self.vignetting)
            out = cv2.multiply(out, gain, dtype=cv2.CV_8U, scale=1.0)
        return out if out is not bgr else bgr.copy()

    # -- the sensor: per frame ----------------------------------------------

    @property
    def changes_frames(self) -> bool:
        return self.exposure_drift > 0.0 or self.bayer

    def exposure_rng(self) -> np.random.Generator:
        """A fresh generator of the per-frame exposure draws."""
        return np.random.default_rng([self.seed, 0x45585030])  # a stream of its own, apart from the read noise

    def sensor(self, left: np.ndarray, right: np.ndarray, rng: np.random.Generator,
               noise: Callable[[np.ndarray], np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
        """Both HxWx3 uint8 views of one frame as the sensors record them: gain, mosaic, noise, demosaic.

        rng: the exposure stream (one draw per frame when exposure drifts);
        noise(img) -> noisy copy, or None for no read noise.
        """
        gain = float(rng.uniform(1.0 - self.exposure_drift, 1.0 + self.exposure_drift)) if self.exposure_drift else 1.0
        views = []
        for view in (left, right):
            if gain != 1.0:
                view = cv2.convertScaleAbs(view, alpha=gain)  # rounds and saturates, as an 8-bit ADC would
            if self.bayer:
                mosaic = mosaic_from_bgr(view, BAYER_TILE)
                view = demosaic(noise(mosaic) if noise is not None else mosaic, BAYER_TILE)
            elif noise is not None:
                view = noise(view)
            views.append(view if view is not left and view is not right else view.copy())
        return views[0], views[1]


@lru_cache(maxsize=4)
def _vignetting_gain(h: int, w: int, strength: float) -> np.ndarray:
    """HxWx3 float32 brightness factor: 1 at the centre, 1 - strength in the corners (read-only)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    gain = np.repeat((1.0 - strength * r2)[:, :, None], 3, axis=2).astype(np.float32)
    gain.flags.writeable = False
    return gain
