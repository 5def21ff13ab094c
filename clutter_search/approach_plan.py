"""The tool's straight way into the shelf and a push's waypoints: pure geometry that both arms use.

Frames: everything is in the ``shelf`` frame (x right, y into the shelf,
z up from the compartment floor; y = 0 is the open front), metres. Poses
are 4x4 ``tcp2shelf``; the tool's z axis (the cup's normal, along the rod)
points along the way the tool moves in, its x axis as close to straight
down as that allows.

A push (both :class:`~clutter_search.sim.arm.SimArm` and the real UR arm):
from the transit pose in front of the shelf (``transit_y_m``) to the
opening (``outside_y_m``), on to ``push_standoff_m`` before the contact
(``near``), touch along the approach, stroke along the push direction, then
back ``near`` -> ``outside`` -> ``transit`` and home. All of the approach
lies on one straight line through the contact, so the tool enters the shelf
only along it. Both arms may turn or tilt that line (``yaw_deg`` /
``pitch_deg``, the candidates of :func:`approach_candidates`, tried in one
order): the simulated arm takes the first that clears its collision model,
the real arm the first that passes its envelope and whole-path checks.

Neither arm moves blind into the shelf: the way in goes at move speed only
as far as the map knows it free (``free_to_m``, from
:mod:`clutter_search.approach_free`), then on to the pre-touch pose and the
touch at touch speed under contact detection (:func:`guard_distance_m`); a
contact met well before the expected face ends the action as ``blocked``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clutter_search.interfaces import ShelfGeometry

#: an approach must point into the shelf (+y) by more than this fraction of its length
MIN_INTO_SHELF = 0.1
#: the way a remove comes in before any candidate turns it: straight into the shelf (shelf frame, unit)
REMOVE_DIRECTION = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class ApproachSettings:
    """Where the tool waits in front of the shelf and how a push meets its contact (shelf frame, m).

    Held by both ``SimArmConfig`` and ``URArmConfig`` (``.approach``), so the
    simulated and the real arm plan the same waypoints.
    """

    #: shelf y of the transit poses in front of the opening, where the arm moves sideways, m
    transit_y_m: float = -0.12
    #: shelf y of the approach pose at the opening, m
    outside_y_m: float = -0.08
    #: the simulated creep goes this far past the point; touching nothing by then is a ``no_contact`` fault, m
    contact_search_m: float = 0.05
    #: pushes go no higher above the floor, so tall objects slide and turn instead of tipping; None: any height, m
    push_height_m: float | None = 0.04
    #: the push's approach creeps at push speed from this far before the contact point, m
    push_standoff_m: float = 0.04
    #: turns of the approach about the vertical, tried in this order (reaches the back corners), deg
    yaws_deg: tuple[float, ...] = (0.0, 15.0, -15.0, 30.0, -30.0)
    #: tilts of a push's approach above the horizontal, tried in this order for each yaw, deg
    pitches_deg: tuple[float, ...] = (0.0, -15.0, -30.0, 15.0)

    def __post_init__(self) -> None:
        if not self.transit_y_m <= self.outside_y_m < 0.0:
            raise ValueError(f"ApproachSettings: expected transit_y_m <= outside_y_m < 0 (in front of the opening), "
                             f"got {self.transit_y_m} and {self.outside_y_m}")
        for name in ("contact_search_m", "push_standoff_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ApproachSettings.{name}: expected > 0 m, got {getattr(self, name)}")
        if self.push_height_m is not None and not self.push_height_m > 0.0:
            raise ValueError(f"ApproachSettings.push_height_m: expected > 0 m or None, got {self.push_height_m}")
        for name in ("yaws_deg", "pitches_deg"):
            angles = getattr(self, name)
            if not (isinstance(angles, tuple) and angles and all(abs(a) < 90.0 for a in angles)):
                raise ValueError(f"ApproachSettings.{name}: expected a non-empty tuple of angles within +-90 deg, "
                                 f"got {angles!r}")


def approach_candidates(settings: ApproachSettings, *, pitch: bool) -> list[tuple[float, float]]:
    """(yaw_deg, pitch_deg) of the approaches to try, in order: each yaw with each tilt (without pitch: level)."""
    pitches = settings.pitches_deg if pitch else (0.0,)
    return [(yaw_deg, pitch_deg) for yaw_deg in settings.yaws_deg for pitch_deg in pitches]


@dataclass(frozen=True)
class ApproachPoses:
    """A straight approach to a point; 4x4 tcp2shelf poses on one line, the tool facing along it.

    direction: (3,) unit, the way the tool comes in. pitch_deg: its tilt above
    the horizontal as tried (0 for a level one). transit (in front of the
    shelf), outside (at the opening), near (gap_m before the point), at (the
    point), far (contact_search_m past it).
    """

    direction: np.ndarray
    pitch_deg: float
    transit: np.ndarray
    outside: np.ndarray
    near: np.ndarray
    at: np.ndarray
    far: np.ndarray


@dataclass(frozen=True)
class PushWaypoints:
    """A push's waypoints for the contact where it is expected (4x4 tcp2shelf poses).

    approach: the way in (its ``at`` is the contact, capped at push_height_m).
    stroke_direction: (3,) unit, the push direction with the approach's tilt
    (the stroke keeps the commanded heading even when the approach is
    turned). stroke_end: the tcp after distance_m from ``at``. retreat:
    near, outside, transit, the straight way out after the stroke (home follows).
    """

    approach: ApproachPoses
    stroke_direction: np.ndarray
    stroke_end: np.ndarray
    retreat: tuple[np.ndarray, np.ndarray, np.ndarray]


def tool_rotation(direction: np.ndarray) -> np.ndarray:
    """3x3 tcp orientation whose z axis (the cup's normal) points along direction.

    The tool x axis points as close to straight down (-z) as the direction
    allows, or along +y for a vertical direction.
    """
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([0.0, 0.0, -1.0]) if abs(z[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    x = ref - z * float(ref @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def tcp_pose(point, direction) -> np.ndarray:
    """4x4 tcp2shelf with the cup at point (3,) m facing along direction (3,), both shelf frame."""
    t = np.eye(4)
    t[:3, :3] = tool_rotation(np.asarray(direction, dtype=float))
    t[:3, 3] = point
    return t


def offset(tcp2shelf: np.ndarray, delta) -> np.ndarray:
    """A copy of the 4x4 pose tcp2shelf moved by delta (3,) m, shelf frame."""
    t = tcp2shelf.copy()
    t[:3, 3] += np.asarray(delta, dtype=float)
    return t


def turned(direction: np.ndarray, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """direction (3,) turned yaw_deg about shelf z, then (if pitch_deg) tilted to pitch_deg above the horizontal."""
    d = np.asarray(direction, dtype=float).copy()
    if yaw_deg:
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        d[:2] = [c * d[0] - s * d[1], s * d[0] + c * d[1]]
    if pitch_deg:
        horiz = np.array([d[0], d[1], 0.0]) / max(np.linalg.norm(d[:2]), 1e-9)
        d = math.cos(math.radians(pitch_deg)) * horiz + [0.0, 0.0, math.sin(math.radians(pitch_deg))]
    return d / np.linalg.norm(d)


def approach_poses(
    point: np.ndarray, d: np.ndarray, gap_m: float, settings: ApproachSettings, pitch_deg: float = 0.0
) -> ApproachPoses:
    """The poses of the straight approach to point (3,) m along d (3,) unit, both shelf frame.

    gap_m: how far before the point ``near`` stands. The transit and outside
    poses are where the line crosses transit_y_m and outside_y_m (or gap_m
    before the point, for a point nearer the front). Raises ValueError if d
    does not point into the shelf (d[1] <= MIN_INTO_SHELF).
    """
    if not d[1] > MIN_INTO_SHELF:
        raise ValueError(f"approach direction {np.round(d, 3).tolist()} does not point into the shelf")

    def along(y: float) -> np.ndarray:
        return point + d * (y - point[1]) / d[1]

    transit = tcp_pose(along(min(settings.transit_y_m, point[1] - gap_m)), d)
    outside = tcp_pose(along(min(settings.outside_y_m, point[1] - gap_m)), d)
    near = tcp_pose(point - d * gap_m, d)
    at = tcp_pose(point, d)
    far = tcp_pose(point + d * settings.contact_search_m, d)
    return ApproachPoses(d, pitch_deg, transit, outside, near, at, far)


def guard_distance_m(
    point: np.ndarray, d: np.ndarray, commanded: np.ndarray, gap_m: float, free_to_m: float | None
) -> float:
    """How far before point the approach's move-speed stretch ends, metres along d: the rest is guarded.

    point: (3,) m, where the approach ends (a face, a contact); d: (3,) unit,
    the approach as planned (a candidate may have turned or tilted it);
    commanded: (3,), the direction the action was asked along (the one the
    loop measured free_to_m on). gap_m: the pre-touch pose stands this far
    before point. free_to_m: metres along the commanded line's top view,
    from the opening, that the map knows free (``approach_free.free_to_m``);
    None: no map; ``math.inf``: everything known free, on any line. The
    fast stretch ends at the pre-touch pose if the map knows the way free
    that far, else where the free way ends (at the opening for None or for a
    candidate turned off the commanded heading, whose line the map was not
    asked about). Returns >= gap_m.
    """
    c = np.asarray(commanded, dtype=float)[:2]
    heading, measured = d[:2] / np.linalg.norm(d[:2]), c / np.linalg.norm(c)
    if free_to_m is None or (float(heading @ measured) < 1.0 - 1e-9 and not math.isinf(free_to_m)):
        free_to_m = 0.0
    # free_to_m is top-view distance; along a tilted d it is longer by 1 / |d_xy|
    free_along_m = max(0.0, free_to_m) / float(np.linalg.norm(d[:2]))
    return max(gap_m, float(point[1]) / float(d[1]) - free_along_m)


def push_point(contact: np.ndarray, settings: ApproachSettings) -> np.ndarray:
    """The contact (3,) m where the tool pushes: lowered to push_height_m (a tall object pushed high tips over)."""
    if settings.push_height_m is None:
        return contact
    return np.array([contact[0], contact[1], min(contact[2], settings.push_height_m)])


def push_waypoints(approach: ApproachPoses, u: np.ndarray, distance_m: float) -> PushWaypoints:
    """The push along u (3,) unit, shelf frame, distance_m past the planned approach's contact point."""
    stroke = turned(u, 0.0, approach.pitch_deg)
    return PushWaypoints(
        approach, stroke, offset(approach.at, stroke * distance_m), (approach.near, approach.outside, approach.transit)
    )


def plan_push_waypoints(
    contact: np.ndarray, direction: np.ndarray, distance_m: float, settings: ApproachSettings,
    yaw_deg: float = 0.0, pitch_deg: float = 0.0,
) -> PushWaypoints:
    """The push at contact (3,) m along direction (3,), both shelf frame, its approach turned and tilted.

    yaw_deg, pitch_deg: the candidate (0, 0: the straight, level approach).
    The simulated arm plans the same waypoints when it picks that candidate.
    Raises ValueError for a zero direction or an approach that does not
    point into the shelf.
    """
    norm = float(np.linalg.norm(direction))
    if not (math.isfinite(norm) and norm > 1e-9):
        raise ValueError(f"push direction {np.asarray(direction).tolist()} is not a direction")
    u = np.asarray(direction, dtype=float) / norm
    point = push_point(np.asarray(contact, dtype=float), settings)
    d = turned(u, yaw_deg, pitch_deg)
    return push_waypoints(approach_poses(point, d, settings.push_standoff_m, settings, pitch_deg), u, distance_m)


def crossing_outside_opening(points: np.ndarray, shelf: ShelfGeometry, margin_m: float = 0.0) -> np.ndarray | None:
    """The first point where the polyline points (N, 3) m, shelf frame, crosses y = 0 outside the opening.

    The opening is x in [0, width_m], z in [0, height_m], shrunk by margin_m
    on every side. None if every crossing of the front plane lies in it.
    """
    pts = np.asarray(points, dtype=float)
    for a, b in zip(pts[:-1], pts[1:]):
        if (a[1] <= 0.0) == (b[1] <= 0.0):
            continue
        x, _, z = a + (b - a) * (0.0 - a[1]) / (b[1] - a[1])
        if not (margin_m <= x <= shelf.width_m - margin_m and margin_m <= z <= shelf.height_m - margin_m):
            return np.array([x, 0.0, z])
    return None
