"""The step's top view for people: the grid map with a legend, a scale, the shelf, the camera, the objects found
and the arm's next motion.

Input is the map's own picture (``Mapper.image()``: one colour per cell
state, the open front at the bottom) and a function taking shelf x-y
metres to its pixels (``GridMapper.image_px``). The result is what a person
is shown for a step (``images/stepNNN_grid.png``): which objects were found
where, what is hidden, and what the arm does next.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import cv2
import numpy as np

from clutter_search.drawing import draw_labels
from clutter_search.gridmap import STATE_COLOURS_BGR, CellState
from clutter_search.interfaces import Action, Clear, Done, ObjectLocation, Push, Remove, Segment

#: BGR colours of the overlay: the next motion, object labels' text, the panel's text
MOTION_BGR = (200, 40, 220)
_TEXT = (30, 30, 30)
_WHITE = (255, 255, 255)
_FONT = cv2.FONT_HERSHEY_SIMPLEX

#: what each cell colour means, in the legend's order
LEGEND = (
    (CellState.OBSERVED, "free: seen, nothing there"),
    (CellState.OBSTACLE, "surface seen (an object's front)"),
    (CellState.HIDDEN, "hidden: behind something"),
    (CellState.UNOBSERVED, "not observed"),
)


def motion_path(action: Action, locations: Sequence[ObjectLocation], segments: Sequence[Segment], *,
                push_distance_m: float, clear_point: Callable[[Segment], np.ndarray]) -> np.ndarray | None:
    """Nx3 shelf points (metres) of the arm's path for action: from the open front to the touch (and on
    along a push); None for Done or an action whose object or segment is not among those given."""
    if isinstance(action, Remove):
        target = next((loc.point_shelf for loc in locations if loc.key == action.key), None)
        return None if target is None else _from_front(np.asarray(target, dtype=float))
    if isinstance(action, (Push, Clear)):
        seg = next((s for s in segments if s.segment_id == action.segment_id), None)
        if seg is None:
            return None
        if isinstance(action, Clear):
            return _from_front(np.asarray(clear_point(seg), dtype=float))
        contact = np.asarray(seg.contact_shelf, dtype=float)
        end = contact + np.asarray(seg.push_dir_shelf, dtype=float) * push_distance_m
        return np.vstack([_from_front(contact), end])
    return None


def _from_front(point: np.ndarray) -> np.ndarray:
    return np.array([[point[0], 0.0, point[2]], point])


def describe(action: Action) -> str:
    """A few words for the picture's title: what the arm does next."""
    match action:
        case Remove():
            return f"next: remove {action.key}"
        case Push():
            return f"next: push unknown segment {action.segment_id}"
        case Clear():
            return f"next: clear unknown segment {action.segment_id}"
        case Done():
            return f"done: {action.reason}"
    return str(action)


