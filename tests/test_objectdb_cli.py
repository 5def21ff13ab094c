"""``clutter-search db``: every action, one-line errors, build-sim wiring on a fake renderer."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.cli import main
from clutter_search.objectdb import DB_ENV_VAR, load_db, validate_db

from test_objectdb import snapshot

DATA = Path(__file__).parent / "data" / "objectdb"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_db_is_listed_in_help(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "db" in capsys.readouterr().out


def test_list(db_path, capsys):
    code, out, _ = run(capsys, "db", "--db", str(db_path), "list")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split()[:2] == ["tea", "box"] and "3 views" in lines[0]
    assert lines[1].split()[:2] == ["soda_can", "cylinder"]
    assert lines[2] == f"2 objects in {db_path}"


def test_db_option_after_action_and_env_default(db_path, capsys, monkeypatch):
    assert run(capsys, "db", "list", "--db", str(db_path))[0] == 0
    monkeypatch.setenv(DB_ENV_VAR, str(db_path))
    code, out, _ = run(capsys, "db", "list")
    assert code == 0 and out.splitlines()[-1] == f"2 objects in {db_path}"


def test_show(db_path, capsys):
    code, out, _ = run(capsys, "db", "--db", str(db_path), "show", "soda_can")
    assert code == 0
    assert "shape:      cylinder" in out
    assert "0.066x0.066x0.122 m" in out
    assert "180.00 deg  models/soda_can/view_180.png" in out


def test_show_unknown_is_one_line_error(db_path, capsys):
    code, out, err = run(capsys, "db", "--db", str(db_path), "show", "milk")
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and err.startswith("clutter-search db: error: no object 'milk'")


def test_validate_ok_and_broken(db_path, capsys):
    code, out, _ = run(capsys, "db", "validate", str(db_path))
    assert code == 0 and out.strip() == f"{db_path}: ok (2 objects, 5 model images)"
    (db_path.parent / "models" / "tea" / "view_000.png").unlink()
    code, out, err = run(capsys, "db", "--db", str(db_path), "validate")
    assert code == 1
    lines = err.splitlines()
    assert lines[0].startswith(f"{db_path}: 1 model image(s) missing. Image paths are relative to the database's "
                               f"folder, {db_path.parent}")
    assert lines[1] == "  tea.views[0].image (line 16): models/tea/view_000.png"
    assert lines[-1] == f"{db_path}: 1 problem(s)"


def test_missing_database_is_one_line_error(tmp_path, capsys):
    code, _, err = run(capsys, "db", "--db", str(tmp_path / "none.xml"), "list")
    assert code == 1 and err.count("\n") == 1 and "none.xml: file: expected a readable" in err


def test_add_and_remove(db_path, capsys):
    images = [str(DATA / "extra" / "jam_0.png"), str(DATA / "extra" / "jam_1.png")]
    code, out, err = run(capsys, "db", "--db", str(db_path), "add", "jam", "--images", *images,
                         "--angles", "0", "180", "--shape", "cylinder", "--size", "0.075", "0.075", "0.1")
    assert code == 0, err
    assert "added jam (2 views)" in out
    jam = load_db(db_path)["jam"]
    assert jam.size_m == (0.075, 0.075, 0.1) and [v.angle_deg for v in jam.views] == [0.0, 180.0]
    code, out, _ = run(capsys, "db", "--db", str(db_path), "remove", "jam", "--yes")
    assert code == 0 and "removed jam" in out
    assert load_db(db_path).names == ("tea", "soda_can")
    assert not (db_path.parent / "models" / "jam").exists()


def test_failed_add_is_one_line_error_and_changes_nothing(db_path, capsys):
    before = db_path.read_bytes()
    code, _, err = run(capsys, "db", "--db", str(db_path), "add", "jam",
                       "--images", str(DATA / "extra" / "not_an_image.png"), "--angles", "0")
    assert code == 1 and err.count("\n") == 1
    assert "jam.views[0].image: expected an image file cv2.imread can read, got unreadable" in err
    assert db_path.read_bytes() == before and not (db_path.parent / "models" / "jam").exists()


@pytest.fixture
def fake_sim(monkeypatch):
    """Two fake object types and a fake renderer; returns the list of its calls."""
    sim = pytest.importorskip("clutter_search.sim", reason="clutter_search.sim is not importable")
    from clutter_search.sim import objects

    from clutter_search.sim import models

    class FakeType:
        def __init__(self, shape, size_m, textureless=False):
            self.shape, self.size_m, self.glossy, self.textureless = shape, size_m, False, textureless

    calls = []

    def fake_render(type_name, angles_deg=range(0, 360, 30), distance_m=1.0, *, camera_config=None):
        calls.append((type_name, tuple(angles_deg), distance_m,
                      camera_config.image_size, round(camera_config.focal_px, 6)))
        rng = np.random.default_rng(len(calls))
        mask = np.zeros((20, 24), np.uint8)
        mask[4:16, 5:19] = 255
        return [(rng.integers(0, 256, (20, 24, 3), dtype=np.uint8), mask) for _ in angles_deg]

    types = {"tea_box": FakeType("box", (0.1, 0.05, 0.08)), "soda_can": FakeType("cylinder", (0.066, 0.066, 0.122))}
    monkeypatch.setattr(objects, "DATABASE_TYPES", types)
    monkeypatch.setattr(models, "render_model_silhouettes", fake_render)
    monkeypatch.setattr(sim, "render_model_views", None, raising=False)  # build-sim needs the silhouettes
    return calls, types, FakeType


def test_build_sim_on_a_fake_renderer(tmp_path, capsys, fake_sim):
    """The wiring: every type rendered at 12 angles, 1.0 m, twice the camera resolution, images + XML
    written, progress on stderr."""
    from clutter_search.sim.camera import Bumblebee2Config

    out_path = tmp_path / "built" / "object_db.xml"
    out_path.parent.mkdir()
    code, out, err = run(capsys, "db", "build-sim", "--out", str(out_path))
    assert code == 0, err
    focal = round(2 * Bumblebee2Config().focal_px, 6)
    assert fake_sim[0] == [(n, tuple(range(0, 360, 30)), 1.0, (2048, 1536), focal) for n in ("tea_box", "soda_can")]
    assert "[ 1/2] rendering tea_box" in err and "[ 2/2] rendering soda_can" in err
    assert validate_db(out_path) == []
    db = load_db(out_path)
    assert db.names == ("tea_box", "soda_can")
    assert db["soda_can"].shape == "cylinder" and db["soda_can"].size_m == (0.066, 0.066, 0.122)
    assert db.relative_image_path(db["tea_box"].views[1]) == "models/tea_box/view_030.png"
    assert len(db["tea_box"].views) == 12 and f"wrote {out_path}: 2 objects, 24 views" in out
    assert not db["tea_box"].textureless and not list((out_path.parent / "models" / "tea_box").glob("mask_*"))


def test_build_sim_views_option_and_stale_views_deleted(tmp_path, capsys, fake_sim):
    """--views N renders N evenly spaced angles; a rebuild with fewer deletes the views nothing lists."""
    out_path = tmp_path / "object_db.xml"
    code, out, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--views", "24")
    assert code == 0, err
    assert fake_sim[0][0][1] == tuple(7.5 * k for k in range(0, 48, 2))
    assert len(load_db(out_path)["tea_box"].views) == 24 and "48 views" in out
    assert (tmp_path / "models" / "tea_box" / "view_015.png").exists()
    code, out, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--views", "12")
    assert code == 0, err
    db = load_db(out_path)
    assert [v.angle_deg for v in db["tea_box"].views] == [30.0 * k for k in range(12)]
    assert sorted(p.name for p in (tmp_path / "models" / "tea_box").iterdir()) == sorted(
        v.image_path.name for v in db["tea_box"].views)
    assert validate_db(out_path) == []
    for bad in ("0", "x"):
        with pytest.raises(SystemExit) as exc:
            main(["db", "build-sim", "--out", str(out_path), "--views", bad])
        assert exc.value.code == 2


def test_build_sim_writes_silhouettes_and_colour_of_textureless_types(tmp_path, capsys, fake_sim):
    """A texture-less type gets a mask beside each view and the median colour of its object pixels; --only
    renders the types named and leaves every other entry and its files exactly as they were."""
    calls, types, fake_type = fake_sim
    out_path = tmp_path / "object_db.xml"
    assert run(capsys, "db", "build-sim", "--out", str(out_path))[0] == 0
    before = out_path.read_text()
    tea_files = {p: p.read_bytes() for p in (tmp_path / "models" / "tea_box").iterdir()}
    types["tub"] = fake_type("cylinder", (0.095, 0.095, 0.085), textureless=True)
    calls.clear()
    code, out, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--only", "tub")
    assert code == 0, err
    assert [c[0] for c in calls] == ["tub"] and "3 objects, 12 views rendered" in out and "2 other entries" in out
    db = load_db(out_path)
    assert db.names == ("tea_box", "soda_can", "tub") and db["tub"].textureless
    # the entries kept are written exactly as before, their files untouched
    assert out_path.read_text().split("<tea_box>")[1].split("<tub>")[0] == before.split("<tea_box>")[1].split(
        "</opencv_storage>")[0]
    assert {p: p.read_bytes() for p in (tmp_path / "models" / "tea_box").iterdir()} == tea_files
    view = db["tub"].views[2]
    assert view.mask_path == tmp_path / "models" / "tub" / "mask_060.png"
    image = cv2.imread(str(view.image_path))
    mask = cv2.imread(str(view.mask_path), cv2.IMREAD_UNCHANGED)
    assert mask.shape == image.shape[:2] and set(np.unique(mask)) == {0, 255}
    pixels = np.concatenate([cv2.imread(str(v.image_path))[mask > 0] for v in db["tub"].views])
    assert db["tub"].color_bgr == tuple(int(c) for c in np.median(pixels, axis=0).round())
    code, _, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--only", "tub,nope")
    assert code == 1 and "--only: expected simulated object types" in err and "nope" in err


def test_build_sim_resolution_option(tmp_path, capsys, fake_sim):
    """--resolution WxH reaches the renderer's camera (focal length scaled with width); bad values exit 2."""
    from clutter_search.sim.camera import Bumblebee2Config

    out_path = tmp_path / "object_db.xml"
    code, _, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--resolution", "1024x768")
    assert code == 0, err
    assert {c[3:] for c in fake_sim[0]} == {((1024, 768), round(Bumblebee2Config().focal_px, 6))}
    assert "1024x768" in err
    for bad, message in (("1024", "expected WIDTHxHEIGHT"), ("axb", "expected WIDTHxHEIGHT"),
                         ("0x768", "must be positive")):
        with pytest.raises(SystemExit) as exc:
            main(["db", "build-sim", "--out", str(out_path), "--resolution", bad])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err


