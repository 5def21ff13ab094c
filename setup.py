"""Build step only (the project is configured in pyproject.toml): the wheel carries the shipped object database.

The database stays where the design card puts it, ``object_db.xml`` and ``models/`` at the top of the
checkout, which an editable install reads in place. A wheel has no checkout, so building one copies the file
and exactly the images (views and silhouette masks) it names into the package, as ``clutter_search/shipped_db/``
(the folder ``clutter_search.objectdb.default_db_path`` falls back to), keeping the image paths relative to the XML.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
#: The shipped database, relative to the checkout.
DB_FILE = "object_db.xml"
#: Its folder inside the built package; the same name as clutter_search.objectdb.database.SHIPPED_DB_DIR.
PACKAGED_DIR = Path("clutter_search", "shipped_db")


def shipped_db_files() -> list[str]:
    """The database file and every image its <image> and <mask> nodes name, as paths relative to the checkout."""
    tree = ET.parse(ROOT / DB_FILE)
    images = {node.text.strip().strip('"') for tag in ("image", "mask") for node in tree.iter(tag) if node.text}
    missing = sorted(p for p in images if not (ROOT / p).is_file())
    if missing:
        raise FileNotFoundError(f"{DB_FILE} names {len(missing)} missing image(s), e.g. {missing[0]}")
    return [DB_FILE, *sorted(images)]


class BuildPyWithDB(build_py):
    """build_py, then the shipped database copied into the built package (not for editable installs)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # the package is the checkout itself: the top-level database is found in place
        for rel in shipped_db_files():
            target = Path(self.build_lib) / PACKAGED_DIR / rel
            self.mkpath(str(target.parent))
            self.copy_file(str(ROOT / rel), str(target))


setup(cmdclass={"build_py": BuildPyWithDB})
