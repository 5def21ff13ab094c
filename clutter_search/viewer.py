"""A live view of an episode for people who debug perception: the Rerun viewer (``--viewer rerun[:FILE]``).

Each step (``search.StepView``, before the arm acts) goes to Rerun on the
``step`` timeline: ``camera/left`` (the left image with the detections
drawn), ``camera/depth`` (metres), ``map/top_view`` (the map for a person:
objects, hidden regions, the next motion), ``shelf/objects`` (the faces
found, 3D points in the shelf frame, labelled), ``shelf/tcp`` (the arm's TCP,
when the arm reports it) and ``log`` (the step's title). ``rerun`` spawns
the viewer (it needs a display); ``rerun:FILE`` writes a ``.rrd`` recording
to open later with ``rerun FILE``. The episode runs the same without it.

rerun-sdk is an optional extra: ``pip install 'clutter-search[viewer]'``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from clutter_search.search import StepView

logger = logging.getLogger(__name__)

#: the --viewer values
VIEWER_SPECS = ("rerun", "rerun:FILE.rrd")
#: what brings rerun-sdk
INSTALL_HINT = "pip install 'clutter-search[viewer]' (or: pip install rerun-sdk)"


def check_viewer_spec(spec: str) -> Path | None:
    """The .rrd path of a ``rerun:FILE`` spec, None for ``rerun``; ValueError for anything else, or when
    rerun-sdk is not installed (before an episode starts)."""
    path = None
    if spec.startswith("rerun:") and spec[len("rerun:"):]:
        path = Path(spec[len("rerun:"):])
        if path.suffix != ".rrd":
            raise ValueError(f"--viewer {spec}: expected a recording file name ending in .rrd")
        if not path.parent.is_dir():
            raise ValueError(f"--viewer {spec}: no such directory {path.parent}")
    elif spec != "rerun":
        raise ValueError(f"--viewer {spec!r}: expected one of {', '.join(VIEWER_SPECS)}")
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise ValueError(f"--viewer {spec}: rerun-sdk is not installed; {INSTALL_HINT}") from None
    return path


class RerunViewer:
    """Callable with each StepView; sends it to a spawned Rerun viewer or into a .rrd file (close() flushes)."""

    def __init__(self, spec: str, run_name: str) -> None:
        path = check_viewer_spec(spec)
        import rerun as rr

        self._rr = rr
        self.recording = rr.RecordingStream("clutter-search", recording_id=run_name)
        if path is None:
            self.recording.spawn()
        else:
            self.recording.save(str(path))
        self.path = path
        logger.info("viewer: %s", "a spawned Rerun viewer" if path is None else f"recording {path}")

    def __call__(self, view: StepView) -> None:
        rr, rec = self._rr, self.recording
        rec.set_time("step", sequence=view.number)
        rec.log("log", rr.TextLog(view.title))
        if view.left is not None:
            rec.log("camera/left", rr.Image(view.left, color_model="BGR"))
        if view.depth_m is not None:
            rec.log("camera/depth", rr.DepthImage(np.nan_to_num(view.depth_m, nan=0.0).astype(np.float32),
                                                  meter=1.0))
        if view.top_view is not None:
            rec.log("map/top_view", rr.Image(view.top_view, color_model="BGR"))
        if view.locations:
            points = np.array([np.asarray(loc.point_shelf, dtype=float) for loc in view.locations])
            rec.log("shelf/objects", rr.Points3D(points, labels=[loc.key for loc in view.locations], radii=0.01))
        if view.tcp_shelf is not None:
            rec.log("shelf/tcp", rr.Points3D([view.tcp_shelf], labels=["TCP"], radii=0.015))

    def close(self) -> None:
        self.recording.flush()
        if self.path is not None:
            logger.info("viewer: wrote %s (open it with: rerun %s)", self.path, self.path)
