"""``clutter-search demo``: what ``make demo`` runs — one episode on fridge-default."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="simulate one search episode on fridge-default and say where the log and report are",
        description="Run `clutter-search simulate --scene fridge-default` with the simulated UR5e "
                    "at the Bumblebee2's 1024x768 and print where the log and the report are.",
    )
    p.add_argument("--out", type=Path, default=Path("runs"), help="where the run directory goes (default: runs)")
    p.add_argument("--planner", default="closest-first",
                   help="removal planner: closest-first, utility, optimal (default: closest-first)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from clutter_search.cli import build_parser

    argv = ["simulate", "--scene", "fridge-default", "--planner", args.planner, "--out", str(args.out)]
    sim_args = build_parser().parse_args(argv)
    return int(sim_args.func(sim_args))
