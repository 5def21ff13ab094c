"""Editing the object database: creating an empty one, adding an object from its images, removing one, and its
digest."""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import cv2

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

    if os.path.lexists(dest):
        raise ObjectDBError(db_path, f"{name}.views", f"no existing {dest} (not part of the database; move it away)")
    made_models = not models.exists()
    staging: Path | None = None
    moved = False
    try:
        models.mkdir(exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=models, prefix=f".{name}."))
        for src, view in zip(sources, entry.views, strict=True):
            staged = staging / view.image_path.name
            if src.suffix.lower() == ".png":
                shutil.copyfile(src, staged)
            elif not cv2.imwrite(str(staged), cv2.imread(str(src), cv2.IMREAD_UNCHANGED)):
                raise ObjectDBError(src, f"{name}.views", "an image that can be stored as PNG")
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
    logger.info("added %s (%d views) to %s", name, len(entry.views), db_path)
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
