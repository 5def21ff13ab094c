"""A picture of a simulated scene: the left camera image with a small top view beside it."""

from __future__ import annotations

import math

import cv2
import numpy as np

from clutter_search.sim.world import SimWorld

_VISIBLE = (130, 215, 120)
_HIDDEN = (120, 120, 240)


def top_view(world: SimWorld, height_px: int = 480, margin_m: float = 0.06) -> np.ndarray:
    """Top view of the shelf (HxWx3 uint8 BGR): walls, object footprints
    (green visible, red hidden), the rays bounding the left camera's view."""
    shelf = world.shelf
    cam = world.cam2shelf[:3, 3]
    y_min = -2.5 * margin_m
    y_max = shelf.depth_m + margin_m
    x_min, x_max = -margin_m, shelf.width_m + margin_m
    scale = height_px / (y_max - y_min)
    width_px = int(round((x_max - x_min) * scale))
    img = np.full((height_px, width_px, 3), 250, np.uint8)

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round((x - x_min) * scale)), int(round((y_max - y) * scale))

    cv2.rectangle(img, px(0, shelf.depth_m), px(shelf.width_m, 0), (200, 200, 200), -1)
    cv2.rectangle(img, px(0, shelf.depth_m), px(shelf.width_m, 0), (90, 90, 90), 2)
    # field of view of the left camera
    w, _ = world.camera.config.image_size
    half = math.atan2(w / 2, world.camera.config.focal_px)
    for sign in (-1, 1):
        ray = np.array([math.sin(sign * half), math.cos(sign * half)])
        start = cam[:2] + ray * (y_min - cam[1]) / ray[1]
        end = cam[:2] + ray * (y_max - cam[1]) / ray[1]
        cv2.line(img, px(*start), px(*end), (150, 150, 150), 1, cv2.LINE_AA)
    cv2.putText(img, f"camera {-cam[1]:.2f} m in front", (8, height_px - 30), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (40, 40, 40), 1, cv2.LINE_AA)
    truth = {t.key: t for t in world.ground_truth()}
    labels = []
    for key in world.instance_keys():
        if not world.in_shelf(key):
            continue
        obj = world.object_type(key)
        pose = world.pose_shelf(key)
        if obj.shape == "box":
            hw, hd = 0.5 * obj.size_m[0], 0.5 * obj.size_m[1]
            corners = np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]])
            pts = corners @ pose[:2, :2].T + pose[:2, 3]
            poly = np.array([px(*q) for q in pts], np.int32)
        else:
            r = 0.5 * obj.size_m[0]
            a = np.linspace(0, 2 * math.pi, 32, endpoint=False)
            poly = np.array([px(pose[0, 3] + r * math.cos(t), pose[1, 3] + r * math.sin(t)) for t in a], np.int32)
        colour = _VISIBLE if truth[key].visible_fraction > 0 else _HIDDEN
        cv2.fillPoly(img, [poly], colour, cv2.LINE_AA)
        cv2.polylines(img, [poly], True, (30, 30, 30), 1, cv2.LINE_AA)
        labels.append((obj.name.split("_")[0], poly.mean(axis=0)))
    for text, (cx, cy) in labels:  # after all shapes, so no footprint covers a label
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        org = (int(cx - tw / 2), int(cy + th / 2))
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (10, 10, 10), 1, cv2.LINE_AA)
    cv2.putText(img, "top view", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.putText(img, "green: visible  red: hidden", (8, height_px - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (40, 40, 40), 1, cv2.LINE_AA)
    return img


def scene_picture(world: SimWorld, height_px: int = 480) -> np.ndarray:
    """Left image scaled to ``height_px`` rows, with the top view beside it (BGR uint8)."""
    left = world.camera.render("left").bgr
    scale = height_px / left.shape[0]
    left = cv2.resize(left, (int(round(left.shape[1] * scale)), height_px), interpolation=cv2.INTER_AREA)
    top = top_view(world, height_px)
    gap = np.full((height_px, 6, 3), 255, np.uint8)
    return np.hstack([left, gap, top])
