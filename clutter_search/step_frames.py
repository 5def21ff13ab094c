"""A step's observation: k frames captured (checked, retaken), perceived, and accumulated in a fresh map."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from clutter_search.frame_check import FrameCheck, capture_checked
from clutter_search.interfaces import Mapper, ObjectLocation, Observation, Perceive, StereoCamera, StereoFrame


@dataclass
class StepFrames:
    """A step's k frames: per-frame locations, the last frame and its observation, timings (s).

    camera_events: the step's retaken captures (``frame_check.capture_checked``).
    """

    per_frame: list[list[ObjectLocation]]
    last: Observation
    last_frame: StereoFrame
    timings_s: dict[str, float]
    perception_timings_s: dict[str, float]
    camera_events: list[dict[str, Any]] = field(default_factory=list)


def observe(camera: StereoCamera, perceive: Perceive, mapper: Mapper, frames: int, *,
            check: FrameCheck | None = None, retries: int = 0) -> StepFrames:
    """Capture and perceive ``frames`` frames into a freshly reset map (the evidence accumulates).

    check, retries: each frame is checked and retaken (``frame_check.capture_checked``).
    """
    mapper.reset()
    per_frame: list[list[ObjectLocation]] = []
    timings = {"capture_s": 0.0, "perceive_s": 0.0, "map_s": 0.0}
    perception_timings: dict[str, float] = {}
    events: list[dict[str, Any]] = []
    obs = frame = None
    for _ in range(frames):
        t = time.monotonic()
        frame = capture_checked(camera, check, retries, events)
        timings["capture_s"] += time.monotonic() - t
        t = time.monotonic()
        obs = perceive(frame)
        timings["perceive_s"] += time.monotonic() - t
        for k, v in obs.timings_s.items():
            perception_timings[k] = perception_timings.get(k, 0.0) + v
        t = time.monotonic()
        mapper.add(obs)
        timings["map_s"] += time.monotonic() - t
        per_frame.append(list(obs.locations))
    if obs is None or frame is None:
        raise ValueError(f"frames must be at least 1, got {frames}")
    return StepFrames(per_frame, obs, frame, timings, perception_timings, events)
