"""Why a planner chose what it chose: the order it would follow and what each candidate is worth.

For the step's log (``plan`` in each step record) and ``clutter-search
replay --plans``. Computed from the same SearchState the planner saw:

- ``order``: the removal order the planner would follow if every removal
  succeeded (``expected_time.rollout``), and its ``expected_time_s`` under
  the shared objective (Dogar et al. 2014; target mode: the expected time to
  reveal the target, all objects: to reveal the hidden area), the order
  completed by the objects it leaves (in reachable order) where it stops
  early, as the objective counts every removable object;
- ``candidates``: every object the arm could take now, with its
  ``remove_time_s``, the ``revealed`` weight taking it alone reveals now
  (target capacity in target mode, m^2 otherwise: ``utility.revealed_weight``)
  and the ratio the utility planner ranks by.
"""

from __future__ import annotations

from typing import Any

from clutter_search.interfaces import SearchState

from planners import Planner
from planners.expected_time import accessible_keys, expected_time, removable_keys, rollout
from planners.utility import revealed_weight


def explain(planner: Planner, state: SearchState) -> dict[str, Any]:
    """JSON-ready reasoning of planner on state (see the module docstring)."""
    order = rollout(planner, state)
    objects = {o.key: o for o in state.objects}
    candidates = []
    for key in accessible_keys(state):
        obj = objects[key]
        revealed = revealed_weight(state, key)
        candidates.append({"key": key, "remove_time_s": round(obj.remove_time_s, 3),
                           "revealed": round(revealed, 6),
                           "revealed_per_s": round(revealed / obj.remove_time_s, 6) if obj.remove_time_s else None,
                           "distance_m": round(obj.distance_m, 3)})
    return {"order": list(order), "expected_time_s": round(expected_time(state, _completed(state, order)), 3),
            "revealed_unit": "m^2" if state.target is None else "target capacity", "candidates": candidates}


def _completed(state: SearchState, order: tuple[str, ...]) -> list[str]:
    """order and then every removable object it leaves, each once its blockers are gone (state order)."""
    done, rest = list(order), set(removable_keys(state)) - set(order)
    while rest:
        key = next(k for k in accessible_keys(state, done) if k in rest)
        done.append(key)
        rest.discard(key)
    return done
