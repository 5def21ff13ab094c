"""Reading the object database: lxml parsing of the FileStorage XML into an :class:`ObjectDB`.

lxml runs with entity resolution, network access, DTD loading and huge trees
off, and any DOCTYPE or entity declaration is rejected before parsing. The
XML's structure is checked here; the entries' values by
:func:`~clutter_search.objectdb.validation.check_entry`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from lxml import etree

from clutter_search.objectdb.database import RESERVED_KEYS, ModelView, ObjectDB, ObjectDBError, ObjectEntry
from clutter_search.objectdb.validation import check_entry, check_name, check_view_images

#: Largest database file read, bytes.
MAX_DB_BYTES = 16 * 2**20

_INT_RE = re.compile(r"[+-]?[0-9]+")
#: Most digits of a count: refused before int(), which raises a bare ValueError past 4300 digits.
_MAX_INT_DIGITS = 18
_TOKEN_RE = re.compile(r'"([^"]*)"|(\S+)')
_XML_DECL_RE = re.compile(rb"<\?xml[^>]*?encoding\s*=\s*[\"']([^\"']*)[\"']")
_DTD_RE = re.compile(rb"<!(DOCTYPE|ENTITY|ELEMENT|ATTLIST|NOTATION)")
_OBJECT_FIELDS = ("shape", "size_m", "distance_m", "textureless", "color_bgr", "provisional", "views")
#: Every view has these; "mask" (a silhouette) is optional, required only by a texture-less entry.
_VIEW_FIELDS = ("angle_deg", "image")
_VIEW_OPTIONAL = ("mask",)


def load_db(path: str | os.PathLike[str], *, check_images: bool = True) -> ObjectDB:
    """Load and validate a database; raise the first ObjectDBError found."""
    db, problems = _load(Path(path), check_images=check_images)
    if problems:
        first = problems[0]
        if len(problems) > 1:
            first.args = (f"{first.args[0]} (and {len(problems) - 1} more problem(s))",)
        raise first
    assert db is not None
    return db


def validate_db(path: str | os.PathLike[str], *, raise_on_error: bool = False,
                check_images: bool = True) -> list[ObjectDBError]:
    """Every problem found in a database file, in file order (empty if valid).

    With ``raise_on_error`` the first problem is raised instead.
    """
    _, problems = _load(Path(path), check_images=check_images)
    if problems and raise_on_error:
        raise problems[0]
    return problems


def _load(path: Path, *, check_images: bool) -> tuple[ObjectDB | None, list[ObjectDBError]]:
    try:
        data = _read_bytes(path)
    except ObjectDBError as exc:
        return None, [exc]
    return parse_db_bytes(path, data, check_images=check_images)


def _read_bytes(path: Path) -> bytes:
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise ObjectDBError(path, "file", "a readable object database file", got=exc.strerror or str(exc)) from exc
    if size > MAX_DB_BYTES:
        raise ObjectDBError(path, "file", f"at most {MAX_DB_BYTES} bytes", got=f"{size} bytes")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ObjectDBError(path, "file", "a readable object database file", got=exc.strerror or str(exc)) from exc


def _line_of(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def _check_text(path: Path, data: bytes) -> None:
    """UTF-8 only, starting with the XML declaration, and no DTD of any kind."""
    if data.startswith(b"\xef\xbb\xbf"):
        raise ObjectDBError(path, "encoding", "UTF-8 without a byte-order mark (cv2.FileStorage rejects one)", line=1)
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ObjectDBError(path, "encoding", "UTF-8 text", line=_line_of(data, exc.start),
                            got=f"byte 0x{data[exc.start]:02x} at offset {exc.start}") from None
    decl = _XML_DECL_RE.match(data)
    if decl and decl.group(1).decode("ascii", "replace").lower().replace("_", "-") not in ("utf-8", "utf8"):
        raise ObjectDBError(path, "encoding", 'UTF-8 (or no encoding in the XML declaration)', line=1,
                            got=repr(decl.group(1).decode("ascii", "replace")))
    dtd = _DTD_RE.search(data)
    if dtd:
        raise ObjectDBError(path, "DOCTYPE", "no DTD or entity declarations (they are never loaded)",
                            line=_line_of(data, dtd.start()), got=f"<!{dtd.group(1).decode()}")
    if not data.lstrip().startswith(b"<?xml"):
        raise ObjectDBError(path, "file", 'an XML declaration <?xml version="1.0"?> first (cv2.FileStorage needs it)',
                            line=1)


def _xml_parser() -> etree.XMLParser:
    return etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, dtd_validation=False,
                           huge_tree=False, attribute_defaults=False, remove_comments=True, remove_pis=True,
                           collect_ids=False)


def parse_db_bytes(path: Path, data: bytes, *, check_images: bool) -> tuple[ObjectDB | None, list[ObjectDBError]]:
    """The database in ``data`` (the bytes of file ``path``) and every problem found, in file order.

    The database is None if the problems leave nothing to read. For the
    reader, and for the writer to parse what it is about to write.
    """
    try:
        _check_text(path, data)
        try:
            root = etree.fromstring(data, _xml_parser())
        except etree.XMLSyntaxError as exc:
            line = exc.position[0] if exc.position else exc.lineno
            raise ObjectDBError(path, "XML", "well-formed XML", line=line, got=exc.msg) from None
        tree = root.getroottree()
        if tree.docinfo.internalDTD is not None or tree.docinfo.externalDTD is not None or tree.docinfo.doctype:
            raise ObjectDBError(path, "DOCTYPE", "no DTD", line=1)
        if root.tag != "opencv_storage":
            raise ObjectDBError(path, "root", "<opencv_storage>", line=root.sourceline, got=f"<{root.tag}>")
        return _parse_root(path, root, check_images=check_images)
    except ObjectDBError as exc:
        return None, [exc]


def _children(path: Path, elem: etree._Element, field: str) -> list[etree._Element]:
    """Element children of a map node; refuses entities, attributes and stray text."""
    out = []
    if elem.attrib:
        raise ObjectDBError(path, field, "no XML attributes", line=elem.sourceline, got=" ".join(elem.attrib))
    if elem.text and elem.text.strip():
        raise ObjectDBError(path, field, "only child nodes", line=elem.sourceline,
                            got=f"text {elem.text.strip()[:40]!r}")
    for child in elem:
        if not isinstance(child.tag, str):
            raise ObjectDBError(path, field, "no entity references", line=child.sourceline, got=str(child)[:40])
        if child.tail and child.tail.strip():
            raise ObjectDBError(path, field, "only child nodes", line=child.sourceline,
                                got=f"text {child.tail.strip()[:40]!r}")
        out.append(child)
    return out


def _tokens(path: Path, elem: etree._Element, field: str) -> list[str]:
    """Whitespace-separated FileStorage values of a leaf node, quotes removed."""
    if elem.attrib:
        raise ObjectDBError(path, field, "no XML attributes", line=elem.sourceline, got=" ".join(elem.attrib))
    if len(elem):
        child = elem[0]
        what = f"<{child.tag}>" if isinstance(child.tag, str) else "an entity reference"
        raise ObjectDBError(path, field, "a value, not child nodes", line=child.sourceline, got=what)
    text = elem.text or ""
    tokens = []
    for m in _TOKEN_RE.finditer(text):
        token = m.group(1) if m.group(1) is not None else m.group(2)
        if m.group(2) is not None and '"' in token:
            raise ObjectDBError(path, field, "values separated by spaces, strings in double quotes",
                                line=elem.sourceline, got=repr(token))
        tokens.append(token)
    return tokens


def _one(path: Path, elem: etree._Element, field: str) -> str:
    tokens = _tokens(path, elem, field)
    if len(tokens) != 1:
        raise ObjectDBError(path, field, "exactly one value", line=elem.sourceline, got=f"{len(tokens)} values")
    return tokens[0]


def _as_int(path: Path, elem: etree._Element, field: str, token: str) -> int:
    if not _INT_RE.fullmatch(token):
        raise ObjectDBError(path, field, "an integer", line=elem.sourceline, got=repr(token[:40]))
    if len(token.lstrip("+-")) > _MAX_INT_DIGITS:
        raise ObjectDBError(path, field, f"an integer of at most {_MAX_INT_DIGITS} digits", line=elem.sourceline,
                            got=f"{len(token.lstrip('+-'))} digits")
    return int(token)


def _as_real(path: Path, elem: etree._Element, field: str, token: str) -> float:
    try:
        value = float(token)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ObjectDBError(path, field, "a finite number", line=elem.sourceline, got=repr(token))
    return value


def _parse_root(path: Path, root: etree._Element, *, check_images: bool) -> tuple[ObjectDB, list[ObjectDBError]]:
    problems: list[ObjectDBError] = []
    nodes: dict[str, etree._Element] = {}
    for child in _children(path, root, "opencv_storage"):
        if child.tag in nodes:
            problems.append(ObjectDBError(path, child.tag, "each node once", line=child.sourceline,
                                          got=f"a second <{child.tag}> (first on line {nodes[child.tag].sourceline})"))
            continue
        nodes[child.tag] = child
    for key in RESERVED_KEYS:
        if key not in nodes:
            raise ObjectDBError(path, key, f"a <{key}> node", line=root.sourceline, got="none")

    count_elem = nodes["obj_count"]
    obj_count = _as_int(path, count_elem, "obj_count", _one(path, count_elem, "obj_count"))
    objects_elem = nodes["objects"]
    names = _tokens(path, objects_elem, "objects")
    mc_elem = nodes["model_count"]
    model_counts = [_as_int(path, mc_elem, "model_count", t) for t in _tokens(path, mc_elem, "model_count")]
    if not names and model_counts == [0]:
        # an empty database written by hand: a lone 0 reads as "no models", as an empty sequence does
        model_counts = []

    if obj_count != len(names):
        problems.append(ObjectDBError(path, "obj_count", f"the number of names in <objects> ({len(names)})",
                                      line=count_elem.sourceline, got=str(obj_count)))
    if len(model_counts) != len(names):
        problems.append(ObjectDBError(path, "model_count", f"one count per object ({len(names)})",
                                      line=mc_elem.sourceline, got=f"{len(model_counts)} counts"))
    seen: set[str] = set()
    valid_names = []
    for name in names:
        try:
            check_name(name, path=path, line=objects_elem.sourceline, field="objects")
        except ObjectDBError as exc:
            problems.append(exc)
            continue
        if name in seen:
            problems.append(ObjectDBError(path, "objects", "unique object names", line=objects_elem.sourceline,
                                          got=f"{name!r} twice"))
            continue
        seen.add(name)
        valid_names.append(name)
    for tag, elem in nodes.items():
        if tag not in RESERVED_KEYS and tag not in seen:
            problems.append(ObjectDBError(path, tag, "a node for a name listed in <objects>", line=elem.sourceline,
                                          got=f"<{tag}>, which is not listed"))

    entries = []
    for name in valid_names:
        elem = nodes.get(name)
        if elem is None:
            problems.append(ObjectDBError(path, name, f"a <{name}> node (listed in <objects>)",
                                          line=objects_elem.sourceline, got="none"))
            continue
        try:
            entry, lines = _parse_object(path, name, elem)
        except ObjectDBError as exc:
            problems.append(exc)
            continue
        index = names.index(name)
        if index < len(model_counts) and model_counts[index] != entry.model_count:
            problems.append(ObjectDBError(path, f"model_count[{index}]",
                                          f"the number of views of {name!r} ({entry.model_count})",
                                          line=mc_elem.sourceline, got=str(model_counts[index])))
        image_problems = check_view_images(path, entry, lines, read=check_images)
        problems.extend(image_problems)
        if not image_problems:
            folder = path.parent.absolute()
            views = tuple(ModelView(v.angle_deg, folder / PurePosixPath(v.image_path),
                                    None if v.mask_path is None else folder / PurePosixPath(v.mask_path))
                          for v in entry.views)
            entry = dataclasses.replace(entry, views=views)
        entries.append(entry)
    return ObjectDB(path, tuple(entries)), problems


@dataclass(frozen=True)
class _RawView:
    """A view as parsed, image path still the XML's string."""

    #: As :attr:`ModelView.angle_deg`.
    angle_deg: float
    #: The <image> node's text: a POSIX path relative to the database's folder, not yet checked.
    image_path: str
    #: The <mask> node's text, as image_path, or None without one.
    mask_path: str | None = None


