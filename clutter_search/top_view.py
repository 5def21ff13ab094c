"""The step's top view for people, after the thesis's figures: the shelf seen from above, what was found where,
what is hidden, and what the arm does next (matplotlib, headless Agg).

Drawn in centimetres in the shelf frame (x from the compartment's left wall,
y from its open front into it): the cells in the thesis's colours (observed,
surface, hidden, not observed) with a legend, the compartment's outline, the
camera and its field of view, each recognised object's footprint at its
fitted yaw with its name and its number in the planner's order, unknown
segments outlined, and the next action (the approach to the object to
remove, or the push arrow). The result is what a person is shown for a step
(``images/stepNNN_grid.png``) and for ``run --step``'s next motion.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from clutter_search.episode_records import action_record, describe_action
from clutter_search.gridmap import STATE_COLOURS_BGR, CellState
from clutter_search.gridmap_occlusion import footprint_centre
from clutter_search.plotting import pyplot
from clutter_search.interfaces import Action, Clear, Done, ObjectLocation, Push, Remove, Segment

#: matplotlib colour of the next motion
MOTION_COLOUR = "#d62ad6"
#: matplotlib colour of a recognised object's footprint
FOOTPRINT_COLOUR = "gold"
#: what each cell colour means, in the legend's order
LEGEND = (
    (CellState.OBSERVED, "free: seen, nothing there"),
    (CellState.OBSTACLE, "surface seen"),
    (CellState.HIDDEN, "hidden: behind something"),
    (CellState.UNOBSERVED, "not observed"),
)


@dataclass(frozen=True)
class MapPicture:
    """The map's part of the picture: cell states, their size and the shelf, where the camera stood.

    states: (rows, cols) uint8 CellState, row 0 at the open front, column 0
    at the left wall; cell_m: a cell's side, m; width_m, depth_m: the
    compartment; camera_xy: (2,) shelf m; view_xy: (2, 2) unit directions of
    the image's left and right edges (None: not known).
    """

    states: np.ndarray
    cell_m: float
    width_m: float
    depth_m: float
    camera_xy: np.ndarray | None = None
    view_xy: np.ndarray | None = None


def motion_path(action: Action, locations: Sequence[ObjectLocation], segments: Sequence[Segment], *,
                push_distance_m: float, clear_point: Callable[[Segment], np.ndarray] | None) -> np.ndarray | None:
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
    """A few words for the picture's title: what the arm does next (``episode_records.describe_action``)."""
    if isinstance(action, Done):
        return f"done: {action.reason}"
    return f"next: {describe_action(action_record(action))}"


def _rgb(state: CellState) -> tuple[float, float, float]:
    b, g, r = STATE_COLOURS_BGR[state]
    return r / 255.0, g / 255.0, b / 255.0


def footprint_corners(point_shelf: np.ndarray, size_m: Sequence[float], yaw_rad: float) -> np.ndarray:
    """4x2 shelf x-y (m) of the base rectangle of an object whose front face's centre is point_shelf."""
    centre = footprint_centre(point_shelf, size_m, yaw_rad)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    half = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.array(size_m[:2]) / 2.0
    return half @ np.array([[c, s], [-s, c]]) + centre


