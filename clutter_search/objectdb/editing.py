"""Editing the object database: creating an empty one, adding an object from its image files or as learned
(:func:`add_entry`), renaming and removing one, and its digest."""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from clutter_search.objectdb.database import (
    MODELS_DIR,
    ModelView,
    ObjectDB,
    ObjectDBError,
    ObjectEntry,
    relative_image_path,
)
from clutter_search.objectdb.reader import load_db
from clutter_search.objectdb.validation import check_entry, check_image_path, check_name
from clutter_search.objectdb.writer import save_db

logger = logging.getLogger(__name__)


def view_filename(angle_deg: float) -> str:
    """File name of a model view: ``view_030.png``, or ``view_012_5.png`` for 12.5 degrees."""
    if float(angle_deg).is_integer():
        return f"view_{int(angle_deg):03d}.png"
    return "view_" + f"{angle_deg:07.3f}".rstrip("0").replace(".", "_") + ".png"


def create_db(path: str | os.PathLike[str], *, force: bool = False) -> ObjectDB:
    """Write an empty database (obj_count 0) to ``path``, creating its folder; returns it.

    An existing file is refused unless ``force``; then only the file is
    replaced (model images already in the folder stay, unlisted).
    """
    path = Path(path)
    if path.is_dir():
        raise ObjectDBError(path, "file", "a file name for the database", got="a folder")
    if os.path.lexists(path) and not force:
        raise ObjectDBError(path, "file", "a path with no file yet (--force replaces one)",
                            got="an existing file")
    path.parent.mkdir(parents=True, exist_ok=True)
    db = ObjectDB(path)
    save_db(db)
    return db


def add_object(db_path: str | os.PathLike[str], name: str, images: Sequence[str | os.PathLike[str]],
               angles_deg: Sequence[float], *, shape: str = "unknown",
               size_m: Sequence[float] | None = None, distance_m: float = 1.0) -> ObjectDB:
    """Add an object, copying its images to ``models/<name>/view_XXX.png``; returns the new database.

    images: one file per view, any format cv2.imread reads (stored as PNG).
    angles_deg: the view angle of each image, degrees in [0, 360).
    size_m: (width, depth, height) in metres, or None if unknown.
    If anything fails the database file and folder are left exactly as they were.
    """
    db_path = Path(db_path)
    db = load_db(db_path)
    check_name(name, path=db_path)
    if name in db:
        raise ObjectDBError(db_path, "name", "a name not yet in the database", got=repr(name))
    if not images or len(images) != len(angles_deg):
        raise ObjectDBError(db_path, f"{name}.views", "one angle per image, at least one image",
                            got=f"{len(images)} images, {len(angles_deg)} angles")
    models = db.folder / MODELS_DIR
    dest = models / name
    angles = [float(a) for a in angles_deg]
    entry = ObjectEntry(name, shape, size_m, tuple(ModelView(a, dest / view_filename(a)) for a in angles), distance_m)
    check_entry(entry, path=db_path)
    sources = [Path(p) for p in images]
    for i, src in enumerate(sources):
        if not src.is_file() or cv2.imread(str(src), cv2.IMREAD_UNCHANGED) is None:
            raise ObjectDBError(src, f"{name}.views[{i}].image", "an image file cv2.imread can read",
                                got="missing" if not src.exists() else "unreadable")

    def write(staging: Path) -> None:
        for src, view in zip(sources, entry.views, strict=True):
            staged = staging / view.image_path.name
            if src.suffix.lower() == ".png":
                shutil.copyfile(src, staged)
            elif not cv2.imwrite(str(staged), cv2.imread(str(src), cv2.IMREAD_UNCHANGED)):
                raise ObjectDBError(src, f"{name}.views", "an image that can be stored as PNG")

    new_db = _install_entry(db, entry, write)
    logger.info("added %s (%d views) to %s", name, len(entry.views), db_path)
    return new_db


def add_entry(db_path: str | os.PathLike[str], entry: ObjectEntry, images: Sequence[np.ndarray],
              masks: Sequence[np.ndarray | None]) -> ObjectDB:
    """Add ``entry`` whose views' images and masks are given as arrays; returns the new database.

    entry: its views' paths are ``models/<name>/view_XXX.png`` (and ``mask_XXX.png``) under the database's
    folder. images: per view hxw(x3|x4) uint8; masks: per view hxw uint8 0/255 or None. Nothing is
    changed unless everything is written: the files go to a staging folder moved into place, then the
    database file is replaced atomically; on any error (or KeyboardInterrupt) both are as before.
    """
    db_path = Path(db_path)
    db = load_db(db_path)
    check_name(entry.name, path=db_path)
    if entry.name in db:
        raise ObjectDBError(db_path, "name", "a name not yet in the database", got=repr(entry.name))
    check_entry(entry, path=db_path)
    if len(images) != len(entry.views) or len(masks) != len(entry.views):
        raise ObjectDBError(db_path, f"{entry.name}.views", "one image and one mask (or None) per view",
                            got=f"{len(entry.views)} views, {len(images)} images, {len(masks)} masks")
    unmatched = [str(v.image_path) for v, m in zip(entry.views, masks) if (v.mask_path is None) != (m is None)]
    if unmatched:
        raise ObjectDBError(db_path, f"{entry.name}.views", "a mask exactly for the views with a mask path",
                            got=f"a mask without a path or a path without a mask at {', '.join(unmatched)}")

    def write(staging: Path) -> None:
        for view, image, mask in zip(entry.views, images, masks, strict=True):
            for path, pixels in ((view.image_path, image), (view.mask_path, mask)):
                if path is not None and not cv2.imwrite(str(staging / Path(path).name), pixels):
                    raise ObjectDBError(db_path, f"{entry.name}.views", f"an image that can be stored as {path}")

    new_db = _install_entry(db, entry, write)
    logger.info("added %s (%d views) to %s", entry.name, len(entry.views), db_path)
    return new_db


