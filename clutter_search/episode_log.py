"""Episode logs: ``runs/<run-id>/episode.jsonl``, one JSON record per line.

Records, in order: one ``start`` (config, scene, seed, object DB digest,
versions), one ``step`` per action, and an ``end`` (summary). Every line is
flushed and fsynced as it is written, so a crash or Ctrl-C loses at most the
line in flight; :func:`read_episode` accepts a log without an ``end`` record
and with a truncated last line. A resumed episode (``episode_resume``) goes
on in the same log: a ``resume`` record after the interrupted part (and its
``end``, if it wrote one), then steps numbered on and the final ``end``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import enum
import hashlib
import json
import logging
import math
import os
import platform
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

logger = logging.getLogger(__name__)

LOG_NAME = "episode.jsonl"
FORMAT_VERSION = 1


class EpisodeLogError(ValueError):
    """An episode log cannot be read: names the file, the line and the problem."""


def to_jsonable(value: Any) -> Any:
    """Convert ``value`` to plain JSON types.

    numpy scalars and arrays become numbers and (nested) lists, NaN and
    infinities become None (strict JSON has neither), dataclasses become
    dicts, sets sorted lists, paths strings, enums their values.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fc":
            return to_jsonable(value.tolist())
        return value.tolist()
    if isinstance(value, enum.Enum):
        return to_jsonable(value.value)
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (set, frozenset)):
        items = [to_jsonable(v) for v in value]
        try:
            return sorted(items)
        except TypeError:
            return items
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    raise TypeError(f"cannot log a value of type {type(value).__name__}: {value!r}")


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, ``sha256:<hex>``."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 16), b""):
            h.update(chunk)
    return f"sha256:{h.hexdigest()}"


def software_versions() -> dict[str, str | None]:
    """Versions of python, numpy, cv2, pybullet and this package (None if absent)."""
    from clutter_search import __version__

    versions: dict[str, str | None] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "clutter_search": __version__,
    }
    try:
        import cv2

        versions["cv2"] = cv2.__version__
    except ImportError:  # pragma: no cover - cv2 is a dependency
        versions["cv2"] = None
    try:
        from importlib.metadata import version

        versions["pybullet"] = version("pybullet")
    except Exception:  # pybullet's module has no __version__; metadata may be absent
        versions["pybullet"] = None
    return versions


