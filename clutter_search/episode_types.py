"""The search loop's public data: its settings (``SearchConfig``), an episode's summary (``EpisodeResult``,
also the log's end record) and what a live viewer is shown of a step (``StepView``).

``clutter_search.search`` runs the loop and re-exports these names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clutter_search.interfaces import ObjectLocation, Segment
from clutter_search.tracking import ObjectTracker, SegmentMatch


@dataclass(frozen=True)
class SearchConfig:
    """Settings of the search loop (the run's context — shelf, known names, devices — is passed apart)."""

    #: Observation frames per step; the grid evidence accumulates over them.
    frames: int = 3
    #: Actions before giving up (one more step observes, never acts).
    max_steps: int = 40
    #: Object name to find (target mode), or None to find every known object.
    target: str | None = None
    #: How far the arm pushes an unknown segment past the first touch, metres.
    push_distance_m: float = 0.02
    #: Pushes of one segment before it counts as pushed without result (the thesis pushed once).
    pushes_per_segment: int = 2
    #: A detection within this distance (shelf x-y, metres) of a tracked object of the same name is that object.
    track_radius_m: float = 0.06
    #: A segment whose contact point lies within this distance (shelf x-y, metres) of an earlier one is that one.
    pushed_radius_m: float = 0.05
    #: ... or that shares at least this fraction of its cells with it.
    pushed_overlap_min: float = 0.3
    #: ... or that lies at most this far off its viewing ray, degrees, ...
    pushed_bearing_deg: float = 2.5
    #: ... and at most this far from it in depth (shelf y, metres).
    pushed_depth_m: float = 0.10
    #: Failed removals of one object after which the planner is told it cannot be removed.
    max_remove_attempts: int = 2
    #: Write per-step pictures (left image with detections, grid map).
    save_images: bool = True
    #: Ground-truth matching: a detection within this distance (shelf x-y, metres) of an instance is it.
    truth_radius_m: float = 0.10
    #: Ground truth: an instance at least this fraction visible counts as visible in the step records.
    visible_fraction_min: float = 0.05
    #: Detections located more than this far outside the compartment (metres) are logged and ignored.
    scope_margin_m: float = 0.05
    #: Height above the floor at which the arm takes hold of an unknown thing it clears, metres.
    clear_height_m: float = 0.03
    #: Retakes of a frame after a camera timeout or a refused frame before the episode ends (status
    #: ``camera timeout`` or ``bad frames``).
    camera_retries: int = 2

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames must be at least 1, got {self.frames}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")
        if self.pushes_per_segment < 1:
            raise ValueError(f"pushes_per_segment must be at least 1, got {self.pushes_per_segment}")
        if self.camera_retries < 0:
            raise ValueError(f"camera_retries must be at least 0, got {self.camera_retries}")

    @property
    def segment_match(self) -> SegmentMatch:
        """When a segment is an earlier pushed or cleared one again."""
        return SegmentMatch(self.pushed_radius_m, self.pushed_bearing_deg, self.pushed_depth_m,
                            self.pushed_overlap_min)


@dataclass
class EpisodeResult:
    """Summary of one episode (also the ``end`` record).

    status: why it ended (done, target found, step limit, arm fault,
    camera timeout, bad frames, camera fault, camera ended, interrupted,
    error: ...); fault, fault_code: ``"<code>: <reason>"`` and the code of
    the arm or camera fault that ended it. steps: actions executed (removals,
    pushes and clears, failed ones included). clears: unknown things taken
    out of the way (planners.common, rule 4). found: tracked keys of every object recognised.
    contact_free_removals: removals whose result lists no contact;
    shelf_contact_free_removals (with ground truth): removals that touched
    no object standing in the shelf (contacts with removed objects, e.g. in
    the drop zone, do not count).
    removal_sequence: tracked keys in removal order. With ground truth:
    truth_found / truth_missed instance keys, removal_sequence_truth.
    """

    success: bool
    status: str
    found: list[str]
    removal_sequence: list[str]
    steps: int
    removals: int
    pushes: int
    wall_time_s: float
    clears: int = 0
    target: str | None = None
    failed_actions: int = 0
    contact_free_removals: int = 0
    shelf_contact_free_removals: int | None = None
    removal_sequence_truth: list[str | None] | None = None
    truth_found: list[str] | None = None
    truth_missed: list[str] | None = None
    false_detections: int | None = None
    fault: str | None = None
    fault_code: str | None = None


#: End status of an episode whose camera gave up, by CameraError code.
CAMERA_STATUS = {"timeout": "camera timeout", "bad_frame": "bad frames"}


@dataclass(frozen=True)
class StepView:
    """What a live viewer is shown of a step, before the arm acts (``run_episode(viewer=...)``).

    left: HxWx3 uint8 BGR rectified left image with the detections drawn;
    depth_m: HxW float32 depth in the rectified left camera, metres, NaN
    invalid; top_view: the map for a person (``Mapper.picture``); tcp_shelf:
    (3,) metres, where the arm's TCP stands in the shelf frame, when the arm
    says (``tcp2shelf``); None where a part is missing.
    """

    number: int
    title: str
    left: np.ndarray | None
    depth_m: np.ndarray | None
    top_view: np.ndarray | None
    locations: list[ObjectLocation]
    tcp_shelf: np.ndarray | None


@dataclass
class EpisodeState:
    """What the loop carries from step to step."""

    tracker: ObjectTracker
    #: Tracked key -> the step it was first recognised.
    found: dict[str, int] = field(default_factory=dict)
    #: Segments pushed and cleared so far (a later step's segment may be one of them again).
    pushed: list[Segment] = field(default_factory=list)
    cleared: list[Segment] = field(default_factory=list)
    #: Tracked key -> failed removals.
    remove_failures: dict[str, int] = field(default_factory=dict)
    removal_sequence: list[str] = field(default_factory=list)
    removal_sequence_truth: list[str | None] = field(default_factory=list)
    steps: int = 0
    removals: int = 0
    pushes: int = 0
    clears: int = 0
    failed: int = 0
    contact_free: int = 0
    target_seen: bool = False
    status: str = "step limit"
    fault: str | None = None
    fault_code: str | None = None