def draw_top_view(scene: MapPicture, *, title: str, locations: Sequence[ObjectLocation] = (),
                  sizes: Mapping[str, Sequence[float] | None] | None = None,
                  yaw_of: Callable[[ObjectLocation], float] | None = None, segments: Sequence[Segment] = (),
                  motion_shelf: np.ndarray | None = None, order: Sequence[str] = ()) -> np.ndarray:
    """HxWx3 uint8 BGR picture of one step (see the module docstring).

    sizes: object name -> (width, depth, height) m, for footprints; yaw_of:
    a location's yaw in the shelf frame, rad; order: the keys in the
    planner's order (numbered on the picture); motion_shelf: Nx3 m, the next
    motion's path (``motion_path``).
    """
    from matplotlib.patches import Patch, Polygon, Rectangle

    plt = pyplot()

    cm = 100.0
    w, d = scene.width_m * cm, scene.depth_m * cm
    lut = np.array([_rgb(CellState(i)) for i in range(4)])
    fig, ax = plt.subplots(figsize=(9.6, 7.2), dpi=100)
    ax.imshow(lut[scene.states], origin="lower", extent=(0, scene.states.shape[1] * scene.cell_m * cm, 0,
                                                            scene.states.shape[0] * scene.cell_m * cm),
              interpolation="nearest")
    ax.add_patch(Rectangle((0, 0), w, d, fill=False, linewidth=2, edgecolor="0.15"))
    bottom = -12.0
    if scene.camera_xy is not None:
        cx, cy = np.asarray(scene.camera_xy) * cm
        # a camera far in front is marked at the bottom edge, its rays drawn from where it stands
        shown = max(cy, bottom + 3)
        ax.plot(cx, shown, marker="^", markersize=12, color="0.15", clip_on=False)
        where = "camera" if shown == cy else f"camera, {-cy:.0f} cm in front"
        ax.annotate(where, (cx, shown), xytext=(10, -4), textcoords="offset points", color="0.15")
        if scene.view_xy is not None:
            for direction in np.asarray(scene.view_xy):
                reach = (d - cy) / max(direction[1], 1e-3)
                ax.plot([cx, cx + direction[0] * reach], [cy, cy + direction[1] * reach], ":", color="0.35", lw=1)
    sizes = sizes or {}
    numbers = {key: n for n, key in enumerate(order, start=1)}
    for loc in locations:
        size = sizes.get(loc.detection.object_name)
        x, y = np.asarray(loc.point_shelf[:2], dtype=float) * cm
        if size is not None:
            corners = footprint_corners(loc.point_shelf, size, 0.0 if yaw_of is None else yaw_of(loc)) * cm
            ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor=FOOTPRINT_COLOUR, linewidth=2))
        label = loc.key if loc.key not in numbers else f"{numbers[loc.key]}. {loc.key}"
        ax.plot(x, y, "o", color="white", markeredgecolor="0.1", markersize=6)
        ax.annotate(label, (x, y), xytext=(0, -14), textcoords="offset points", ha="center", fontsize=8,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.3", "alpha": 0.9})
    for seg in segments:
        cells = np.asarray(seg.cells).reshape(-1, 2)
        if len(cells) == 0:
            continue
        mask = np.zeros(scene.states.shape, dtype=float)
        mask[cells[:, 0], cells[:, 1]] = 1.0
        ax.contour(mask, levels=[0.5], colors="orange", linewidths=1.5, origin="lower",
                   extent=(0, scene.states.shape[1] * scene.cell_m * cm, 0, scene.states.shape[0] * scene.cell_m * cm))
        cx, cy = np.asarray(seg.contact_shelf[:2], dtype=float) * cm
        ax.annotate(f"unknown {seg.segment_id}", (cx, cy), xytext=(4, 4), textcoords="offset points", fontsize=8,
                    color="darkorange")
    if motion_shelf is not None and len(motion_shelf) >= 2:
        path = np.asarray(motion_shelf, dtype=float)[:, :2] * cm
        for a, b in zip(path[:-1], path[1:]):
            ax.annotate("", xy=b, xytext=a, arrowprops={"arrowstyle": "-|>", "color": MOTION_COLOUR, "lw": 2.5})
    handles = [Patch(facecolor=_rgb(state), edgecolor="0.3", label=text) for state, text in LEGEND]
    handles += [Patch(facecolor="none", edgecolor=FOOTPRINT_COLOUR, label="object found: footprint at its fitted yaw"),
                Patch(facecolor="none", edgecolor="orange", label="unknown segment"),
                Patch(facecolor=MOTION_COLOUR, label="the arm's next motion")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=8, frameon=False)
    ax.set_xlim(-3, w + 3)
    ax.set_ylim(bottom, d + 3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm), from the left wall")
    ax.set_ylabel("y (cm), from the open front")
    ax.set_title(title, loc="left", fontsize=11)
    fig.tight_layout()
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    plt.close(fig)
    return np.ascontiguousarray(rgba[..., 2::-1])
