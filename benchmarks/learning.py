"""`clutter-search db learn --camera sim` over the simulated database types (issue 15): time and accuracy.

Learns each type into a fresh database (``--out``, replaced), as a user
would with one command per object, and prints per type the wall time of
the command (12 views, goal < 20 s), the learned shape, texture flag and
size against the simulator's truth (goal: within 1 cm). The database it
writes is the one the recognition goal is measured on::

    .venv/bin/python benchmarks/learning.py --out /tmp/learned/object_db.xml
    .venv/bin/python benchmarks/recognition.py --db /tmp/learned/object_db.xml --no-tables --seed 5000

(``--only A,B`` learns a subset.)
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from clutter_search.cli import main as cli_main
from clutter_search.objectdb import create_db, load_db
from clutter_search.sim.object_set import DATABASE_TYPES


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="database to write (its folder is emptied)")
    parser.add_argument("--only", default=None, metavar="A,B", help="learn only these types")
    parser.add_argument("--views", type=int, default=12)
    args = parser.parse_args()
    names = [n.strip() for n in args.only.split(",")] if args.only else list(DATABASE_TYPES)
    if args.out.parent.exists():
        shutil.rmtree(args.out.parent)
    create_db(args.out)
    times = {}
    for name in names:
        t0 = time.perf_counter()
        code = cli_main(["-q", "db", "--db", str(args.out), "learn", name, "--camera", "sim",
                         "--views", str(args.views)])
        times[name] = time.perf_counter() - t0
        if code:
            print(f"{name}: db learn failed (exit {code})")
    db = load_db(args.out)
    errors = []
    print(f"{'type':18s} {'time s':>7s}  shape (truth)        texture-less (truth)  size error cm (w d h)")
    for entry in db:
        truth = DATABASE_TYPES[entry.name]
        err = (np.array(entry.size_m) - truth.size_m) * 100
        errors.append(np.abs(err).max())
        print(f"{entry.name:18s} {times[entry.name]:7.1f}  {entry.shape:8s} ({truth.shape:8s})  "
              f"{str(entry.textureless):5s} ({str(truth.textureless):5s})      "
              + " ".join(f"{e:+5.1f}" for e in err))
    t = np.array(list(times.values()))
    print(f"{len(db)}/{len(names)} learned; time per object median {np.median(t):.1f} s, max {t.max():.1f} s "
          f"(goal < 20 s); largest size error {max(errors, default=float('nan')):.1f} cm (goal <= 1 cm); "
          f"shapes right {sum(e.shape == DATABASE_TYPES[e.name].shape for e in db)}/{len(db)}, "
          f"texture flags right {sum(e.textureless == DATABASE_TYPES[e.name].textureless for e in db)}/{len(db)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
