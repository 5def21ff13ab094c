"""Data types and protocols shared by every step of the search loop.

Frames and units (docs/architecture.md): metres and radians inside the code,
``cam`` is the rectified left camera (x right, y down, z forward), ``shelf``
has its origin at the front-left corner of the compartment floor (x right,
y into the shelf, z up). Transforms are 4x4 float64 arrays named ``A2B``.

Nothing here imports OpenCV or pybullet: planners and tests build these
types by hand.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np


class CalibrationError(ValueError):
    """A stereo calibration is malformed or does not fit the images."""


class ArmFault(RuntimeError):
    """The arm refused or aborted a command; the loop must stop commanding."""

    def __init__(self, reason: str, *, code: str = "fault") -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = code


class CameraError(RuntimeError):
    """The camera gave no usable frame; the loop ends the episode cleanly (status from ``code``)."""

    def __init__(self, reason: str, *, code: str = "camera_fault") -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = code


class CameraTimeout(CameraError):
    """No frame arrived within the camera's timeout; the loop retries the capture (``SearchConfig.camera_retries``)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason, code="timeout")


@dataclass(frozen=True)
class ShelfGeometry:
    """Inner size of one shelf compartment, metres, in the shelf frame.

    The compartment spans x in [0, width_m], y in [0, depth_m] (y = 0 is the
    open front), z in [0, height_m] above its floor.
    """

    width_m: float = 0.60
    depth_m: float = 0.40
    height_m: float = 0.30


# --------------------------------------------------------------------------
# Camera side
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class StereoCalibration:
    """OpenCV stereo calibration of a camera pair.

    K1, K2: 3x3 float64 intrinsics in pixels. D1, D2: distortion vectors
    (OpenCV order k1 k2 p1 p2 [k3 ...]). R (3x3), T (3,) map points from the
    left camera to the right camera (``x_right = R x_left + T``), T in metres.
    image_size: (width, height) in pixels.
    """

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int]

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T))


@dataclass(frozen=True)
class StereoFrame:
    """One stereo capture.

    left, right: HxWx3 uint8 BGR (or HxW uint8 grey) images, not rectified
    unless ``rectified`` is True. stamp_s: capture time, seconds (monotonic
    or epoch, per source).
    """

    left: np.ndarray
    right: np.ndarray
    stamp_s: float
    rectified: bool = False


@dataclass(frozen=True)
class DepthImage:
    """Metric depth in the rectified left camera.

    z_m: HxW float32 depth along the optical axis in metres, NaN where
    invalid. valid: HxW bool. K: 3x3 float64 intrinsics of the rectified left
    image that z_m is registered to.
    """

    z_m: np.ndarray
    valid: np.ndarray
    K: np.ndarray


@runtime_checkable
class StereoCamera(Protocol):
    """A stereo camera: the simulated or real Bumblebee2, or a replay."""

    @property
    def calibration(self) -> StereoCalibration: ...

    def capture(self) -> StereoFrame: ...


# --------------------------------------------------------------------------
# Perception results
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Detection:
    """One recognised object instance in the left image.

    quad_px: 4x2 float64 image corners of the matched model view (pixels,
    rectified left image). centroid_px: (u, v) mean of the inlier keypoints.
    view_angle_deg: the object's yaw relative to the camera's line of sight
    to it, degrees, in the model views' convention: from the recogniser, the
    best-matching view's angle (interpolated between neighbouring views);
    after localisation (``perception_cycle.PerceptionCycle``) the yaw fitted to the
    stereo points of the matched keypoints wherever that fit succeeds.
    source: which recogniser found it: ``"surf"`` (features; also SIFT or
    ORB) or ``"contour"`` (a texture-less object by its outline,
    ``contour_recognition``: no inliers, the quad the box of its placed
    model silhouette, hidden part included).
    """

    object_name: str
    instance: int
    view_angle_deg: float
    inliers: int
    quad_px: np.ndarray
    centroid_px: tuple[float, float]
    source: str = "surf"


@dataclass(frozen=True)
class ObjectLocation:
    """Where a detection lies in 3D and whether something stands in front.

    point_cam: (3,) metres in the cam frame at the descriptor centroid.
    point_shelf: (3,) metres in the shelf frame. blocked_gap_m: how much
    nearer than the object's surface the nearest thing in front of it is
    (0 when nothing is in front).
    """

    detection: Detection
    point_cam: np.ndarray
    point_shelf: np.ndarray
    blocked: bool
    blocked_gap_m: float = 0.0

    @property
    def key(self) -> str:
        """Stable id of the instance: ``name#instance``."""
        return f"{self.detection.object_name}#{self.detection.instance}"


