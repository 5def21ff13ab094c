"""The model-feature cache on disk: shared by processes that build the same entries at once, and by later readers.

The processes are real (multiprocessing 'spawn': fresh interpreters, as evaluate's workers are), each with
its own ModelFeatureCache on one folder.
"""

from __future__ import annotations

import logging
import multiprocessing
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.features import create_feature
from clutter_search.model_features import ModelFeatureCache, _extract

MODELS = Path(__file__).parent / "data" / "perception" / "models"
#: Rounds of the race: each round asks for every model view with other extractor parameters (new keys), so the
#: builders miss, compute and write the same entries at the same moment once per round.
ROUNDS = 12
#: Generous: two fresh interpreters importing cv2 and numpy on a loaded 2-core machine.
PROCESS_TIMEOUT_S = 300.0


def _images() -> list[np.ndarray]:
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(MODELS.glob("*/*.png"))]


def _params(round_: int) -> tuple[tuple[str, int], ...]:
    return (("nfeatures", 200 + round_),)


class _Count(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.records += 1


def _build(directory: str, barrier, results) -> None:
    """A builder: every round, wait for the other, then get every view's features (computing and writing them)."""
    warnings = _Count()
    logging.getLogger("clutter_search.model_features").addHandler(warnings)
    images = _images()
    hits = misses = 0
    for round_ in range(ROUNDS):
        feature = create_feature("orb", **dict(_params(round_)))
        cache = ModelFeatureCache(directory)  # nothing in memory: every entry comes from disk or is computed
        barrier.wait(PROCESS_TIMEOUT_S)
        for image in images:
            cache.get(image, feature, _params(round_))
        hits, misses = hits + cache.hits, misses + cache.misses
    results.put(("builder", hits, misses, warnings.records))


def _read_back(directory: str, results) -> None:
    """The third process: every entry must come from disk, readable, equal to a fresh computation."""
    warnings = _Count()
    logging.getLogger("clutter_search.model_features").addHandler(warnings)
    cache = ModelFeatureCache(directory)
    unequal = 0
    for round_ in range(ROUNDS):
        feature = create_feature("orb", **dict(_params(round_)))
        for image in _images():
            cached, fresh = cache.get(image, feature, _params(round_)), _extract(image, feature)
            unequal += not all(np.array_equal(getattr(cached, f), getattr(fresh, f))
                               for f in ("points", "sizes", "descriptors"))
    results.put(("reader", cache.hits, cache.misses, warnings.records, unequal))


def _run(ctx, target, *args) -> None:
    process = ctx.Process(target=target, args=args)
    process.start()
    return process


def test_two_processes_building_the_same_entries_leave_a_cache_a_third_reads(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    directory = str(tmp_path / "model-features")
    barrier, results = ctx.Barrier(2), ctx.Queue()
    builders = [_run(ctx, _build, directory, barrier, results) for _ in range(2)]
    outcomes = [results.get(timeout=PROCESS_TIMEOUT_S) for _ in builders]
    for process in builders:
        process.join(PROCESS_TIMEOUT_S)
        assert process.exitcode == 0
    views = len(_images())
    for _, hits, misses, warnings in outcomes:
        assert hits + misses == ROUNDS * views and warnings == 0
    reader = _run(ctx, _read_back, directory, results)
    _, hits, misses, warnings, unequal = results.get(timeout=PROCESS_TIMEOUT_S)
    reader.join(PROCESS_TIMEOUT_S)
    assert reader.exitcode == 0
    assert (hits, misses, warnings, unequal) == (ROUNDS * views, 0, 0, 0)
    files = sorted(Path(directory).iterdir())
    assert len(files) == ROUNDS * views and all(f.suffix == ".npz" and not f.name.startswith(".") for f in files)


@pytest.mark.parametrize("damage", ["truncated", "empty", "not_a_zip"])
def test_a_damaged_entry_is_computed_again_and_replaced(tmp_path, damage, caplog):
    """What a copy cut short or a full disk leaves (a writer of this cache never does): a miss, not a crash."""
    image, feature = _images()[0], create_feature("orb")
    ModelFeatureCache(tmp_path).get(image, feature, ())
    entry, = tmp_path.glob("*.npz")
    good = entry.read_bytes()
    entry.write_bytes({"truncated": good[: len(good) // 2], "empty": b"", "not_a_zip": b"PK\x03\x04" + good[:40]}
                      [damage])
    cache = ModelFeatureCache(tmp_path)
    vf = cache.get(image, feature, ())
    assert (cache.hits, cache.misses) == (0, 1) and "ignoring unreadable cache entry" in caplog.text
    assert np.array_equal(vf.descriptors, _extract(image, feature).descriptors)
    assert entry.read_bytes() == good
    with np.load(entry) as z:  # the rewritten entry is whole
        assert set(z.files) == {"points", "sizes", "descriptors"}
    assert zipfile.is_zipfile(entry)
