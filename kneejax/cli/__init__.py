"""Command line: ``python -m kneejax <command>`` (or the ``kneejax`` console script).

One module per command, each with ``add_command(subparsers)``; nothing below this package imports it.

Commands:
  estimate   knee angles of recordings, written as CSV          (kneejax.cli.estimate)
  plot       the estimate of one recording as a figure          (kneejax.cli.plot)
  reproduce  the paper's Tables 1-2 on the simulated knee analog (kneejax.cli.reproduce; the main job)
  simulate   write simulated knee-analog sessions as NPZ        (kneejax.cli.reproduce)
  report     one recording, or a folder's cohort, as an HTML page (kneejax.cli.report)
  live       knee angles from two LSL streams as they come, or a recording played as streams (kneejax.cli.live)
  tune       fit thresholds and hinge-axis offsets to labelled sessions, PARAMS.json (kneejax.cli.tune)
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .. import cache, progress
from ..session import SessionError
from .common import CliError

#: command -> the module of this package that defines it; a run imports only its command's module
#: (``tune`` imports the tuning package and its optimiser, which ``estimate`` does not need)
COMMANDS = {"estimate": "estimate", "plot": "plot", "reproduce": "reproduce", "simulate": "reproduce", "tune": "tune",
            "report": "report", "live": "live"}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or of ``command`` alone (what :func:`main` needs to run it)."""
    p = argparse.ArgumentParser(prog="kneejax", description="3D knee rotations from two IMUs (Vitali et al. 2017).")
    sub = p.add_subparsers(dest="command", required=True)
    names = dict.fromkeys(COMMANDS.values()) if command not in COMMANDS else [COMMANDS[command]]
    for name in names:
        importlib.import_module(f"{__name__}.{name}").add_command(sub)
    for parser in sub.choices.values():  # options of every command
        parser.add_argument("--no-cache", action="store_true",
                            help="no persistent compilation cache (also KNEEJAX_NO_CACHE=1; docs/performance.md)")
        parser.add_argument("--quiet", action="store_true", help="no progress bars (none either where stderr is not a terminal)")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None  # else help, or an error that lists the commands
    args = build_parser(command).parse_args(argv)
    if args.no_cache:
        cache.disable()
    else:
        cache.enable()  # compiled functions from earlier runs are loaded, not compiled again
    progress.set_quiet(args.quiet)
    try:
        return args.func(args)
    except (SessionError, CliError, ValueError) as e:
        print(f"kneejax {args.command}: error: {e}", file=sys.stderr)
        return 2


__all__ = ["CliError", "build_parser", "main"]
