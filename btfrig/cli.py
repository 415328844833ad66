"""The ``btfrig`` command: plan, run and postprocess BTF measurements.

Each part of the package contributes its subcommands through a ``register(subparsers)``
function in its own ``cli`` module, so this file only dispatches. It also gives every
subcommand the common options (``-v``/``-q`` before or after the subcommand), prints
``--version``, strips reStructuredText markup from help texts (they come from docstrings),
and ends quietly when the reader of the output goes away (``btfrig inspect F | head -1``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys

from btfrig.errors import BtfrigError

# Modules that add subcommands (each has ``register(subparsers)``).
_COMMAND_MODULES = [
    "btfrig.rig.cli",  # check
    "btfrig.acquisition.cli",  # measure, resume, status
    "btfrig.sim.cli",  # sim-render, groundtruth
    "btfrig.postprocess.cli",  # postprocess
    "btfrig.compress.cli",  # compress, export, inspect
    "btfrig.pipeline.cli",  # demo, batch, trade, fidelity, report, view
    "btfrig.mitsuba.cli",  # render (a material preview of a BTF file)
]

#: Exit status after the reader of standard output closed it (128 + SIGPIPE, as a shell reports it).
EXIT_BROKEN_PIPE = 141

_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`~?([^`<]*?)(?:\s*<[^>]*>)?`")


def plain_text(text: str) -> str:
    """``text`` without reStructuredText markup: ````code````, ``:role:`target```, ``**bold**``.

    A role's target keeps only its last dotted component when written ``~a.b.c``.
    """
    def role(m):
        target = m.group(1).strip()
        return target.rsplit(".", 1)[-1] if m.group(0).split("`", 1)[1].startswith("~") else target

    text = _ROLE.sub(role, text)
    text = re.sub(r"``(.+?)``", r"\1", text)
    return re.sub(r"\*\*(.+?)\*\*", r"\1", text)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose help is plain text (descriptions come from docstrings)."""

    def format_help(self) -> str:
        return plain_text(super().format_help())

    def format_usage(self) -> str:
        return plain_text(super().format_usage())


def version() -> str:
    """The installed distribution's version, else the package's ``__version__`` (a bare checkout)."""
    from importlib import metadata

    try:
        return metadata.version("btfrig")
    except metadata.PackageNotFoundError:
        from btfrig._version import __version__

        return __version__


def _add_common_options(parser: argparse.ArgumentParser, *, default) -> None:
    """``-v``/``-q`` on ``parser``; a subcommand's (``default`` SUPPRESS) leaves the top level's alone."""
    parser.add_argument("-v", "--verbose", action="count", default=default,
                        help="more logging (-vv: raw device traffic)")
    parser.add_argument("-q", "--quiet", action="count", default=default,
                        help="less output: errors only, no progress line")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="btfrig", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"btfrig {version()}")
    _add_common_options(parser, default=0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for subparser in sub.choices.values():
        _add_common_options(subparser, default=argparse.SUPPRESS)
    return parser


def _drop_stdout() -> None:
    """Point standard output at the null device: the reader has gone, later flushes must not fail."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no real file descriptor (captured output)
        pass


def main(argv=None) -> int:
    """Run ``btfrig ARGV``; returns the exit status.

    A closed standard output (the reader went away: ``btfrig inspect F | head -1``) ends the
    command quietly with :data:`EXIT_BROKEN_PIPE`, also while printing help.
    """
    try:
        try:
            return _dispatch(argv)
        finally:
            sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
    except BrokenPipeError:
        _drop_stdout()
        return EXIT_BROKEN_PIPE


def _dispatch(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2) + (10 if args.quiet and not args.verbose else 0)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except BtfrigError as exc:  # a user's mistake: one line; anything else is a bug and keeps its traceback
        print(f"btfrig {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"btfrig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
