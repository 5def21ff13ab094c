"""The object database's rules, checked once for an entry read from a file and for one about to be added.

Each check raises :class:`ObjectDBError` naming the file, the field (``tea.size_m``,
``tea.views[0].angle_deg``), the source line where there is one, and what was expected.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from clutter_search.objectdb.database import (
    MASK_MIN_PIXELS,
    RESERVED_KEYS,
    SHAPES,
    MissingImageError,
    ObjectDBError,
    ObjectEntry,
)

# FileStorage node names: a letter, then letters, digits, '_' or '-'
# (OpenCV's XML writer refuses anything else; '_' alone marks an unnamed node).
_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")


def check_name(name: str, *, path: str | os.PathLike[str] = "<object>", line: int | None = None,
               field: str = "name") -> None:
    """Raise ObjectDBError unless ``name`` can be an object's FileStorage node name."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or name.lower().startswith("xml"):
        raise ObjectDBError(path, field, "a name of 1-64 letters, digits, '_' or '-' starting with a letter "
                            "(and not 'xml...')", line=line, got=repr(name))
    if name in RESERVED_KEYS:
        raise ObjectDBError(path, field, f"a name other than {', '.join(RESERVED_KEYS)}", line=line, got=repr(name))


def check_entry(entry: ObjectEntry, *, path: str | os.PathLike[str],
                lines: Mapping[str, int | None] | None = None) -> None:
    """Raise ObjectDBError at the first of an entry's values that breaks a rule.

    The rules, in the order checked: a shape of :data:`SHAPES`; size_m, if known,
    three positive finite sizes in metres; distance_m a positive finite
    distance in metres; color_bgr, if given, three whole numbers 0-255; a
    texture-less entry has a color_bgr and a size; each view's angle_deg in
    [0, 360) and different from every earlier view's; each view of a
    texture-less entry has a mask. The name is checked by :func:`check_name`,
    image and mask files by :func:`check_view_images`.

    lines: source line of each field of an entry read from a file, keyed like
    the error's field (``tea.size_m``); absent for an entry about to be added.
    """
    lines = lines or {}

    def refuse(field: str, expected: str, got: str) -> None:
        raise ObjectDBError(path, field, expected, line=lines.get(field), got=got)

    name = entry.name
    if entry.shape not in SHAPES:
        # refused, not warned about: any other word (a typo like 'bx') silently turns the yaw fit off
        refuse(f"{name}.shape", f"one of {', '.join(SHAPES)} (unknown: no yaw fit)", repr(entry.shape))
    if entry.size_m is not None and (len(entry.size_m) != 3
                                     or not all(math.isfinite(v) and v > 0 for v in entry.size_m)):
        refuse(f"{name}.size_m", "three positive sizes in metres (width depth height)",
               " ".join(map(str, entry.size_m)) or "nothing")
    if not (math.isfinite(entry.distance_m) and entry.distance_m > 0):
        refuse(f"{name}.distance_m", "a positive distance in metres", str(entry.distance_m))
    if entry.color_bgr is not None and (len(entry.color_bgr) != 3 or not all(0 <= v <= 255 for v in entry.color_bgr)):
        refuse(f"{name}.color_bgr", "three whole numbers 0-255 (blue green red)",
               " ".join(map(str, entry.color_bgr)) or "nothing")
    if entry.textureless:
        # what the contour recogniser matches a texture-less object by: its outline, its size and its colour
        if entry.color_bgr is None:
            refuse(f"{name}.color_bgr", "the colour of a texture-less object (blue green red, 0-255)", "none")
        if entry.size_m is None:
            refuse(f"{name}.size_m", "the size of a texture-less object (width depth height, metres)", "none")
    angles: set[float] = set()
    for i, view in enumerate(entry.views):
        field = f"{name}.views[{i}].angle_deg"
        if not (math.isfinite(view.angle_deg) and 0.0 <= view.angle_deg < 360.0):
            refuse(field, "degrees in [0, 360)", str(view.angle_deg))
        if view.angle_deg in angles:
            refuse(field, "a different angle for each view", f"{view.angle_deg:g} again")
        angles.add(view.angle_deg)
        if entry.textureless and view.mask_path is None:
            refuse(f"{name}.views[{i}].mask", "a silhouette mask for each view of a texture-less object", "none")