def _install_entry(db: ObjectDB, entry: ObjectEntry, write: Callable[[Path], None]) -> ObjectDB:
    """Write an entry's files with ``write(staging_folder)``, move them to ``models/<name>`` and save the database
    with the entry appended; on any error the folder and file are left as they were."""
    models = db.folder / MODELS_DIR
    dest = models / entry.name
    if os.path.lexists(dest):
        raise ObjectDBError(db.path, f"{entry.name}.views",
                            f"no existing {dest} (not part of the database; move it away)")
    made_models = not models.exists()
    staging: Path | None = None
    moved = False
    try:
        models.mkdir(exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=models, prefix=f".{entry.name}."))
        write(staging)
        os.rename(staging, dest)
        moved = True
        new_db = ObjectDB(db.path, db.objects + (entry,))
        save_db(new_db)
    except BaseException:
        if moved:
            shutil.rmtree(dest, ignore_errors=True)
        elif staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        if made_models:
            try:
                models.rmdir()
            except OSError:
                pass
        raise
    return new_db


def rename_object(db_path: str | os.PathLike[str], old: str, new: str) -> ObjectDB:
    """Rename object ``old`` to ``new``; returns the new database.

    Its views in ``models/<old>/`` move to ``models/<new>/`` (a folder holding anything else, or views
    elsewhere, stay where they are and keep their paths; a warning says so). The folder is renamed first and
    the database file replaced atomically after; if that fails the folder is renamed back. A provisional entry
    (learned during an episode, ``unknown_<n>``) is provisional no more: naming it is the user's word on it.
    """
    db_path = Path(db_path)
    db = load_db(db_path, check_images=False)
    check_name(new, path=db_path)
    entry = db.get(old)
    if entry is None:
        raise ObjectDBError(db_path, "name", f"one of {', '.join(db.names) or '(empty database)'}", got=repr(old))
    if new in db:
        raise ObjectDBError(db_path, "new name", "a name not yet in the database", got=repr(new))
    folder = db.folder / MODELS_DIR / old
    dest = db.folder / MODELS_DIR / new
    files = {f for view in entry.views for f in db.files(view)}
    others = {f for o in db.objects if o.name != old for v in o.views for f in db.files(v)}
    movable = folder.is_dir() and not (files & others) and set(folder.iterdir()) <= files
    if movable and os.path.lexists(dest):
        raise ObjectDBError(db_path, "new name", f"a name with no {dest} yet (not part of the database; move it "
                            "away)")

    def moved(path: Path | None) -> Path | None:
        return None if path is None or not movable or path.parent != folder else dest / path.name

    views = tuple(replace(v, image_path=moved(db.image_path(v)), mask_path=moved(db.mask_path(v))) for v in entry.views)
    renamed = replace(entry, name=new, views=views, provisional=False)
    new_db = ObjectDB(db.path, tuple(renamed if o.name == old else o for o in db.objects))
    if folder.is_dir() and not movable:
        logger.warning("%s holds files that are not %s's views: its views stay there under their paths", folder, old)
    moved_folder = False
    try:
        if movable:
            os.rename(folder, dest)
            moved_folder = True
        save_db(new_db)
    except BaseException:
        if moved_folder:
            os.rename(dest, folder)
        raise
    logger.info("renamed %s to %s in %s", old, new, db_path)
    return new_db


def remove_object(db_path: str | os.PathLike[str], name: str, *, delete_images: bool = True) -> ObjectDB:
    """Remove an object and (by default) its image files; returns the new database.

    The file is rewritten first; images are deleted only after that
    succeeded, and only those inside the folder no other object uses.
    """
    db_path = Path(db_path)
    db = load_db(db_path, check_images=False)
    entry = db.get(name)
    if entry is None:
        raise ObjectDBError(db_path, "name", f"one of {', '.join(db.names) or '(empty database)'}", got=repr(name))
    new_db = ObjectDB(db.path, tuple(o for o in db.objects if o.name != name))
    save_db(new_db)
    if delete_images:
        still_used = {f for o in new_db.objects for v in o.views for f in db.files(v)}
        folder = db.folder.resolve()
        dirs = set()
        for file in (f for view in entry.views for f in db.files(view)):
            if file in still_used:
                continue
            try:
                full = check_image_path(db.folder, relative_image_path(db.folder, file), path=db_path, field="image")
                full.unlink()
                dirs.add(full.parent)
            except (ValueError, OSError) as exc:
                logger.warning("could not delete %s: %s", file, exc)
        for d in sorted(dirs, key=lambda p: len(p.parts), reverse=True):
            while d != folder and d.is_relative_to(folder):
                try:
                    d.rmdir()
                except OSError:
                    break
                d = d.parent
    logger.info("removed %s from %s", name, db_path)
    return new_db


def db_digest(db: ObjectDB) -> str:
    """sha256 over the database file and every model image and mask, as ``sha256:<hex>``."""
    h = hashlib.sha256()
    h.update(db.path.read_bytes())
    for entry in db.objects:
        for view in entry.views:
            for file in db.files(view):
                h.update(relative_image_path(db.folder, file).encode("utf-8") + b"\0")
                h.update(file.read_bytes())
    return f"sha256:{h.hexdigest()}"
