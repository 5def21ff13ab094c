"""Build the planners' SearchState from the grid map and the located objects.

For every recognised object: its footprint on the map (from its located
surface point, its size and its view angle), what blocks the arm's approach
to it, and the arm time to remove it. From the map: the hidden regions
grouped by occluder set (with target capacity in target mode) and the
unknown segments.

Accessibility: the arm is mounted beside the camera and reaches straight
from its base towards the object's front. The approach corridor is the
object's width plus ``corridor_clearance_m`` on each side, from the base to
the object's front face. Any other known footprint with cells in that
corridor blocks it; so does an unknown segment there (as the key
``segment#<id>``, which the planners' removal orders cannot take, see
``planners.expected_time``; once pushed, ``planners.common`` clears it when
nothing else is reachable) when ``segments_block`` is set. A push's
corridor is ``push_corridor_half_m`` either side of the line from the base
to the segment's contact point: the known footprints in it are the segment's
``blocked_by`` (the planners push only unblocked segments). The perception's
own obstacle flag (``ObjectLocation.blocked``, the thesis's depth check)
adds the blocker ``unknown`` only when ``trust_blocked_flag`` is set and
nothing on the map explains it.

Arm time: ``ArmTimeModel.remove_time_s`` = overhead + out-and-back travel
from the arm base at constant speed (see its docstring).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clutter_search.approach_free import free_to_m
from clutter_search.gridmap import GridMap
from clutter_search.gridmap_occlusion import area_behind_segments, footprint_cells, hidden_regions
from clutter_search.interfaces import ObjectLocation, PlanObject, SearchState, Segment, ShelfGeometry, segment_key
from clutter_search.segments import find_segments

logger = logging.getLogger(__name__)

Size = tuple[float, float, float]


@dataclass(frozen=True)
class ArmTimeModel:
    """Seconds to remove one object: ``overhead_s + 2 * reach / speed_m_s``.

    reach is the horizontal distance from the arm base to the object's
    located point, metres; the factor 2 is going in and coming back out, the
    overhead covers grasping, carrying to the drop zone and releasing.
    base_xy: arm base in the shelf x-y plane, metres; None: the camera's
    position (the arm is mounted beside it).
    """

    overhead_s: float = 6.0
    speed_m_s: float = 0.25
    base_xy: tuple[float, float] | None = None

    def remove_time_s(self, point_xy: np.ndarray, camera_xy: np.ndarray | None) -> float:
        base = self.base_xy if self.base_xy is not None else camera_xy
        if base is None:
            return self.overhead_s
        reach = float(np.hypot(point_xy[0] - base[0], point_xy[1] - base[1]))
        return self.overhead_s + 2.0 * reach / self.speed_m_s


@dataclass(frozen=True)
class StateConfig:
    """How perception becomes a SearchState (see the module docstring)."""

    #: (width, depth, height) of objects whose size the database does not give, metres.
    default_size_m: Size = (0.07, 0.07, 0.12)
    #: Clearance either side of an object's width in its approach corridor, metres.
    corridor_clearance_m: float = 0.01
    #: Unknown segments in an object's approach corridor block it.
    segments_block: bool = True
    #: Perception's own obstacle flag adds the blocker ``unknown`` when nothing on the map explains it.
    trust_blocked_flag: bool = False
    #: Smallest unknown segment, grid cells (``segments.find_segments``).
    min_segment_cells: int = 6
    #: Cells around a known footprint that it explains (``segments.find_segments``).
    explain_margin_cells: int = 2
    #: Height of a push's contact above the floor, metres.
    push_height_m: float = 0.05
    #: Contact offset across the segment's face, as a fraction of its half-width (0: centre).
    push_offset: float = 0.0
    #: Contact this far past the segment's near edge, metres (a washed-out face is placed short).
    push_depth_m: float = 0.03
    #: Cells around a footprint that count as its occluded margin (``gridmap_occlusion.hidden_regions``).
    occluder_margin_cells: int = 1
    #: Arm time of one push, seconds.
    push_time_s: float = 8.0
    #: Half-width of a push's approach corridor (the pushing tool's radius plus clearance), metres.
    push_corridor_half_m: float = 0.03
    #: Arm time of a removal from the arm base's distance.
    timing: ArmTimeModel = field(default_factory=ArmTimeModel)
    #: The tool's radius and slack, metres: an approach is known free (``approach_free``) where no cell that
    #: is not free comes this near its line, and up to this far before the first that does.
    free_margin_m: float = 0.02


def _size_of(name: str, sizes: Mapping[str, Size | None], default: Size) -> Size:
    size = sizes.get(name)
    return tuple(size) if size is not None else default  # type: ignore[return-value]


def object_footprints(
    gmap: GridMap,
    locations: Sequence[ObjectLocation],
    sizes: Mapping[str, Size | None],
    default_size_m: Size = StateConfig.default_size_m,
) -> dict[str, np.ndarray]:
    """key -> Nx2 int64 (row, col) footprint cells of each located object.

    The view angle is the object's rotation relative to facing the camera
    (the model views were taken facing it), so its yaw in the shelf frame is
    the view angle minus the bearing of the camera ray to the object.
    """
    return {
        loc.key: footprint_cells(
            gmap,
            loc,
            _size_of(loc.detection.object_name, sizes, default_size_m)[:2],
            shelf_yaw_rad(loc, gmap.camera_xy),
        )
        for loc in locations
    }


def shelf_yaw_rad(location: ObjectLocation, camera_xy: np.ndarray | None) -> float:
    """Yaw about z in the shelf frame (0: front faces -y) from the detection's view angle."""
    yaw = float(np.deg2rad(location.detection.view_angle_deg))
    if camera_xy is None:
        return yaw
    dx, dy = np.asarray(location.point_shelf, dtype=np.float64)[:2] - np.asarray(camera_xy)[:2]
    bearing = float(np.arctan2(dx, dy))  # from +y towards +x
    return yaw - bearing