# --------------------------------------------------------------------------
# db new: an empty database every reader accepts
# --------------------------------------------------------------------------


def test_new_writes_an_empty_database_that_cv2_lxml_and_load_db_read(tmp_path, capsys):
    import cv2
    from lxml import etree

    path = tmp_path / "mine" / "object_db.xml"
    code, out, err = run(capsys, "db", "new", str(path))
    assert code == 0, err
    assert f"wrote {path}" in out
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened() and fs.getNode("obj_count").real() == 0 and fs.getNode("objects").size() == 0
    fs.release()
    root = etree.parse(str(path)).getroot()
    assert root.tag == "opencv_storage" and root.findtext("obj_count") == "0"
    assert len(load_db(path)) == 0 and validate_db(path) == []
    code, out, _ = run(capsys, "db", "validate", str(path))
    assert code == 0 and out.strip() == f"{path}: ok (0 objects, 0 model images)"
    assert [p.name for p in path.parent.iterdir()] == ["object_db.xml"]  # no temporary file left behind


def test_new_then_add_then_load_finds_the_object(tmp_path, capsys):
    path = tmp_path / "object_db.xml"
    assert run(capsys, "db", "new", str(path))[0] == 0
    code, _, err = run(capsys, "db", "--db", str(path), "add", "tea", "--shape", "box",
                       "--size", "0.1", "0.05", "0.2", "--images", str(DATA / "models" / "tea" / "view_000.png"),
                       "--angles", "0")
    assert code == 0, err
    db = load_db(path)
    assert db.names == ("tea",) and db["tea"].shape == "box"
    assert db.image_path(db["tea"].views[0]) == tmp_path / "models" / "tea" / "view_000.png"
    assert run(capsys, "db", "validate", str(path))[0] == 0


