"""Detections drawn on the image they were found in: the episode's step pictures and ``perception detect --show``.

The top view's picture (map, objects, the next motion) is ``clutter_search.top_view``."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from clutter_search.interfaces import Detection, ObjectLocation

#: BGR colours: a located detection with nothing in front, a blocked one, one not located (no depth).
_GREEN = (60, 200, 60)
_RED = (40, 40, 230)
_YELLOW = (0, 200, 230)


def draw_detections(image: np.ndarray, items: Sequence[ObjectLocation | Detection]) -> np.ndarray:
    """A copy of ``image`` with each detection's quad, centroid, key, view angle and blocked flag drawn.

    image: HxWx3 uint8 BGR or HxW uint8 grey, the rectified left image the
    detections' pixel coordinates refer to. items: located detections
    (ObjectLocation: red and flagged BLOCKED when something stands in front,
    else green) or detections that were not located (Detection: yellow).
    Lines and text scale with the image width. Returns HxWx3 uint8 BGR.
    """
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    scale = max(out.shape[1] / 1024.0, 0.35)
    labels = []
    for item in items:
        located = isinstance(item, ObjectLocation)
        det = item.detection if located else item
        blocked = located and item.blocked
        colour = (_RED if blocked else _GREEN) if located else _YELLOW
        quad = np.asarray(det.quad_px, dtype=np.float64).reshape(-1, 2)
        if len(quad) >= 3 and np.all(np.isfinite(quad)):
            cv2.polylines(out, [np.round(quad).astype(np.int32)], True, colour, max(1, round(2 * scale)))
        u, v = (int(round(c)) for c in det.centroid_px)
        cv2.circle(out, (u, v), max(2, round(4 * scale)), colour, -1)
        text = f"{det.object_name}#{det.instance} {det.view_angle_deg:.0f}deg" + (" BLOCKED" if blocked else "")
        labels.append((text, (u, v), colour))
    draw_labels(out, labels, font_scale=0.5 * scale * 1.4)
    return out


def draw_labels(out: np.ndarray, labels: Sequence[tuple[str, tuple[float, float], tuple[int, int, int]]], *,
                font_scale: float = 0.45) -> list[tuple[int, int, int, int]]:
    """Each (text, (u, v) pixel, BGR colour) in a boxed label just above its point, in place; the boxes
    (x0, y0, x1, y1) pixels, in the order drawn.

    A label that would overlap one already drawn moves up until it does not
    (the points nearest the image's bottom, the front of a shelf, first), with
    a line back to its point. Text is dark on white, the box edged in the colour.
    """
    thickness = max(1, round(font_scale * 2))
    placed: list[tuple[int, int, int, int]] = []
    for text, (u, v), colour in sorted(labels, key=lambda item: -item[1][1]):
        u, v = int(round(u)), int(round(v))
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thickness)
        x0, y1 = int(np.clip(u - tw // 2, 0, max(0, out.shape[1] - tw - 6))), v - 9
        while any(x0 < b[2] and b[0] < x0 + tw + 6 and y1 - th - 6 < b[3] and b[1] < y1 for b in placed):
            y1 -= th + 8
        y1 = max(y1, th + 6)
        box = (x0, y1 - th - 6, x0 + tw + 6, y1)
        placed.append(box)
        if y1 < v - 9:
            cv2.line(out, (u, v - 5), (u, y1), colour, 1, cv2.LINE_AA)
        cv2.rectangle(out, box[:2], box[2:], (255, 255, 255), -1)
        cv2.rectangle(out, box[:2], box[2:], colour, thickness)
        cv2.putText(out, text, (x0 + 3, y1 - 4), cv2.FONT_HERSHEY_SIMPLEX, font_scale, (30, 30, 30), thickness,
                    cv2.LINE_AA)
    return placed
