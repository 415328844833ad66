"""The user-facing error family: what the ``btfrig`` command reports as one line.

Every error a user can cause (a bad config, a damaged or missing file, a run directory in the wrong state,
an output path that must not be touched, a full disk) is a :class:`BtfrigError`. The command prints
its message as one line and exits non-zero; anything else is a bug and keeps its traceback.

This module is at the bottom layer: it imports nothing from btfrig, and every part may import it.
"""

from __future__ import annotations

__all__ = ["BtfrigError", "ConfigError", "RunError", "FileFormatError", "MissingInputError", "OutputExistsError",
           "DiskFullError", "UnusableOutputError"]


class BtfrigError(Exception):
    """Base of every error the command line reports as one line (no traceback)."""


class ConfigError(BtfrigError, ValueError):
    """A config, sampling file or command-line setting that cannot be used; the message names the field."""


class RunError(BtfrigError):
    """A run directory in a state that forbids the command (locked, torn plan, incomplete)."""


class FileFormatError(BtfrigError, ValueError):
    """A file that is not what it claims (damaged, truncated, out of bounds); the message names the file."""


class MissingInputError(BtfrigError, FileNotFoundError):
    """A file or directory named as an input (on the command line, in a config) does not exist."""


class OutputExistsError(BtfrigError, FileExistsError):
    """An output path exists and is not a finished output of the same kind: it is never touched."""


class DiskFullError(BtfrigError, OSError):
    """The disk filled while writing; nothing already written was replaced."""


class UnusableOutputError(BtfrigError):
    """The command ran but its output cannot be used (no usable shot, all-flagged views, ...)."""