def test_new_refuses_an_existing_file_unless_forced(db_path, capsys):
    before = db_path.read_bytes()
    code, _, err = run(capsys, "db", "new", str(db_path))
    assert code == 1 and err.count("\n") == 1
    assert "expected a path with no file yet (--force replaces one), got an existing file" in err
    assert db_path.read_bytes() == before
    assert run(capsys, "db", "new", str(db_path), "--force")[0] == 0
    assert len(load_db(db_path)) == 0


def test_hand_written_empty_database_with_a_lone_zero_count_loads(tmp_path):
    path = tmp_path / "object_db.xml"
    path.write_text('<?xml version="1.0"?>\n<opencv_storage>\n<obj_count>0</obj_count>\n<objects></objects>\n'
                    "<model_count>0</model_count>\n</opencv_storage>\n")
    assert validate_db(path) == [] and len(load_db(path)) == 0


def test_add_to_a_missing_file_says_how_to_start_one(tmp_path, capsys):
    code, _, err = run(capsys, "db", "--db", str(tmp_path / "none.xml"), "add", "tea",
                       "--images", str(DATA / "models" / "tea" / "view_000.png"), "--angles", "0")
    assert code == 1 and err.count("\n") == 1 and "clutter-search db new PATH" in err
    assert not (tmp_path / "none.xml").exists()


