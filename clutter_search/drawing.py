"""Pictures for people: detections drawn on the image they were found in (the episode's step pictures and
``perception detect --show``), and the arm's next motion drawn on the top view (``run --step``)."""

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
        label = f"{det.object_name}#{det.instance} {det.view_angle_deg:.0f}deg" + (" BLOCKED" if blocked else "")
        cv2.putText(out, label, (u + 6, v - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 1.4,
                    colour, max(1, round(scale * 1.5)), cv2.LINE_AA)
    return out


#: BGR colour of a planned motion on the top view
_MAGENTA = (200, 40, 220)


def draw_motion(top_view: np.ndarray, path_px: np.ndarray, label: str, *, upscale: int = 2) -> np.ndarray:
    """A copy of the top view, upscale times larger, with a motion's path drawn as arrows and labelled.

    top_view: HxWx3 uint8 BGR grid picture (open front at the bottom).
    path_px: Nx2 (u, v) pixels of the path's points in top_view, in order
    (e.g. in front of the shelf, the touch, the end of a push). The last
    point is ringed; the label goes along the top. Returns
    (H * upscale)x(W * upscale)x3 uint8 BGR with a band for the label.
    """
    out = cv2.resize(top_view, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_NEAREST)
    band = np.full((28, out.shape[1], 3), 255, np.uint8)
    out = np.vstack([band, out])
    points = np.round(np.asarray(path_px, dtype=np.float64) * upscale + [0, band.shape[0]]).astype(np.int32)
    for a, b in zip(points[:-1], points[1:]):
        cv2.arrowedLine(out, tuple(int(v) for v in a), tuple(int(v) for v in b), _MAGENTA, 2, cv2.LINE_AA,
                        tipLength=min(0.3, 12.0 / max(1.0, float(np.linalg.norm(b - a)))))
    cv2.circle(out, tuple(int(v) for v in points[-1]), 7, _MAGENTA, 2, cv2.LINE_AA)
    cv2.putText(out, label, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (40, 40, 40), 1, cv2.LINE_AA)
    return out