def annotate_top_view(top_view: np.ndarray, px_of: Callable[[np.ndarray], np.ndarray], *, title: str,
                      locations: Sequence[ObjectLocation], motion_shelf: np.ndarray | None, px_per_m: float,
                      camera_x_m: float | None = None, upscale: int = 2) -> np.ndarray:
    """The top view upscale times larger, with its shelf outline, objects, next motion, a title, legend, scale.

    top_view: HxWx3 uint8 BGR map picture. px_of: shelf x-y (..., 2) m ->
    (..., 2) pixels of top_view. locations: the step's tracked objects,
    labelled at their visible face. motion_shelf: Nx3 shelf metres
    (``motion_path``) drawn as arrows, or None. px_per_m: top_view pixels
    per metre, for the scale bar. camera_x_m: the camera's shelf x, marked
    below the open front. Returns an image with a title band on top, a
    camera band below and the legend on the right.
    """
    grid = cv2.resize(top_view, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_NEAREST)
    h, w = grid.shape[:2]
    top, bottom, side = 30, 34, 250
    out = np.full((top + h + bottom, w + side, 3), 255, np.uint8)
    out[top:top + h, :w] = grid
    cv2.rectangle(out, (0, top), (w - 1, top + h - 1), _TEXT, 2)  # the compartment's walls; the front below

    def px(xy: np.ndarray) -> np.ndarray:
        return np.asarray(px_of(np.asarray(xy, dtype=float)), dtype=float) * upscale + [0, top]

    if motion_shelf is not None and len(motion_shelf) >= 2:
        points = np.round(px(np.asarray(motion_shelf)[:, :2])).astype(int)
        for a, b in zip(points[:-1], points[1:]):
            length = max(1.0, float(np.linalg.norm(b - a)))
            cv2.arrowedLine(out, tuple(map(int, a)), tuple(map(int, b)), MOTION_BGR, 3, cv2.LINE_AA,
                            tipLength=min(0.3, 14.0 / length))
        cv2.circle(out, tuple(map(int, points[1])), 9, MOTION_BGR, 2, cv2.LINE_AA)
    _label_objects(out, [(loc.key, px(np.asarray(loc.point_shelf)[:2])) for loc in locations])
    if camera_x_m is not None:
        u = int(round(px(np.array([camera_x_m, 0.0]))[0]))
        y = top + h + 8
        cv2.fillConvexPoly(out, np.array([[u, y], [u - 9, y + 18], [u + 9, y + 18]], np.int32), _TEXT)
        cv2.putText(out, "camera (looking in)", (u + 14, y + 15), _FONT, 0.45, _TEXT, 1, cv2.LINE_AA)
    cv2.putText(out, "open front", (6, top + h + 22), _FONT, 0.45, _TEXT, 1, cv2.LINE_AA)
    cv2.putText(out, title, (6, 21), _FONT, 0.6, _TEXT, 1, cv2.LINE_AA)
    _legend(out, w + 12, top + 6, px_per_m * upscale)
    return out


def _label_objects(out: np.ndarray, labels: list[tuple[str, np.ndarray]]) -> None:
    """A dot at each face and its key in a box above it, kept clear of the others (``drawing.draw_labels``)."""
    for _, (u, v) in labels:
        cv2.circle(out, (int(round(u)), int(round(v))), 5, _WHITE, -1)
        cv2.circle(out, (int(round(u)), int(round(v))), 5, _TEXT, 1)
    draw_labels(out, [(key, (float(u), float(v)), _TEXT) for key, (u, v) in labels])


def _legend(out: np.ndarray, x: int, y: int, px_per_m: float) -> None:
    for state, text in LEGEND:
        cv2.rectangle(out, (x, y), (x + 18, y + 18), STATE_COLOURS_BGR[state], -1)
        cv2.rectangle(out, (x, y), (x + 18, y + 18), _TEXT, 1)
        cv2.putText(out, text, (x + 26, y + 14), _FONT, 0.42, _TEXT, 1, cv2.LINE_AA)
        y += 28
    cv2.arrowedLine(out, (x, y + 9), (x + 18, y + 9), MOTION_BGR, 3, cv2.LINE_AA, tipLength=0.5)
    cv2.putText(out, "the arm's next motion", (x + 26, y + 14), _FONT, 0.42, _TEXT, 1, cv2.LINE_AA)
    y += 28
    cv2.circle(out, (x + 9, y + 9), 5, _WHITE, -1)
    cv2.circle(out, (x + 9, y + 9), 5, _TEXT, 1)
    cv2.putText(out, "object found (its face)", (x + 26, y + 14), _FONT, 0.42, _TEXT, 1, cv2.LINE_AA)
    y += 40
    bar = int(round(0.1 * px_per_m))
    cv2.line(out, (x, y), (x + bar, y), _TEXT, 3)
    for end in (x, x + bar):
        cv2.line(out, (end, y - 6), (end, y + 6), _TEXT, 2)
    cv2.putText(out, "10 cm", (x + bar + 8, y + 5), _FONT, 0.45, _TEXT, 1, cv2.LINE_AA)
