"""The type-check rule, executable: mypy finds no error in the parts listed in pyproject.toml.

``[tool.mypy] files`` names what is checked (at least ``btfrig/compress``, the run format and the stack
format); adding a part is one line there. The planted test shows the check is not vacuous: the same
command with one file holding a type error fails and names it.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REQUIRED = {"btfrig/acquisition", "btfrig/compress", "btfrig/rig", "btfrig/runformat.py", "btfrig/stackformat.py"}


def _mypy(*extra: str) -> subprocess.CompletedProcess:
    """``python -m mypy`` in the repository root with its pyproject config (plus ``extra`` files)."""
    return subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                           "--no-error-summary", *extra], cwd=ROOT, capture_output=True, text=True, timeout=600)


def _configured_files() -> list[str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]["files"]


def test_the_checked_parts_include_compress_and_the_formats():
    files = _configured_files()
    assert REQUIRED <= set(files), files
    assert all((ROOT / f).exists() for f in files), files


def test_mypy_finds_no_error():
    res = _mypy()
    assert res.returncode == 0, res.stdout + res.stderr


def test_a_planted_type_error_fails_the_check(tmp_path):
    bad = tmp_path / "planted.py"
    bad.write_text("from btfrig.compress.codecs import encode\n\n"
                   "def f() -> int:\n    return encode\n")  # a function is not an int
    res = _mypy(*_configured_files(), str(bad))
    assert res.returncode == 1, res.stdout + res.stderr
    assert "planted.py:4: error: Incompatible return value type" in res.stdout, res.stdout
    assert "btfrig/" not in res.stdout, res.stdout  # the configured parts stay clean; only the plant fails
