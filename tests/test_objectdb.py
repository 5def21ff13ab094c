"""Object database: load, save, cv2.FileStorage agreement, edits that fail cleanly."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from lxml import etree

import clutter_search
from clutter_search import atomic_io
from clutter_search.objectdb import (
    DB_ENV_VAR,
    ModelView,
    ObjectDB,
    ObjectDBError,
    ObjectEntry,
    add_object,
    db_digest,
    default_db_path,
    load_db,
    relative_image_path,
    remove_object,
    save_db,
    serialize_db,
    validate_db,
)
from clutter_search.objectdb import editing, reader

DATA = Path(__file__).parent / "data" / "objectdb"


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too) with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def read_with_cv2(path: Path) -> dict:
    """The database's content as cv2.FileStorage sees it."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()

    def seq(node: cv2.FileNode) -> list:
        if node.isNone():
            return []
        items = [node.at(i) for i in range(node.size())] if node.isSeq() else [node]
        return [n.string() if n.isString() else n.real() for n in items]

    out = {"obj_count": int(fs.getNode("obj_count").real()), "objects": seq(fs.getNode("objects")),
           "model_count": [int(v) for v in seq(fs.getNode("model_count"))], "nodes": {}}
    for name in out["objects"]:
        node = fs.getNode(name)
        views = node.getNode("views")
        view_nodes = [views.at(i) for i in range(views.size())] if views.isSeq() else []
        size = node.getNode("size_m")
        color = node.getNode("color_bgr")
        out["nodes"][name] = {
            "shape": node.getNode("shape").string(),
            "size_m": None if size.isNone() else tuple(seq(size)),
            "distance_m": node.getNode("distance_m").real(),
            "textureless": not node.getNode("textureless").isNone() and node.getNode("textureless").real() == 1,
            "color_bgr": None if color.isNone() else tuple(int(v) for v in seq(color)),
            "views": [(v.getNode("angle_deg").real(), v.getNode("image").string(),
                       None if v.getNode("mask").isNone() else v.getNode("mask").string()) for v in view_nodes],
        }
    fs.release()
    return out


def as_plain(db: ObjectDB) -> dict:
    return {
        "obj_count": len(db), "objects": list(db.names), "model_count": [o.model_count for o in db],
        "nodes": {o.name: {"shape": o.shape, "size_m": o.size_m, "distance_m": o.distance_m,
                           "textureless": o.textureless, "color_bgr": o.color_bgr,
                           "views": [(v.angle_deg, db.relative_image_path(v),
                                      None if v.mask_path is None else relative_image_path(db.folder, v.mask_path))
                                     for v in o.views]} for o in db},
    }


def write_xml(db_path: Path, text: str | bytes) -> Path:
    data = text.encode("utf-8") if isinstance(text, str) else text
    db_path.write_bytes(data)
    return db_path


GOOD_HEAD = """<?xml version="1.0"?>
<opencv_storage>
<obj_count>1</obj_count>
<objects>tea</objects>
<model_count>1</model_count>
"""


def one_object(image: str = "models/tea/view_000.png", shape: str = "box") -> str:
    return (GOOD_HEAD + f"<tea>\n  <shape>{shape}</shape>\n  <size_m>0.1 0.05 0.2</size_m>\n"
            f"  <views>\n    <_>\n      <angle_deg>0.</angle_deg>\n      <image>{image}</image></_></views></tea>\n"
            "</opencv_storage>\n")


# --------------------------------------------------------------------------
# Loading, lookup, defaults
# --------------------------------------------------------------------------


def test_load_fixture(db_path):
    db = load_db(db_path)
    assert db.names == ("tea", "soda_can")
    tea = db["tea"]
    assert tea.shape == "box"
    assert tea.size_m == (0.125, 0.065, 0.078)
    assert tea.distance_m == 1.0
    assert [v.angle_deg for v in tea.views] == [0.0, 120.0, 240.0]
    assert tea.views[1].image_path == db_path.parent / "models" / "tea" / "view_120.png"
    assert db.image_path(tea.views[1]) == tea.views[1].image_path
    assert db.relative_image_path(tea.views[1]) == "models/tea/view_120.png"
    assert "soda_can" in db and "milk" not in db and len(db) == 2
    assert db.get("milk") is None
    with pytest.raises(KeyError, match="no object 'milk'.*known: tea, soda_can"):
        db["milk"]
    assert validate_db(db_path) == []