def check_image_path(folder: Path, image: str, *, path: str | os.PathLike[str], field: str,
                     line: int | None = None, must_exist: bool = True) -> Path:
    """Resolve a relative image path inside ``folder``; raise ObjectDBError if it is unsafe (or absent)."""
    pure = PurePosixPath(image)
    if not image or "\\" in image or '"' in image or pure.is_absolute() or ".." in pure.parts:
        raise ObjectDBError(path, field, "a relative POSIX path inside the database's folder (no '..', no '\\')",
                            line=line, got=repr(image))
    try:
        folder_real = folder.resolve()
        full = (folder / pure).resolve()
        if not full.is_relative_to(folder_real):
            raise ObjectDBError(path, field, f"a path that stays inside {folder_real}", line=line,
                                got=f"{image!r} -> {full}")
        if must_exist and not full.is_file():
            raise MissingImageError(path, field, image, folder, line=line)
    except OSError as exc:  # a name too long for the file system, a symlink loop: is_file() lets these through
        shown = image if len(image) <= 80 else f"{image[:40]}... ({len(image)} characters)"
        raise ObjectDBError(path, field, "a path the file system can look up", line=line,
                            got=f"{shown!r}: {exc.strerror or exc}") from None
    return full


def check_view_images(path: Path, entry: ObjectEntry, lines: Mapping[str, int | None], *,
                 read: bool) -> list[ObjectDBError]:
    """Every view's image and mask path (still as the XML's strings) is safe; with ``read``, the image is
    also present and readable by cv2.imread, and the mask a usable silhouette of it
    (:func:`check_mask`). Returns the problems, one per view at most.

    path: the database file, whose folder the paths are relative to. lines: as for :func:`check_entry`.
    """
    problems = []
    for i, view in enumerate(entry.views):
        field = f"{entry.name}.views[{i}].image"
        line = lines.get(field)
        try:
            full = check_image_path(path.parent, view.image_path, path=path, field=field, line=line,
                                    must_exist=read)
            mask_full = None
            if view.mask_path is not None:
                mask_full = check_image_path(path.parent, str(view.mask_path), path=path,
                                             field=f"{entry.name}.views[{i}].mask",
                                             line=lines.get(f"{entry.name}.views[{i}].mask"), must_exist=read)
            if read:
                image = cv2.imread(str(full), cv2.IMREAD_UNCHANGED)
                if image is None:
                    raise ObjectDBError(path, field, "an image cv2.imread can read", line=line,
                                        got=f"{view.image_path!r} is unreadable")
                if mask_full is not None:
                    check_mask(path, f"{entry.name}.views[{i}].mask", mask_full, image.shape[:2],
                               line=lines.get(f"{entry.name}.views[{i}].mask"), shown=str(view.mask_path))
        except ObjectDBError as exc:
            problems.append(exc)
    return problems


def check_mask(path: str | os.PathLike[str], field: str, mask_file: Path, image_hw: tuple[int, int], *,
               line: int | None = None, shown: str | None = None) -> np.ndarray:
    """The silhouette mask in ``mask_file`` as an HxW bool array (True on the object), checked to be usable.

    A usable mask is an 8-bit single-channel image cv2.imread reads, of the
    view image's height and width ``image_hw``, holding only 0 (background)
    and 255 (object), with at least :data:`MASK_MIN_PIXELS` object pixels and
    some background (an outline inside the image). ObjectDBError otherwise,
    naming the database file, the field and the mask file (as ``shown``, default its name).
    """
    shown = repr(shown if shown is not None else mask_file.name)
    mask = cv2.imread(str(mask_file), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise ObjectDBError(path, field, "a mask image cv2.imread can read", line=line, got=f"{shown} is unreadable")
    if mask.ndim != 2 or mask.dtype != np.uint8:
        channels = 1 if mask.ndim == 2 else mask.shape[2]
        raise ObjectDBError(path, field, "an 8-bit single-channel mask", line=line,
                            got=f"{shown}: {channels} channel(s) of {mask.dtype}")
    if mask.shape != tuple(image_hw):
        raise ObjectDBError(path, field, f"a mask of the view image's size {image_hw[1]}x{image_hw[0]}", line=line,
                            got=f"{shown}: {mask.shape[1]}x{mask.shape[0]}")
    stray = (mask != 0) & (mask != 255)
    if stray.any():
        raise ObjectDBError(path, field, "a mask of 0 (background) and 255 (object) only", line=line,
                            got=f"{shown}: {int(stray.sum())} pixels of other values")
    on = int(np.count_nonzero(mask))
    if on < MASK_MIN_PIXELS:
        raise ObjectDBError(path, field, f"a silhouette of at least {MASK_MIN_PIXELS} object pixels", line=line,
                            got=f"{shown}: {on}")
    if on == mask.size:
        raise ObjectDBError(path, field, "a silhouette with background around it (an outline inside the image)",
                            line=line, got=f"{shown}: every pixel is object")
    return mask == 255
