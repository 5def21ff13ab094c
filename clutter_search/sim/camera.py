"""Simulated Bumblebee2 BB2-08S2 (3.8 mm lens) rendered with pybullet's TinyRenderer.

The two views are ideal pinholes with parallel optical axes, zero
distortion and identical intrinsics, so the calibration returned by
:attr:`SimBumblebee2.calibration` is exact and the pair is already rectified:
``x_right = x_left + T`` with ``T = (-baseline, 0, 0)``, and a point at depth
z has disparity ``f * B / z`` pixels.

OpenGL conventions (see :func:`gl_projection_from_K`): OpenCV's camera looks
along +z with y down, OpenGL's along -z with y up, and OpenCV puts pixel
centres at integer coordinates; the projection matrix folds all three in, so
a point projects to exactly ``K @ p / z`` in the rendered image.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pybullet as p

from clutter_search.calibration import calibration_from_yaml, calibration_to_yaml
from clutter_search.interfaces import StereoCalibration, StereoFrame
from clutter_search.sim.camera_effects import CameraEffects
from clutter_search.sim.sensor_noise import GaussianNoise

logger = logging.getLogger(__name__)

__all__ = [
    "Bumblebee2Config",
    "CameraStats",
    "LightConfig",
    "RenderResult",
    "SimBumblebee2",
    "calibration_from_yaml",
    "calibration_to_yaml",
    "gl_projection_from_K",
    "gl_view_from_cam2world",
    "render_view",
    "scene_state",
]

#: OpenCV camera axes -> OpenGL eye axes (x same, y and z flipped).
_CV2GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class LightConfig:
    """Scene lighting, shared by the scene and the model-view renders (TinyRenderer's light model)."""

    #: Unit-free vector toward the (distant) diffuse light, shelf frame, as TinyRenderer's ``lightDirection``.
    direction_shelf: tuple[float, float, float] = (-0.35, -1.0, 0.9)
    #: TinyRenderer's ambient, diffuse and specular coefficients.
    ambient: float = 0.55
    diffuse: float = 0.55
    specular: float = 0.0
    #: Cast shadows (TinyRenderer's shadow-map pass).
    shadow: bool = True
    #: Position of the vertical strip lamp whose mirror reflection washes out glossy faces
    #: (see :mod:`clutter_search.sim.glossy`), shelf frame, metres.
    lamp_xy_shelf_m: tuple[float, float] = (0.0, -0.55)
    #: Glossy faces wash out fully within this angle of the mirror direction ...
    glossy_full_deg: float = 0.75
    #: ... and not at all beyond this one (cosine falloff between): a 2-3 degree
    #: push, as in the thesis, brings the texture back.
    glossy_zero_deg: float = 2.0


@dataclass(frozen=True)
class Bumblebee2Config:
    """The simulated stereo head (use :meth:`at_resolution` to change the image size)."""

    #: (width, height) pixels.
    image_size: tuple[int, int] = (1024, 768)
    #: Focal length in pixels at ``image_size``.
    focal_px: float = 819.5
    #: Distance of the two optical centres, metres.
    baseline_m: float = 0.12
    #: Midpoint between the optical centres, shelf frame, metres (default: centred on the
    #: default 0.6 m wide compartment, 0.62 m in front of it, 0.17 m above its floor, so
    #: objects stand 0.6-1.0 m away); the rig looks along +y.
    rig_xyz_shelf_m: tuple[float, float, float] = (0.30, -0.62, 0.17)
    #: Downward tilt of the (parallel) optical axes, degrees.
    pitch_deg: float = 8.0
    #: Standard deviation of the sensor noise when noise is on, 8-bit levels
    #: (the model: :mod:`clutter_search.sim.sensor_noise`).
    noise_sigma_dn: float = 2.0
    #: Seeds the noise generator.
    noise_seed: int = 0
    #: Clip planes, metres.
    near_m: float = 0.05
    far_m: float = 8.0
    #: Real-camera effects (lamp, defocus, vignetting, exposure, Bayer; :mod:`clutter_search.sim.camera_effects`);
    #: all off by default: the ideal pinhole with read noise only.
    effects: CameraEffects = field(default_factory=CameraEffects)

    def at_resolution(self, width: int, height: int) -> Bumblebee2Config:
        """The same camera at another image size, focal length scaled with width."""
        return replace(self, image_size=(int(width), int(height)), focal_px=self.focal_px * width / self.image_size[0])

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 intrinsics, principal point at the image centre."""
        w, h = self.image_size
        return np.array([[self.focal_px, 0.0, (w - 1) / 2.0], [0.0, self.focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])

    def calibration(self) -> StereoCalibration:
        """Exact OpenCV calibration of the pair (zero distortion, R = I)."""
        return StereoCalibration(
            K1=self.K,
            D1=np.zeros(5),
            K2=self.K.copy(),
            D2=np.zeros(5),
            R=np.eye(3),
            T=np.array([-self.baseline_m, 0.0, 0.0]),
            image_size=self.image_size,
        )

    def left2shelf(self) -> np.ndarray:
        """4x4 float64: left camera (OpenCV axes) -> shelf frame."""
        pitch = math.radians(self.pitch_deg)
        z_axis = np.array([0.0, math.cos(pitch), -math.sin(pitch)])
        x_axis = np.array([1.0, 0.0, 0.0])
        y_axis = np.cross(z_axis, x_axis)
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([x_axis, y_axis, z_axis])
        pose[:3, 3] = np.asarray(self.rig_xyz_shelf_m) - 0.5 * self.baseline_m * x_axis
        return pose

    def right2shelf(self) -> np.ndarray:
        """4x4 float64: right camera -> shelf frame (left shifted by +B along its x)."""
        left = self.left2shelf()
        right = left.copy()
        right[:3, 3] = left[:3, 3] + self.baseline_m * left[:3, 0]
        return right


def gl_projection_from_K(K: np.ndarray, image_size: tuple[int, int], near_m: float, far_m: float) -> np.ndarray:
    """4x4 OpenGL projection reproducing the pinhole K in a WxH render.

    TinyRenderer samples pixel (i, r) at the integer point (i, r) of the
    OpenGL window (r counted from the bottom), and pybullet returns rows top
    first (v = H - 1 - r). Solving ``u = fx x/z + cx``, ``v = fy y/z + cy``
    for NDC at those sample points gives the principal-point terms below
    (checked against silhouettes in tests/test_sim_camera.py).
    """
    w, h = image_size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    n, f = near_m, far_m
    return np.array(
        [
            [2 * fx / w, 0.0, 1.0 - 2.0 * cx / w, 0.0],
            [0.0, 2 * fy / h, 2.0 * (cy + 1.0) / h - 1.0, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def gl_view_from_cam2world(cam2world: np.ndarray) -> np.ndarray:
    """4x4 OpenGL view matrix (world -> GL eye) of an OpenCV-axes camera pose."""
    return _CV2GL @ np.linalg.inv(cam2world)


@dataclass
class RenderResult:
    """One rendered view.

    bgr: HxWx3 uint8. z_m: HxW float32 metric depth along the optical axis
    (far plane where nothing was hit). seg: HxW int32 pybullet body unique
    id per pixel, -1 where nothing was hit.
    """

    bgr: np.ndarray
    z_m: np.ndarray
    seg: np.ndarray


def render_view(
    client: int,
    K: np.ndarray,
    image_size: tuple[int, int],
    cam2world: np.ndarray,
    light: LightConfig,
    shelf2world: np.ndarray,
    near_m: float = 0.05,
    far_m: float = 8.0,
) -> RenderResult:
    """Render one pinhole view with TinyRenderer (works in DIRECT mode)."""
    w, h = image_size
    view = gl_view_from_cam2world(cam2world)
    proj = gl_projection_from_K(K, image_size, near_m, far_m)
    light_dir = shelf2world[:3, :3] @ np.asarray(light.direction_shelf, float)
    _, _, rgba, depth, seg = p.getCameraImage(
        w,
        h,
        viewMatrix=view.T.reshape(-1).tolist(),
        projectionMatrix=proj.T.reshape(-1).tolist(),
        renderer=p.ER_TINY_RENDERER,
        lightDirection=light_dir.tolist(),
        lightColor=[1.0, 1.0, 1.0],
        lightDistance=3.0,
        shadow=int(light.shadow),
        lightAmbientCoeff=light.ambient,
        lightDiffuseCoeff=light.diffuse,
        lightSpecularCoeff=light.specular,
        physicsClientId=client,
    )
    rgba = np.asarray(rgba, np.uint8).reshape(h, w, 4)
    bgr = np.ascontiguousarray(rgba[:, :, 2::-1])
    d = np.asarray(depth, np.float64).reshape(h, w)
    z = (far_m * near_m / (far_m - (far_m - near_m) * d)).astype(np.float32)
    seg = np.asarray(seg, np.int64).reshape(h, w)
    seg = np.where(seg < 0, -1, seg & ((1 << 24) - 1)).astype(np.int32)
    return RenderResult(bgr, z, seg)


PostProcess = Callable[[RenderResult, np.ndarray], np.ndarray]


def scene_state(client: int) -> tuple:
    """Hashable snapshot of what can move in a client: per body its id, base pose and joint positions.

    Every body counts (objects, shelf, an arm...). Two equal snapshots render
    the same image: link poses follow from the base pose and the joints, and
    bodies added or removed change the ids. Visual shapes changed after
    creation (``changeVisualShape``) are not part of it; nothing changes them
    once a world is built.
    """
    states = []
    for i in range(p.getNumBodies(physicsClientId=client)):
        body = p.getBodyUniqueId(i, physicsClientId=client)
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
        n_joints = p.getNumJoints(body, physicsClientId=client)
        joints = p.getJointStates(body, range(n_joints), physicsClientId=client) if n_joints else ()
        states.append((body, *pos, *quat, tuple(s[0] for s in joints)))
    return tuple(states)


@dataclass
class CameraStats:
    """What a SimBumblebee2 has done so far (for benchmarks and evaluation records)."""

    #: Stereo captures, and TinyRenderer calls (each view of a new scene state is rendered once).
    captures: int = 0
    renders: int = 0
    #: Seconds spent rendering (getCameraImage, conversions, glossy washout) and adding noise.
    render_s: float = 0.0
    noise_s: float = 0.0


@dataclass
class SimBumblebee2:
    """The simulated stereo head: a :class:`clutter_search.interfaces.StereoCamera`.

    client: pybullet client id; shelf2world: 4x4 pose of the shelf frame;
    postprocess(render, cam2world) -> bgr: view-dependent effects (glossy
    washout) applied to each view before noise.

    Each view is rendered once per state of the scene: the camera keeps its
    last render of each view with the :func:`scene_state` and the view
    parameters it was made with, and renders again only when one of them
    changed. So the k frames of a step share one render per view and differ
    only by their sensor noise, and ground truth of the same state needs no
    render of its own. Cached results are read-only.
    """

    client: int
    config: Bumblebee2Config = field(default_factory=Bumblebee2Config)
    shelf2world: np.ndarray = field(default_factory=lambda: np.eye(4))
    light: LightConfig = field(default_factory=LightConfig)
    noise: bool = False
    postprocess: PostProcess | None = None

    def __post_init__(self) -> None:
        self._noise = GaussianNoise(self.config.noise_sigma_dn, self.config.noise_seed)
        self._exposure = self.config.effects.exposure_rng()
        self._renders: dict[str, tuple[Hashable, RenderResult]] = {}
        self.stats = CameraStats()

    @property
    def calibration(self) -> StereoCalibration:
        return self.config.calibration()

    @property
    def cam2shelf(self) -> np.ndarray:
        """4x4 float64: rectified left camera -> shelf."""
        return self.config.left2shelf()

    @property
    def noise_state(self) -> dict[str, Any]:
        """Where the sensor's random streams stand (read noise, and exposure drift when on); set it to continue."""
        state = {"camera_noise": self._noise.state}
        if self.config.effects.exposure_drift:
            state["camera_exposure"] = self._exposure.bit_generator.state
        return state

    @noise_state.setter
    def noise_state(self, value: dict[str, Any]) -> None:
        self._noise.state = value["camera_noise"]
        if "camera_exposure" in value:
            self._exposure.bit_generator.state = value["camera_exposure"]

    def render(self, which: str = "left") -> RenderResult:
        """The ``"left"`` or ``"right"`` view of the scene now, glossy washout and optics applied, no noise (read-only).

        Optics: the config's defocus and vignetting (``CameraEffects.optics``); the sensor's effects
        (exposure, Bayer, read noise) differ per frame and come in :meth:`capture`.
        """
        if which not in ("left", "right"):
            raise ValueError(f"view must be 'left' or 'right', got {which!r}")
        c = self.config
        cam2world = self.shelf2world @ (c.left2shelf() if which == "left" else c.right2shelf())
        key = (cam2world.tobytes(), c, self.light, self.postprocess, scene_state(self.client))
        cached = self._renders.get(which)
        if cached is not None and cached[0] == key:
            return cached[1]
        t0 = time.perf_counter()
        result = render_view(self.client, c.K, c.image_size, cam2world, self.light, self.shelf2world, c.near_m, c.far_m)
        if self.postprocess is not None:
            result.bgr = self.postprocess(result, cam2world)
        if c.effects.changes_optics:
            result.bgr = c.effects.optics(result.bgr)
        for array in (result.bgr, result.z_m, result.seg):
            array.flags.writeable = False
        self._renders[which] = (key, result)
        seconds = time.perf_counter() - t0
        self.stats.renders += 1
        self.stats.render_s += seconds
        logger.debug("rendered the %s view in %.3f s", which, seconds, extra={"render_s": seconds})
        return result

    def capture(self) -> StereoFrame:
        """Both views, BGR uint8, already rectified; with noise on, fresh noise on each.

        With the config's exposure or Bayer effects on, the views also get this frame's gain and go through
        the mosaic (``CameraEffects.sensor``).
        """
        t0 = time.perf_counter()
        left, right = self.render("left").bgr, self.render("right").bgr
        t1 = time.perf_counter()
        effects = self.config.effects
        if effects.changes_frames:
            left, right = effects.sensor(left, right, self._exposure, self._noise if self.noise else None)
        elif self.noise:
            left, right = self._noise(left), self._noise(right)
        else:
            left, right = left.copy(), right.copy()
        t2 = time.perf_counter()
        self.stats.captures += 1
        self.stats.noise_s += t2 - t1
        logger.debug("stereo capture %dx%d in %.3f s (noise %.3f s)", *self.config.image_size, t2 - t0, t2 - t1,
                     extra={"noise_s": t2 - t1})
        return StereoFrame(left=left, right=right, stamp_s=time.monotonic(), rectified=True)
