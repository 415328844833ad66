"""What every ``btfrig`` command shares: --version, -v/-q anywhere, --json, plain help, a closed pipe."""

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from btfrig.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
FAST = ROOT / "configs" / "sim-rig-fast.yaml"


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return parser, sub.choices


def test_version(capsys):
    from btfrig import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"btfrig {__version__}"


@pytest.mark.parametrize("argv, level", [(["-v", "measure"], logging.INFO), (["measure", "-v"], logging.INFO),
                                         (["measure", "-vv"], logging.DEBUG), (["measure", "-q"], logging.ERROR),
                                         (["-q", "measure"], logging.ERROR), (["measure"], logging.WARNING)])
def test_verbosity_before_or_after_the_subcommand(monkeypatch, argv, level):
    seen = {}
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.update(kw))
    monkeypatch.setattr("btfrig.acquisition.cli.measure", lambda *a, **kw: seen.update(progress=kw["progress"]))
    assert main(argv + [str(FAST), "--out", "x", "--dry-run"]) == 0
    assert seen["level"] == level and seen["progress"] == (level != logging.ERROR)


def test_plain_text_strips_restructuredtext():
    from btfrig.cli import plain_text

    assert plain_text("``btfrig check CONFIG``: see :func:`btfrig.open` and :class:`~btfrig.rig.grbl.GrblAxis`, "
                      "**not** :mod:`x <btfrig.x>`") == "btfrig check CONFIG: see btfrig.open and GrblAxis, not x"


def test_no_help_text_shows_markup():
    parser, subs = _subcommands()
    assert {"check", "measure", "postprocess", "inspect", "demo"} <= set(subs)
    for name, text in [("btfrig", parser.format_help())] + [(n, p.format_help()) for n, p in subs.items()]:
        assert "``" not in text and ":func:`" not in text and ":class:`" not in text, name
        assert "-v, --verbose" in text and "-q, --quiet" in text, name


def test_check_json(tmp_path, capsys):
    from test_rig_cli import write_config

    assert main(["check", str(write_config(tmp_path)), "--time-scale", "100", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["errors"] == [] and {r["device"] for r in out["devices"]} == {"rail", "yaw", "tilt", "roll", "lamp"}
    rail = next(r for r in out["devices"] if r["device"] == "rail")
    assert rail["limits"]["units"] == "deg" and rail["error"] is None


def _three(tmp_path):
    csv = tmp_path / "three.csv"
    csv.write_text("theta_deg,phi_deg\n0,0\n40,0\n40,180\n")
    return str(csv)


def test_measure_dry_run_json(tmp_path, capsys):
    assert main(["measure", str(FAST), "--out", str(tmp_path / "r"), "--sampling", _three(tmp_path), "--dry-run",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["directions"] == 3 and out["shots"]["sample"] == 9 and out["total_shots"] > 9
    assert out["predicted_s"]["scheduled_s"] >= out["predicted_s"]["lower_bound_s"] > 0
    assert not (tmp_path / "r").exists()
    assert main(["measure", str(FAST), "--out", str(tmp_path / "r"), "--json"]) == 1
    assert "--json needs --dry-run" in capsys.readouterr().err and not (tmp_path / "r").exists()
    assert main(["measure", str(FAST), "--sampling", _three(tmp_path), "--dry-run"]) == 0  # no --out needed
    assert "shots: sample 9" in capsys.readouterr().out
    assert main(["measure", str(FAST)]) == 1
    assert "--out RUN is required" in capsys.readouterr().err


def test_shipped_config_by_name_from_another_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["measure", "sim-rig-fast.yaml", "--out", "r", "--sampling", _three(tmp_path), "--dry-run",
                 "--json"]) == 0
    assert Path(json.loads(capsys.readouterr().out)["config"]) == FAST  # the shipped file
    (tmp_path / "sim-rig-fast.yaml").write_text("rig: [not, a, mapping]\n")  # the user's own file wins
    assert main(["measure", "sim-rig-fast.yaml", "--out", "r", "--dry-run"]) == 1
    assert capsys.readouterr().err.startswith("btfrig measure: error: sim-rig-fast.yaml: ")


def test_postprocess_json(tmp_path, capsys):
    from btfrig.frames import dir_from_angles
    from btfrig.testing.synthrun import make_synthetic_run
    from pp_helpers import SMALL_CAM

    dirs = np.array([dir_from_angles(0, 0), dir_from_angles(np.deg2rad(45), 0.3)])
    run = tmp_path / "run"
    make_synthetic_run(run, cam=SMALL_CAM, view_dirs=dirs, light_dirs=dirs, brackets=(1.0,), seed=3)
    assert main(["postprocess", str(run), "--resolution", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["counts"]["ok"] == 4 and Path(out["summary"]).is_file() and Path(out["stack"]).is_dir()


def test_closed_pipe_exits_quietly(tmp_path):
    """``btfrig inspect F | head -1``: no traceback, exit 141 (the reader went away)."""
    from btfrig.stackformat import create_stack, finalize_stack
    from compress_helpers import small_btf

    x, d = small_btf(8, 6)
    st = create_stack(tmp_path / "st.zarr", nominal_view_dir=d, nominal_light_dir=d, resolution=x.shape[2],
                      pixels_per_mm=4.0, provenance={})
    st.group["normtex"][...] = x
    st.group["valid"][...] = True
    st.group["shot_ok"][...] = True
    finalize_stack(st)
    f = tmp_path / "s.btfz"
    assert main(["compress", str(tmp_path / "st.zarr"), "--components", "2", "-o", str(f)]) == 0
    # argparse itself ignores a failed write of help or version (exit 0); a command's output gives 141
    for args, rc in ((["inspect", str(f)], 141), (["inspect", "--help"], 0), (["--version"], 0)):
        read_end, write_end = os.pipe()
        os.close(read_end)  # the reader is gone before the first line: every write fails with EPIPE
        try:
            p = subprocess.run([sys.executable, "-m", "btfrig.cli", *args], stdout=write_end, stderr=subprocess.PIPE,
                               env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path, timeout=120)
        finally:
            os.close(write_end)
        err = p.stderr.decode()
        assert p.returncode == rc and "Traceback" not in err and "BrokenPipe" not in err, (args, err)
