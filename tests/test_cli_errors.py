"""The command's error contract: a user's mistake is one line and exit 1; a bug keeps its traceback.

``btfrig.cli`` catches :class:`~btfrig.errors.BtfrigError` (and Ctrl-C) only. Every user-facing error
(a missing input, a bad argument or config value, a damaged file) must therefore be one; a plain
``ValueError`` from inside (a numpy shape mismatch) is a bug and must reach the traceback.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from btfrig import errors
from btfrig.cli import main

ROOT = Path(__file__).resolve().parents[1]
FAST = str(ROOT / "configs" / "sim-rig-fast.yaml")
MISSING = "/nonexistent-btfrig-input"


def _one_line(capsys, *needles) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


@pytest.mark.parametrize("argv", [
    ["inspect", f"{MISSING}.btfz"],
    ["inspect", f"{MISSING}.btf"],
    ["export", f"{MISSING}.btfz", "-o", "{tmp}/x.btf"],
    ["compress", MISSING, "-o", "{tmp}/x.btfz"],
    ["check", f"{MISSING}.yaml"],
    ["measure", f"{MISSING}.yaml", "--dry-run"],
    ["measure", FAST, "--dry-run", "--sampling", f"{MISSING}.csv"],
    ["resume", MISSING],
    ["status", MISSING],
    ["postprocess", MISSING],
    ["report", MISSING],
    ["sim-render", f"{MISSING}.yaml", "-o", "{tmp}/x.dng"],
    ["groundtruth", f"{MISSING}.yaml", "-o", "{tmp}/g.zarr"],
    ["demo", "--config", f"{MISSING}.yaml", "--out", "{tmp}/demo"],
])
def test_a_missing_input_is_one_line_naming_it(tmp_path, capsys, argv):
    assert main([a.format(tmp=tmp_path) for a in argv]) == 1
    _one_line(capsys, MISSING)


@pytest.mark.parametrize("argv, needle", [
    (["sim-render", FAST, "--view", "95,0", "-o", "{tmp}/x.dng"], "--view: theta 95.0 deg must be in [0, 90)"),
    (["sim-render", FAST, "--light", "abc", "-o", "{tmp}/x.dng"], "--light: expected THETA_DEG,PHI_DEG"),
    (["groundtruth", "no-such-material", "-o", "{tmp}/g.zarr"], "known materials"),
    (["batch", "--codec", "pvpac", "{tmp}"], "unknown compression method 'pvpac'"),
    (["measure", FAST, "--dry-run", "--sampling", "h9"], "unknown sampling 'h9'"),
])
def test_a_bad_argument_is_one_line(tmp_path, capsys, argv, needle):
    assert main([a.format(tmp=tmp_path) for a in argv]) == 1
    _one_line(capsys, needle)


def test_the_installed_command_reports_a_missing_file_in_one_line():
    res = subprocess.run([sys.executable, "-m", "btfrig.cli", "inspect", "/nonexistent.btfz"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr == "btfrig inspect: error: /nonexistent.btfz: no such BTF file\n"


def _boom(*_a, **_kw):
    raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")


def test_a_planted_internal_value_error_is_not_swallowed(monkeypatch, tmp_path):
    monkeypatch.setattr("btfrig.compress.cli.inspect_summary", _boom)
    with pytest.raises(ValueError, match="could not be broadcast"):
        main(["inspect", str(tmp_path / "any.btfz")])


def test_a_planted_internal_value_error_shows_its_traceback(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        import btfrig.compress.cli as c
        from btfrig.cli import main

        def boom(*a, **kw):
            raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

        c.inspect_summary = boom
        sys.exit(main(["inspect", {str(tmp_path / "any.btfz")!r}]))
    """)
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1
    assert "Traceback (most recent call last)" in res.stderr and "in boom" in res.stderr, res.stderr
    assert res.stderr.rstrip().endswith("ValueError: operands could not be broadcast together with shapes (3,) (4,)")


def test_interrupt_is_one_line_and_exit_130(monkeypatch, capsys, tmp_path):
    def interrupted(*_a, **_kw):
        raise KeyboardInterrupt

    monkeypatch.setattr("btfrig.compress.cli.inspect_summary", interrupted)
    assert main(["inspect", str(tmp_path / "any.btfz")]) == 130
    assert capsys.readouterr().err == "btfrig inspect: interrupted\n"


def test_every_user_error_class_is_a_btfrig_error():
    from btfrig.acquisition.cli import AcqError
    from btfrig.compress.btffile import BTFFileError, MissingFileError
    from btfrig.compress.evaluate import QueryError
    from btfrig.rig.device import DeviceError, LimitError
    from btfrig.runformat import RunFormatError
    from btfrig.sampling import SamplingError

    classes = [getattr(errors, n) for n in errors.__all__] + [AcqError, BTFFileError, MissingFileError, QueryError,
                                                              DeviceError, LimitError, RunFormatError, SamplingError]
    assert all(issubclass(c, errors.BtfrigError) for c in classes), [c for c in classes
                                                                     if not issubclass(c, errors.BtfrigError)]
    # callers that catch the builtin kinds keep working
    assert issubclass(errors.MissingInputError, FileNotFoundError) and issubclass(MissingFileError, FileNotFoundError)
    assert issubclass(errors.ConfigError, ValueError) and issubclass(errors.FileFormatError, ValueError)
