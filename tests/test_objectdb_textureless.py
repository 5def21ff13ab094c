"""Texture-less entries of the object database: colour, silhouette masks, the checks at load, the model set."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from clutter_search.model_features import model_images_from_db
from clutter_search.objectdb import (
    MissingImageError,
    ModelView,
    ObjectDB,
    ObjectDBError,
    ObjectEntry,
    db_digest,
    load_db,
    remove_object,
    save_db,
)

from test_objectdb import as_plain, read_with_cv2

SHIPPED = Path(__file__).resolve().parent.parent / "object_db.xml"
VIEW_HW = (30, 40)


def _write_views(folder: Path, name: str, n: int, *, masks: bool) -> list[ModelView]:
    """n views of 40x30 px (a grey rectangle on black), each with a mask of that rectangle if ``masks``."""
    model_dir = folder / "models" / name
    model_dir.mkdir(parents=True, exist_ok=True)
    views = []
    for k in range(n):
        image = np.zeros((*VIEW_HW, 3), np.uint8)
        image[5:25, 8:32] = (200, 210, 220)
        cv2.imwrite(str(model_dir / f"view_{30 * k:03d}.png"), image)
        mask_path = None
        if masks:
            mask = np.where(image[..., 0] > 0, 255, 0).astype(np.uint8)
            mask_path = model_dir / f"mask_{30 * k:03d}.png"
            cv2.imwrite(str(mask_path), mask)
        views.append(ModelView(30.0 * k, model_dir / f"view_{30 * k:03d}.png", mask_path))
    return views


@pytest.fixture
def plain_db(tmp_path) -> Path:
    """A database of one textured entry and one texture-less entry with masks, saved."""
    textured = ObjectEntry("tea", "box", (0.1, 0.05, 0.2), tuple(_write_views(tmp_path, "tea", 2, masks=False)))
    plain = ObjectEntry("tub", "cylinder", (0.095, 0.095, 0.085), tuple(_write_views(tmp_path, "tub", 2, masks=True)),
                        textureless=True, color_bgr=(236, 240, 241))
    return save_db(ObjectDB(tmp_path / "object_db.xml", (textured, plain)))


def test_a_textureless_entry_round_trips_and_cv2_reads_the_same(plain_db):
    db = load_db(plain_db)
    tub = db["tub"]
    assert tub.textureless and tub.color_bgr == (236, 240, 241)
    assert all(v.mask_path is not None and v.mask_path.is_absolute() and v.mask_path.is_file() for v in tub.views)
    assert not db["tea"].textureless and db["tea"].color_bgr is None
    assert all(v.mask_path is None for v in db["tea"].views)
    text = plain_db.read_text()
    assert "<textureless>1</textureless>" in text and "<mask>models/tub/mask_000.png</mask>" in text
    # the textured entry is written exactly as before the fields existed
    tea_node = text[text.index("<tea>"):text.index("</tea>")]
    assert "textureless" not in tea_node and "mask" not in tea_node and "color_bgr" not in tea_node
    fs = cv2.FileStorage(str(plain_db), cv2.FILE_STORAGE_READ)
    node = fs.getNode("tub")
    assert int(node.getNode("textureless").real()) == 1
    color = node.getNode("color_bgr")
    assert [int(color.at(i).real()) for i in range(color.size())] == [236, 240, 241]
    assert node.getNode("views").at(1).getNode("mask").string() == "models/tub/mask_030.png"
    fs.release()
    assert read_with_cv2(plain_db) == as_plain(db)


def test_the_features_model_set_leaves_textureless_entries_out(plain_db):
    models = model_images_from_db(load_db(plain_db))
    assert {m.object_name for m in models} == {"tea"} and len(models) == 2


def test_the_digest_covers_the_masks(plain_db):
    before = db_digest(load_db(plain_db))
    mask = plain_db.parent / "models" / "tub" / "mask_030.png"
    m = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    m[0, 0] = 255
    cv2.imwrite(str(mask), m)
    assert db_digest(load_db(plain_db)) != before


def test_removing_a_textureless_entry_deletes_its_masks(plain_db):
    remove_object(plain_db, "tub")
    assert not (plain_db.parent / "models" / "tub").exists()
    assert load_db(plain_db).names == ("tea",)


def _edit(db_path: Path, old: str, new: str) -> None:
    text = db_path.read_text()
    assert old in text
    db_path.write_text(text.replace(old, new, 1))


def _mask(db_path: Path) -> Path:
    return db_path.parent / "models" / "tub" / "mask_030.png"


def _refused(db_path: Path, field: str, *words: str) -> ObjectDBError:
    with pytest.raises(ObjectDBError) as info:
        load_db(db_path)
    message = str(info.value)
    assert message.startswith(str(db_path)) and f"{field}:" in message, message
    for word in words:
        assert word in message, message
    return info.value


@pytest.mark.parametrize("what, change, field, words", [
    ("missing file", lambda p: _mask(p).unlink(), "tub.views[1].mask", ("mask_030.png", "missing")),
    ("empty", lambda p: cv2.imwrite(str(_mask(p)), np.zeros(VIEW_HW, np.uint8)), "tub.views[1].mask",
     ("at least 100 object pixels", "'models/tub/mask_030.png': 0")),
    ("too few pixels", lambda p: cv2.imwrite(str(_mask(p)), np.pad(np.full((5, 5), 255, np.uint8), ((0, 25), (0, 35)))),
     "tub.views[1].mask", ("at least 100", "mask_030.png': 25")),
    ("all object", lambda p: cv2.imwrite(str(_mask(p)), np.full(VIEW_HW, 255, np.uint8)), "tub.views[1].mask",
     ("background around it",)),
    ("wrong size", lambda p: cv2.imwrite(str(_mask(p)), np.pad(np.full((20, 20), 255, np.uint8), 5)),
     "tub.views[1].mask", ("view image's size 40x30", "30x30")),
    ("three channels", lambda p: cv2.imwrite(str(_mask(p)), np.full((*VIEW_HW, 3), 255, np.uint8)),
     "tub.views[1].mask", ("single-channel", "3 channel")),
    ("grey levels", lambda p: cv2.imwrite(str(_mask(p)), np.full(VIEW_HW, 128, np.uint8)), "tub.views[1].mask",
     ("0 (background) and 255 (object) only",)),
    ("unreadable", lambda p: _mask(p).write_bytes(b"not a png"), "tub.views[1].mask", ("unreadable",)),
])
def test_a_textureless_entry_without_a_usable_silhouette_is_refused(plain_db, what, change, field, words):
    change(plain_db)
    error = _refused(plain_db, field, *words)
    assert isinstance(error, MissingImageError) == (what == "missing file")


@pytest.mark.parametrize("old, new, field, words", [
    ("\n      <mask>models/tub/mask_030.png</mask>", "", "tub.views[1].mask", ("a silhouette mask for each view",)),
    ("<textureless>1</textureless>", "<textureless>2</textureless>", "tub.textureless", ("0 or 1",)),
    ("<textureless>1</textureless>", "<textureless>yes</textureless>", "tub.textureless", ("an integer",)),
    ("236 240 241", "236 240", "tub.color_bgr", ("three whole numbers 0-255",)),
    ("236 240 241", "236 240 256", "tub.color_bgr", ("three whole numbers 0-255",)),
    ("<mask>models/tub/mask_030.png</mask>", "<mask>../mask_030.png</mask>", "tub.views[1].mask", ("'..'",)),
])
def test_bad_textureless_fields_are_refused_with_the_field(plain_db, old, new, field, words):
    _edit(plain_db, old, new)
    _refused(plain_db, field, *words)


def test_a_textureless_entry_needs_a_colour_and_a_size(plain_db):
    text = plain_db.read_text()
    start = text.index("  <color_bgr>")
    plain_db.write_text(text[:start] + text[text.index("</color_bgr>", start) + len("</color_bgr>\n"):])
    _refused(plain_db, "tub.color_bgr", "colour of a texture-less object", "got none")


def test_a_mask_on_a_textured_view_is_checked_too(plain_db, tmp_path):
    _edit(plain_db, "<image>models/tea/view_030.png</image>",
          "<image>models/tea/view_030.png</image>\n      <mask>models/tea/nothing.png</mask>")
    _refused(plain_db, "tea.views[1].mask", "missing")


def test_check_images_false_reads_paths_only(plain_db):
    _mask(plain_db).unlink()
    assert load_db(plain_db, check_images=False)["tub"].textureless


# -- the shipped database -----------------------------------------------------------


def test_the_shipped_database_has_the_textureless_types_with_silhouettes():
    from clutter_search.sim.objects import OBJECT_TYPES, TEXTURELESS_TYPES

    db = load_db(SHIPPED)
    assert [n for n in db.names if n in TEXTURELESS_TYPES] == list(TEXTURELESS_TYPES)
    for name, obj in TEXTURELESS_TYPES.items():
        entry = db[name]
        assert entry.textureless and entry.size_m == obj.size_m and entry.shape == obj.shape
        for view in entry.views:
            image = cv2.imread(str(view.image_path))
            mask = cv2.imread(str(view.mask_path), cv2.IMREAD_UNCHANGED)
            assert mask.shape == image.shape[:2]
            # the silhouette is the object: its pixels are far from the background, its colour the entry's
            on = image[mask > 0].astype(float)
            assert np.abs(np.median(on, axis=0) - entry.color_bgr).max() < 40, name
        # the entry's colour is near the type's surface colour as lit at the model views
        assert np.abs(np.subtract(entry.color_bgr, obj.color_bgr)).max() < 60, (name, entry.color_bgr)
    for name in OBJECT_TYPES:
        assert not db[name].textureless and all(v.mask_path is None for v in db[name].views)


def test_the_shipped_surf_model_set_is_the_textured_groceries():
    from clutter_search.sim.objects import OBJECT_TYPES

    models = model_images_from_db(load_db(SHIPPED))
    assert sorted({m.object_name for m in models}) == sorted(OBJECT_TYPES)
    assert len(models) == 12 * len(OBJECT_TYPES)


def test_the_shipped_database_is_written_back_byte_for_byte(tmp_path):
    shutil.copytree(SHIPPED.parent / "models", tmp_path / "models")
    copy = tmp_path / "object_db.xml"
    shutil.copy(SHIPPED, copy)
    save_db(load_db(copy))
    assert copy.read_bytes() == SHIPPED.read_bytes()
