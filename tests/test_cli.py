"""The command line answers --help and lists its subcommands."""

import subprocess
import sys
from pathlib import Path

from clutter_search.cli import build_parser, main


def test_help_lists_subcommands(capsys):
    parser = build_parser()
    text = parser.format_help()
    assert "subcommands" in text


def test_no_subcommand_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage: clutter-search" in capsys.readouterr().out


def test_console_script_runs():
    script = Path(sys.executable).with_name("clutter-search")
    out = subprocess.run([str(script), "--help"], capture_output=True, text=True, check=True)
    assert "usage: clutter-search" in out.stdout


def test_quiet_and_verbose_work_after_the_subcommand_and_the_simulator_says_nothing_of_itself():
    script = Path(sys.executable).with_name("clutter-search")
    out = subprocess.run([str(script), "sim", "snapshot", "--scene", "fridge-default", "--size", "160x120",
                          "--out", "/dev/null/x", "-q"], capture_output=True, text=True)
    # -q after the subcommand: only the error (the output folder cannot be made), no pybullet banner
    assert out.returncode == 2
    assert "/dev/null/x: cannot create the directory" in out.stderr and "Traceback" not in out.stderr
    assert "pybullet build time" not in out.stderr + out.stdout
    parsed = build_parser().parse_args(["db", "list", "-vv"])
    assert parsed.verbose == 2
    assert build_parser().parse_args(["-q", "db", "list"]).quiet is True  # before it, as always


def test_the_simulator_imports_without_its_banner():
    out = subprocess.run([sys.executable, "-c", "import clutter_search.sim; import pybullet"],
                         capture_output=True, text=True, check=True)
    assert out.stderr == "" and out.stdout == ""
    bare = subprocess.run([sys.executable, "-c", "import pybullet"], capture_output=True, text=True, check=True)
    assert "pybullet build time" in bare.stderr  # what the quiet import keeps off every command


def test_every_option_with_a_default_shows_it_in_its_help():
    import argparse

    def walk(parser, where):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, f"{where} {name}")
            elif (action.option_strings and action.help not in (None, argparse.SUPPRESS)
                  and action.default not in (None, False, argparse.SUPPRESS) and not isinstance(action.default, bool)):
                yield where, action

    missing = [f"{where} {action.option_strings[0]}" for where, action in walk(build_parser(), "clutter-search")
               if "default" not in action.help]
    assert not missing, missing
    assert build_parser().parse_args(["simulate"]).planner == "closest-first"  # defaults themselves unchanged
