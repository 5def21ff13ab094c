"""Planners on hand-made states: the thesis rules, Dogar's greedy counterexamples, exactness."""

import dataclasses

import numpy as np
import pytest

from clutter_search.interfaces import Clear, Done, HiddenRegion, PlanObject, Push, Remove, SearchState, Segment
from planners import PLANNERS
from planners.expected_time import (
    after_removal,
    exhaustive_optimal,
    expected_time,
    removable_keys,
    rollout,
)
from planners.optimal import components, optimal_order
from planners.random_state import random_search_state


def obj(key, distance=0.5, time=5.0, blocked_by=()):
    return PlanObject(key, key.split("#")[0], distance, time, frozenset(blocked_by))


def region(area, *occluders, capacity=None):
    return HiddenRegion(area, frozenset(occluders), capacity)


def segment(segment_id, y):
    return Segment(segment_id, np.zeros((1, 2), int), np.array([0.3, y, 0.05]), np.array([0.0, 1.0, 0.0]), 1e-3)


# --------------------------------------------------------------------------
# Dogar et al. (2014): where the greedy V_A/T_A is suboptimal
# --------------------------------------------------------------------------


def accessibility_trap():
    """A reveals nothing but blocks B, which hides most; C hides a little on its own."""
    return SearchState(
        objects=(obj("a#0"), obj("b#0", blocked_by={"a#0"}), obj("c#0")),
        regions=(region(0.8, "b#0"), region(0.2, "c#0")),
    )


def joint_occlusion_trap():
    """Most area is hidden behind A and B together; C alone hides a little."""
    return SearchState(
        objects=(obj("a#0"), obj("b#0"), obj("c#0")),
        regions=(region(0.7, "a#0", "b#0"), region(0.3, "c#0")),
    )


@pytest.mark.parametrize("make", [accessibility_trap, joint_occlusion_trap])
def test_optimal_beats_greedy_on_dogars_examples(make):
    state = make()
    greedy = rollout(PLANNERS["utility"], state)
    best = rollout(PLANNERS["optimal"], state)
    assert greedy[0] == "c#0"
    assert expected_time(state, best) < expected_time(state, greedy) - 0.05
    assert expected_time(state, best) == pytest.approx(exhaustive_optimal(state)[1])


def test_accessibility_trap_costs():
    state = accessibility_trap()
    # Unit-free check of the objective: times 5 s each.
    assert expected_time(state, ("c#0", "a#0", "b#0")) == pytest.approx(0.2 * 5 + 0.8 * 15)
    assert expected_time(state, ("a#0", "b#0", "c#0")) == pytest.approx(0.8 * 10 + 0.2 * 15)


def test_greedy_is_optimal_without_blocking_or_joint_area():
    rng = np.random.default_rng(3)
    for _ in range(40):
        state = random_search_state(rng, 6, p_block=0.0, n_joint=0)
        greedy = rollout(PLANNERS["utility"], state)
        assert expected_time(state, greedy) == pytest.approx(exhaustive_optimal(state)[1], rel=1e-9)


# --------------------------------------------------------------------------
# Exactness of the connected-components planner
# --------------------------------------------------------------------------


def test_optimal_equals_exhaustive_on_random_states():
    rng = np.random.default_rng(2014)
    worse = []
    for i in range(200):
        n = 1 + i % 7
        target = "obj0" if i % 2 else None
        state = random_search_state(
            rng, n, target=target, p_block=float(rng.uniform(0.0, 0.5)), p_unknown_blocker=0.05
        )
        order = optimal_order(state)
        best = exhaustive_optimal(state)[1]
        if expected_time(state, order) > best * (1 + 1e-9) + 1e-12:
            worse.append(i)
    assert worse == []


def test_components_link_blocking_and_joint_area():
    state = SearchState(
        objects=(obj("a#0"), obj("b#0", blocked_by={"a#0"}), obj("c#0"), obj("d#0"), obj("e#0")),
        regions=(region(0.1, "c#0", "d#0"), region(0.2, "e#0")),
    )
    assert sorted(sorted(c) for c in components(state)) == [["a#0", "b#0"], ["c#0", "d#0"], ["e#0"]]


