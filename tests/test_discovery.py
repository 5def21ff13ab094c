"""Online discovery (``--learn-unknown``): an unknown thing the loop clears is learned, and met again as known.

The episodes are real: pybullet renders, stereo, SURF and the contour recogniser, the grid map and the
planner; the arm teleports (``--teleport``) and each step takes one frame, to keep them short.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.cli import main
from clutter_search.discovery import add_learned, next_free_name
from clutter_search.objectdb import editing
from clutter_search.episode_log import read_episode
from clutter_search.objectdb import (
    DB_ENV_VAR,
    ModelView,
    ObjectDB,
    ObjectDBError,
    ObjectEntry,
    default_db_path,
    load_db,
    remove_object,
    save_db,
    validate_db,
)
from clutter_search.search import SearchConfig
from clutter_search.sim.object_set import DATABASE_TYPES
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.wiring import EpisodeSpec, run_spec


def _db_without(folder: Path, name: str) -> Path:
    """A copy of the shipped database (file and models/) in ``folder``, without the entry ``name``."""
    shipped = default_db_path()
    shutil.copytree(shipped.parent / "models", folder / "models")
    shutil.copyfile(shipped, folder / "object_db.xml")
    remove_object(folder / "object_db.xml", name)
    return folder / "object_db.xml"


def _shelf(thing: str) -> SceneSpec:
    """The thing in front of a cereal box that hides a tea box (the loop pushes the thing, then clears it)."""
    return SceneSpec(f"unknown-{thing}", (
        ObjectPlacement("cereal_box", 0, 0.30, 0.25),
        ObjectPlacement(thing, 0, 0.30, 0.10),
        ObjectPlacement("tea_box", 0, 0.30, 0.35),
    ))


def _episode(db_path: Path, thing: str, out: Path, run_id: str):
    spec = EpisodeSpec(scene=_shelf(thing), arm="teleport", db_path=db_path, learn_unknown=True,
                       config=SearchConfig(frames=1, max_steps=10, save_images=False))
    result, run_dir = run_spec(spec, out, run_id=run_id)
    return result, read_episode(run_dir)


@pytest.fixture(scope="module", params=[("coffee_can", False), ("plain_yogurt_tub", True)],
                ids=["coffee_can", "plain_yogurt_tub"])
def two_episodes(request, tmp_path_factory):
    """Episode 1 and 2 on the same shelf with a thing the database does not know: (thing, texture-less?, db
    path, its bytes before, (result, log) of each episode)."""
    thing, plain = request.param
    folder = tmp_path_factory.mktemp(thing)
    db_path = _db_without(folder, thing)
    before = db_path.read_bytes()
    first = _episode(db_path, thing, folder / "runs", "episode1")
    second = _episode(db_path, thing, folder / "runs", "episode2")
    return thing, plain, db_path, before, first, second


def test_episode_1_clears_the_unknown_thing_and_learns_it(two_episodes):
    thing, plain, db_path, before, (result, log), _ = two_episodes
    kinds = [s["action"]["kind"] for s in log.steps]
    assert "clear" in kinds and result.clears == 1 and result.success, (kinds, result)
    learned = [s["learned"] for s in log.steps if "learned" in s]
    assert len(learned) == 1 and log.steps[kinds.index("clear")].get("learned") == learned[0]
    record = learned[0]
    assert record["learned"] and record["name"] == "unknown_1" and record["provisional"]
    assert record["db"] == str(db_path) and record["views"] >= 1 and record["textureless"] is plain
    width, depth, height = record["size_m"]
    truth = DATABASE_TYPES[thing].size_m
    # measured from the front by stereo: the grazing sides give no depth, the top may take in some of the lid
    assert abs(height - truth[2]) <= 0.02 and truth[0] - 0.03 <= width <= truth[0] + 0.01, (record, truth)
    assert depth == width  # not seen from the front: taken as deep as wide
    assert db_path.read_bytes() != before


def test_the_learned_entry_is_provisional_with_its_masks_and_loads(two_episodes):
    _, plain, db_path, _, (_, log), _ = two_episodes
    assert validate_db(db_path) == []
    db = load_db(db_path)
    entry = db["unknown_1"]
    assert entry.provisional and entry.textureless is plain and entry.shape == "unknown"
    assert (entry.color_bgr is not None) is plain
    assert not any(e.provisional for e in db if e.name != "unknown_1")
    for view in entry.views:
        image = cv2.imread(str(db.image_path(view)), cv2.IMREAD_UNCHANGED)
        mask = cv2.imread(str(db.mask_path(view)), cv2.IMREAD_UNCHANGED)
        assert image.shape[2] == 4 and np.array_equal(image[:, :, 3], mask)
        assert mask.any() and not mask.all()
    # the crop is the thing: its depth was about the camera's distance to the front face of the shelf's thing
    assert 0.5 < entry.distance_m < 0.9


def test_episode_2_recognises_unknown_1_and_removes_it_without_a_push_or_a_clear(two_episodes):
    _, _, _, _, _, (result, log) = two_episodes
    kinds = [s["action"]["kind"] for s in log.steps]
    assert "push" not in kinds and "clear" not in kinds, kinds
    assert "unknown_1" in [d["object"] for d in log.steps[0]["detections"]]
    assert result.removal_sequence[0] == "unknown_1#0" and result.status == "done", result
    assert result.removals == 3 and result.truth_missed == []
    # unknown_1 is known now: nothing is learned again
    assert not any("learned" in s for s in log.steps)


def test_the_shipped_database_is_never_written_by_learning(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(DB_ENV_VAR, raising=False)
    shipped = default_db_path()
    before = shipped.read_bytes()
    spec = EpisodeSpec(scene=_shelf("coffee_can"), arm="teleport", learn_unknown=True)
    with pytest.raises(ObjectDBError, match="--learn-unknown.*a database of your own"):
        run_spec(spec, tmp_path / "runs")
    code = main(["simulate", "--scene", "fridge-default", "--teleport", "--learn-unknown", "--out",
                 str(tmp_path / "cli")])
    assert code == 2 and "--db PATH" in capsys.readouterr().err
    assert shipped.read_bytes() == before
    assert not (tmp_path / "cli").exists() or not any((tmp_path / "cli").iterdir())


# --------------------------------------------------------------------------
# The database side: the provisional flag, names, the atomic write
# --------------------------------------------------------------------------


def _view(folder: Path, name: str) -> ModelView:
    path = folder / "models" / name / "view_000.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.zeros((30, 40, 3), np.uint8)
    image[5:25, 8:32] = (40, 90, 200)
    cv2.imwrite(str(path), image)
    return ModelView(0.0, path)


def test_provisional_round_trips_and_a_database_without_the_field_reads_as_not_provisional(tmp_path):
    entries = (ObjectEntry("tea", "box", (0.1, 0.05, 0.2), (_view(tmp_path, "tea"),)),
               ObjectEntry("unknown_1", "unknown", (0.08, 0.08, 0.14), (_view(tmp_path, "unknown_1"),),
                           0.7, provisional=True))
    path = save_db(ObjectDB(tmp_path / "db.xml", entries))
    text = path.read_text()
    assert text.count("<provisional>1</provisional>") == 1
    assert "provisional" not in text[text.index("<tea>"):text.index("</tea>")]
    db = load_db(path)
    assert db["unknown_1"].provisional and not db["tea"].provisional
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert int(fs.getNode("unknown_1").getNode("provisional").real()) == 1
    fs.release()
    assert not any(e.provisional for e in load_db(default_db_path()))
    path.write_text(text.replace("<provisional>1</provisional>", "<provisional>2</provisional>"))
    with pytest.raises(ObjectDBError, match=r"unknown_1\.provisional: expected 0 or 1, got 2"):
        load_db(path)


def test_db_list_and_show_say_which_entries_are_provisional(tmp_path, capsys):
    entries = (ObjectEntry("tea", "box", (0.1, 0.05, 0.2), (_view(tmp_path, "tea"),)),
               ObjectEntry("unknown_1", "unknown", (0.08, 0.08, 0.14), (_view(tmp_path, "unknown_1"),),
                           provisional=True))
    path = save_db(ObjectDB(tmp_path / "db.xml", entries))
    assert main(["db", "--db", str(path), "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("tea") and "provisional" not in lines[0]
    assert lines[1].startswith("unknown_1") and lines[1].endswith("provisional")
    assert main(["db", "--db", str(path), "show", "unknown_1"]) == 0
    assert "provisional" in capsys.readouterr().out
    assert main(["db", "--db", str(path), "show", "tea"]) == 0
    assert "provisional" not in capsys.readouterr().out


def test_the_next_name_skips_the_numbers_in_use_and_stray_folders(tmp_path):
    entries = tuple(ObjectEntry(n, "unknown", None, (_view(tmp_path, n),)) for n in ("unknown_1", "unknown_3"))
    db = load_db(save_db(ObjectDB(tmp_path / "db.xml", entries)))
    assert next_free_name(db) == "unknown_2"
    (tmp_path / "models" / "unknown_2").mkdir()
    assert next_free_name(db) == "unknown_4"


def test_a_failed_write_leaves_the_database_and_its_folder_as_they_were(tmp_path, monkeypatch):
    from clutter_search.discovery import SegmentView

    path = save_db(ObjectDB(tmp_path / "db.xml", (ObjectEntry("tea", "box", None, (_view(tmp_path, "tea"),)),)))
    before = path.read_bytes()
    mask = np.zeros((60, 40), bool)
    mask[10:50, 8:32] = True
    bgra = np.dstack([np.full((60, 40, 3), 120, np.uint8), mask.astype(np.uint8) * 255])
    view = SegmentView(1, bgra, mask, 0.0, 0.08, 0.14, 0.7)

    def refuse(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(editing, "save_db", refuse)
    with pytest.raises(OSError, match="disk full"):
        add_learned(path, [view], textureless=False)
    assert path.read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["tea"]
    monkeypatch.undo()
    entry = add_learned(path, [view], textureless=True)
    assert entry.name == "unknown_1" and entry.color_bgr == (120, 120, 120)
    assert load_db(path)["unknown_1"].textureless
    # naming it is the user's word on it: provisional no more, its folder moved
    renamed = editing.rename_object(path, "unknown_1", "tub")["tub"]
    assert not renamed.provisional and load_db(path)["tub"].views[0].image_path.parent.name == "tub"


def test_an_episode_that_learned_resumes_with_the_database_it_left(tmp_path):
    """Cut right after the clear that learned unknown_1: the database is no longer the one the start record
    names, but the one the episode's learning left, so the resume goes on; without --learn-unknown it is refused."""
    import dataclasses
    import json

    from clutter_search.episode_resume import ResumeError

    db_path = _db_without(tmp_path, "coffee_can")
    whole, log = _episode(db_path, "coffee_can", tmp_path / "runs", "whole")
    lines = (log.path if log.path.is_file() else log.path / "episode.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    cut_at = next(i for i, r in enumerate(records) if r.get("type") == "step" and r.get("learned"))
    cut = tmp_path / "cut" / "episode.jsonl"
    cut.parent.mkdir()
    cut.write_text("\n".join(lines[: cut_at + 1]) + "\n")
    spec = EpisodeSpec(scene=_shelf("coffee_can"), arm="teleport", db_path=db_path, learn_unknown=True,
                       config=SearchConfig(frames=1, max_steps=10, save_images=False))
    with pytest.raises(ResumeError, match="learn_unknown"):
        run_spec(dataclasses.replace(spec, learn_unknown=False), tmp_path / "runs", resume=cut)
    resumed, _ = run_spec(spec, tmp_path / "runs", resume=cut)
    assert resumed.success and resumed.removal_sequence == whole.removal_sequence, (resumed, whole)
    assert [e.name for e in load_db(db_path) if e.provisional] == ["unknown_1"]  # nothing learned twice
