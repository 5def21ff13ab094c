"""``clutter-search db``: every action, one-line errors, build-sim wiring on a fake renderer."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from clutter_search.cli import main
from clutter_search.objectdb import DB_ENV_VAR, load_db, validate_db

DATA = Path(__file__).parent / "data" / "objectdb"


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    shutil.copytree(DATA, tmp_path / "db")
    return tmp_path / "db" / "object_db.xml"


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
    assert lines[0].startswith(f"{db_path}:16: tea.views[0].image: expected an existing image file")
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
    code, out, _ = run(capsys, "db", "--db", str(db_path), "remove", "jam")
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

    class FakeType:
        def __init__(self, shape, size_m):
            self.shape, self.size_m, self.glossy = shape, size_m, False

    calls = []

    def fake_render(type_name, angles_deg=range(0, 360, 30), distance_m=1.0, *, camera_config=None):
        calls.append((type_name, tuple(angles_deg), distance_m,
                      camera_config.image_size, round(camera_config.focal_px, 6)))
        rng = np.random.default_rng(len(calls))
        return [rng.integers(0, 256, (6, 8, 3), dtype=np.uint8) for _ in angles_deg]

    monkeypatch.setattr(objects, "OBJECT_TYPES", {"tea_box": FakeType("box", (0.1, 0.05, 0.08)),
                                                  "soda_can": FakeType("cylinder", (0.066, 0.066, 0.122))})
    monkeypatch.setattr(sim, "render_model_views", fake_render, raising=False)
    return calls


def test_build_sim_on_a_fake_renderer(tmp_path, capsys, fake_sim):
    """The wiring: every type rendered at 12 angles, 1.0 m, twice the camera resolution, images + XML
    written, progress on stderr."""
    from clutter_search.sim.camera import Bumblebee2Config

    out_path = tmp_path / "built" / "object_db.xml"
    out_path.parent.mkdir()
    code, out, err = run(capsys, "db", "build-sim", "--out", str(out_path))
    assert code == 0, err
    focal = round(2 * Bumblebee2Config().focal_px, 6)
    assert fake_sim == [(n, tuple(range(0, 360, 30)), 1.0, (2048, 1536), focal) for n in ("tea_box", "soda_can")]
    assert "[ 1/2] rendering tea_box" in err and "[ 2/2] rendering soda_can" in err
    assert validate_db(out_path) == []
    db = load_db(out_path)
    assert db.names == ("tea_box", "soda_can")
    assert db["soda_can"].shape == "cylinder" and db["soda_can"].size_m == (0.066, 0.066, 0.122)
    assert db.relative_image_path(db["tea_box"].views[1]) == "models/tea_box/view_030.png"
    assert len(db["tea_box"].views) == 12 and f"wrote {out_path}: 2 objects, 24 views" in out


def test_build_sim_views_option_and_stale_views_deleted(tmp_path, capsys, fake_sim):
    """--views N renders N evenly spaced angles; a rebuild with fewer deletes the views nothing lists."""
    out_path = tmp_path / "object_db.xml"
    code, out, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--views", "24")
    assert code == 0, err
    assert fake_sim[0][1] == tuple(7.5 * k for k in range(0, 48, 2))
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


def test_build_sim_resolution_option(tmp_path, capsys, fake_sim):
    """--resolution WxH reaches the renderer's camera (focal length scaled with width); bad values exit 2."""
    from clutter_search.sim.camera import Bumblebee2Config

    out_path = tmp_path / "object_db.xml"
    code, _, err = run(capsys, "db", "build-sim", "--out", str(out_path), "--resolution", "1024x768")
    assert code == 0, err
    assert {c[3:] for c in fake_sim} == {((1024, 768), round(Bumblebee2Config().focal_px, 6))}
    assert "1024x768" in err
    for bad, message in (("1024", "expected WIDTHxHEIGHT"), ("axb", "expected WIDTHxHEIGHT"),
                         ("0x768", "must be positive")):
        with pytest.raises(SystemExit) as exc:
            main(["db", "build-sim", "--out", str(out_path), "--resolution", bad])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