def test_unknown_blocker_and_cycle_make_objects_unremovable():
    state = SearchState(
        objects=(
            obj("a#0", blocked_by={"segment"}),
            obj("b#0", blocked_by={"c#0"}),
            obj("c#0", blocked_by={"b#0"}),
            obj("d#0"),
            obj("e#0", blocked_by={"a#0"}),
        ),
        regions=(region(0.1, "a#0"), region(0.2, "d#0")),
    )
    assert removable_keys(state) == {"d#0"}
    assert optimal_order(state) == ("d#0",)
    with pytest.raises(ValueError, match="removable"):
        expected_time(state, ("d#0", "a#0"))


def test_expected_time_rejects_blocked_order():
    state = accessibility_trap()
    with pytest.raises(ValueError, match="before its blockers"):
        expected_time(state, ("b#0", "a#0", "c#0"))


def test_after_removal_drops_revealed_regions():
    state = after_removal(joint_occlusion_trap(), "a#0")
    assert [o.key for o in state.objects] == ["b#0", "c#0"]
    assert {r.occluders for r in state.regions} == {frozenset({"b#0"}), frozenset({"c#0"})}


def test_target_mode_weights_by_capacity():
    # B hides more area but less of it can hold the target.
    state = SearchState(
        objects=(obj("a#0"), obj("b#0")),
        regions=(region(0.1, "a#0", capacity=0.09), region(0.5, "b#0", capacity=0.01)),
        target="milk",
    )
    assert PLANNERS["utility"](state) == Remove("a#0")
    assert PLANNERS["optimal"](state) == Remove("a#0")
    assert PLANNERS["utility"](SearchState(state.objects, state.regions)) == Remove("b#0")


# --------------------------------------------------------------------------
# The thesis's rules: nearest first, push when nothing known is reachable, Done
# --------------------------------------------------------------------------


