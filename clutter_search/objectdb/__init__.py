"""The object database: known objects, their model views and metadata (thesis 4.0.6).

The file is OpenCV FileStorage XML, so ``cv2.FileStorage(path,
cv2.FILE_STORAGE_READ)`` reads it as well as this module does::

    <?xml version="1.0"?>
    <opencv_storage>
    <obj_count>2</obj_count>
    <objects>
      tea cereal</objects>
    <model_count>
      12 12</model_count>
    <tea>
      <shape>box</shape>
      <size_m>
        0.07 0.07 0.12</size_m>
      <distance_m>1.</distance_m>
      <views>
        <_>
          <angle_deg>0.</angle_deg>
          <image>models/tea/view_000.png</image></_>
        ...</views></tea>
    ...
    </opencv_storage>

``size_m`` is (width, depth, height) in metres and may be absent (unknown);
``distance_m`` is the camera distance the views were taken at (default 1.0);
view angles are degrees in [0, 360). Image paths are POSIX paths relative to
the database's folder and may not leave it.

Reading is done with lxml with entity resolution, network access, DTD
loading and huge trees off; any DOCTYPE or entity declaration is rejected
before parsing. Every problem raises (or, from :func:`validate_db`, is
returned as) one :class:`ObjectDBError` naming the file, line, field and what
was expected. Writes are atomic (:mod:`clutter_search.atomic_io`).

Modules: ``database`` (the types and the error), ``validation`` (the rules
for names, entries and image paths, one check for read and added entries),
``reader`` (the XML parser), ``writer`` (the XML serializer and
:func:`save_db`), ``editing`` (:func:`create_db`, :func:`add_object`,
:func:`remove_object`).
"""

from clutter_search.objectdb.database import (
    DB_ENV_VAR,
    FITTED_SHAPES,
    MODELS_DIR,
    RESERVED_KEYS,
    SHAPES,
    SHIPPED_DB_DIR,
    MissingImageError,
    ModelView,
    ObjectDB,
    ObjectDBError,
    ObjectEntry,
    default_db_path,
    is_shipped_db,
    relative_image_path,
)
from clutter_search.objectdb.editing import add_object, create_db, db_digest, remove_object, view_filename
from clutter_search.objectdb.reader import MAX_DB_BYTES, load_db, validate_db
from clutter_search.objectdb.validation import check_entry, check_image_path, check_name
from clutter_search.objectdb.writer import save_db, serialize_db

__all__ = [
    "DB_ENV_VAR",
    "FITTED_SHAPES",
    "MAX_DB_BYTES",
    "MODELS_DIR",
    "RESERVED_KEYS",
    "SHAPES",
    "SHIPPED_DB_DIR",
    "MissingImageError",
    "ModelView",
    "ObjectDB",
    "ObjectDBError",
    "ObjectEntry",
    "add_object",
    "check_entry",
    "check_image_path",
    "check_name",
    "create_db",
    "db_digest",
    "default_db_path",
    "is_shipped_db",
    "load_db",
    "relative_image_path",
    "remove_object",
    "save_db",
    "serialize_db",
    "validate_db",
    "view_filename",
]
