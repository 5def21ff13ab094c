"""Online discovery (issue 15): each object type in turn is the unknown thing, learned in one episode, met again.

Per type: a copy of the shipped database without it; a shelf with the type
standing in front of a cereal box that hides a tea box. Episode 1
(``--learn-unknown``, teleport arm, one frame a step) pushes the unknown
thing, clears it and learns it as ``unknown_1``; episode 2 on the same shelf
with the grown database should recognise ``unknown_1`` and remove it like a
known object, with no push and no clear. Printed per type: whether it was
learned, texture-less or not (the keypoints of its best view), its measured
size against the truth, its views, episode 2's actions.

The texture threshold (``DiscoveryConfig.min_keypoints``) and the view
settings were chosen on the coffee can and the plain yogurt tub (the tests'
things); the default types here are the others::

    .venv/bin/python benchmarks/discovery.py [--types butter_box,soda_can] [--out /tmp/discovery] [--merge DIR]

``--merge DIR`` then writes DIR/object_db.xml: the shipped database with each
type's entry replaced by what episode 1 learned of it, under the type's name
(as a person would rename ``unknown_1``), for ``benchmarks/recognition.py
--db DIR/object_db.xml``: do learned views bring false detections?
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import tempfile
import time
from pathlib import Path

from clutter_search.episode_log import read_episode
from clutter_search.objectdb import MODELS_DIR, ModelView, ObjectDB, default_db_path, load_db, remove_object, save_db
from clutter_search.search import SearchConfig
from clutter_search.sim.object_set import DATABASE_TYPES
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.wiring import EpisodeSpec, run_spec

#: Held out from the tuning (coffee_can, plain_yogurt_tub); not the cereal box and tea box of the scene.
HELD_OUT = ("butter_box", "cookie_box", "cream_carton", "milk_carton", "soda_can", "water_bottle", "jam_jar",
            "yogurt_cup", "egg_carton", "plain_jar")


def shelf_with(type_name: str) -> SceneSpec:
    """The unknown thing in front of the cereal box (left of its centre, so the box stays in view)."""
    return SceneSpec(f"unknown-{type_name}", (
        ObjectPlacement("cereal_box", 0, 0.30, 0.25),
        ObjectPlacement(type_name, 0, 0.25, 0.10),
        ObjectPlacement("tea_box", 0, 0.30, 0.35),
    ))


def one_type(type_name: str, out: Path) -> dict:
    """Both episodes for one type; what was learned and how episode 2 went."""
    folder = out / type_name
    shutil.copytree(default_db_path().parent / "models", folder / "models")
    shutil.copyfile(default_db_path(), folder / "object_db.xml")
    remove_object(folder / "object_db.xml", type_name)
    config = SearchConfig(frames=1, max_steps=10, save_images=False)
    rows = {}
    for episode in (1, 2):
        spec = EpisodeSpec(scene=shelf_with(type_name), arm="teleport", db_path=folder / "object_db.xml",
                           learn_unknown=True, config=config)
        t0 = time.monotonic()
        result, run_dir = run_spec(spec, folder / "runs", run_id=f"episode{episode}")
        steps = read_episode(run_dir).steps
        rows[episode] = dict(kinds=[s["action"]["kind"] for s in steps], result=result,
                             learned=[s["learned"] for s in steps if "learned" in s], wall_s=time.monotonic() - t0)
    entry = load_db(folder / "object_db.xml").get("unknown_1")
    return dict(rows=rows, entry=entry)


def merge(out: Path, learned_in: Path, names: list[str]) -> Path:
    """The shipped database in ``out`` with each of ``names`` learned (``learned_in/<name>``) in place of its
    shipped entry (see the module docstring); returns the file."""
    shipped = load_db(default_db_path())
    shutil.copytree(shipped.folder / MODELS_DIR, out / MODELS_DIR)
    entries = {e.name: e for e in shipped}
    for name in names:
        learned = load_db(learned_in / name / "object_db.xml").get("unknown_1")
        if learned is not None:
            shutil.rmtree(out / MODELS_DIR / name)
            shutil.copytree(learned_in / name / MODELS_DIR / "unknown_1", out / MODELS_DIR / name)
            entries[name] = dataclasses.replace(learned, name=name)

    def moved(entry):  # the same file names, under out/models/<name>/
        folder = out / MODELS_DIR / entry.name
        return dataclasses.replace(entry, views=tuple(
            ModelView(v.angle_deg, folder / v.image_path.name, v.mask_path and folder / v.mask_path.name)
            for v in entry.views))

    return save_db(ObjectDB(out / "object_db.xml", tuple(moved(e) for e in entries.values())))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--types", default=",".join(HELD_OUT), help="comma-separated simulated types")
    parser.add_argument("--out", type=Path, default=None, help="where the databases and runs go (default: a temp dir)")
    parser.add_argument("--merge", type=Path, default=None, metavar="DIR",
                        help="write DIR/object_db.xml: the shipped database with the learned entries in place of "
                             "their types' (see above)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    out = args.out or Path(tempfile.mkdtemp(prefix="discovery-"))
    print(f"{'type':<16} {'learned':<8} {'plain':<5} {'kp':>4} {'views':>5} {'width cm':>12} {'height cm':>12}  "
          f"episode 2")
    handled = learned = 0
    names = [n.strip() for n in args.types.split(",") if n.strip()]
    for name in names:
        got = one_type(name, out)
        truth = DATABASE_TYPES[name].size_m
        ep1, ep2 = got["rows"][1], got["rows"][2]
        record = ep1["learned"][0] if ep1["learned"] else {"learned": False, "reason": "never cleared"}
        entry = got["entry"]
        ok2 = "unknown_1" in " ".join(ep2["result"].removal_sequence) and not {"push", "clear"} & set(ep2["kinds"])
        handled += ok2
        learned += entry is not None
        size = tuple(f"{entry.size_m[i] * 100:5.1f}/{truth[i] * 100:5.1f}" if entry else "-" for i in (0, 2))
        print(f"{name:<16} {str(entry is not None):<8} {str(bool(entry and entry.textureless)):<5} "
              f"{record.get('keypoints') or 0:>4} {record.get('views', 0):>5} {size[0]:>12} {size[1]:>12}  "
              f"{'ok' if ok2 else 'NO'}: {' '.join(ep2['kinds'])} (episode 1: {' '.join(ep1['kinds'])}"
              f"{'' if record['learned'] else '; ' + record['reason']})")
    print(f"learned {learned}/{len(names)}; episode 2 removed unknown_1 without a push or a clear: "
          f"{handled}/{len(names)}; runs in {out}")
    if args.merge is not None:
        print(f"merged database: {merge(args.merge, out, names)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