def test_closest_first_takes_nearest_accessible():
    state = SearchState(
        objects=(obj("far#0", 0.6), obj("near#0", 0.3, blocked_by={"x#0"}), obj("x#0", 0.4)),
        regions=(region(0.5, "far#0"),),
    )
    assert PLANNERS["closest-first"](state) == Remove("x#0")


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_pushes_then_stops(name):
    plan = PLANNERS[name]
    segments = (segment(4, 0.3), segment(2, 0.1))
    assert plan(SearchState(objects=(), segments=segments)) == Push(2)
    assert plan(SearchState(objects=(), segments=segments, pushed=frozenset({2}))) == Push(4)
    done = plan(SearchState(objects=(), segments=segments, pushed=frozenset({2, 4})))
    assert done == Done("nothing hidden remains")
    blocked = SearchState(objects=(obj("a#0", blocked_by={"unknown"}),))
    assert isinstance(plan(blocked), Done) and "inaccessible" in plan(blocked).reason


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_stops_when_target_found(name):
    state = SearchState(objects=(obj("milk#0"),), regions=(region(0.1, "milk#0", capacity=0.1),),
                        target="milk", target_found=True)
    assert PLANNERS[name](state) == Done("target found")


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_removes_every_removable_object(name):
    rng = np.random.default_rng(7)
    for n in range(0, 7):
        state = random_search_state(rng, n, p_unknown_blocker=0.1)
        order = rollout(PLANNERS[name], state)
        expected_time(state, order)  # raises unless complete and feasible
        assert set(order) == removable_keys(state)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_clears_a_pushed_unknown_thing_in_front_of_a_known_object(name):
    plan = PLANNERS[name]
    behind = obj("milk#0", blocked_by={"segment#3"})
    segments = (segment(3, 0.1), segment(5, 0.05))
    # first the thesis's push of every segment, front-most first
    assert plan(SearchState(objects=(behind,), segments=segments)) == Push(5)
    assert plan(SearchState(objects=(behind,), segments=segments, pushed=frozenset({5}))) == Push(3)
    # both pushed, nothing revealed: the one in front of the milk goes (not segment 5, which blocks nothing)
    pushed = SearchState(objects=(behind,), segments=segments, pushed=frozenset({3, 5}))
    assert plan(pushed) == Clear(3)
    # tried once already: not again
    tried = SearchState(objects=(behind,), segments=segments, pushed=frozenset({3, 5}), cleared=frozenset({3}))
    assert plan(tried) == Done("remaining known objects are inaccessible")
    # a segment the arm cannot reach without shoving a known object is left alone
    walled = SearchState(objects=(behind,), segments=(Segment(3, np.zeros((1, 2), int), np.array([0.3, 0.1, 0.05]),
                                                              np.array([0.0, 1.0, 0.0]), 1e-3,
                                                              blocked_by=frozenset({"jam#0"})),),
                         pushed=frozenset({3}))
    assert isinstance(plan(walled), Done)
    # a reachable known object still goes first
    free = SearchState(objects=(behind, obj("jam#0")), segments=segments, pushed=frozenset({3, 5}))
    assert plan(free) == Remove("jam#0")


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_clears_a_pushed_unknown_thing_that_hides_room_for_an_object(name):
    plan = PLANNERS[name]
    big = dataclasses.replace(segment(3, 0.1), hides_m2=0.02)  # 20 x 10 cm hidden behind it
    small = dataclasses.replace(segment(5, 0.05), hides_m2=0.001)
    sought = dict(smallest_footprint_m2=0.004)
    pushed = frozenset({3, 5})
    # nothing known is left, but the big thing hides room for one: it goes, not the small one in front
    assert plan(SearchState(objects=(), segments=(big, small), pushed=pushed, **sought)) == Clear(3)
    # tried once already, or room for nothing sought: done
    tried = SearchState(objects=(), segments=(big, small), pushed=pushed, cleared=frozenset({3}), **sought)
    assert plan(tried) == Done("nothing hidden remains")
    assert plan(SearchState(objects=(), segments=(small,), pushed=pushed, **sought)) == Done("nothing hidden remains")
    # not pushed yet: the thesis's push first
    assert plan(SearchState(objects=(), segments=(big,), **sought)) == Push(3)
    # a known object is left (out of reach, not behind it): rule 4's business, not this one
    stuck = obj("jam#0", blocked_by={"unknown"})
    assert plan(SearchState(objects=(stuck,), segments=(big,), pushed=pushed, **sought)) == Done(
        "remaining known objects are inaccessible")
    # no sizes known (no map): nothing is cleared for room
    assert plan(SearchState(objects=(), segments=(big,), pushed=pushed)) == Done("nothing hidden remains")


def test_target_mode_pushes_before_useless_removals():
    state = SearchState(
        objects=(obj("a#0"),),
        regions=(region(0.1, "a#0", capacity=0.0),),
        segments=(segment(1, 0.2),),
        target="milk",
    )
    for plan in PLANNERS.values():
        assert plan(state) == Push(1)


@pytest.mark.parametrize("seed", range(6))
def test_a_planners_explanation_is_its_own_order_and_the_optimal_one_is_never_slower(seed):
    from planners.expected_time import accessible_keys, rollout
    from planners.explain import explain

    state = random_search_state(np.random.default_rng(seed), 6, target="obj2" if seed % 2 else None)
    explained = {name: explain(planner, state) for name, planner in PLANNERS.items()}
    for name, planner in PLANNERS.items():
        assert explained[name]["order"] == list(rollout(planner, state))
        assert [c["key"] for c in explained[name]["candidates"]] == accessible_keys(state)
        assert explained[name]["revealed_unit"] == ("m^2" if seed % 2 == 0 else "target capacity")
    best = explained["optimal"]["expected_time_s"]
    assert all(best <= e["expected_time_s"] + 1e-3 for e in explained.values())
    # the utility planner's first removal is the candidate with the most revealed per second
    first = explained["utility"]["order"][:1]
    top = max(explained["utility"]["candidates"], key=lambda c: c["revealed_per_s"])
    if first and top["revealed_per_s"] > 0:
        assert first == [top["key"]]
