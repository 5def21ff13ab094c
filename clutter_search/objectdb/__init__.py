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

A texture-less object (a plain one-colour pack, nothing for SURF to match)
is marked so and carries what an outline matcher needs::

    <tub>
      <shape>cylinder</shape>
      <size_m>
        0.095 0.095 0.085</size_m>
      <distance_m>1.</distance_m>
      <textureless>1</textureless>
      <color_bgr>
        236 240 240</color_bgr>
      <views>
        <_>
          <angle_deg>0.</angle_deg>
          <image>models/tub/view_000.png</image>
          <mask>models/tub/mask_000.png</mask></_>
        ...</views></tub>

``textureless`` is 0 or 1 (absent: 0); ``color_bgr`` the object's colour as
its views show it, blue green red 0-255 (the median of its pixels over every
view; optional on other entries); ``mask`` per view the object's silhouette
in that view: an 8-bit single-channel PNG of the view image's width and
height, 255 on the object and 0 elsewhere, path rules as ``image``. A
texture-less entry needs ``size_m``, ``color_bgr`` and a mask on every view;
at load (images checked) each mask must be readable, of the view's size,
only 0 and 255, with at least ``MASK_MIN_PIXELS`` object pixels and some
background, or ObjectDBError names the file, the field
(``tub.views[3].mask``) and the reason. The features recogniser leaves
texture-less entries out (``model_features.model_images_from_db``).

An entry learned during an episode (``simulate --learn-unknown``, an
``unknown_<n>``) carries ``<provisional>1</provisional>`` (0 or 1, absent:
0): its views, size and name are the loop's guesses from what the camera saw
of it, for a person to check (``db list`` and ``db show`` say so). Entries
without these fields are written exactly as before they existed.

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
    MASK_MIN_PIXELS,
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
from clutter_search.objectdb.editing import (
    add_entry,
    add_object,
    create_db,
    db_digest,
    remove_object,
    rename_object,
    view_filename,
)
from clutter_search.objectdb.reader import MAX_DB_BYTES, load_db, validate_db
from clutter_search.objectdb.validation import check_entry, check_image_path, check_mask, check_name
from clutter_search.objectdb.writer import save_db, serialize_db

__all__ = [
    "DB_ENV_VAR",
    "FITTED_SHAPES",
    "MASK_MIN_PIXELS",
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
    "add_entry",
    "add_object",
    "check_entry",
    "check_image_path",
    "check_mask",
    "check_name",
    "create_db",
    "db_digest",
    "default_db_path",
    "is_shipped_db",
    "load_db",
    "relative_image_path",
    "remove_object",
    "rename_object",
    "save_db",
    "serialize_db",
    "validate_db",
    "view_filename",
]
