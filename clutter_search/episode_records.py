"""The episode log's step records: plain, JSON-ready dicts built from the loop's types.

``EpisodeLog`` turns numpy arrays into lists; these functions choose what is
kept. ``describe_action`` and ``describe_result`` read the records, so the
loop's log lines and the report's table say the same thing.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from clutter_search.interfaces import Action, ActionKind, ActionResult, ObjectLocation, Segment

#: end status of a target episode that emptied every hidden region without seeing the target
TARGET_ABSENT = "target not on the shelf"


def action_record(action: Action) -> dict[str, Any]:
    """``{"kind": ..., <the action's fields>}``."""
    return {"kind": str(action.kind), **dataclasses.asdict(action)}


def location_record(loc: ObjectLocation, truth_key: str | None) -> dict[str, Any]:
    """One tracked detection: image and shelf positions, view angle, recogniser (source), blocked flag, truth."""
    det = loc.detection
    return {
        "key": loc.key,
        "object": det.object_name,
        "instance": det.instance,
        "view_angle_deg": det.view_angle_deg,
        "inliers": det.inliers,
        "source": det.source,
        "point_shelf": loc.point_shelf,
        "point_cam": loc.point_cam,
        "blocked": loc.blocked,
        "blocked_gap_m": loc.blocked_gap_m,
        "centroid_px": det.centroid_px,
        "quad_px": det.quad_px,
        "truth_key": truth_key,
    }


def ignored_record(loc: ObjectLocation) -> dict[str, Any]:
    """A detection located outside the compartment, which the loop ignores."""
    return {"object": loc.detection.object_name, "point_shelf": loc.point_shelf, "inliers": loc.detection.inliers}


def segment_record(seg: Segment, pushed: bool) -> dict[str, Any]:
    """One unknown segment: size, bounding box in grid cells (row, col), push point and direction, the hidden
    area behind it."""
    cells = np.asarray(seg.cells).reshape(-1, 2)
    bbox = [cells.min(axis=0), cells.max(axis=0)] if len(cells) else None
    return {
        "segment_id": seg.segment_id,
        "cells": int(len(cells)),
        "bbox_cells": bbox,
        "area_m2": seg.area_m2,
        "contact_shelf": seg.contact_shelf,
        "push_dir_shelf": seg.push_dir_shelf,
        "hides_m2": seg.hides_m2,
        "pushed": pushed,
    }


def handled_segment_record(seg: Segment) -> dict[str, Any]:
    """The segment a push or clear acted on, whole (every cell, the face): what a resumed episode needs to know
    it again (``tracking.times_handled``)."""
    return {
        "segment_id": seg.segment_id,
        "cells": np.asarray(seg.cells).reshape(-1, 2),
        "contact_shelf": seg.contact_shelf,
        "push_dir_shelf": seg.push_dir_shelf,
        "area_m2": seg.area_m2,
        "face_shelf": seg.face_shelf,
    }


def result_record(result: ActionResult) -> dict[str, Any]:
    """What the arm reported."""
    return dataclasses.asdict(result)


def describe_action(action: Mapping[str, Any]) -> str:
    """An action record in words: ``remove tea_box#0``, ``push segment 3``, ``done (...)``."""
    kind = action.get("kind")
    match kind:  # a StrEnum member equals its string, as read back from the log
        case ActionKind.REMOVE:
            return f"remove {action.get('key')}"
        case ActionKind.PUSH:
            return f"push segment {action.get('segment_id')}"
        case ActionKind.CLEAR:
            return f"clear segment {action.get('segment_id')} (an unknown thing in the way)"
        case ActionKind.DONE:
            return f"done ({action.get('reason', '')})"
        case _:
            return str(kind)


def describe_result(result: ActionResult | None, fault: str | None) -> str:
    """An action's outcome in words: ``ok in 9.8s``, ``failed (...)``, ``ARM FAULT ...``, ``stop``."""
    if fault is not None:
        return f"ARM FAULT {fault}"
    if result is None:
        return "stop"
    if not result.ok:
        return f"failed ({result.fault})"
    extra = f", touched {', '.join(result.contacts)}" if result.contacts else ""
    return f"ok in {result.duration_s:.1f}s{extra}"