@dataclass
class Observation:
    """What perception makes of one stereo frame (the one name for a frame's result).

    locations: the recognised instances that got a depth, localised and
    obstacle-checked; their instance numbers are per frame. cam2shelf: 4x4
    float64 rectified left camera -> shelf, used for localisation and the grid
    update. depth: metric depth in the rectified left camera (None if the
    frame had no usable disparity). image: HxWx3 uint8 BGR rectified left
    image the detections' pixel coordinates refer to. disparity_px: HxW
    float32 disparity of the rectified pair, NaN invalid. detections: every
    recognised instance, localised or not (those merely without depth stay).
    timings_s: seconds per perception stage, keys ending in ``_s``
    (``rectify_s``, ``disparity_s``, ``recognise_s``, ``localise_s``,
    ``total_s``); with parallel stages the sum exceeds ``total_s``.
    """

    locations: list[ObjectLocation]
    cam2shelf: np.ndarray
    depth: DepthImage | None = None
    image: np.ndarray | None = None
    disparity_px: np.ndarray | None = None
    detections: list[Detection] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


#: Perception of one frame: the search loop's view of ``perception_cycle.PerceptionCycle``.
Perceive = Callable[[StereoFrame], Observation]


@dataclass(frozen=True)
class Segment:
    """A connected obstacle region of the grid map that no known object explains.

    cells: Nx2 int (row, col) grid cells. contact_shelf: (3,) metres, the point
    on its camera-facing side to push. push_dir_shelf: (3,) unit vector of the
    push in the shelf frame. area_m2: its area in the top view. blocked_by:
    keys of the known objects in the arm's approach to the contact point
    (pushing now would shove them; see ``search_state``). face_shelf: (3,)
    metres, the camera-facing edge of the segment on the push line (where a
    removal's cup meets the thing), None if unknown. hides_m2: the hidden
    free area behind it in the top view (``gridmap_occlusion.area_behind_segments``).
    """

    segment_id: int
    cells: np.ndarray
    contact_shelf: np.ndarray
    push_dir_shelf: np.ndarray
    area_m2: float
    blocked_by: frozenset[str] = frozenset()
    face_shelf: np.ndarray | None = None
    hides_m2: float = 0.0


# --------------------------------------------------------------------------
# Planning
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class HiddenRegion:
    """Hidden shelf area that becomes visible once all its occluders are gone.

    occluders: keys (``name#instance``) of the known objects that cover it;
    empty for area hidden by something unknown or by the shelf itself.
    target_capacity_m2: the part of area_m2 that can hold the target's
    footprint (target mode; equals area_m2 when no target is set).
    """

    area_m2: float
    occluders: frozenset[str]
    target_capacity_m2: float | None = None


@dataclass(frozen=True)
class PlanObject:
    """A known object as the planners see it.

    blocked_by: keys of the objects that must go before this one can be
    reached (accessibility). remove_time_s: expected arm time to remove it.
    distance_m: from the camera, along its optical axis.
    """

    key: str
    name: str
    distance_m: float
    remove_time_s: float
    blocked_by: frozenset[str] = frozenset()


@dataclass(frozen=True)
class SearchState:
    """Everything a planner may use; built from perception by the loop.

    objects: the recognised, not yet removed objects. regions: the hidden
    area, grouped by occluder set. segments: unknown segments with their
    ids; pushed: ids of segments already pushed without revealing a known
    object; cleared: ids of segments whose removal was already tried (a
    segment left after that is not tried again). target: the object name
    searched for, or None to find all. smallest_footprint_m2: the smallest
    base area (top view) of an object sought (the target, or any known
    object): hidden area behind an unknown segment smaller than that cannot
    hold one.
    """

    objects: tuple[PlanObject, ...]
    regions: tuple[HiddenRegion, ...] = ()
    segments: tuple[Segment, ...] = ()
    pushed: frozenset[int] = frozenset()
    cleared: frozenset[int] = frozenset()
    target: str | None = None
    target_found: bool = False
    push_time_s: float = 8.0
    smallest_footprint_m2: float = 0.0


class ActionKind(StrEnum):
    """The kind of an action, as written in the log's ``action.kind`` and read by the report."""

    REMOVE = "remove"
    PUSH = "push"
    CLEAR = "clear"
    DONE = "done"


@dataclass(frozen=True)
class Remove:
    """Take the recognised object ``key`` (``name#instance``) out of the shelf."""

    kind: ClassVar[ActionKind] = ActionKind.REMOVE
    key: str


