"""The object database's types: the database, its entries and views, and its one error type."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

#: Environment variable that overrides :func:`default_db_path`.
DB_ENV_VAR = "CLUTTER_SEARCH_DB"
#: Top-level node names of the file; no object may be called one of them.
RESERVED_KEYS = ("obj_count", "objects", "model_count")
#: Folder, inside the database's folder, that holds ``<name>/view_XXX.png`` of each object.
MODELS_DIR = "models"
#: Shapes whose outline localisation fits the yaw to (``model_geometry``); any other object gets no yaw fit.
FITTED_SHAPES = ("box", "cylinder")
#: Every shape an entry may have: a fitted one, or "unknown" (the default of ``db add``).
SHAPES = (*FITTED_SHAPES, "unknown")
#: Folder, inside the installed package, of the shipped database's copy in a wheel (setup.py writes it).
SHIPPED_DB_DIR = "shipped_db"
#: Fewest object pixels a texture-less entry's silhouette mask may have: a smaller outline is no shape to match.
MASK_MIN_PIXELS = 100


class ObjectDBError(ValueError):
    """An object database file (or an object to add) is malformed.

    The message reads ``<file>:<line>: <field>: expected <what>, got <what>``;
    the parts are also attributes.
    """

    def __init__(self, path: str | os.PathLike[str], field: str, expected: str, *,
                 line: int | None = None, got: str | None = None) -> None:
        self.path = str(path)
        self.field = field
        self.expected = expected
        self.line = line
        self.got = got
        where = f"{self.path}:{line}" if line is not None else self.path
        message = f"{where}: {field}: expected {expected}"
        if got is not None:
            message += f", got {got}"
        super().__init__(message)


class MissingImageError(ObjectDBError):
    """A view's image file is absent (a database copied without its ``models/`` folder, a deleted file)."""

    def __init__(self, path: str | os.PathLike[str], field: str, image: str, folder: Path, *,
                 line: int | None = None) -> None:
        #: The image path as the XML has it, relative to ``folder``.
        self.image = image
        #: The folder image paths are relative to: the database file's.
        self.folder = folder
        super().__init__(path, field, "an existing image file (paths are relative to the database's folder)",
                         line=line, got=f"{image!r} is missing")


@dataclass(frozen=True)
class ModelView:
    """One model image of an object."""

    #: The object's turn about its vertical axis, degrees in [0, 360).
    angle_deg: float
    #: The image file. Absolute in a loaded database (so it can be opened from any working directory);
    #: a relative path means relative to the database's folder. The XML always stores it relative to that folder.
    image_path: Path
    #: The object's silhouette in this view: a single-channel 8-bit PNG of the image's size, 255 on the
    #: object and 0 elsewhere; None when the view has none. Paths as ``image_path``.
    mask_path: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "angle_deg", float(self.angle_deg))
        object.__setattr__(self, "image_path", Path(self.image_path))
        if self.mask_path is not None:
            object.__setattr__(self, "mask_path", Path(self.mask_path))


@dataclass(frozen=True)
class ObjectEntry:
    """One known object: its shape, size and model views."""

    #: FileStorage node name: a letter, then letters, digits, '_' or '-' (see :func:`check_name`).
    name: str
    #: One of :data:`SHAPES`: box, cylinder or unknown.
    shape: str
    #: (width, depth, height) in metres, or None if unknown.
    size_m: tuple[float, float, float] | None
    #: The model views, in file order.
    views: tuple[ModelView, ...]
    #: Camera distance the views were taken at, metres.
    distance_m: float = 1.0
    #: A plain pack with no print: recognised by its outline, size and colour, never by features, so every
    #: view has a silhouette mask and the entry a colour.
    textureless: bool = False
    #: The object's colour as its views show it, (blue, green, red) 0-255 (the median of its pixels), or None.
    color_bgr: tuple[int, int, int] | None = None
    #: Learned during an episode (``simulate --learn-unknown``) from what the camera saw of an unknown thing, not
    #: taught on purpose: its name (``unknown_<n>``), its few views and its size are the loop's guesses to check.
    provisional: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "views", tuple(self.views))
        if self.size_m is not None:
            object.__setattr__(self, "size_m", tuple(float(v) for v in self.size_m))
        if self.color_bgr is not None:
            object.__setattr__(self, "color_bgr", tuple(self.color_bgr))

    @property
    def model_count(self) -> int:
        return len(self.views)


@dataclass(frozen=True)
class ObjectDB:
    """The object database loaded from (or to be saved to) ``path``."""

    #: The XML file; made absolute.
    path: Path
    #: The entries, in file order.
    objects: tuple[ObjectEntry, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path).absolute())
        object.__setattr__(self, "objects", tuple(self.objects))

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def get(self, name: str) -> ObjectEntry | None:
        for entry in self.objects:
            if entry.name == name:
                return entry
        return None

    def __getitem__(self, name: str) -> ObjectEntry:
        entry = self.get(name)
        if entry is None:
            raise KeyError(f"no object {name!r} in {self.path} (known: {', '.join(self.names) or 'none'})")
        return entry

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self.get(name) is not None

    def __iter__(self) -> Iterator[ObjectEntry]:
        return iter(self.objects)

    def __len__(self) -> int:
        return len(self.objects)

    def image_path(self, view: ModelView) -> Path:
        """Absolute path of a view's image."""
        return self.folder / view.image_path

    def relative_image_path(self, view: ModelView) -> str:
        """A view's image path as the XML stores it: POSIX, relative to the folder."""
        return relative_image_path(self.folder, view.image_path)

    def mask_path(self, view: ModelView) -> Path | None:
        """Absolute path of a view's silhouette mask, or None."""
        return None if view.mask_path is None else self.folder / view.mask_path

    def files(self, view: ModelView) -> tuple[Path, ...]:
        """Absolute paths of a view's files: its image, then its mask if it has one."""
        mask = self.mask_path(view)
        return (self.image_path(view),) if mask is None else (self.image_path(view), mask)


def relative_image_path(folder: Path, image_path: str | os.PathLike[str]) -> str:
    """``image_path`` relative to ``folder`` as a POSIX string; ValueError if it is outside."""
    image_path = Path(image_path)
    if image_path.is_absolute():
        rel = Path(os.path.relpath(image_path, Path(folder).absolute()))
    else:
        rel = image_path
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"image {image_path} is outside the database folder {folder}")
    return rel.as_posix()


def default_db_path() -> Path:
    """The database to use when none is given.

    ``$CLUTTER_SEARCH_DB`` if set; else the top-level ``object_db.xml`` of the
    checkout this package is imported from (an editable install, as ``make
    demo`` / ``make test`` create); else the copy of it that a wheel carries
    in the package (``clutter_search/shipped_db/``, see setup.py).
    """
    env = os.environ.get(DB_ENV_VAR, "").strip()
    if env:
        return Path(env).expanduser()
    package = Path(__file__).resolve().parents[1]
    # in a checkout this file is <checkout>/clutter_search/objectdb/database.py
    checkout_db = package.parent / "object_db.xml"
    if checkout_db.is_file():
        return checkout_db
    return package / SHIPPED_DB_DIR / "object_db.xml"


def is_shipped_db(path: str | os.PathLike[str]) -> bool:
    """True if ``path`` is the database that comes with the package (the checkout's or the wheel's copy)."""
    package = Path(__file__).resolve().parents[1]
    shipped = (package.parent / "object_db.xml", package / SHIPPED_DB_DIR / "object_db.xml")
    return Path(path).resolve() in {p.resolve() for p in shipped}