def test_loaded_image_paths_work_from_any_working_directory(db_path, monkeypatch, tmp_path):
    monkeypatch.chdir(db_path.parent.parent)
    db = load_db(Path("db") / "object_db.xml")
    monkeypatch.chdir(tmp_path.parent)
    assert db.path == db_path and all(v.image_path.is_absolute() for o in db for v in o.views)
    assert all(cv2.imread(str(v.image_path)) is not None for o in db for v in o.views)


def test_save_refuses_images_outside_the_target_folder(db_path, tmp_path):
    db = load_db(db_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with pytest.raises(ObjectDBError, match="views: expected image paths inside the database folder"):
        save_db(db, elsewhere / "object_db.xml")
    assert not (elsewhere / "object_db.xml").exists()


def test_default_db_path_is_the_checkout_file_unless_env_overrides(monkeypatch, tmp_path):
    monkeypatch.delenv(DB_ENV_VAR, raising=False)
    assert default_db_path() == Path(clutter_search.__file__).resolve().parent.parent / "object_db.xml"
    monkeypatch.setenv(DB_ENV_VAR, str(tmp_path / "other.xml"))
    assert default_db_path() == tmp_path / "other.xml"


def test_missing_file(tmp_path):
    with pytest.raises(ObjectDBError, match="nope.xml: file: expected a readable object database file"):
        load_db(tmp_path / "nope.xml")


def test_error_message_names_file_line_field_expected(db_path):
    write_xml(db_path, GOOD_HEAD.replace("<obj_count>1", "<obj_count>x") + "</opencv_storage>\n")
    with pytest.raises(ObjectDBError) as info:
        load_db(db_path)
    err = info.value
    assert (err.path, err.line, err.field) == (str(db_path), 3, "obj_count")
    assert str(err) == f"{db_path}:3: obj_count: expected an integer, got 'x'"


# --------------------------------------------------------------------------
# Saving: round trip, FileStorage format, both readers agree
# --------------------------------------------------------------------------


def test_save_is_idempotent_and_round_trips(db_path):
    original = db_path.read_bytes()
    db = load_db(db_path)
    save_db(db)
    assert db_path.read_bytes() == original
    copy = db_path.with_name("copy.xml")
    save_db(db, copy)
    again = load_db(copy)
    assert again.objects == db.objects


def test_save_is_atomic_leaves_no_temp_files_and_keeps_mode(db_path):
    os.chmod(db_path, 0o640)
    before = set(os.listdir(db_path.parent))
    save_db(load_db(db_path))
    assert set(os.listdir(db_path.parent)) == before
    assert db_path.stat().st_mode & 0o777 == 0o640


def test_save_refuses_invalid_db_and_writes_nothing(db_path):
    db = load_db(db_path)
    before = snapshot(db_path.parent)
    bad = ObjectDB(db_path, db.objects + (ObjectEntry("jam", "cylinder", None, (ModelView(0.0, "models/jam/x.png"),)),))
    with pytest.raises(ObjectDBError, match=r"jam\.views\[0\]\.image: expected an existing image file"):
        save_db(bad)
    with pytest.raises(ObjectDBError, match="objects: expected a name"):
        save_db(ObjectDB(db_path, (ObjectEntry("bad name", "box", None, ()),)))
    assert snapshot(db_path.parent) == before


def _tricky_db(folder: Path) -> ObjectDB:
    """One object whose image names need quoting and escaping, an unknown size and fractional angles."""
    (folder / "models" / "jam").mkdir(parents=True)
    rng = np.random.default_rng(5)
    views = []
    for angle, name in [(12.5, "1st view & lid.png"), (300.25, "second.png")]:
        cv2.imwrite(str(folder / "models" / "jam" / name), rng.integers(0, 256, (8, 8, 3), dtype=np.uint8))
        views.append(ModelView(angle, f"models/jam/{name}"))
    return ObjectDB(folder / "object_db.xml", (ObjectEntry("jam", "cylinder", None, views, 0.8),))


@pytest.mark.parametrize("case", ["fixture", "single", "empty", "tricky"])
def test_cv2_filestorage_and_lxml_read_the_same(db_path, case):
    db = load_db(db_path)
    if case == "single":
        db = ObjectDB(db_path, db.objects[:1])
    elif case == "empty":
        db = ObjectDB(db_path, ())
    elif case == "tricky":
        db = _tricky_db(db_path.parent / "tricky")
    save_db(db)
    assert db.path.read_bytes().startswith(b'<?xml version="1.0"?>\n<opencv_storage>\n')
    ours = as_plain(load_db(db.path))
    assert ours == as_plain(db)
    assert read_with_cv2(db.path) == ours


def _write_with_cv2(db: ObjectDB, path: Path) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("obj_count", len(db))
    fs.startWriteStruct("objects", cv2.FileNode_SEQ)
    for name in db.names:
        fs.write("", name)
    fs.endWriteStruct()
    fs.startWriteStruct("model_count", cv2.FileNode_SEQ)
    for o in db:
        fs.write("", o.model_count)
    fs.endWriteStruct()
    for o in db:
        fs.startWriteStruct(o.name, cv2.FileNode_MAP)
        fs.write("shape", o.shape)
        fs.startWriteStruct("size_m", cv2.FileNode_SEQ)
        for v in o.size_m:
            fs.write("", v)
        fs.endWriteStruct()
        fs.write("distance_m", o.distance_m)
        fs.startWriteStruct("views", cv2.FileNode_SEQ)
        for v in o.views:
            fs.startWriteStruct("", cv2.FileNode_MAP)
            fs.write("angle_deg", v.angle_deg)
            fs.write("image", db.relative_image_path(v))
            fs.endWriteStruct()
        fs.endWriteStruct()
        fs.endWriteStruct()
    fs.release()


def _shape_of(path: Path) -> list[tuple[str, int]]:
    """Element tags with their depth, in document order."""
    root = etree.parse(str(path)).getroot()
    return [(e.tag, len(list(e.iterancestors()))) for e in root.iter()]


def test_format_mirrors_what_cv2_filestorage_writes(db_path):
    db = load_db(db_path)
    theirs = db_path.with_name("written_by_cv2.xml")
    _write_with_cv2(db, theirs)
    assert _shape_of(db_path) == _shape_of(theirs)
    assert load_db(theirs).objects == db.objects
    ours_lines = db_path.read_text().splitlines()
    theirs_lines = theirs.read_text().splitlines()
    # Same text line for line; only float spellings differ (we write 0.065, OpenCV 0.065000000000000002).
    number = re.compile(r"[-+]?[0-9][0-9.e+-]*")
    assert [number.sub("N", line) for line in ours_lines] == [number.sub("N", line) for line in theirs_lines]


def test_digest_changes_with_an_image(db_path):
    db = load_db(db_path)
    first = db_digest(db)
    assert first.startswith("sha256:") and db_digest(db) == first
    cv2.imwrite(str(db.image_path(db["tea"].views[0])), np.zeros((12, 16, 3), np.uint8))
    assert db_digest(db) != first


# --------------------------------------------------------------------------
# One test per malformed input
# --------------------------------------------------------------------------


def assert_problem(path: Path, field: str, expected: str, line: int | None) -> ObjectDBError:
    with pytest.raises(ObjectDBError) as info:
        load_db(path)
    err = info.value
    assert err.field == field, str(err)
    assert expected in err.expected, str(err)
    assert err.line == line, str(err)
    assert str(err).startswith(f"{path}:{line}: {field}: expected" if line else f"{path}: {field}: expected")
    return err


def test_malformed_xml(db_path):
    write_xml(db_path, GOOD_HEAD + "<tea>\n  <shape>box</shap>\n</tea>\n</opencv_storage>\n")
    err = assert_problem(db_path, "XML", "well-formed XML", 7)
    assert "shap" in err.got


def test_truncated_file(db_path):
    write_xml(db_path, db_path.read_bytes()[:200])
    assert_problem(db_path, "XML", "well-formed XML", 11)


def test_wrong_root(db_path):
    write_xml(db_path, '<?xml version="1.0"?>\n<storage><obj_count>0</obj_count></storage>\n')
    assert_problem(db_path, "root", "<opencv_storage>", 2)


def test_obj_count_disagrees_with_objects(db_path):
    text = db_path.read_text().replace("<obj_count>2</obj_count>", "<obj_count>3</obj_count>")
    err = assert_problem(write_xml(db_path, text), "obj_count", "the number of names in <objects> (2)", 3)
    assert err.got == "3"


def test_model_count_length_disagrees(db_path):
    text = db_path.read_text().replace("  3 2</model_count>", "  3</model_count>")
    assert_problem(write_xml(db_path, text), "model_count", "one count per object (2)", 6)


def test_model_count_disagrees_with_views(db_path):
    text = db_path.read_text().replace("  3 2</model_count>", "  3 12</model_count>")
    err = assert_problem(write_xml(db_path, text), "model_count[1]", "the number of views of 'soda_can' (2)", 6)
    assert err.got == "12"


def test_listed_object_without_node(db_path):
    text = db_path.read_text().replace("tea soda_can</objects>", "tea soda_can milk</objects>")
    text = text.replace("<obj_count>2", "<obj_count>3").replace("3 2</model_count>", "3 2 1</model_count>")
    assert_problem(write_xml(db_path, text), "milk", "a <milk> node (listed in <objects>)", 4)


def test_node_not_listed(db_path):
    text = db_path.read_text().replace("tea soda_can</objects>", "tea</objects>")
    text = text.replace("<obj_count>2", "<obj_count>1").replace("3 2</model_count>", "3</model_count>")
    assert_problem(write_xml(db_path, text), "soda_can", "a node for a name listed in <objects>", 23)


def test_duplicate_names(db_path):
    text = db_path.read_text().replace("tea soda_can</objects>", "tea tea</objects>")
    problems = validate_db(write_xml(db_path, text))
    assert [(p.field, p.line) for p in problems][:1] == [("objects", 4)]
    assert problems[0].got == "'tea' twice"


def test_duplicate_object_node(db_path):
    text = db_path.read_text()
    tea = text[text.index("<tea>"): text.index("</tea>") + len("</tea>\n")]
    text = text.replace("</opencv_storage>", tea + "</opencv_storage>")
    err = assert_problem(write_xml(db_path, text), "tea", "each node once", 35)
    assert "first on line 8" in err.got


@pytest.mark.parametrize("bad", ["9lives", "objects", "xml_thing", "tea.box", "té"])
def test_invalid_name(db_path, bad):
    text = GOOD_HEAD.replace("<objects>tea", f"<objects>{bad}") + "</opencv_storage>\n"
    problems = validate_db(write_xml(db_path, text))
    assert problems and problems[0].field == "objects" and problems[0].line == 4, problems
    assert repr(bad) in problems[0].got


def test_missing_image(db_path):
    (db_path.parent / "models" / "soda_can" / "view_180.png").unlink()
    err = assert_problem(db_path, "soda_can.views[1].image", "an existing image file", 34)
    assert "view_180.png" in err.got


def test_unreadable_image(db_path):
    (db_path.parent / "models" / "tea" / "view_120.png").write_bytes(b"not a png at all")
    err = assert_problem(db_path, "tea.views[1].image", "an image cv2.imread can read", 19)
    assert "unreadable" in err.got


@pytest.mark.parametrize("image", ["../outside.png", "/etc/passwd", "models/../../outside.png", "models\\tea\\x.png"])
def test_image_path_escaping_the_folder(db_path, image):
    shutil.copy(DATA / "extra" / "jam_0.png", db_path.parent.parent / "outside.png")
    assert_problem(write_xml(db_path, one_object(image)), "tea.views[0].image", "a relative POSIX path", 12)


def test_image_symlink_escaping_the_folder(db_path):
    outside = db_path.parent.parent / "outside.png"
    shutil.copy(DATA / "extra" / "jam_0.png", outside)
    (db_path.parent / "models" / "link.png").symlink_to(outside)
    assert_problem(write_xml(db_path, one_object("models/link.png")), "tea.views[0].image",
                   "a path that stays inside", 12)


def test_external_entity_is_never_resolved(db_path):
    text = ('<?xml version="1.0"?>\n<!DOCTYPE opencv_storage [ <!ENTITY xxe SYSTEM "file:///etc/passwd"> ]>\n'
            + one_object().split("\n", 1)[1].replace("<shape>box", "<shape>&xxe;"))
    err = assert_problem(write_xml(db_path, text), "DOCTYPE", "no DTD or entity declarations", 2)
    assert "root:" not in str(err)


def test_billion_laughs(db_path):
    lols = "".join(f'  <!ENTITY lol{i} "{("&lol%d;" % (i - 1)) * 10}">\n' for i in range(1, 10))
    text = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [\n  <!ENTITY lol0 "lol">\n' + lols + "]>\n"
            "<opencv_storage><objects>&lol9;</objects></opencv_storage>\n")
    assert_problem(write_xml(db_path, text), "DOCTYPE", "no DTD or entity declarations", 2)


def test_plain_doctype_and_undeclared_entity(db_path):
    write_xml(db_path, '<?xml version="1.0"?>\n<!DOCTYPE opencv_storage SYSTEM "http://example.com/x.dtd">\n'
              "<opencv_storage/>\n")
    assert_problem(db_path, "DOCTYPE", "no DTD", 2)
    write_xml(db_path, one_object().replace("<shape>box", "<shape>&xxe;"))
    err = assert_problem(db_path, "XML", "well-formed XML", 7)
    assert "xxe" in err.got


def test_non_utf8_text(db_path):
    data = one_object().encode().replace(b"<shape>box", b"<shape>caf\xe9")
    err = assert_problem(write_xml(db_path, data), "encoding", "UTF-8 text", 7)
    assert "0xe9" in err.got


def test_non_utf8_declared_encoding(db_path):
    text = one_object().replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="ISO-8859-1"?>')
    err = assert_problem(write_xml(db_path, text), "encoding", "UTF-8", 1)
    assert "ISO-8859-1" in err.got


def test_byte_order_mark(db_path):
    assert_problem(write_xml(db_path, b"\xef\xbb\xbf" + one_object().encode()), "encoding",
                   "without a byte-order mark", 1)


def test_utf16_text(db_path):
    assert_problem(write_xml(db_path, one_object().encode("utf-16")), "encoding", "UTF-8 text", 1)


@pytest.mark.parametrize("field, xml, expected, line", [
    ("tea.size_m", "<size_m>0.1 0.05</size_m>", "three positive sizes", 8),
    ("tea.size_m", "<size_m>0.1 -0.05 0.2</size_m>", "three positive sizes", 8),
    ("tea.size_m", "<size_m>0.1 nan 0.2</size_m>", "a finite number", 8),
    ("tea.colour", "<colour>red</colour>", "one of the fields", 8),
])
def test_bad_object_fields(db_path, field, xml, expected, line):
    text = one_object().replace("<size_m>0.1 0.05 0.2</size_m>", xml)
    assert_problem(write_xml(db_path, text), field, expected, line)


@pytest.mark.parametrize("angle, expected", [("360.", "degrees in [0, 360)"), ("-1", "degrees in [0, 360)"),
                                             ("ten", "a finite number")])
def test_bad_view_angle(db_path, angle, expected):
    text = one_object().replace("<angle_deg>0.</angle_deg>", f"<angle_deg>{angle}</angle_deg>")
    assert_problem(write_xml(db_path, text), "tea.views[0].angle_deg", expected, 11)


def test_validate_collects_every_problem_in_order(db_path):
    (db_path.parent / "models" / "tea" / "view_000.png").unlink()
    (db_path.parent / "models" / "soda_can" / "view_180.png").write_bytes(b"junk")
    text = db_path.read_text().replace("<obj_count>2", "<obj_count>5")
    problems = validate_db(write_xml(db_path, text))
    assert [p.field for p in problems] == ["obj_count", "tea.views[0].image", "soda_can.views[1].image"]
    with pytest.raises(ObjectDBError, match=r"obj_count.*\(and 2 more problem\(s\)\)"):
        load_db(db_path)
    with pytest.raises(ObjectDBError, match="obj_count"):
        validate_db(db_path, raise_on_error=True)


def test_oversized_file(db_path, monkeypatch):
    monkeypatch.setattr(reader, "MAX_DB_BYTES", 100)
    assert_problem(db_path, "file", "at most 100 bytes", None)


# --------------------------------------------------------------------------
# add_object / remove_object
# --------------------------------------------------------------------------


# (add_object keywords, text of one_object() to replace, replacement): one broken rule each
ENTRY_PROBLEMS = [
    ({"size_m": (0.1, -0.05, 0.2)}, "0.1 0.05 0.2", "0.1 -0.05 0.2"),
    ({"distance_m": 0.0}, "  <views>", "  <distance_m>0.</distance_m>\n  <views>"),
    ({"shape": ""}, "<shape>box", '<shape>""'),
    # any shape but box or cylinder turns the yaw fit off, so a typo is refused rather than taken as unknown
    ({"shape": "bx"}, "<shape>box", "<shape>bx"),
    ({"angles": [0.0, 0.0]}, "</_></views>",
     "</_>\n    <_><angle_deg>0.</angle_deg><image>models/tea/view_120.png</image></_></views>"),
]


@pytest.mark.parametrize("change, old, new", ENTRY_PROBLEMS)
def test_read_and_added_entries_break_a_rule_with_the_same_message(db_path, change, old, new):
    """One check for an entry read from a file and for one about to be added."""
    values = {"shape": "box", "size_m": (0.1, 0.05, 0.2), "distance_m": 1.0, "angles": [0.0], **change}
    angles = values.pop("angles")
    text = one_object().replace(old, new).replace("<model_count>1<", f"<model_count>{len(angles)}<")
    with pytest.raises(ObjectDBError) as read:
        load_db(write_xml(db_path.with_name("read.xml"), text))
    with pytest.raises(ObjectDBError) as added:
        add_object(db_path, "jam", [DATA / "extra" / "jam_0.png"] * len(angles), angles, **values)
    assert read.value.field.startswith("tea.") and added.value.field.startswith("jam.")
    assert (read.value.field[4:], read.value.expected, read.value.got) == (
        added.value.field[4:], added.value.expected, added.value.got)


def test_add_object_copies_images_and_saves(db_path):
    images = [DATA / "extra" / "jam_0.png", DATA / "extra" / "jam_1.png"]
    db = add_object(db_path, "jam", images, [0, 90], shape="cylinder", size_m=(0.075, 0.075, 0.1))
    assert db.names == ("tea", "soda_can", "jam")
    again = load_db(db_path)
    assert again.objects == db.objects
    jam = again["jam"]
    assert [again.relative_image_path(v) for v in jam.views] == ["models/jam/view_000.png", "models/jam/view_090.png"]
    assert jam.views[0].image_path == db_path.parent / "models" / "jam" / "view_000.png"
    assert again.image_path(jam.views[1]).read_bytes() == images[1].read_bytes()
    assert read_with_cv2(db_path) == as_plain(again)


def test_add_object_converts_other_formats_to_png(db_path, tmp_path):
    jpg = tmp_path / "view.jpg"
    cv2.imwrite(str(jpg), np.full((10, 10, 3), 128, np.uint8))
    db = add_object(db_path, "jam", [jpg], [12.5])
    stored = db.image_path(db["jam"].views[0])
    assert stored.name == "view_012_5.png"
    assert stored.read_bytes().startswith(b"\x89PNG")
    assert db["jam"].size_m is None and db["jam"].shape == "unknown"


def _fail_on_call(n: int, real):
    calls = {"n": 0}

    def wrapper(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == n:
            raise OSError(28, "No space left on device")
        return real(*args, **kwargs)

    return wrapper


@pytest.mark.parametrize("failure", ["unreadable image", "missing image", "duplicate name", "bad name",
                                     "count mismatch", "copy fails", "replace fails", "fsync fails"])
def test_failed_add_leaves_database_exactly_as_it_was(db_path, monkeypatch, failure):
    before = snapshot(db_path.parent)
    images = [DATA / "extra" / "jam_0.png", DATA / "extra" / "jam_1.png"]
    name, angles = "jam", [0, 90]
    if failure == "unreadable image":
        images[1] = DATA / "extra" / "not_an_image.png"
    elif failure == "missing image":
        images[1] = DATA / "extra" / "nope.png"
    elif failure == "duplicate name":
        name = "tea"
    elif failure == "bad name":
        name = "jam jar"
    elif failure == "count mismatch":
        angles = [0]
    elif failure == "copy fails":
        monkeypatch.setattr(editing.shutil, "copyfile", _fail_on_call(2, shutil.copyfile))
    elif failure == "replace fails":
        monkeypatch.setattr(atomic_io.os, "replace", _fail_on_call(1, os.replace))
    elif failure == "fsync fails":
        monkeypatch.setattr(atomic_io.os, "fsync", _fail_on_call(1, os.fsync))
    with pytest.raises((ObjectDBError, OSError)) as info:
        add_object(db_path, name, images, angles)
    if failure.endswith(" fails"):
        assert "No space left on device" in str(info.value)
    assert snapshot(db_path.parent) == before
    assert sorted(p.name for p in (db_path.parent / "models").iterdir()) == ["soda_can", "tea"]


def test_add_refuses_existing_model_folder(db_path):
    stray = db_path.parent / "models" / "jam"
    stray.mkdir()
    (stray / "keep.txt").write_text("mine")
    before = snapshot(db_path.parent)
    with pytest.raises(ObjectDBError, match="no existing .*jam"):
        add_object(db_path, "jam", [DATA / "extra" / "jam_0.png"], [0])
    assert snapshot(db_path.parent) == before


def test_failed_add_removes_models_folder_it_created(tmp_path):
    db_path = tmp_path / "object_db.xml"
    save_db(ObjectDB(db_path, ()))
    before = snapshot(tmp_path)
    with pytest.raises(ObjectDBError):
        add_object(db_path, "jam", [DATA / "extra" / "jam_0.png", DATA / "extra" / "not_an_image.png"], [0, 1])
    assert snapshot(tmp_path) == before and not (tmp_path / "models").exists()
    add_object(db_path, "jam", [DATA / "extra" / "jam_0.png"], [0])
    assert load_db(db_path).names == ("jam",)


def test_remove_object_deletes_its_images(db_path):
    db = remove_object(db_path, "tea")
    assert db.names == ("soda_can",)
    assert load_db(db_path).names == ("soda_can",)
    assert not (db_path.parent / "models" / "tea").exists()
    assert (db_path.parent / "models" / "soda_can" / "view_000.png").exists()
    assert read_with_cv2(db_path) == as_plain(db)


def test_remove_object_can_keep_images(db_path):
    remove_object(db_path, "tea", delete_images=False)
    assert (db_path.parent / "models" / "tea" / "view_000.png").exists()


@pytest.mark.parametrize("failure", ["unknown name", "replace fails", "write fails"])
def test_failed_remove_leaves_database_exactly_as_it_was(db_path, monkeypatch, failure):
    before = snapshot(db_path.parent)
    name = "milk" if failure == "unknown name" else "tea"
    if failure == "replace fails":
        monkeypatch.setattr(atomic_io.os, "replace", _fail_on_call(1, os.replace))
    elif failure == "write fails":
        # the first open() in atomic_io is the temporary file's, for writing
        monkeypatch.setattr(atomic_io, "open", _fail_on_call(1, open), raising=False)
    with pytest.raises((ObjectDBError, OSError)) as info:
        remove_object(db_path, name)
    if failure.endswith(" fails"):
        assert "No space left on device" in str(info.value)
    assert snapshot(db_path.parent) == before


def test_serialize_rejects_quotes_in_strings(db_path):
    db = load_db(db_path)
    bad = ObjectDB(db_path, (ObjectEntry("tea", 'say "box"', None, db["tea"].views),))
    with pytest.raises(ValueError):
        serialize_db(bad)
