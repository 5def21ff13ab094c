"""A worker's side of a sweep: run one episode, make its results row from its own log.

:class:`EpisodeRunner` loads the object database and builds the recogniser
once, when the worker process starts, then runs episodes one after another.
Each episode runs in a scratch folder on the worker's machine; the runner
returns the row together with the bytes of its ``episode.jsonl``, and the
driver writes that to ``DIR/runs/<run id>/`` (so a cluster needs no shared
file system, and a killed attempt leaves no half run behind).
"""

from __future__ import annotations

import datetime as _dt
import functools
import logging
import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clutter_search.episode_log import LOG_NAME, Episode, read_episode
from clutter_search.evaluation.plan import EpisodeTask, EvaluationConfig, draw_target
from clutter_search.evaluation.store import COLUMN_NAMES
from clutter_search.wiring import RESOLUTIONS, EpisodeSpec, run_spec

logger = logging.getLogger(__name__)

#: Per-step ``timings_s`` entries summed into the row's wall-second columns.
_TIMING_COLUMNS = {"arm_s": "act_s", "perception_s": "perceive_s", "render_s": "capture_s"}


@dataclass(frozen=True)
class EpisodeOutcome:
    """What a worker hands back: the results row and the episode's log (None if none was written)."""

    row: dict[str, Any]
    log: bytes | None


@functools.cache
def code_version() -> str:
    """``<package version>+<git describe>`` in a checkout, else the package version."""
    from clutter_search import __version__

    checkout = Path(__file__).resolve().parents[2]
    if not (checkout / "pyproject.toml").is_file():
        # an installed wheel: a git repository around the environment is some other project's
        return __version__
    try:
        described = subprocess.run(
            ["git", "-C", str(checkout), "describe", "--always", "--dirty", "--tags"],
            capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+{described}" if described else __version__


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def base_row(task: EpisodeTask, config_digest: str, *, target: str | None, reason: str,
             attempts: int) -> dict[str, Any]:
    """A row with the task's columns filled in and every measured column NULL (an episode that never ran)."""
    row: dict[str, Any] = dict.fromkeys(COLUMN_NAMES)
    row.update(seed=task.seed, planner=task.planner, config_digest=config_digest, run_id=task.run_id,
               scene=task.scene_name, objects=task.n_objects, target=target, success=0, reason=reason,
               code_version=code_version(), attempts=attempts, worker=worker_name(), finished_utc=_now())
    return row


def row_from_episode(row: dict[str, Any], episode: Episode) -> dict[str, Any]:
    """``row`` with the columns an episode log gives: its end record and the summed step timings."""
    out = dict(row)
    out["db_digest"] = episode.start.get("object_db_digest") if episode.start else None
    for column, key in _TIMING_COLUMNS.items():
        out[column] = sum(float(step.get("timings_s", {}).get(key, 0.0)) for step in episode.steps)
    out["action_time_s"] = sum(float((step.get("result") or {}).get("duration_s") or 0.0) for step in episode.steps)
    end = episode.end
    if end is None:
        return out
    out.update({name: end.get(name) for name in ("steps", "removals", "pushes", "clears", "failed_actions",
                                                 "contact_free_removals", "shelf_contact_free_removals",
                                                 "false_detections")})
    out["success"] = int(bool(end.get("success")))
    out["reason"] = row["reason"] if row["reason"].startswith("error:") else end_reason(end)
    out["loop_s"] = end.get("wall_time_s")
    if end.get("truth_found") is not None:
        out["found"] = len(end["truth_found"])
        out["known"] = len(end["truth_found"]) + len(end.get("truth_missed") or [])
    return out


def end_reason(end: dict[str, Any]) -> str:
    """Why an episode ended, for the ``reason`` column: its status, with the fault code when a fault ended it."""
    status, code = str(end.get("status")), end.get("fault_code")
    return f"{status}: {code}" if code and status in ("arm fault", "camera fault") else status


def start_visibility(scene: Any, resolution: str) -> dict[str, float]:
    """Type name -> largest visible fraction of its instances before any action (ground truth).

    Only chooses targets for the "hidden" target mode; the episode itself never sees it.
    """
    from clutter_search.sim import Bumblebee2Config, SimWorld

    camera_config = Bumblebee2Config().at_resolution(*RESOLUTIONS[resolution])
    visible: dict[str, float] = {}
    with SimWorld(scene, camera_config=camera_config, noise=False) as world:
        for truth in world.ground_truth():
            visible[truth.name] = max(visible.get(truth.name, 0.0), float(truth.visible_fraction))
    return visible


class EpisodeRunner:
    """Runs tasks of one sweep in this process; the database and recogniser are built once.

    config, config_digest: the sweep's. db_path: object database (None: the
    shipped one on this machine). threads: SURF and OpenCV threads of this
    worker (one per core it has to itself).
    """

    def __init__(self, config: EvaluationConfig, config_digest: str, db_path: str | os.PathLike[str] | None,
                 threads: int = 1) -> None:
        import cv2

        from clutter_search.features.surf import set_num_threads
        from clutter_search.objectdb import db_digest, default_db_path, load_db
        from clutter_search.perception_cycle import build_recognizer

        set_num_threads(threads)
        cv2.setNumThreads(threads)
        self.config = config
        self.config_digest = config_digest
        self.db = load_db(db_path if db_path is not None else default_db_path())
        digest = db_digest(self.db)
        if config.db_digest and digest != config.db_digest:
            raise ValueError(f"{self.db.path} on {socket.gethostname()} has digest {digest}, the sweep's database "
                             f"{config.db_digest}: install the same object database on every node")
        self.recognizer = build_recognizer(self.db)
        code_version()
        logger.info("worker %s ready: %s, %d thread(s)", worker_name(), self.db.path, threads)

    def __call__(self, task: EpisodeTask, attempt: int) -> EpisodeOutcome:
        """Run ``task``; an exception becomes a row with reason ``error: ...`` (and the log so far)."""
        scratch = Path(tempfile.mkdtemp(prefix="clutter-search-episode-"))
        reason = "no end record"
        target = self.config.target
        t0 = time.monotonic()
        try:
            try:
                scene = task.scene()
                if self.config.target_draw is not None:
                    hidden = self.config.target_draw == "hidden"
                    visible = start_visibility(scene, self.config.resolution) if hidden else None
                    target = draw_target(scene, task.seed, tuple(self.db.names), visible)
                spec = EpisodeSpec(scene=scene, planner=task.planner, config=self.config.search_config(target),
                                   camera="sim", arm="teleport" if self.config.teleport else "sim",
                                   resolution=self.config.resolution, noise=True,
                                   camera_effects=self.config.camera_effects, inject=self.config.inject_specs())
                run_spec(spec, scratch, run_id=task.run_id, db=self.db, recognizer=self.recognizer)
            except Exception as exc:  # one broken episode is a row, not the end of the sweep
                logger.exception("%s failed", task)
                reason = f"error: {type(exc).__name__}: {exc}"
            wall_s = time.monotonic() - t0
            row = base_row(task, self.config_digest, target=target, reason=reason, attempts=attempt)
            row["wall_s"] = wall_s
            log_path = scratch / task.run_id / LOG_NAME
            if not log_path.is_file():
                return EpisodeOutcome(row, None)
            return EpisodeOutcome(row_from_episode(row, read_episode(log_path)), log_path.read_bytes())
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
