"""``clutter-search db learn`` (sim, replay with scripted operator input) and ``db rename``; bad input leaves the
database byte-identical."""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.cli import main
from clutter_search.objectdb import load_db, validate_db
from clutter_search.recognition import Recognizer
from clutter_search.calibration import calibration_to_yaml
from clutter_search.sim import Bumblebee2Config, ObjectPlacement, SceneSpec, SimWorld
from clutter_search.sim.turntable import SimTurntable
from hardware.replay import record
from test_objectdb_cli import run



def tree_hash(folder: Path) -> str:
    """sha256 over every file under ``folder`` (hidden ones too): names and bytes."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()




@pytest.fixture(scope="module")
def replay_dir(tmp_path_factory) -> Path:
    """A recording of a soda can on the learning rig: 0 deg, an empty shelf, 180 deg twice."""
    out = tmp_path_factory.mktemp("replay")
    with SimTurntable("soda_can") as rig:
        def stage(i: int) -> None:
            if i == 1:
                rig.world.remove(rig.key)
            else:
                rig.turn(0.0 if i == 0 else 180.0)

        record(rig.camera, 4, out, before_frame=stage)
    return out


def test_learn_in_sim_writes_views_with_masks_size_and_shape_and_recognition_finds_it(db_path, capsys):
    code, out, err = run(capsys, "db", "--db", str(db_path), "learn", "can", "--sim-type", "soda_can",
                         "--camera", "sim", "--views", "4")
    assert code == 0, err
    assert "learned can: cylinder" in out
    assert validate_db(db_path) == []
    db = load_db(db_path)
    entry = db["can"]
    assert [v.angle_deg for v in entry.views] == [0.0, 90.0, 180.0, 270.0]
    assert entry.shape == "cylinder" and not entry.textureless
    assert np.allclose(entry.size_m, (0.066, 0.066, 0.122), atol=0.01)
    view = cv2.imread(str(db.image_path(entry.views[0])), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(db.mask_path(entry.views[0])), cv2.IMREAD_GRAYSCALE)
    assert view.shape[2] == 4 and np.array_equal(view[:, :, 3], mask)
    assert (db.folder / "models" / "can" / "view_090.png").is_file()
    # the learned views find the can in a scene the default camera sees (0.8 m away, turned 20 deg)
    recognizer = Recognizer.from_db(db)
    with SimWorld(SceneSpec("one-can", (ObjectPlacement("soda_can", 0, 0.3, 0.2, 20.0),)), noise=True) as world:
        names = [d.object_name for d in recognizer.detect(world.camera.capture().left)]
    assert "can" in names


def test_learn_a_plain_pack_marks_it_textureless_with_its_colour(db_path, capsys):
    code, out, err = run(capsys, "db", "--db", str(db_path), "learn", "tub", "--sim-type", "plain_yogurt_tub",
                         "--camera", "sim", "--views", "3")
    assert code == 0, err
    entry = load_db(db_path)["tub"]
    assert entry.textureless and entry.shape == "cylinder"
    assert all(abs(c - t) < 30 for c, t in zip(entry.color_bgr, (236, 240, 240)))
    assert validate_db(db_path) == []


def test_replay_asks_the_operator_refuses_an_empty_view_and_retakes_on_request(db_path, replay_dir, capsys,
                                                                             monkeypatch):
    # turn 0, keep; turn 180 (empty: refused), turn 180, no (retake), turn 180, yes
    monkeypatch.setattr("sys.stdin", io.StringIO("\n\n\n\nn\n\ny\n"))
    code, out, err = run(capsys, "db", "--db", str(db_path), "learn", "cup", "--camera", f"replay:{replay_dir}",
                         "--views", "2", "--preview-dir", str(db_path.parent.parent / "preview"))
    assert code == 0, err
    assert err.count("turn cup to 0 degrees and press Enter") == 1
    assert err.count("turn cup to 180 degrees and press Enter") == 3
    assert "view 180 deg refused: no" in err and err.count("keep it?") == 3
    assert (db_path.parent.parent / "preview" / "cup_view_180.png").is_file()
    entry = load_db(db_path)["cup"]
    assert [v.angle_deg for v in entry.views] == [0.0, 180.0] and entry.shape == "cylinder"


def test_replay_out_of_frames_writes_nothing(db_path, replay_dir, capsys, monkeypatch):
    before = tree_hash(db_path.parent)
    monkeypatch.setattr("sys.stdin", io.StringIO("\n" * 20))
    code, _, err = run(capsys, "db", "--db", str(db_path), "learn", "cup", "--camera", f"replay:{replay_dir}",
                       "--views", "4")
    assert code == 1 and "no frame left for view" in err and "nothing written" in err
    assert tree_hash(db_path.parent) == before


def test_ctrl_c_during_a_view_writes_nothing(db_path, replay_dir, capsys, monkeypatch):
    class Interrupting(io.StringIO):
        calls = 0

        def readline(self, *args):
            Interrupting.calls += 1
            if Interrupting.calls == 3:
                raise KeyboardInterrupt
            return "\n"

    before = tree_hash(db_path.parent)
    monkeypatch.setattr("sys.stdin", Interrupting())
    code, _, err = run(capsys, "db", "--db", str(db_path), "learn", "cup", "--camera", f"replay:{replay_dir}",
                       "--views", "2")
    assert code == 130 and "interrupted: nothing written" in err
    assert tree_hash(db_path.parent) == before


def test_ctrl_c_while_writing_leaves_the_database_as_it_was(db_path, capsys, monkeypatch):
    import clutter_search.objectdb.editing as editing

    def interrupted(db):
        raise KeyboardInterrupt

    before = tree_hash(db_path.parent)
    monkeypatch.setattr(editing, "save_db", interrupted)
    code = main(["db", "--db", str(db_path), "learn", "can", "--sim-type", "soda_can", "--camera", "sim",
                 "--views", "1"])
    assert code == 130
    assert tree_hash(db_path.parent) == before


@pytest.mark.parametrize("argv, message", [
    (["learn", "tea", "--camera", "sim", "--sim-type", "tea_box"], "name: expected a name not yet in the database"),
    (["learn", "9lives", "--camera", "sim"], "9lives"),
    (["learn", "cup", "--camera", "sim"], "sim type: expected one of"),
    (["learn", "cup", "--camera", "bumblebee2"], "bumblebee2: --camera: expected a camera that opens"),
    (["learn", "cup", "--camera", "replay:NOFRAMES"], "no left_NNNNNN.png frames"),
    (["rename", "jam", "marmalade"], "name: expected one of tea, soda_can, got 'jam'"),
    (["rename", "tea", "soda_can"], "new name: expected a name not yet in the database"),
    (["rename", "tea", "green tea"], "green tea"),
])
def test_bad_input_is_one_clear_line_and_the_database_stays_byte_identical(db_path, capsys, argv, message):
    frames = db_path.parent.parent / "no_frames"  # a calibration, no frames
    frames.mkdir()
    calibration_to_yaml(Bumblebee2Config().calibration(), frames / "calib.yml")
    argv = [a.replace("NOFRAMES", str(frames)) for a in argv]
    before = tree_hash(db_path.parent)
    code, _, err = run(capsys, "db", "--db", str(db_path), *argv)
    assert code == 1 and err.count("\n") == 1 and message in err, err
    assert tree_hash(db_path.parent) == before


def test_rename_moves_the_models_folder_and_keeps_everything_else(db_path, capsys):
    before = load_db(db_path)
    code, out, err = run(capsys, "db", "--db", str(db_path), "rename", "soda_can", "cola")
    assert code == 0, err
    assert out.startswith("renamed soda_can to cola")
    after = load_db(db_path)
    assert after.names == ("tea", "cola")
    assert not (db_path.parent / "models" / "soda_can").exists()
    old, new = before["soda_can"], after["cola"]
    assert [after.relative_image_path(v) for v in new.views] == [
        f"models/cola/{Path(v.image_path).name}" for v in old.views]
    assert (new.shape, new.size_m, [v.angle_deg for v in new.views]) == (
        old.shape, old.size_m, [v.angle_deg for v in old.views])
    assert after["tea"] == before["tea"]
    assert validate_db(db_path) == []


def test_learn_into_a_missing_database_says_how_to_start_one(tmp_path, capsys):
    code, _, err = run(capsys, "db", "--db", str(tmp_path / "none.xml"), "learn", "cup", "--camera", "sim")
    assert code == 1 and "start one with `clutter-search db new PATH`" in err
    assert not any(tmp_path.iterdir())
