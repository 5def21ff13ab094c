"""``clutter-search arm recover`` and ``arm power-on``: the operator's way back to a ready controller."""

from __future__ import annotations

import argparse
import sys


def register(actions: argparse._SubParsersAction) -> None:
    """Add ``recover`` and ``power-on`` to the ``arm`` command's actions."""
    recover = actions.add_parser(
        "recover",
        help="after a stop: close the safety pop-up, unlock a protective stop, restart safety, power on",
        description="Bring a UR controller back after a protective stop or a safety violation (each step asks "
        "first), then power on and release the brakes. An emergency stop needs its button turned back first. "
        "Nothing moves; the next `arm check` or episode goes home first, backing out of the shelf along the "
        "tool if the arm stands in it (docs/hardware.md).",
    )
    power = actions.add_parser("power-on", help="power the arm on and release its brakes (asks first)")
    for parser, func in ((recover, _recover), (power, _power_on)):
        parser.add_argument("spec", help="ur:HOST")
        parser.add_argument("--yes", action="store_true", help="answer yes to every question (scripts)")
        parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for each step (default 60)")
        parser.set_defaults(func=func)


def _confirm(args: argparse.Namespace):
    def confirm(question: str) -> bool:
        if args.yes:
            print(f"{question} yes (--yes)")
            return True
        try:
            return input(f"{question} [y/N] ").strip().lower() in ("y", "yes")
        except EOFError:
            return False

    return confirm


def _run(args: argparse.Namespace, action: str) -> int:
    from hardware.ur_recovery import RecoveryError, power_on, recover

    if not args.spec.startswith("ur:") or not args.spec[3:]:
        print(f"arm {action}: expected ur:HOST, got {args.spec!r}", file=sys.stderr)
        return 2
    host = args.spec[3:]
    step = recover if action == "recover" else power_on
    try:
        status = step(host, _confirm(args), timeout_s=args.timeout)
    except RecoveryError as exc:
        print(f"arm {action}: {exc}", file=sys.stderr)
        return 1
    print(f"robot {status.robot_mode}, safety {status.safety_status}, remote {status.remote}: "
          f"{'ready' if status.ready else 'not ready'} (run `clutter-search arm check {args.spec}` next)")
    return 0 if status.ready else 1


def _recover(args: argparse.Namespace) -> int:
    return _run(args, "recover")


def _power_on(args: argparse.Namespace) -> int:
    return _run(args, "power-on")
