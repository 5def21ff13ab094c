"""Writing the object database: FileStorage XML laid out as cv2.FileStorage writes it, saved atomically."""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from xml.sax.saxutils import escape

from clutter_search.atomic_io import atomic_write
from clutter_search.objectdb.database import ObjectDB, ObjectDBError, relative_image_path
from clutter_search.objectdb.reader import parse_db_bytes
from clutter_search.objectdb.validation import check_name

logger = logging.getLogger(__name__)

# Strings OpenCV writes without quotes; anything else gets "...".
_BARE_STRING_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_./-]*")


def _fmt_real(value: float) -> str:
    """A float as OpenCV writes integral values ("30."), else Python's shortest repr."""
    value = float(value)
    if value.is_integer() and abs(value) < 1e15:
        return f"{int(value)}."
    return repr(value)


def _fmt_string(value: str) -> str:
    if '"' in value:
        raise ValueError(f"FileStorage strings cannot contain double quotes: {value!r}")
    if _BARE_STRING_RE.fullmatch(value):
        return escape(value)
    return '"' + escape(value, {"'": "&apos;", "\t": "&#x09;", "\n": "&#x0a;"}) + '"'


def _fmt_seq(values: Sequence[str], indent: str, width: int = 72) -> str:
    """Sequence body as OpenCV lays it out: a new line, then values wrapped at ``width``."""
    lines: list[str] = []
    current = ""
    for v in values:
        if current and len(indent) + len(current) + 1 + len(v) > width:
            lines.append(current)
            current = v
        else:
            current = f"{current} {v}" if current else v
    lines.append(current)
    return "\n" + "\n".join(indent + line for line in lines)


def serialize_db(db: ObjectDB, folder: str | os.PathLike[str] | None = None) -> bytes:
    """The FileStorage XML text of a database, UTF-8.

    Image paths are written relative to ``folder`` (default: the database's);
    ValueError if one lies outside it or a string contains a double quote.
    """
    folder = Path(folder) if folder is not None else db.folder
    out = ['<?xml version="1.0"?>', "<opencv_storage>", f"<obj_count>{len(db.objects)}</obj_count>"]
    out.append(f"<objects>{_fmt_seq([_fmt_string(o.name) for o in db.objects], '  ')}</objects>")
    out.append(f"<model_count>{_fmt_seq([str(o.model_count) for o in db.objects], '  ')}</model_count>")
    for o in db.objects:
        body = [f"<{o.name}>", f"  <shape>{_fmt_string(o.shape)}</shape>"]
        if o.size_m is not None:
            body.append(f"  <size_m>{_fmt_seq([_fmt_real(v) for v in o.size_m], '    ')}</size_m>")
        body.append(f"  <distance_m>{_fmt_real(o.distance_m)}</distance_m>")
        # written only where set, so the entries that have none read as they always did
        if o.textureless:
            body.append("  <textureless>1</textureless>")
        if o.color_bgr is not None:
            body.append(f"  <color_bgr>{_fmt_seq([str(int(v)) for v in o.color_bgr], '    ')}</color_bgr>")
        if o.provisional:
            body.append("  <provisional>1</provisional>")
        views = "".join(
            f"\n    <_>\n      <angle_deg>{_fmt_real(v.angle_deg)}</angle_deg>"
            f"\n      <image>{_fmt_string(relative_image_path(folder, v.image_path))}</image>"
            + ("" if v.mask_path is None else
               f"\n      <mask>{_fmt_string(relative_image_path(folder, v.mask_path))}</mask>")
            + "</_>"
            for v in o.views
        )
        body.append(f"  <views>{views or chr(10) + '    '}</views></{o.name}>")
        out.extend(body)
    out.append("</opencv_storage>")
    return ("\n".join(out) + "\n").encode("utf-8")


def save_db(db: ObjectDB, path: str | os.PathLike[str] | None = None, *, check_images: bool = True) -> Path:
    """Write a database atomically to ``path`` (default ``db.path``); returns the path.

    The text is parsed back and validated (images relative to the target
    folder) before anything is written, so a saved file always loads.
    """
    target = Path(path) if path is not None else db.path
    for entry in db.objects:
        check_name(entry.name, path=target, field="objects")
    try:
        data = serialize_db(db, target.parent)
    except ValueError as exc:
        raise ObjectDBError(target, "views", "image paths inside the database folder, strings without '\"'",
                            got=str(exc)) from None
    _, problems = parse_db_bytes(target, data, check_images=check_images)
    if problems:
        raise problems[0]
    atomic_write(target, data)
    logger.info("wrote %s (%d objects)", target, len(db.objects))
    return target

