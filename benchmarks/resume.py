"""Resumed episodes against uninterrupted ones: the same final removal sequence (issue 13).

Each random scene is run whole, then cut and resumed (``wiring.run_spec(...,
resume=RUN)``) several ways: an injected arm fault at step k (the log ends
with an ``arm fault`` end record), and a killed writer after step j (the
whole run's log cut to its first j steps plus half of step j+1, no end
record: the torn line a killed process leaves). Prints one line per resume
and how many final removal sequences equal the whole run's. Goal: all.

    .venv/bin/python benchmarks/resume.py OUT [--arm teleport|sim] [--seeds 11,12,13,14,15] [--objects 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from clutter_search.episode_log import read_episode
from clutter_search.fault_injection import parse_inject
from clutter_search.objectdb import default_db_path, load_db
from clutter_search.perception_cycle import build_recognizer
from clutter_search.search import SearchConfig
from clutter_search.sim.scenes import random_scene
from clutter_search.wiring import EpisodeSpec, run_spec


def cut_log(whole_dir: Path, run_dir: Path, after_step: int) -> None:
    """A copy of whole_dir's log as a killed writer leaves it: the start, after_step steps, half a line."""
    lines = (whole_dir / "episode.jsonl").read_bytes().split(b"\n")
    run_dir.mkdir()
    torn = lines[1 + after_step][:80]
    (run_dir / "episode.jsonl").write_bytes(b"\n".join(lines[:1 + after_step]) + b"\n" + torn)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="run directories go here (created)")
    ap.add_argument("--arm", default="teleport", choices=("teleport", "sim"))
    ap.add_argument("--seeds", default="11,12,13,14,15")
    ap.add_argument("--objects", type=int, default=5)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    db = load_db(default_db_path())
    parts = {"db": db, "recognizer": build_recognizer(db, None)}
    matched = total = 0
    for seed in map(int, args.seeds.split(",")):
        spec = EpisodeSpec(scene=random_scene(seed, args.objects), arm=args.arm,
                           config=SearchConfig(frames=1, max_steps=12, save_images=False))
        t = time.monotonic()
        whole, whole_dir = run_spec(spec, args.out, run_id=f"s{seed}-whole", **parts)
        print(f"seed {seed}: whole {whole.status}, {whole.steps} actions, {whole.removal_sequence} "
              f"({time.monotonic() - t:.0f} s)", flush=True)
        n_steps = len(read_episode(whole_dir).steps)
        cuts = [("kill", j) for j in (1, 2, 3) if j < n_steps - 1] + [("fault", 2 + seed % 2)]
        for how, k in cuts:
            if how == "fault":
                cut_spec = dataclasses.replace(spec, inject=parse_inject(f"arm:protective_stop@step{k}"))
                _, run_dir = run_spec(cut_spec, args.out, run_id=f"s{seed}-fault{k}", **parts)
            else:
                run_dir = args.out / f"s{seed}-kill{k}"
                cut_log(whole_dir, run_dir, k)
            t = time.monotonic()
            result, _ = run_spec(spec, resume=run_dir, **parts)
            ep = read_episode(run_dir)
            same = result.removal_sequence == whole.removal_sequence
            numbered = [s["step"] for s in ep.steps] == list(range(1, len(ep.steps) + 1))
            matched += same
            total += 1
            print(f"  {how} at step {k}: {'SAME' if same else 'DIFFERENT'} {result.removal_sequence}, "
                  f"status {result.status}, steps numbered on {numbered}, "
                  f"resume {json.dumps(ep.resumes[0]['world'])} ({time.monotonic() - t:.0f} s)", flush=True)
    print(f"{matched}/{total} resumed sequences equal the uninterrupted run's ({args.arm} arm)")


if __name__ == "__main__":
    main()