def _flag(path: Path, fields: dict[str, etree._Element], name: str, tag: str) -> bool:
    """An entry's optional 0/1 field ``tag`` (absent: 0) as a bool."""
    elem = fields.get(tag)
    if elem is None:
        return False
    flag = _as_int(path, elem, f"{name}.{tag}", _one(path, elem, f"{name}.{tag}"))
    if flag not in (0, 1):
        raise ObjectDBError(path, f"{name}.{tag}", "0 or 1", line=elem.sourceline, got=str(flag))
    return flag == 1


def _parse_object(path: Path, name: str, elem: etree._Element) -> tuple[ObjectEntry, dict[str, int | None]]:
    """An object's node as an entry whose views hold the XML's image strings, checked by check_entry;
    also the source line of each field, keyed like the errors' fields."""
    fields: dict[str, etree._Element] = {}
    for child in _children(path, elem, name):
        if child.tag not in _OBJECT_FIELDS:
            raise ObjectDBError(path, f"{name}.{child.tag}", f"one of the fields {', '.join(_OBJECT_FIELDS)}",
                                line=child.sourceline, got=f"<{child.tag}>")
        if child.tag in fields:
            raise ObjectDBError(path, f"{name}.{child.tag}", "each field once", line=child.sourceline,
                                got="a second one")
        fields[child.tag] = child
    for required in ("shape", "views"):
        if required not in fields:
            raise ObjectDBError(path, f"{name}.{required}", f"a <{required}> field", line=elem.sourceline, got="none")
    lines = {f"{name}.{tag}": child.sourceline for tag, child in fields.items()}

    shape = _one(path, fields["shape"], f"{name}.shape")
    size_m = None
    if "size_m" in fields:
        size_elem = fields["size_m"]
        size_m = [_as_real(path, size_elem, f"{name}.size_m", t) for t in _tokens(path, size_elem, f"{name}.size_m")]
    distance_m = 1.0
    if "distance_m" in fields:
        d_elem = fields["distance_m"]
        distance_m = _as_real(path, d_elem, f"{name}.distance_m", _one(path, d_elem, f"{name}.distance_m"))
    textureless, provisional = (_flag(path, fields, name, tag) for tag in ("textureless", "provisional"))
    color_bgr = None
    if "color_bgr" in fields:
        c_elem = fields["color_bgr"]
        color_bgr = tuple(_as_int(path, c_elem, f"{name}.color_bgr", t)
                          for t in _tokens(path, c_elem, f"{name}.color_bgr"))

    views = []
    for i, view_elem in enumerate(_children(path, fields["views"], f"{name}.views")):
        where = f"{name}.views[{i}]"
        if view_elem.tag != "_":
            raise ObjectDBError(path, where, "an unnamed <_> node", line=view_elem.sourceline, got=f"<{view_elem.tag}>")
        vf: dict[str, etree._Element] = {}
        for child in _children(path, view_elem, where):
            if child.tag not in _VIEW_FIELDS + _VIEW_OPTIONAL or child.tag in vf:
                raise ObjectDBError(path, f"{where}.{child.tag}", "angle_deg and image (and a mask), once each",
                                    line=child.sourceline, got=f"<{child.tag}>")
            vf[child.tag] = child
            lines[f"{where}.{child.tag}"] = child.sourceline
        for required in _VIEW_FIELDS:
            if required not in vf:
                raise ObjectDBError(path, f"{where}.{required}", f"an <{required}> field",
                                    line=view_elem.sourceline, got="none")
        a_elem = vf["angle_deg"]
        angle = _as_real(path, a_elem, f"{where}.angle_deg", _one(path, a_elem, f"{where}.angle_deg"))
        mask = _one(path, vf["mask"], f"{where}.mask") if "mask" in vf else None
        views.append(_RawView(angle, _one(path, vf["image"], f"{where}.image"), mask))
    entry = ObjectEntry(name, shape, size_m, tuple(views), distance_m, textureless, color_bgr, provisional)
    check_entry(entry, path=path, lines=lines)
    return entry, lines
