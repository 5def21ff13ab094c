"""Many episodes in one process: does anything grow? Resident memory, open files, pybullet connections.

One process runs --episodes teleport episodes on random scenes (as an
evaluation worker does: the object database and the recogniser built once),
and after episode --early (default 20) and after the last one it reports the
resident memory (VmRSS), the open file descriptors and the connected pybullet
clients. Goals (issue 13): memory growth from episode 20 to 200 under 10%,
descriptors and connections flat.

    .venv/bin/python benchmarks/long_run.py [--episodes 200] [--early 20] [--resolution half] [--frames 1]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import tempfile
import time
from pathlib import Path

from clutter_search.objectdb import default_db_path, load_db
from clutter_search.perception_cycle import build_recognizer
from clutter_search.search import SearchConfig
from clutter_search.sim import random_scene
from clutter_search.sim.pybullet_quiet import pybullet
from clutter_search.wiring import EpisodeSpec, run_spec


def resident_mb() -> float:
    """This process's resident memory (VmRSS), MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("/proc/self/status has no VmRSS line")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def pybullet_clients(upto: int = 64) -> int:
    """Connected pybullet clients among ids 0..upto-1."""
    return sum(pybullet.getConnectionInfo(i)["isConnected"] for i in range(upto))


def snapshot() -> dict[str, float]:
    gc.collect()
    return {"rss_mb": resident_mb(), "fds": open_fds(), "pybullet": pybullet_clients()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--early", type=int, default=20, help="the episode after which the baseline is taken")
    ap.add_argument("--resolution", default="half")
    ap.add_argument("--frames", type=int, default=1)
    ap.add_argument("--first-seed", type=int, default=30000)
    args = ap.parse_args(argv)
    if not 0 < args.early < args.episodes:
        ap.error("--early must lie between 0 and --episodes")
    db = load_db(default_db_path())
    recognizer = build_recognizer(db, None)
    before = snapshot()
    early = None
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(1, args.episodes + 1):
            scene = random_scene(args.first_seed + k, 4 + k % 7)
            spec = EpisodeSpec(scene=scene, planner="closest-first", arm="teleport", resolution=args.resolution,
                               config=SearchConfig(frames=args.frames, save_images=False))
            run_spec(spec, Path(tmp) / "runs", db=db, recognizer=recognizer)
            if k == args.early:
                early = snapshot()
            if k % 20 == 0:
                now = snapshot()
                print(f"episode {k:4d}: rss {now['rss_mb']:.0f} MB, fds {now['fds']}, pybullet clients "
                      f"{now['pybullet']}, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    last = snapshot()
    growth = (last["rss_mb"] - early["rss_mb"]) / early["rss_mb"]
    print(f"{args.episodes} teleport episodes in one process ({args.resolution}, {args.frames} frame(s) per step), "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"  before the first: rss {before['rss_mb']:.0f} MB, fds {before['fds']}, pybullet {before['pybullet']}")
    print(f"  after episode {args.early}: rss {early['rss_mb']:.0f} MB, fds {early['fds']}, pybullet "
          f"{early['pybullet']}")
    print(f"  after episode {args.episodes}: rss {last['rss_mb']:.0f} MB, fds {last['fds']}, pybullet "
          f"{last['pybullet']}")
    print(f"  memory growth {growth * 100:+.1f}% (goal < 10%); fds {last['fds'] - early['fds']:+d}, pybullet "
          f"{last['pybullet'] - early['pybullet']:+d} (goal: flat)")
    return 0 if growth < 0.10 and last["fds"] <= early["fds"] and last["pybullet"] <= early["pybullet"] else 1


if __name__ == "__main__":
    sys.exit(main())
