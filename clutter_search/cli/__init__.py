"""The ``clutter-search`` command line.

Each module in this package that defines ``register(subparsers)`` adds its
subcommands; ``register`` attaches a handler with
``parser.set_defaults(func=handler)``, and the handler takes the parsed
arguments and returns an exit code. Logging is configured here and only here.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from clutter_search import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clutter-search",
        description="Find known objects on cluttered, occluded shelves.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    subparsers = parser.add_subparsers(title="subcommands", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    _verbosity_everywhere(subparsers)
    return parser


def _default_shown(parser: argparse.ArgumentParser) -> None:
    """Every option's default in its help: appended where the help does not already say it."""
    for action in parser._actions:
        default = action.default
        if (action.help in (None, argparse.SUPPRESS) or default in (None, False, argparse.SUPPRESS)
                or not action.option_strings or "default" in action.help or isinstance(default, bool)):
            continue
        action.help = f"{action.help} (default: {default})".replace("%", "%%").replace("%%(", "%(")


def _verbosity_everywhere(subparsers: argparse._SubParsersAction) -> None:
    """-v / -q after any subcommand too (``clutter-search simulate -q``), as before it; every default shown."""
    for sub in subparsers.choices.values():
        _default_shown(sub)
        options = {o for action in sub._actions for o in action.option_strings}
        if "-v" not in options:
            sub.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                             help="more log output (-vv for debug)")
        if "-q" not in options:
            sub.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                             help="only warnings and errors")
        for action in sub._actions:
            if isinstance(action, argparse._SubParsersAction):
                _verbosity_everywhere(action)


def _configure_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)-7s %(name)s: %(message)s", datefmt="%H:%M:%S")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    _configure_logging(args.verbose, args.quiet)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
