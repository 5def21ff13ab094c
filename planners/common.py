"""The decision shell shared by every planner: Done, Push or the planner's Remove.

A planner only ranks the accessible known objects; this module applies the
thesis's loop rules around that choice:

1. target mode and the target is found: Done;
2. an accessible known object exists: Remove the one the planner picks
   (in target mode, when no removal can reveal any target capacity and an
   unknown segment is still unpushed, Push first: the target may be that
   segment, unrecognised);
3. an unknown segment not yet pushed and not blocked by a known object
   (``Segment.blocked_by``): Push the front-most one (smallest shelf y of
   its contact point, i.e. nearest the open front); rule 2's Push also
   takes only such segments;
4. known objects remain, none reachable, and unknown segments that were
   pushed without revealing anything block them (``segment#<id>`` in their
   ``blocked_by``): Clear the front-most such segment that is itself
   reachable and not tried before (``SearchState.cleared``): the arm takes
   the unknown thing out of the way, as it would a known object;
5. no known object remains at all, and an unknown segment pushed without
   revealing anything hides area that could hold an object sought
   (``Segment.hides_m2`` at least ``SearchState.smallest_footprint_m2``):
   Clear the front-most such segment, reachable and not tried before, as
   in rule 4 (a thing no database knows, standing in front, hides what is
   behind it as a known one would);
6. otherwise Done, saying whether known objects remain unreachable.
"""

from __future__ import annotations

from collections.abc import Callable

from clutter_search.interfaces import Action, Clear, Done, Push, Remove, SearchState, segment_key

from planners.expected_time import accessible_keys, revealable_regions

Chooser = Callable[[SearchState, list[str]], str]


def decide(state: SearchState, choose: Chooser) -> Action:
    """Apply the loop rules above; ``choose(state, accessible_keys)`` returns one of those keys."""
    if state.target is not None and state.target_found:
        return Done("target found")
    accessible = accessible_keys(state)
    unpushed = sorted(
        (s for s in state.segments if s.segment_id not in state.pushed and not s.blocked_by),
        key=lambda s: (float(s.contact_shelf[1]), s.segment_id),
    )
    if accessible:
        if state.target is not None and unpushed and not revealable_regions(state):
            return Push(unpushed[0].segment_id)
        return Remove(choose(state, accessible))
    if unpushed:
        return Push(unpushed[0].segment_id)
    blocking = {key for o in state.objects for key in o.blocked_by}
    clearable = sorted(
        (s for s in state.segments
         if s.segment_id in state.pushed and s.segment_id not in state.cleared and not s.blocked_by
         and (segment_key(s.segment_id) in blocking
              or (not state.objects and state.smallest_footprint_m2 > 0
                  and s.hides_m2 >= state.smallest_footprint_m2))),
        key=lambda s: (float(s.contact_shelf[1]), s.segment_id),
    )
    if clearable:
        return Clear(clearable[0].segment_id)
    if state.objects:
        return Done("remaining known objects are inaccessible")
    if state.target is not None:
        return Done("target not found")
    return Done("nothing hidden remains")
