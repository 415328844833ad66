"""Cost of the capture-time pose check per frame (decode, markers, pose), on sim-rig frames.

Measures ``btfrig measure`` on configs/sim-rig.yaml's default camera (512 x 384) with the planar
stand-in renderer and a 4-direction sampling (no chessboard shots), once with
``acquisition.pose_check.enabled: false`` and once with the check on every lit frame, and times
:func:`btfrig.postprocess.posecheck.check_pose` on each lit frame of the run (median and max of
``--repeat`` calls, so imports and first-call costs are excluded).

Usage: ``python benchmarks/posecheck_cost.py [--width 512] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
FOUR = "theta_deg,phi_deg\n0,0\n30,0\n45,200\n60,90\n"


def _config(tmp: Path, width: int, enabled: bool) -> Path:
    d = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    if width != d["camera"]["width"]:
        s, h = width / d["camera"]["width"], width * 3 // 4
        i = d["camera"]["intrinsics"]
        d["camera"].update(width=width, height=h)
        d["camera"]["intrinsics"] = {"fx": i["fx"] * s, "fy": i["fy"] * s, "cx": (width - 1) / 2, "cy": (h - 1) / 2}
    d["sim"] = {"renderer": "planar", "time_scale": 1e7, "seed": 0}
    (tmp / "four.csv").write_text(FOUR)
    d["acquisition"] = {"sampling": str(tmp / "four.csv"), "calibration": {"geocal_poses": 0},
                        "exposure": {"policy": "fixed", "exposure_s": 0.01}, "pose_check": {"enabled": enabled}}
    p = tmp / f"cfg-{enabled}.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    from btfrig.postprocess.calibrate import camera_from_config
    from btfrig.postprocess.posecheck import check_pose
    from btfrig.runformat import read_journal, read_run

    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        walls = {}
        for enabled in (False, True):
            out = tmp / f"run-{enabled}"
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "btfrig.cli", "measure", str(_config(tmp, a.width, enabled)),
                            "--out", str(out), "--quiet"], check=True, cwd=ROOT)
            walls[enabled] = time.perf_counter() - t0
        run = read_run(tmp / "run-True")
        checks = read_journal(tmp / "run-True")[-1]["pose_checks"]
        cam = camera_from_config(run.config_data)
        times, cpu, errs = [], [], []
        lit = [r for r in run.shots() if r.get("lamp") and r.get("view_dir") is not None]
        for r in lit:
            best, cpu_best = [], []
            for _ in range(a.repeat):
                t, c = time.perf_counter(), time.process_time()
                res = check_pose(r["path"], cam, r["view_dir"])
                best.append(time.perf_counter() - t)
                cpu_best.append(time.process_time() - c)
            times.append(np.median(best))
            cpu.append(np.median(cpu_best))
            if res.error_deg is not None:
                errs.append(res.error_deg)
    times, cpu = np.array(times) * 1e3, np.array(cpu) * 1e3
    print(f"camera {a.width} px wide, {len(lit)} lit frames: check_pose median {np.median(times):.1f} ms wall "
          f"({np.median(cpu):.1f} ms CPU), max {times.max():.1f} ms wall per frame")
    print(f"verdicts in the run: {checks}; max error on correctly posed frames {max(errs):.2f} deg")
    print(f"measure wall time: check off {walls[False]:.1f} s, on {walls[True]:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
