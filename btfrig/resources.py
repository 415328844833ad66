"""The data files that ship with btfrig: rig configs, sample materials, sampling schemes.

They live in the repository's top-level ``configs/`` directory, which the wheel installs as
the package ``btfrig._configs`` (``pyproject.toml`` maps one onto the other), so an installed
btfrig reads them with :mod:`importlib.resources`. Run from a source checkout (the package on
``PYTHONPATH``, or an editable install), the checkout's own ``configs/`` is used, so an edit
there takes effect at once.

A shipped file is named by its path below ``configs/``, with or without that prefix::

    shipped_path("sim-rig.yaml")            # the simulated rig
    shipped_path("configs/sim-rig.yaml")    # the same file
    shipped_path("materials/woven.yaml")

:func:`resolve` is what the commands use: a path that exists (the user's own file) always
wins; otherwise a shipped file of that name; otherwise the path unchanged, so that the
caller's "not found" error names what the user typed.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path, PurePosixPath

__all__ = ["data_dir", "shipped_path", "resolve", "shipped_names"]

_PACKAGE = "btfrig._configs"
_PREFIX = "configs"


def data_dir() -> Path:
    """The directory holding the shipped configs (``materials/``, ``sampling/`` below it).

    Returns
    -------
    pathlib.Path
        The checkout's ``configs/`` when btfrig runs from a source tree, else the installed
        package data of ``btfrig._configs``.
    """
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / _PREFIX / "__init__.py").is_file():
        return checkout / _PREFIX
    root = importlib.resources.files(_PACKAGE)
    if not isinstance(root, Path):  # e.g. a zip import: not a layout btfrig is installed in
        raise RuntimeError(f"{_PACKAGE}: package data is not on the file system ({root!r})")
    return root


def _relative(name) -> PurePosixPath | None:
    """``name`` as a path below ``configs/``, or None when it cannot name a shipped file."""
    p = PurePosixPath(str(name).replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or not p.parts:
        return None
    if p.parts[0] == _PREFIX:
        p = PurePosixPath(*p.parts[1:])
    return p if p.parts else None


def shipped_path(name) -> Path | None:
    """Path of the shipped file ``name`` (e.g. ``sim-rig.yaml``, ``materials/woven.yaml``).

    Returns
    -------
    pathlib.Path or None
        None when btfrig ships no such file.
    """
    rel = _relative(name)
    if rel is None:
        return None
    p = data_dir().joinpath(*rel.parts)
    return p if p.is_file() else None


def resolve(path) -> Path:
    """The file a command should read for ``path``: the user's own, else a shipped one.

    Parameters
    ----------
    path : str or os.PathLike
        What the user typed: a path, or the name of a shipped file.

    Returns
    -------
    pathlib.Path
        ``path`` itself when it exists or names no shipped file; else the shipped file.
    """
    p = Path(path)
    if p.exists():
        return p
    return shipped_path(path) or p


def shipped_names(subdir: str = "", pattern: str = "*.yaml") -> list[str]:
    """Names (relative to ``configs/``) of the shipped files in ``subdir`` matching ``pattern``."""
    base = data_dir() / subdir if subdir else data_dir()
    return sorted(str(PurePosixPath(subdir, q.name)) if subdir else q.name
                  for q in base.glob(pattern) if q.is_file())
