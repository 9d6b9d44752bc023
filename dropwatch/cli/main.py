"""``dropwatch``'s parser and entry point: each command group adds its own sub-parsers."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from dropwatch import __version__
from dropwatch.cli import interrupts
from dropwatch.cli.common import EXIT_INPUT, INPUT_ERRORS


def _commands():
    # Imported here so `dropwatch --help` stays fast and each command lives in its own module.
    from dropwatch.cli import evaluate_command, offline_commands, run_command
    from dropwatch.cli import survey_command, sweep_command

    return [run_command, offline_commands, evaluate_command, sweep_command, survey_command]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dropwatch",
        description="Catadioptric stereo droplet monitor for inkjet 3D printers.")
    parser.add_argument("--version", action="version", version=f"dropwatch {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in _commands():
        module.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)  # a NumberArg option checks its number here
        level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
        logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
        with interrupts.sigterm_raises():
            return int(args.func(args) or 0)
    except INPUT_ERRORS as exc:
        print(f"dropwatch: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (interrupts.Terminated)
        # A command notes on the exception what it leaves behind (a partial file, say).
        name = interrupts.signal_name(exc)
        print("; ".join([f"dropwatch: {interrupts.describe(name)}",
                         *getattr(exc, "__notes__", ())]), file=sys.stderr)
        return interrupts.exit_status(name)
    except BrokenPipeError:
        # The reader went away (`dropwatch plugins | head`): stop quietly, as a filter does; the
        # pipe is pointed at devnull so the interpreter's final flush cannot fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
