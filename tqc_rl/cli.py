"""The ``tqc-rl`` command line.

Each feature module lists its subcommands in ``COMMANDS`` (:class:`Command`); a command's
handler receives the parsed arguments and returns an exit code. Bad input
(:class:`UsageError` or ``ValueError``, e.g. a bad ``key=value``) is reported as one line on
stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

# Modules that contribute subcommands, in the order they appear in --help.
COMMAND_MODULES: tuple[str, ...] = (
    "tqc_rl.train.cli",
    "tqc_rl.toy.cli",
    "tqc_rl.diagnostics.cli",
    "tqc_rl.sweep.cli",
)


EXIT_RUN_IN_USE = 3  # another process holds a run directory; it was left alone
EXIT_WRITE_FAILED = 4  # a file could not be written (e.g. a full disk); see the message


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


@dataclass(frozen=True)
class Command:
    """One subcommand, ``tqc-rl NAME``: its line in ``--help``, arguments and handler.

    ``arguments`` adds the command's arguments to its parser (none: it takes none);
    ``description`` is its ``tqc-rl NAME --help`` text (default: ``help``), kept as written
    when ``raw_description``.
    """

    name: str
    help: str
    handler: Callable[[argparse.Namespace], int]
    arguments: Callable[[argparse.ArgumentParser], object] | None = None
    description: str | None = None
    raw_description: bool = False


def add_run_dirs(parser: argparse.ArgumentParser, output: str) -> None:
    """The ``RUN_DIR ...`` arguments and the ``-o/--output`` file (default ``output``)."""
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR", help="runs or folders of runs")
    parser.add_argument("-o", "--output", default=output, help=f"file to write ({output})")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tqc-rl", description="Truncated Quantile Critics: training, studies, diagnostics."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        for command in importlib.import_module(name).COMMANDS:
            raw = command.raw_description
            subparser = subparsers.add_parser(
                command.name,
                help=command.help,
                description=command.description or command.help,
                formatter_class=argparse.RawDescriptionHelpFormatter
                if raw
                else argparse.HelpFormatter,
            )
            if command.arguments is not None:
                command.arguments(subparser)
            subparser.set_defaults(handler=command.handler)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args) or 0)
    except (UsageError, ValueError) as error:
        print(f"tqc-rl {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # Re-import so that feature modules and this entry point share one UsageError class.
    from tqc_rl.cli import main as package_main

    sys.exit(package_main())
