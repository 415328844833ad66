"""Helpers for the acquisition tests (not a test module): tiny simulated-rig configs and runs.

The configs derive from ``configs/sim-rig.yaml`` with the cheap ``planar`` stand-in renderer,
a tiny camera, a fast time scale and positioning errors that do not depend on the order of
moves (a fixed per-axis offset only), so that a run is reproducible shot by shot.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import yaml

from btfrig.runformat import read_run

ROOT = Path(__file__).resolve().parents[1]
FIVE_DIRECTIONS = "theta_deg,phi_deg\n0,0\n30,0\n30,120\n60,240\n45,60\n"


def tiny_config(tmp_path, *, width=64, height=48, time_scale=1000.0, faults=None, acquisition=None,
                name="tiny.yaml", realistic_error=False) -> Path:
    """Write a tiny simulated-rig config under ``tmp_path`` and return its path (``realistic_error``:
    the simulator's default positioning error, else only a small encoder offset)."""
    d = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    s = width / 512
    d["camera"].update(width=width, height=height)
    d["camera"]["intrinsics"] = {"fx": 1666.7 * s, "fy": 1666.7 * s, "cx": (width - 1) / 2, "cy": (height - 1) / 2}
    d["sim"] = {"renderer": "planar", "time_scale": time_scale, "faults": faults or [],
                "positioning_error": {"settle_deg": 0.0, "error_deg": 0.0, "offset_deg": 0.05, "noise_deg": 0.0}}
    if realistic_error:
        del d["sim"]["positioning_error"]  # btfrig.sim.rig.DEFAULT_POSITIONING_ERROR
    d["acquisition"] = {"calibration": {"geocal_poses": 10}, **(acquisition or {})}
    path = Path(tmp_path) / name
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def five_csv(tmp_path) -> Path:
    p = Path(tmp_path) / "five.csv"
    p.write_text(FIVE_DIRECTIONS)
    return p


def btfrig_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "btfrig.cli", *map(str, args)]


def run_btfrig(*args, timeout=120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    return subprocess.run(btfrig_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def checksums(run_dir) -> dict:
    """(shot, bracket_index) -> sha256 of every verified frame."""
    return {(r["shot"], r["bracket_index"]): r["sha256"] for r in read_run(run_dir).shots()}