def _in_corridor(base: np.ndarray, goal_xy: np.ndarray, half_m: float, front_m: float, xy: np.ndarray) -> bool:
    """Whether any of the Mx2 points ``xy`` lies in the corridor from ``base`` towards ``goal_xy``.

    base, goal_xy: (2,) shelf x-y, metres (goal_xy may be longer: only its
    first two entries count). The corridor is ``half_m`` either side of the
    line and runs from the base to ``front_m`` along it.
    """
    ahead = np.asarray(goal_xy, dtype=np.float64)[:2] - base
    length = float(np.linalg.norm(ahead))
    if length == 0 or len(xy) == 0:
        return False
    u = ahead / length
    n = np.array([-u[1], u[0]])
    rel = xy - base
    along, across = rel @ u, np.abs(rel @ n)
    return bool(np.any((along > 0) & (along < front_m) & (across <= half_m)))


def _arm_base(gmap: GridMap, config: StateConfig) -> np.ndarray | None:
    base = config.timing.base_xy if config.timing.base_xy is not None else gmap.camera_xy
    return None if base is None else np.asarray(base, dtype=np.float64)


def approach_blockers(
    gmap: GridMap,
    locations: Sequence[ObjectLocation],
    footprints: Mapping[str, np.ndarray],
    sizes: Mapping[str, Size | None],
    segments: Sequence[Segment] = (),
    config: StateConfig = StateConfig(),
) -> dict[str, frozenset[str]]:
    """key -> keys of what stands in each object's approach corridor (see the module docstring)."""
    base = _arm_base(gmap, config)
    out: dict[str, frozenset[str]] = {}
    if base is None:
        return {loc.key: frozenset() for loc in locations}
    others: list[tuple[str, np.ndarray]] = [(k, gmap.xy_of(c)) for k, c in footprints.items()]
    if config.segments_block:
        others += [(segment_key(s.segment_id), gmap.xy_of(s.cells)) for s in segments]
    for loc in locations:
        ahead = np.asarray(loc.point_shelf, dtype=np.float64)[:2] - base
        length = float(np.linalg.norm(ahead))
        blockers: set[str] = set()
        if length > 0:
            u = ahead / length
            width = _size_of(loc.detection.object_name, sizes, config.default_size_m)[0]
            half = width / 2.0 + config.corridor_clearance_m
            # The object's front: where the corridor meets its own footprint.
            own = gmap.xy_of(footprints[loc.key]) - base if len(footprints[loc.key]) else ahead[None, :]
            front = float(np.min(own @ u)) - gmap.cell_m / 2.0
            blockers = {
                key for key, xy in others
                if key != loc.key and _in_corridor(base, loc.point_shelf, half, front, xy)
            }
        if loc.blocked and not blockers and config.trust_blocked_flag:
            blockers.add("unknown")
        elif loc.blocked and not blockers:
            logger.debug("%s flagged blocked, but nothing on the map is in its corridor", loc.key)
        out[loc.key] = frozenset(blockers)
    return out


def push_blockers(
    gmap: GridMap,
    segments: Sequence[Segment],
    footprints: Mapping[str, np.ndarray],
    config: StateConfig = StateConfig(),
) -> tuple[Segment, ...]:
    """The segments with ``blocked_by`` set: known footprints in each push's approach corridor.

    A footprint cell up to half a cell short of the segment's near edge (the
    contact point less ``push_depth_m``) counts: beyond it the cup has
    touched the segment.
    """
    base = _arm_base(gmap, config)
    if base is None:
        return tuple(segments)
    out = []
    for seg in segments:
        length = float(np.linalg.norm(np.asarray(seg.contact_shelf)[:2] - base))
        front = length - config.push_depth_m - gmap.cell_m / 2.0
        blockers = frozenset(
            key for key, cells in footprints.items()
            if _in_corridor(base, seg.contact_shelf, config.push_corridor_half_m, front, gmap.xy_of(cells))
        )
        out.append(dataclasses.replace(seg, blocked_by=blockers))
    return tuple(out)


