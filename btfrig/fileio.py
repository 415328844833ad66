"""Crash-safe file writing: nothing half-written ever replaces a good file."""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import shutil
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["atomic_write", "atomic_write_bytes", "fsync_dir", "sha256_file", "temp_path", "swap_in",
           "clean_stale_temporaries", "pid_alive", "remove_own"]

#: ``.NAME.KIND-PID``: what this package writes beside an output before it is complete (``tmp``: a file
#: of :func:`atomic_write`; ``partial``: a stack being written; ``old``: the previous output, set aside
#: by :func:`swap_in` for the moment of the swap).
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|partial|old)-(?P<pid>[0-9]+)$")


def fsync_dir(path) -> None:
    """fsync a directory so a rename inside it survives a power loss."""
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Open a temporary file next to ``path``; on success fsync it and rename it over ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
    >>> with atomic_write(p, "w") as f:
    ...     _ = f.write("hello")
    >>> p.read_text()
    'hello'
    """
    path = Path(path)
    tmp = temp_path(path, "tmp")
    f = open(tmp, mode)
    try:
        yield f
        f.flush()
        os.fsync(f.fileno())
        f.close()
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException:
        f.close()
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary name, fsync, rename)."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def sha256_file(path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's contents."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def temp_path(path, kind: str) -> Path:
    """``.NAME.KIND-PID`` beside ``path``: this process's temporary for it (``kind``: tmp, partial, old)."""
    path = Path(path)
    if kind not in ("tmp", "partial", "old"):
        raise ValueError(f"temp_path: unknown kind {kind!r}")
    return path.with_name(f".{path.name}.{kind}-{os.getpid()}")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (ours, or one we may not signal, counts as alive)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_own(path) -> None:
    """Remove a file or directory tree this process created (missing is fine)."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def clean_stale_temporaries(directory, name: str | None = None) -> list[Path]:
    """Remove the temporaries of dead processes in ``directory`` (only for output ``name`` if given).

    Only entries named like this package's temporaries (``.NAME.tmp-PID``, ``.NAME.partial-PID``,
    ``.NAME.old-PID``) whose process no longer exists are touched; nothing else ever is. An
    ``.NAME.old-PID`` whose ``NAME`` is missing is the previous output of a swap that was killed
    between its two renames: it is renamed back instead of removed. Returns the paths removed
    or restored.
    """
    directory = Path(directory)
    try:
        entries = list(os.scandir(directory))
    except (FileNotFoundError, NotADirectoryError):
        return []
    done = []
    for e in entries:
        m = _TEMP_RE.match(e.name)
        if m is None or (name is not None and m["name"] != name):
            continue
        pid = int(m["pid"])
        if pid <= 0 or pid_alive(pid):
            continue
        p, final = Path(e.path), directory / m["name"]
        if m["kind"] == "old" and not (final.exists() or final.is_symlink()):
            os.replace(p, final)
            fsync_dir(directory)
            log.warning("%s: restored from %s (a swap was interrupted)", final, p.name)
        else:
            remove_own(p)
            log.info("%s: removed a stale temporary of process %d", p, pid)
        done.append(p)
    return done


def swap_in(new, final) -> None:
    """Install the finished file or directory ``new`` as ``final`` (same file system).

    The previous ``final`` (if any) is renamed aside to ``.NAME.old-PID``, ``new`` is renamed in,
    the directories are fsynced, then the old one is removed. A process killed between the two
    renames leaves the old output under the aside name, which :func:`clean_stale_temporaries`
    renames back; at no moment is a half-written output under ``final``.
    """
    new, final = Path(new), Path(final)
    old = temp_path(final, "old")
    had = final.exists() or final.is_symlink()
    if had:
        os.replace(final, old)
    try:
        os.replace(new, final)
    except BaseException:
        if had:
            os.replace(old, final)
        raise
    fsync_dir(final.parent)
    if new.parent != final.parent:
        fsync_dir(new.parent)
    if had:
        remove_own(old)
