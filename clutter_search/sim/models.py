"""Model views of the simulated objects for the object database (thesis 4.0.6, 5.1.2).

Each view shows one object alone, its centre ``distance_m`` in front of
the scene camera (same intrinsics, pitch and lighting), rotated about its
vertical axis by the view angle (0 deg: front face toward the camera;
positive: counter-clockwise seen from above, as ObjectPlacement.yaw_deg).
Model views are taken in good conditions: no glossy washout, no noise.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable

import numpy as np
import pybullet as p

from clutter_search.sim.camera import Bumblebee2Config, LightConfig, render_view
from clutter_search.sim.meshes import create_textured_visual
from clutter_search.sim.objects import object_type

logger = logging.getLogger(__name__)

#: Margin (pixels) around the object's silhouette in the cropped views.
MODEL_MARGIN_PX = 8


def render_model_views(
    type_name: str,
    angles_deg: Iterable[float] = range(0, 360, 30),
    distance_m: float = 1.0,
    *,
    camera_config: Bumblebee2Config = Bumblebee2Config(),
    light: LightConfig = LightConfig(),
    margin_px: int = MODEL_MARGIN_PX,
) -> list[np.ndarray]:
    """Render ``type_name`` at each view angle: list of hxwx3 uint8 BGR crops
    (object plus ``margin_px``) on a plain background."""
    return [bgr for bgr, _ in render_model_silhouettes(type_name, angles_deg, distance_m, camera_config=camera_config,
                                                       light=light, margin_px=margin_px)]


def render_model_silhouettes(
    type_name: str,
    angles_deg: Iterable[float] = range(0, 360, 30),
    distance_m: float = 1.0,
    *,
    camera_config: Bumblebee2Config = Bumblebee2Config(),
    light: LightConfig = LightConfig(),
    margin_px: int = MODEL_MARGIN_PX,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """As :func:`render_model_views`, each crop with the object's silhouette in it:
    (hxwx3 uint8 BGR, hxw uint8 mask, 255 where the object's pixels are, else 0)."""
    obj = object_type(type_name)
    angles = [float(a) for a in angles_deg]
    client = p.connect(p.DIRECT)
    try:
        vis, tex = create_textured_visual(client, obj)
        body = p.createMultiBody(0, -1, vis, physicsClientId=client)
        p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=client)
        # camera: the scene camera's orientation, object centre on its optical axis
        cam2world = camera_config.left2shelf()
        cam2world[:3, 3] = -distance_m * cam2world[:3, 2]
        c = camera_config
        views = []
        for angle in angles:
            quat = p.getQuaternionFromEuler([0.0, 0.0, math.radians(angle)])
            p.resetBasePositionAndOrientation(body, [0, 0, 0], quat, physicsClientId=client)
            r = render_view(client, c.K, c.image_size, cam2world, light, np.eye(4), c.near_m, c.far_m)
            ys, xs = np.nonzero(r.seg == body)
            if len(xs) == 0:
                raise RuntimeError(f"{type_name}: object not in view at {distance_m} m")
            h, w = r.seg.shape
            x0, y0 = max(0, xs.min() - margin_px), max(0, ys.min() - margin_px)
            x1, y1 = min(w, xs.max() + 1 + margin_px), min(h, ys.max() + 1 + margin_px)
            mask = np.where(r.seg[y0:y1, x0:x1] == body, 255, 0).astype(np.uint8)
            views.append((np.ascontiguousarray(r.bgr[y0:y1, x0:x1]), mask))
        logger.debug("rendered %d model views of %s", len(views), type_name)
        return views
    finally:
        p.disconnect(physicsClientId=client)