def new_run_id(*parts: str) -> str:
    """A sortable run id: UTC time stamp plus the given parts, file-name safe."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    tail = "-".join(re.sub(r"[^A-Za-z0-9_.-]+", "_", p) for p in parts if p)
    return f"{stamp}-{tail}" if tail else stamp


def check_out_dir(out_dir: str | os.PathLike[str]) -> Path:
    """``out_dir`` as a Path; ValueError when it names something other than a directory (``--out``)."""
    base = Path(out_dir)
    if base.exists() and not base.is_dir():
        raise ValueError(f"--out {base}: expected a directory for the run directories, but it is a file")
    for parent in base.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"--out {base}: {parent} is a file, not a directory")
    return base


def make_run_dir(out_dir: str | os.PathLike[str], run_id: str) -> Path:
    """Create ``out_dir/run_id`` (adding ``-2``, ``-3``... if it exists) and return it."""
    base = check_out_dir(out_dir)
    base.mkdir(parents=True, exist_ok=True)
    candidate = base / run_id
    n = 2
    while True:
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            candidate = base / f"{run_id}-{n}"
            n += 1


class EpisodeLog:
    """Append-only writer of one episode's ``episode.jsonl`` (and its images).

    Use as a context manager, or call :meth:`close`. Each record is written as
    one line, flushed and fsynced before the call returns.
    """

    def __init__(self, run_dir: str | os.PathLike[str]) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / LOG_NAME
        self._fh: TextIO | None = open(self.path, "a", encoding="utf-8")
        self.started = False
        self.ended = False
        self.steps_written = 0

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def _write(self, record: dict[str, Any]) -> None:
        if self._fh is None:
            raise ValueError(f"{self.path}: log is closed")
        line = json.dumps(to_jsonable(record), allow_nan=False, separators=(",", ":"))
        self._fh.write(line + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def start(self, *, config: Any = None, scene: Any = None, seed: int | None = None,
              db_digest: str | None = None, **extra: Any) -> None:
        """Write the ``start`` record; versions and wall-clock time are added."""
        if self.started:
            raise ValueError(f"{self.path}: start record already written")
        record = {
            "type": "start",
            "format": FORMAT_VERSION,
            "time_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "config": config,
            "scene": scene,
            "seed": seed,
            "object_db_digest": db_digest,
            "versions": software_versions(),
        }
        record.update(extra)
        self._write(record)
        self.started = True

    def step(self, record: Mapping[str, Any]) -> None:
        """Write one ``step`` record (the loop's summary of one action)."""
        if not self.started:
            raise ValueError(f"{self.path}: write the start record before steps")
        self._write({"type": "step", **record})
        self.steps_written += 1

    def resume(self, record: Mapping[str, Any]) -> None:
        """Write a ``resume`` record: the log goes on with steps and an end (``episode_resume``)."""
        self._write({"type": "resume", **record})
        self.started, self.ended = True, False

    def end(self, record: Mapping[str, Any]) -> None:
        """Write the ``end`` record; further writes are refused."""
        if self.ended:
            raise ValueError(f"{self.path}: end record already written")
        self._write({"type": "end", **record})
        self.ended = True

    def image_path(self, step: int, kind: str, ext: str = "png") -> Path:
        """Where the image ``kind`` (``left``, ``grid``) of step ``step`` goes."""
        img_dir = self.run_dir / "images"
        img_dir.mkdir(exist_ok=True)
        return img_dir / f"step{step:03d}_{kind}.{ext}"

    def save_image(self, step: int, kind: str, image: np.ndarray, ext: str = "png") -> str:
        """Write an HxWx3 uint8 BGR (or HxW grey) image; returns its path relative to the run."""
        import cv2

        path = self.image_path(step, kind, ext)
        if not cv2.imwrite(str(path), image):
            raise OSError(f"{path}: could not write image")
        return str(path.relative_to(self.run_dir))


@dataclass
class Episode:
    """One episode log read back: ``start`` (or None), ``steps``, ``end`` (or None).

    truncated: the last line was cut off mid-write (a crash) and was skipped.
    resumes: the ``resume`` records of a resumed episode, in order; interrupted_ends: the ``end`` records of
    the parts before them (the steps of all parts are in ``steps``, ``end`` is the last part's).
    """

    path: Path
    start: dict[str, Any] | None
    steps: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    truncated: bool = False
    resumes: list[dict[str, Any]] = field(default_factory=list)
    interrupted_ends: list[dict[str, Any]] = field(default_factory=list)

    @property
    def run_dir(self) -> Path:
        return self.path.parent

    @property
    def complete(self) -> bool:
        return self.end is not None


def resolve_log_path(path: str | os.PathLike[str]) -> Path:
    """Accept a run directory or the ``episode.jsonl`` inside it."""
    p = Path(path)
    if p.is_dir():
        p = p / LOG_NAME
    if not p.is_file():
        raise EpisodeLogError(f"{p}: no episode log here (expected a run directory or {LOG_NAME})")
    return p


def read_episode(path: str | os.PathLike[str]) -> Episode:
    """Read an episode log written by :class:`EpisodeLog`.

    Accepts a log without an ``end`` record and a truncated last line (both
    what a crash leaves). Anything else malformed raises EpisodeLogError
    naming the file and line.
    """
    p = resolve_log_path(path)
    lines = p.read_bytes().split(b"\n")
    last_nonempty = max((i for i, line in enumerate(lines, start=1) if line.strip()), default=0)
    episode = Episode(path=p, start=None)
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            if number == last_nonempty:
                # What a crash mid-write leaves; every earlier line is intact.
                logger.warning("%s: line %d is truncated (crash mid-write?); skipped", p, number)
                episode.truncated = True
                break
            raise EpisodeLogError(f"{p}: line {number}: not a JSON record ({exc})") from exc
        except (ValueError, RecursionError) as exc:  # a number of over 4300 digits, nesting past the recursion limit
            raise EpisodeLogError(f"{p}: line {number}: not a JSON record the reader can hold "
                                  f"({str(exc)[:80]})") from None
        if not isinstance(record, dict) or "type" not in record:
            raise EpisodeLogError(f"{p}: line {number}: expected an object with a 'type' field")
        kind = record["type"]
        if kind == "start":
            if episode.start is not None or episode.steps:
                raise EpisodeLogError(f"{p}: line {number}: 'start' must be the first record, once")
            episode.start = record
        elif kind == "step":
            if episode.start is None:
                raise EpisodeLogError(f"{p}: line {number}: 'step' before the 'start' record")
            if episode.end is not None:
                raise EpisodeLogError(f"{p}: line {number}: 'step' after the 'end' record")
            episode.steps.append(record)
        elif kind == "resume":
            if episode.start is None:
                raise EpisodeLogError(f"{p}: line {number}: 'resume' before the 'start' record")
            episode.resumes.append(record)
            if episode.end is not None:
                episode.interrupted_ends.append(episode.end)
                episode.end = None
        elif kind == "end":
            if episode.end is not None:
                raise EpisodeLogError(f"{p}: line {number}: a second 'end' record")
            episode.end = record
        else:
            raise EpisodeLogError(f"{p}: line {number}: unknown record type {kind!r} "
                                  "(expected start, step, end or resume)")
    if episode.start is None:
        raise EpisodeLogError(f"{p}: no 'start' record")
    return episode
