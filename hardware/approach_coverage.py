"""Count the removes and pushes the real arm's checks accept, straight approach only vs with candidates.

Run as ``python -m hardware.approach_coverage``. Pure planning (no robot):
``check_remove`` / ``check_push`` with the default ``URArmConfig`` (the
simulated rig) over a grid of remove points (x 0.05..0.55, y 0.05..0.30,
z 0.03..0.22 m, shelf frame) and push contacts (the same x, y at z 0.04 m)
with straight and +-0.5 oblique directions: with only the straight
candidate, with the simulated arm's turns and tilts (no roll), and with the
default candidate lists (turns, tilts and the tool's rolls).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools

import numpy as np

from clutter_search.interfaces import ArmFault
from hardware.ur_config import URArmConfig
from hardware.ur_plan import STRAIGHT, check_push, check_remove

XS = (0.05, 0.15, 0.25, 0.35, 0.45, 0.55)
YS = (0.05, 0.10, 0.15, 0.20, 0.25, 0.30)
ZS = (0.03, 0.09, 0.15, 0.22)
DIRECTIONS = ((0.0, 1.0, 0.0), (0.5, 1.0, 0.0), (-0.5, 1.0, 0.0))
PUSH_Z_M = 0.04
DISTANCE_M = 0.04


def straight_only(config: URArmConfig) -> URArmConfig:
    """config with the straight candidate only (no turn, tilt or roll)."""
    approach = dataclasses.replace(config.approach, yaws_deg=(0.0,), pitches_deg=(0.0,))
    return dataclasses.replace(config, approach=approach, approach_rolls_deg=(0.0,))


def coverage(config: URArmConfig) -> dict[str, collections.Counter]:
    """Per action kind, a Counter of outcomes: 'straight', 'candidate' (another one taken), 'refused'."""
    out = collections.defaultdict(collections.Counter)
    for point in itertools.product(XS, YS, ZS):
        try:
            plan = check_remove(np.array(point), config)
            out["remove"]["straight" if plan.candidate == STRAIGHT else "candidate"] += 1
        except ArmFault:
            out["remove"]["refused"] += 1
    for (x, y), direction in itertools.product(itertools.product(XS, YS), DIRECTIONS):
        try:
            plan = check_push(np.array([x, y, PUSH_Z_M]), np.array(direction), DISTANCE_M, config)
            key = "straight" if plan.candidate == STRAIGHT else "candidate"
        except ArmFault:
            key = "refused"
        out["push (all)"][key] += 1
        out["push straight" if direction[0] == 0 else "push oblique"][key] += 1
    return out


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    config = URArmConfig()
    no_roll = dataclasses.replace(config, approach_rolls_deg=(0.0,))
    for name, cfg in (("straight only", straight_only(config)), ("sim's turn/tilt", no_roll),
                      ("with candidates", config)):
        for kind, counts in coverage(cfg).items():
            total = sum(counts.values())
            accepted = total - counts["refused"]
            print(f"{name:<16} {kind:<14} accepted {accepted:>3}/{total} (straight {counts['straight']}, "
                  f"other candidate {counts['candidate']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
