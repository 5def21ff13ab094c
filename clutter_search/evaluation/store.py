"""The results of a sweep: ``DIR/results.sqlite``, one row per finished episode.

SQLite because it comes with Python, pandas (``read_sql``), duckdb and the
``sqlite3`` shell read it without this project's code, and each row is its
own transaction: a killed sweep keeps every row it finished, and a half-written
row does not exist. Table ``episodes`` has the columns of :data:`COLUMNS`,
keyed by (seed, planner, config_digest); table ``meta`` (key, value) holds
``schema_version``, ``config`` (JSON of the ``EvaluationConfig``),
``config_digest`` and ``created_utc``.

Only the driver of a sweep writes; a file of another configuration or of a
newer schema is refused (:class:`ResultsError`), never changed.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import sqlite3
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

RESULTS_NAME = "results.sqlite"
#: Folder of the episodes' own logs, ``DIR/runs/<run_id>/episode.jsonl``.
RUNS_NAME = "runs"
SCHEMA_VERSION = 1


class ResultsError(ValueError):
    """A results file that cannot be used: names the file and what is wrong."""


@dataclass(frozen=True)
class Column:
    """One column of table ``episodes``: name, SQLite type, meaning (docs/evaluation.md lists them)."""

    name: str
    sql_type: str
    meaning: str


COLUMNS: tuple[Column, ...] = (
    Column("seed", "INTEGER NOT NULL", "scene seed (`sim.random_scene`)"),
    Column("planner", "TEXT NOT NULL", "planner name (`planners.PLANNERS`)"),
    Column("config_digest", "TEXT NOT NULL", "digest of the sweep configuration (table `meta`)"),
    Column("run_id", "TEXT NOT NULL", "run directory under `DIR/runs/` with the episode's `episode.jsonl`"),
    Column("scene", "TEXT NOT NULL", "scene name, `random-<seed>-<objects>`"),
    Column("objects", "INTEGER NOT NULL", "objects in the scene"),
    Column("target", "TEXT", "object type searched for (target mode), NULL: all known objects"),
    Column("success", "INTEGER NOT NULL", "1 if the episode succeeded (every known object found / the target found)"),
    Column("reason", "TEXT NOT NULL", "why it ended: done, target found, step limit, arm fault, error: ..."),
    Column("steps", "INTEGER", "actions executed (removals, pushes, clears, failed ones included)"),
    Column("removals", "INTEGER", "successful removals"),
    Column("pushes", "INTEGER", "successful pushes"),
    Column("clears", "INTEGER", "unknown things taken out of the way"),
    Column("failed_actions", "INTEGER", "actions the arm reported as failed"),
    Column("contact_free_removals", "INTEGER", "removals whose result lists no contact"),
    Column("shelf_contact_free_removals", "INTEGER", "removals that touched no object standing in the shelf"),
    Column("found", "INTEGER", "ground-truth instances recognised"),
    Column("known", "INTEGER", "ground-truth instances of types the database knows"),
    Column("false_detections", "INTEGER", "tracked objects that matched no ground-truth instance"),
    Column("action_time_s", "REAL", "arm time the actions took by the arm's own clock (simulated seconds)"),
    Column("wall_s", "REAL", "wall seconds of the whole episode on its worker (scene build included)"),
    Column("loop_s", "REAL", "wall seconds of the search loop (`EpisodeResult.wall_time_s`)"),
    Column("arm_s", "REAL", "wall seconds spent acting (sum of the steps' `timings_s.act_s`)"),
    Column("perception_s", "REAL", "wall seconds of perception (sum of `timings_s.perceive_s`)"),
    Column("render_s", "REAL", "wall seconds of camera capture, i.e. rendering (sum of `timings_s.capture_s`)"),
    Column("code_version", "TEXT NOT NULL", "clutter-search version on the worker, with `git describe` if a checkout"),
    Column("db_digest", "TEXT", "`objectdb.db_digest` of the database the worker used"),
    Column("attempts", "INTEGER NOT NULL", "1, or 2 when the first worker died mid-episode"),
    Column("worker", "TEXT NOT NULL", "host:pid of the worker process"),
    Column("finished_utc", "TEXT NOT NULL", "when the row was written (ISO 8601, UTC)"),
)
COLUMN_NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)

_CREATE = (
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "CREATE TABLE episodes (" + ", ".join(f"{c.name} {c.sql_type}" for c in COLUMNS)
    + ", PRIMARY KEY (seed, planner, config_digest))",
)


class ResultsStore:
    """Reads and appends the rows of one results file (use as a context manager).

    Open with :meth:`create_or_check` for a sweep (creates the file, or checks
    that it was written by the same configuration) or :meth:`open_existing`
    for a report.
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, meta: dict[str, str]) -> None:
        self.path = path
        self._conn = conn
        self.meta = meta

    # -- opening ---------------------------------------------------------------

    @classmethod
    def create_or_check(cls, path: str | os.PathLike[str], config: Mapping[str, Any], digest: str) -> ResultsStore:
        """Open ``path`` for a sweep of ``config`` (digest ``digest``), creating it if absent.

        Raises ResultsError for a file of another configuration, a newer or
        older schema, or one that is not a results file.
        """
        path = Path(path)
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            conn = _connect(path)
            meta = {"schema_version": str(SCHEMA_VERSION), "config": json.dumps(dict(config), sort_keys=True),
                    "config_digest": digest, "created_utc": _now()}
            with conn:
                for statement in _CREATE:
                    conn.execute(statement)
                conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", meta.items())
            return cls(path, conn, meta)
        store = cls.open_existing(path)
        if store.meta.get("config_digest") != digest:
            store.close()
            raise ResultsError(f"{path}: written by another configuration "
                               f"({_config_difference(store.config, config)}); it is left as it is: "
                               "give the same options to resume it, or another --out for this configuration")
        return store

    @classmethod
    def open_existing(cls, path: str | os.PathLike[str]) -> ResultsStore:
        """Open an existing results file (any configuration); ResultsError if it is not one we can read."""
        path = Path(path)
        if not path.is_file():
            raise ResultsError(f"{path}: no results file here")
        conn = _connect(path)
        try:
            meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
            version = int(meta["schema_version"])
        except (sqlite3.DatabaseError, KeyError, ValueError) as exc:
            conn.close()
            raise ResultsError(f"{path}: not a clutter-search results file ({exc})") from None
        if version != SCHEMA_VERSION:
            conn.close()
            newer = "newer" if version > SCHEMA_VERSION else "older"
            raise ResultsError(f"{path}: results schema version {version} is {newer} than this clutter-search's "
                               f"({SCHEMA_VERSION}); it is left as it is: use the clutter-search that wrote it, "
                               "or another --out")
        return cls(path, conn, meta)

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._conn.close()

    # -- contents --------------------------------------------------------------

    @property
    def config(self) -> dict[str, Any]:
        return json.loads(self.meta["config"])

    def finished(self) -> set[tuple[int, str]]:
        """(seed, planner) of every row of this file's configuration."""
        rows = self._conn.execute("SELECT seed, planner FROM episodes WHERE config_digest = ?",
                                  (self.meta["config_digest"],))
        return {(int(seed), str(planner)) for seed, planner in rows}

    def add(self, row: Mapping[str, Any]) -> None:
        """Insert one row (all of COLUMN_NAMES) in its own transaction."""
        missing = set(COLUMN_NAMES) - set(row)
        if missing:
            raise ValueError(f"results row lacks {sorted(missing)}")
        with self._conn:
            self._conn.execute(f"INSERT INTO episodes ({', '.join(COLUMN_NAMES)}) "
                               f"VALUES ({', '.join('?' * len(COLUMN_NAMES))})",
                               [row[name] for name in COLUMN_NAMES])

    def rows(self) -> list[dict[str, Any]]:
        """Every row, ordered by seed and planner."""
        cursor = self._conn.execute(f"SELECT {', '.join(COLUMN_NAMES)} FROM episodes ORDER BY seed, planner")
        return [dict(zip(COLUMN_NAMES, values)) for values in cursor]


def _connect(path: Path) -> sqlite3.Connection:
    try:
        # A reader (pandas, duckdb) holding the file briefly must not fail a commit.
        return sqlite3.connect(path, timeout=30.0)
    except sqlite3.Error as exc:
        raise ResultsError(f"{path}: cannot open ({exc})") from None


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _config_difference(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    keys: Iterable[str] = sorted(set(old) | set(new))
    diffs = [f"{k}: {old.get(k)!r} there, {new.get(k)!r} here" for k in keys if old.get(k) != new.get(k)]
    return "; ".join(diffs) or "same fields, different digest"
