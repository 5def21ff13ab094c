"""Run a planned sweep: skip the finished rows, run the rest on Ray, keep each row as it arrives.

Every finished episode is written at once: its log to
``DIR/runs/<run id>/episode.jsonl``, then its row to ``DIR/results.sqlite``
(one transaction), so Ctrl-C or a killed driver loses only the episodes
still running, and the same command resumes where it stopped.
"""

from __future__ import annotations

import functools
import logging
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from clutter_search.atomic_io import atomic_write
from clutter_search.episode_log import LOG_NAME
from clutter_search.evaluation.engine import Finished, ray_session, run_tasks
from clutter_search.evaluation.episode import EpisodeRunner, base_row
from clutter_search.evaluation.plan import Sweep
from clutter_search.evaluation.store import RESULTS_NAME, RUNS_NAME, ResultsStore

logger = logging.getLogger(__name__)



@dataclass
class Progress:
    """Counts of a running sweep and the progress line after each finished episode.

    total: tasks of the sweep; done, successes: rows so far (resumed ones
    included); new: rows of this run, which alone set the rate.
    """

    total: int
    done: int = 0
    successes: int = 0
    new: int = 0
    started_s: float = field(default_factory=time.monotonic)

    def add(self, row: Mapping[str, Any]) -> str:
        """Count ``row``; returns ``[done/total] run: outcome | success so far | episodes/h | ETA``."""
        self.done += 1
        self.new += 1
        self.successes += int(row["success"])
        per_s = self.new / max(time.monotonic() - self.started_s, 1e-9)
        eta_s = (self.total - self.done) / per_s
        steps = "" if row["steps"] is None else f", {row['steps']} steps"
        wall = "" if row["wall_s"] is None else f", {row['wall_s']:.0f} s"
        return (f"[{self.done}/{self.total}] {row['run_id']}: {'success' if row['success'] else 'failure'} "
                f"({row['reason']}{steps}{wall}) | success {self.successes}/{self.done} "
                f"({100.0 * self.successes / self.done:.0f}%) | {3600.0 * per_s:.1f} episodes/h | "
                f"ETA {_duration(eta_s)}")


def _duration(seconds: float) -> str:
    minutes, s = divmod(int(round(seconds)), 60)
    hours, m = divmod(minutes, 60)
    return f"{hours}:{m:02d}:{s:02d}"


@dataclass(frozen=True)
class SweepResult:
    """What a run of a sweep did: rows added now, rows already there, the results file."""

    ran: int
    skipped: int
    results: Path


def run_sweep(sweep: Sweep, out_dir: str | os.PathLike[str], *, address: str | None = None,
              workers: int | None = None, on_progress: Callable[[str], None] | None = None,
              make_runner: Callable[[int], Any] | None = None) -> SweepResult:
    """Run the tasks of ``sweep`` that ``out_dir`` has no row for.

    address, workers: see ``engine.ray_session``. on_progress: called with a
    progress line after each episode. make_runner: the workers' runner factory
    (default: an ``EpisodeRunner`` of this sweep; tests pass others). Raises
    ResultsError when ``out_dir`` holds results of another configuration.
    """
    out_dir = Path(out_dir)
    digest = sweep.config.digest()
    with ResultsStore.create_or_check(out_dir / RESULTS_NAME, sweep.config.as_dict(), digest) as store:
        finished = store.finished()
        todo = [task for task in sweep.tasks if task.key not in finished]
        keys = {task.key for task in sweep.tasks}
        kept = [row for row in store.rows() if (row["seed"], row["planner"]) in keys]
        progress = Progress(total=len(sweep.tasks), done=len(kept), successes=sum(r["success"] for r in kept))
        if todo:
            logger.info("%d episode(s) to run, %d already in %s", len(todo), len(kept), store.path)
            runner = make_runner or functools.partial(EpisodeRunner, sweep.config, digest, sweep.db_path)
            with ray_session(address, workers) as engine:
                progress.started_s = time.monotonic()  # the rate is the workers', not Ray's start-up
                for done in run_tasks(todo, runner, engine):
                    row = _keep(store, out_dir, done, digest, sweep.config.target)
                    if on_progress is not None:
                        on_progress(progress.add(row))
    return SweepResult(ran=len(todo), skipped=len(sweep.tasks) - len(todo), results=out_dir / RESULTS_NAME)


def _keep(store: ResultsStore, out_dir: Path, done: Finished, digest: str,
          sweep_target: str | None) -> dict[str, Any]:
    """Write a finished task's log, then its row; returns the row.

    sweep_target: the target of every episode, for the row of a task no worker
    finished (None in random target mode: the worker draws it).
    """
    if done.error is not None:
        row = base_row(done.task, digest, target=sweep_target, reason=done.error, attempts=done.attempts)
        row["worker"], log = "-", None
    else:
        row, log = done.outcome.row, done.outcome.log
    if log is not None:
        run_dir = out_dir / RUNS_NAME / row["run_id"]
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(run_dir / LOG_NAME, log)
    store.add(row)
    return row
