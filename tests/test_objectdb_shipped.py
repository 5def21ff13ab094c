"""The shipped object_db.xml validates, covers the simulated object set, and both readers agree."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from clutter_search.objectdb import load_db, validate_db

from test_objectdb import as_plain, read_with_cv2

SHIPPED = Path(__file__).resolve().parent.parent / "object_db.xml"


def test_shipped_database_validates():
    assert validate_db(SHIPPED) == []


def test_shipped_database_is_read_the_same_by_cv2():
    assert read_with_cv2(SHIPPED) == as_plain(load_db(SHIPPED))


def test_shipped_database_covers_the_simulated_objects():
    from clutter_search.sim.objects import DATABASE_TYPES

    db = load_db(SHIPPED)
    assert list(db.names) == list(DATABASE_TYPES)  # the printed groceries, then the texture-less packs
    for entry in db:
        obj = DATABASE_TYPES[entry.name]
        assert entry.shape == obj.shape and entry.size_m == tuple(obj.size_m)
        assert [v.angle_deg for v in entry.views] == [float(a) for a in range(0, 360, 30)]
        assert entry.distance_m == 1.0


def test_shipped_database_is_small():
    db = load_db(SHIPPED)
    total = SHIPPED.stat().st_size + sum(db.image_path(v).stat().st_size for o in db for v in o.views)
    assert total < 20 * 2**20


def test_shipped_views_match_the_current_simulation():
    """Fails when the simulated objects' look changed: rebuild with `clutter-search db build-sim`."""
    from clutter_search.cli.db import MODEL_RESOLUTION
    from clutter_search.sim import Bumblebee2Config, render_model_views

    camera = Bumblebee2Config().at_resolution(*MODEL_RESOLUTION)  # what `db build-sim` renders at
    db = load_db(SHIPPED)
    for name, view_index in (("tea_box", 0), ("soda_can", 3), ("egg_carton", 2)):
        view = db[name].views[view_index]
        rendered = render_model_views(name, angles_deg=[view.angle_deg], distance_m=db[name].distance_m,
                                      camera_config=camera)[0]
        shipped = cv2.imread(str(view.image_path))
        assert rendered.shape == shipped.shape, f"{name}: rebuild the database with `clutter-search db build-sim`"
        diff = np.abs(rendered.astype(np.int16) - shipped.astype(np.int16)).mean()
        assert diff < 2.0, f"{name}: views differ by {diff:.1f} grey levels; run `clutter-search db build-sim`"