def build_search_state(
    gmap: GridMap,
    locations: Sequence[ObjectLocation],
    sizes: Mapping[str, Size | None],
    *,
    target: str | None = None,
    pushed: frozenset[int] = frozenset(),
    config: StateConfig = StateConfig(),
) -> SearchState:
    """The planners' SearchState for these located objects on this map.

    gmap: the map of this step (updated at least once for regions and
    segments). locations: the recognised objects, keys ``name#instance``.
    sizes: object name -> (width, depth, height) metres, None if unknown.
    target: the name searched for (target mode) or None. pushed: ids of the
    segments already pushed. ``target_found`` is set when the target is among
    the locations.
    """
    if gmap.camera_xy is None:
        objects = tuple(
            PlanObject(loc.key, loc.detection.object_name, float(loc.point_cam[2]),
                       config.timing.remove_time_s(np.asarray(loc.point_shelf)[:2], None))
            for loc in locations
        )
        found = target is not None and any(loc.detection.object_name == target for loc in locations)
        return SearchState(objects=objects, pushed=pushed, target=target, target_found=found,
                           push_time_s=config.push_time_s)
    footprints = object_footprints(gmap, locations, sizes, config.default_size_m)
    segments = find_segments(
        gmap,
        footprints,
        min_cells=config.min_segment_cells,
        explain_margin_cells=config.explain_margin_cells,
        push_height_m=config.push_height_m,
        push_offset=config.push_offset,
        push_depth_m=config.push_depth_m,
    )
    segments = push_blockers(gmap, segments, footprints, config)
    behind = area_behind_segments(gmap, footprints, {s.segment_id: s.cells for s in segments})
    segments = tuple(dataclasses.replace(s, hides_m2=behind[s.segment_id]) for s in segments)
    blockers = approach_blockers(gmap, locations, footprints, sizes, segments, config)
    objects = tuple(
        PlanObject(
            key=loc.key,
            name=loc.detection.object_name,
            distance_m=float(loc.point_cam[2]),
            remove_time_s=config.timing.remove_time_s(np.asarray(loc.point_shelf)[:2], gmap.camera_xy),
            blocked_by=blockers[loc.key],
        )
        for loc in sorted(locations, key=lambda loc: loc.key)
    )
    target_size = None
    if target is not None:
        target_size = _size_of(target, sizes, config.default_size_m)[:2]
    regions = hidden_regions(gmap, footprints, target_size, config.occluder_margin_cells)
    sought = [target_size] if target_size is not None else [_size_of(n, sizes, config.default_size_m)[:2]
                                                             for n in sizes] or [config.default_size_m[:2]]
    found = target is not None and any(loc.detection.object_name == target for loc in locations)
    return SearchState(
        objects=objects,
        regions=regions,
        segments=segments,
        pushed=pushed,
        target=target,
        target_found=found,
        push_time_s=config.push_time_s,
        smallest_footprint_m2=min(w * d for w, d in sought),
    )


class GridMapper:
    """The search loop's Mapper (``clutter_search.search.Mapper``) on a GridMap.

    shelf, grid: the compartment and ``GridMap`` keyword arguments (cell_m,
    slab_z_m, ...). sizes: object name -> (width, depth, height) metres.
    """

    def __init__(
        self,
        shelf: ShelfGeometry,
        sizes: Mapping[str, Size | None],
        *,
        grid: Mapping[str, Any] | None = None,
        config: StateConfig = StateConfig(),
    ) -> None:
        self.map = GridMap(shelf, **dict(grid or {}))
        self.sizes = dict(sizes)
        self.config = config

    def reset(self) -> None:
        self.map.reset()

    def add(self, observation: Any) -> None:
        """Add one Observation's depth (skipped when it has none) seen from its cam2shelf."""
        if observation.depth is not None:
            self.map.update(observation.depth, observation.cam2shelf)

    def state(self, locations: Sequence[ObjectLocation], target: str | None) -> SearchState:
        return build_search_state(self.map, locations, self.sizes, target=target, config=self.config)

    def stats(self) -> dict[str, Any]:
        return self.map.stats()

    def free_to_m(self, point_shelf: np.ndarray, direction_shelf: np.ndarray) -> float | None:
        """``approach_free.free_to_m`` on this step's map with ``config.free_margin_m``; None before any frame."""
        if not self.map.frames:
            return None
        return free_to_m(self.map.states(), self.map.cell_m, point_shelf, direction_shelf, self.config.free_margin_m)

    def image(self) -> np.ndarray | None:
        return self.map.to_image(scale=4) if self.map.frames else None

    def picture(self, title: str, locations: Sequence[ObjectLocation], motion_shelf: np.ndarray | None,
                segments: Sequence[Segment] = (), order: Sequence[str] = ()) -> np.ndarray | None:
        """The map for a person (``top_view.draw_top_view``): legend, objects, segments, the next motion."""
        from clutter_search.top_view import MapPicture, draw_top_view

        if not self.map.frames:
            return None
        gmap = self.map
        scene = MapPicture(gmap.states(), gmap.cell_m, gmap.shelf.width_m, gmap.shelf.depth_m, gmap.camera_xy,
                           gmap.camera_view_xy)
        return draw_top_view(scene, title=title, locations=locations, sizes=self.sizes,
                             yaw_of=lambda loc: shelf_yaw_rad(loc, gmap.camera_xy), segments=segments,
                             motion_shelf=motion_shelf, order=order)
