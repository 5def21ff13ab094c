"""A scene as a JSON file: the arrangement ``sim snapshot`` writes, read back by ``--scene-file``.

Format (``scene.json`` of a snapshot carries the same ``placements``)::

    {"name": "my-shelf",
     "placements": [
        {"type_name": "cereal_box", "instance": 0, "x_m": 0.20, "y_m": 0.09, "yaw_deg": 0.0, "level": 0},
        ...]}

The same ``placements`` are in a snapshot's ``scene.json`` and in the
``scene`` of every episode log's start record, so any of them reproduces
the shelf. type_name: an object type (``clutter-search sim scenes`` lists them); instance:
its number among objects of that type (from 0); x_m, y_m: the footprint's
centre in the shelf frame, metres (x from the compartment's left wall, y
from its open front into it); yaw_deg: about z, 0 = front facing the open
front; level: the shelf level (0: the compartment floor). ``instance``,
``yaw_deg`` and ``level`` may be left out (0).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

from clutter_search.interfaces import ShelfGeometry
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec


class SceneFileError(ValueError):
    """A scene file that cannot be read; the message names the file and field."""


def scene_record(spec: SceneSpec | None) -> dict[str, Any] | None:
    """The JSON-ready dict of spec (name, seed, every placement with its key), as :func:`scene_from_file` reads."""
    if spec is None:
        return None
    return {
        "name": spec.name,
        "seed": spec.seed,
        "placements": [dataclasses.asdict(pl) | {"key": pl.key} for pl in spec.placements],
    }


def _number(entry: dict, field: str, where: str, default: float | None = None) -> float:
    value = entry.get(field, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneFileError(f"{where}.{field}: expected a finite number, got {value!r}")
    return float(value)


def scene_from_file(path: str | os.PathLike[str]) -> SceneSpec:
    """The SceneSpec in a scene file; SceneFileError naming the file and field on anything malformed."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise SceneFileError(f"{path}: expected a readable scene file ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise SceneFileError(f"{path}: not JSON ({exc})") from None
    return scene_from_record(doc, str(path), path.stem, keep_seed=False)


def scene_from_record(doc: Any, where_from: str, default_name: str = "scene", *, keep_seed: bool = True) -> SceneSpec:
    """The SceneSpec of a scene file's content or of a start record's ``scene`` (with its seed, so the record
    it makes is the same); SceneFileError naming ``where_from`` and the field on anything malformed."""
    entries = doc.get("placements") if isinstance(doc, dict) else None
    if not isinstance(entries, list) or not entries:
        raise SceneFileError(f"{where_from}: field 'placements': expected a list of objects "
                             "(type_name, x_m, y_m[, instance, yaw_deg, level])")
    placements = []
    for k, entry in enumerate(entries):
        where = f"{where_from}: placements[{k}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("type_name"), str):
            raise SceneFileError(f"{where}.type_name: expected an object type name")
        instance, level = _number(entry, "instance", where, 0), _number(entry, "level", where, 0)
        if instance != int(instance) or instance < 0 or level != int(level) or level < 0:
            raise SceneFileError(f"{where}: instance and level must be whole numbers >= 0")
        x, y = _number(entry, "x_m", where), _number(entry, "y_m", where)
        shelf = ShelfGeometry()
        if not (0.0 < x < shelf.width_m and 0.0 < y < shelf.depth_m):
            raise SceneFileError(f"{where}: x_m, y_m = {x}, {y}: expected inside the compartment, "
                                 f"0 < x_m < {shelf.width_m} and 0 < y_m < {shelf.depth_m} m")
        yaw_deg = _number(entry, "yaw_deg", where, 0.0)
        placements.append(ObjectPlacement(entry["type_name"], int(instance), x, y, yaw_deg, int(level)))
    # a scene file's name, or a snapshot's scene.json's "scene"
    name = next((doc[k] for k in ("name", "scene") if isinstance(doc.get(k), str)), default_name)
    seed = doc.get("seed") if keep_seed and isinstance(doc.get("seed"), int) else None
    try:
        return SceneSpec(name, tuple(placements), seed)
    except (KeyError, ValueError) as exc:  # an unknown type, a repeated instance
        raise SceneFileError(f"{where_from}: {exc.args[0] if exc.args else exc}") from None
