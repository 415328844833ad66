"""The ``btfrig`` command.

Each part of the package contributes its subcommands through a ``register(subparsers)``
function in its own ``cli`` module, so this file only dispatches.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from btfrig.errors import BtfrigError

# Modules that add subcommands; a module that does not exist yet is skipped.
_COMMAND_MODULES = [
    "btfrig.rig.cli",  # check
    "btfrig.acquisition.cli",  # measure, resume, status
    "btfrig.sim.cli",  # render / ground truth helpers
    "btfrig.postprocess.cli",  # postprocess
    "btfrig.compress.cli",  # compress, export, inspect
    "btfrig.pipeline.cli",  # demo, batch, report
]


class CliError(BtfrigError):
    """An error that the CLI reports as one line, without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="btfrig", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: raw traffic)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (BtfrigError, FileNotFoundError, ValueError) as exc:
        print(f"btfrig {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"btfrig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