@dataclass(frozen=True)
class Push:
    """Push unknown segment ``segment_id`` so that a known object behind its face may turn and be recognised."""

    kind: ClassVar[ActionKind] = ActionKind.PUSH
    segment_id: int


@dataclass(frozen=True)
class Clear:
    """Take the unknown thing of a segment out of the shelf: it stands in front of known objects."""

    kind: ClassVar[ActionKind] = ActionKind.CLEAR
    segment_id: int


#: Object name handed to ``Arm.remove`` for a ``Clear``: nothing the database knows.
UNKNOWN_OBJECT = "unknown"


def segment_key(segment_id: int) -> str:
    """The blocker key of an unknown segment in ``PlanObject.blocked_by``: ``segment#<id>``."""
    return f"segment#{segment_id}"


@dataclass(frozen=True)
class Done:
    """End the episode: nothing known remains hidden, the target is found, or the step limit."""

    kind: ClassVar[ActionKind] = ActionKind.DONE
    reason: str = "nothing hidden remains"


Action = Remove | Push | Clear | Done

#: A removal planner (``planners.PLANNERS`` values): a pure function of the perceived state.
Planner = Callable[[SearchState], Action]


#: ``ActionResult.fault`` prefix (``"unreachable: <reason>"``) of an action refused before anything moved (out
#: of reach, refused by a check): the arm stands where it was, healthy; the loop counts a failed action
UNREACHABLE_FAULT = "unreachable"


@dataclass
class ActionResult:
    """What the arm reports after an action.

    contacts: names of bodies other than the handled one touched on the way.
    """

    ok: bool
    fault: str | None = None
    removed_count: int = 0
    duration_s: float = 0.0
    contacts: list[str] = field(default_factory=list)


@runtime_checkable
class Arm(Protocol):
    """A manipulator that removes and pushes: sim UR5e, real UR, dry run.

    remove: take out the thing whose camera-facing surface the cup meets at
    point_shelf, (3,) float64 metres in the shelf frame (a recognised
    object's ``ObjectLocation.point_shelf``, or a segment's face for a
    ``Clear``). name: the database name of the object there, or
    ``UNKNOWN_OBJECT`` for an unknown thing; arms that act on the place
    ignore it (the teleporting arm picks the instance by it). push: touch
    contact_shelf (3,) m moving along direction_shelf (3,), shelf frame,
    then push up to distance_m further.

    free_to_m: how far the way in is known free, metres along the top view
    of the straight approach (a remove's along shelf +y, a push's along
    direction_shelf) from the opening (``approach_free.free_to_m`` on the
    step's map); None: nothing is known (no map), the whole way in the shelf
    is guarded. Arms that move through the shelf go at move speed only that
    far and cover the rest to the pre-touch pose at touch speed under
    contact detection; a contact met before the expected face ends the
    action as ``blocked`` (not ok, nothing held, the arm home), not a fault.
    """

    def remove(self, point_shelf: np.ndarray, name: str, *, free_to_m: float | None = None) -> ActionResult: ...

    def push(
        self, contact_shelf: np.ndarray, direction_shelf: np.ndarray, distance_m: float, *,
        free_to_m: float | None = None,
    ) -> ActionResult: ...

    def home(self) -> None: ...

    def stop(self) -> None: ...


class Mapper(Protocol):
    """The grid-map side of a step: accumulate a step's frames, then build the planner's state."""

    def reset(self) -> None:
        """Start a fresh map for a new step."""

    def add(self, observation: Observation) -> None:
        """Add one frame's evidence."""

    def state(self, locations: Sequence[ObjectLocation], target: str | None) -> SearchState:
        """The SearchState for these (tracked) objects; ``pushed`` and ``cleared`` are left empty."""

    def stats(self) -> dict[str, Any]:
        """Map statistics for the log (cells observed, obstacle, hidden...)."""

    def free_to_m(self, point_shelf: np.ndarray, direction_shelf: np.ndarray) -> float | None:
        """Metres along the top view of the approach to point_shelf (3,) along direction_shelf (3,), shelf
        frame, from the opening, that this step's map knows free for the tool (``Arm.remove``'s free_to_m);
        None without a map."""

    def image(self) -> np.ndarray | None:
        """HxWx3 uint8 BGR picture of the map, or None."""

    def picture(self, title: str, locations: Sequence[ObjectLocation], motion_shelf: np.ndarray | None,
                segments: Sequence[Segment] = (), order: Sequence[str] = ()) -> np.ndarray | None:
        """HxWx3 uint8 BGR picture for a person: the map titled, the objects' footprints labelled (numbered
        by ``order``), the segments outlined, the next motion (Nx3 shelf metres) drawn; None without a map."""