# --------------------------------------------------------------------------
# db validate, shapes, db remove: as a new user meets them
# --------------------------------------------------------------------------


def test_validate_of_a_copy_without_models_says_once_where_images_are_looked_for(tmp_path, capsys):
    shipped = Path(__file__).resolve().parent.parent / "object_db.xml"
    copy = tmp_path / "copy.xml"
    shutil.copyfile(shipped, copy)
    code, _, err = run(capsys, "db", "validate", str(copy))
    assert code == 1
    lines = err.splitlines()
    assert len(lines) <= 8, err
    assert lines[0] == (f"{copy}: 216 model image(s) missing. Image paths are relative to the database's folder, "
                        f"{tmp_path}: a database copied elsewhere needs its models/ folder beside it.")
    assert lines[1].startswith("  tea_box.views[0].image (line ") and lines[1].endswith(": models/tea_box/view_000.png")
    assert lines[-2] == "  ... and 211 more" and lines[-1] == f"{copy}: 216 problem(s)"


def test_validate_refuses_a_shape_without_yaw_fit_and_lists_the_valid_ones(db_path, capsys):
    db_path.write_text(db_path.read_text().replace("<shape>box</shape>", "<shape>bx</shape>", 1))
    code, _, err = run(capsys, "db", "validate", str(db_path))
    assert code == 1
    assert "tea.shape: expected one of box, cylinder, unknown (unknown: no yaw fit), got 'bx'" in err


def test_add_refuses_an_unknown_shape(db_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["db", "--db", str(db_path), "add", "jam", "--shape", "bx",
              "--images", str(DATA / "extra" / "jam_0.png"), "--angles", "0"])
    assert exc.value.code == 2 and "choose from 'box', 'cylinder', 'unknown'" in capsys.readouterr().err
    assert "jam" not in load_db(db_path)


def test_remove_that_deletes_images_needs_yes_when_not_at_a_terminal(db_path, capsys):
    before = snapshot(db_path.parent)
    code, out, err = run(capsys, "db", "--db", str(db_path), "remove", "tea")
    assert code == 1 and out == ""
    assert "nothing removed: to remove tea from" in err and "delete its 3 model image file(s), pass --yes" in err
    assert snapshot(db_path.parent) == before
    code, _, err = run(capsys, "db", "--db", str(db_path), "remove", "tea", "--keep-images")
    assert code == 0, err
    assert "tea" not in load_db(db_path) and (db_path.parent / "models" / "tea" / "view_000.png").is_file()


def test_remove_asks_at_a_terminal(db_path, capsys, monkeypatch):
    class Terminal:
        def __init__(self, answer: str) -> None:
            self.answer = answer

        def isatty(self) -> bool:
            return True

        def readline(self) -> str:
            return self.answer

    monkeypatch.setattr("sys.stdin", Terminal("n\n"))
    code, _, err = run(capsys, "db", "--db", str(db_path), "remove", "tea")
    assert code == 1 and "delete its 3 model image file(s)? [y/N]" in err and "tea" in load_db(db_path)
    monkeypatch.setattr("sys.stdin", Terminal("y\n"))
    assert run(capsys, "db", "--db", str(db_path), "remove", "tea")[0] == 0
    assert "tea" not in load_db(db_path) and not (db_path.parent / "models" / "tea").exists()


def test_remove_from_the_shipped_database_needs_yes_even_keeping_images(db_path, capsys, monkeypatch):
    # the checkout's own object_db.xml is never touched here: a copy stands in for it
    monkeypatch.setattr("clutter_search.cli.db.is_shipped_db", lambda path: Path(path) == db_path)
    before = snapshot(db_path.parent)
    code, _, err = run(capsys, "db", "--db", str(db_path), "remove", "tea", "--keep-images")
    assert code == 1 and f"remove tea from the shipped database {db_path}, pass --yes" in err
    assert snapshot(db_path.parent) == before
    assert run(capsys, "db", "--db", str(db_path), "remove", "tea", "--keep-images", "--yes")[0] == 0


def test_shipped_database_is_recognised(db_path, monkeypatch):
    from clutter_search.objectdb import default_db_path, is_shipped_db

    monkeypatch.delenv(DB_ENV_VAR, raising=False)
    shipped = Path(__file__).resolve().parent.parent / "object_db.xml"
    assert default_db_path() == shipped
    assert is_shipped_db(shipped) and not is_shipped_db(db_path)
