"""The ``tqc-rl`` command line.

Each feature module registers its own subcommands through ``add_commands(subparsers)``;
the handler it sets with ``set_defaults(handler=...)`` receives the parsed arguments and
returns an exit code. Bad input is reported as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tqc-rl", description="Truncated Quantile Critics: training, studies, diagnostics."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(subparsers)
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
