"""Specular washout of glossy surfaces, applied to a rendered view.

TinyRenderer's Phong specular is too weak to hide a label, yet the thesis's
push exists because a glossy face at the mirror angle shows only the
reflected lamp. We model the fridge lamp as a long vertical strip at
``LightConfig.lamp_xy_shelf_m`` and post-process each render using its
segmentation mask, depth and the known object poses:

- Glossy box, vertical face: the face washes out as a whole when its normal
  lies within ``glossy_full_deg`` (azimuth) of the half vector between the
  directions from the face centre to the camera and to the lamp (the mirror
  angle of a vertical strip depends only on azimuth), fading out by a cosine
  to nothing at ``glossy_zero_deg``. Turning the object by more than
  ``glossy_zero_deg`` (2 deg by default) brings the texture back, the
  effect of the thesis's 2-3 degree push. Whole-face washout is a deliberate
  simplification of plastic wrap's broad, bright reflection.
- Glossy cylinder (bottles, jars): the same test per pixel with the surface
  normal, giving the familiar vertical highlight stripe.

The test is evaluated per camera, so the two stereo views differ as real
highlights do. Pixels are blended toward near-white (``_WHITE``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clutter_search.sim.camera import LightConfig, RenderResult
from clutter_search.sim.objects import ObjectType

_WHITE = 252.0
_MAX_BLEND = 1.0
#: Box faces are +x, -x, +y, -y in the object frame (top/bottom never wash out).
_BOX_FACES = (("right", 0, 1.0), ("left", 0, -1.0), ("back", 1, 1.0), ("front", 1, -1.0))


@dataclass(frozen=True)
class GlossyBody:
    """A glossy object in the world: body id, type and pose (4x4, object -> shelf)."""

    body_id: int
    obj: ObjectType
    pose_shelf: np.ndarray


def lobe_weight(angle_deg: np.ndarray | float, light: LightConfig) -> np.ndarray:
    """Washout weight in [0, 1] for the angle between a normal and the half vector."""
    a = np.abs(np.asarray(angle_deg, np.float64))
    full, zero = light.glossy_full_deg, light.glossy_zero_deg
    t = np.clip((a - full) / max(zero - full, 1e-9), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(math.pi * t))


def half_azimuth_rad(point_shelf: np.ndarray, cam_shelf: np.ndarray, light: LightConfig) -> np.ndarray:
    """Azimuth (rad, about shelf z from +x) of the mirror normal at points.

    point_shelf: Nx3 (or 3,) metres; cam_shelf: (3,) camera centre, metres.
    """
    pts = np.atleast_2d(point_shelf)[:, :2]
    to_cam = cam_shelf[:2] - pts
    to_lamp = np.asarray(light.lamp_xy_shelf_m, float) - pts
    h = (to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True)
         + to_lamp / np.linalg.norm(to_lamp, axis=1, keepdims=True))
    return np.arctan2(h[:, 1], h[:, 0])


def mirror_yaw_deg(
    x_m: float, y_m: float, z_m: float, cam_shelf: np.ndarray, light: LightConfig, face: str = "front"
) -> float:
    """Yaw (deg) that puts a box's vertical face centred at (x, y, z) at the mirror angle."""
    face_az = {"front": -90.0, "right": 0.0, "back": 90.0, "left": 180.0}[face]
    az = math.degrees(float(half_azimuth_rad(np.array([x_m, y_m, z_m]), np.asarray(cam_shelf, float), light)[0]))
    return (az - face_az + 180.0) % 360.0 - 180.0


def _angle_diff_deg(a_rad: np.ndarray, b_rad: np.ndarray) -> np.ndarray:
    return np.degrees(np.abs((a_rad - b_rad + math.pi) % (2 * math.pi) - math.pi))


def apply_washout(
    render: RenderResult,
    K: np.ndarray,
    cam2shelf: np.ndarray,
    bodies: list[GlossyBody],
    light: LightConfig,
) -> np.ndarray:
    """Return a copy of ``render.bgr`` (HxWx3 uint8) with glossy highlights."""
    out = None
    cam = cam2shelf[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for body in bodies:
        mask = render.seg == body.body_id
        if not mask.any():
            continue
        vs, us = np.nonzero(mask)
        z = render.z_m[vs, us].astype(np.float64)
        pts_cam = np.column_stack([(us - cx) / fx * z, (vs - cy) / fy * z, z])
        pts_shelf = pts_cam @ cam2shelf[:3, :3].T + cam2shelf[:3, 3]
        shelf2obj = np.linalg.inv(body.pose_shelf)
        pts_obj = pts_shelf @ shelf2obj[:3, :3].T + shelf2obj[:3, 3]
        weight = np.zeros(len(z))
        rot = body.pose_shelf[:3, :3]
        if rot[2, 2] < 0.95:  # tipped over: no vertical faces to reflect the strip lamp
            continue
        if body.obj.shape == "box":
            half = 0.5 * np.asarray(body.obj.size_m)
            q = pts_obj / half
            face_axis = np.argmax(np.abs(q), axis=1)
            for _, axis, sign in _BOX_FACES:
                n_obj = np.zeros(3)
                n_obj[axis] = sign
                centre_shelf = body.pose_shelf[:3, :3] @ (n_obj * half) + body.pose_shelf[:3, 3]
                n_shelf = rot @ n_obj
                if np.dot(n_shelf, cam - centre_shelf) <= 0:
                    continue
                angle = _angle_diff_deg(math.atan2(n_shelf[1], n_shelf[0]), half_azimuth_rad(centre_shelf, cam, light))
                w = float(lobe_weight(angle, light)[0])
                if w > 0:
                    on_face = (face_axis == axis) & (np.sign(q[np.arange(len(q)), axis]) == sign)
                    weight[on_face] = w
        else:
            hh = 0.5 * body.obj.size_m[2]
            side = np.abs(pts_obj[:, 2]) < hh - 1e-3
            n_obj = np.column_stack([pts_obj[:, 0], pts_obj[:, 1], np.zeros(len(z))])
            n_shelf = n_obj @ rot.T
            angle = _angle_diff_deg(np.arctan2(n_shelf[:, 1], n_shelf[:, 0]), half_azimuth_rad(pts_shelf, cam, light))
            weight = np.where(side, lobe_weight(angle, light), 0.0)
        if not np.any(weight > 0):
            continue
        if out is None:
            out = render.bgr.astype(np.float32)
        a = (_MAX_BLEND * weight)[:, None]
        out[vs, us] = out[vs, us] * (1.0 - a) + _WHITE * a
    if out is None:
        return render.bgr
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
