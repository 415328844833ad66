"""Error against ground truth by light and view elevation up to 85 deg, per exposure strategy (issue 12).

What it measures
----------------
Each strategy is one complete simulated measurement with the project's own commands on the Mitsuba rig
(``configs/sim-rig.yaml``: the 512 x 384 camera), the same seeds everywhere,

    btfrig measure CFG --out RUN --sampling CSV        # CFG: acquisition.exposure.strategy = STRATEGY
    btfrig postprocess RUN --resolution R              # the config's true camera imposed (as sim_noise_floor.py)

scored against the simulator's ground truth of the same sampling

    btfrig groundtruth MATERIAL --sampling CSV --resolution R --spp N -o GT.zarr

over the texels valid in both, slots whose recorded directions are within ``--dir-tol-deg`` of the nominal
ones (the plan moves a light off a view that coincides with it) and ok in the run. The sampling is one
direction per ring at 0/30/60/75/85 deg (views x lights: 25 pairs). Per strategy it prints

* rig time: the simulated clock at the last frame's trigger plus one transfer (moves, exposures, transfers,
  test shots), and the frame count;
* per light elevation and per view elevation: the relative RMS error (RMS of measured - truth over the mean
  truth), the fraction of valid texels that are negative (the issue's "22 % negative"), the RMS of
  (measured - truth) / sigma with sigma the stack's ``noise`` array (1: the estimate is right; above 1: errors
  other than sensor noise, registration and the white reference's among them), and shots ok / planned.

Run (about 15 CPU-minutes at nice 19 on the 2-core workplace, mostly Mitsuba)::

    PYTHONPATH=. .venv/bin/python benchmarks/exposure_elevation.py [--resolution 64] [--gt-spp 64] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from sim_noise_floor import _btfrig, run_child, true_camera_json  # noqa: E402 - the benchmark's own helpers

ELEVATIONS = (0.0, 30.0, 60.0, 75.0, 85.0)
AZIMUTHS = (0.0, 0.0, 180.0, 90.0, 270.0)  # spread the rings' single directions around the sample
STRATEGIES = ("global", "per-configuration")


def write_sampling(path: Path) -> Path:
    path.write_text("theta_deg,phi_deg\n" + "".join(f"{t:g},{p:g}\n" for t, p in zip(ELEVATIONS, AZIMUTHS)))
    return path


def derive(dest: Path, *, strategy: str, resolution: int, snr: float) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    data.setdefault("acquisition", {}).setdefault("exposure", {}).update(strategy=strategy, target_snr=snr)
    data.setdefault("postprocess", {})["resolution"] = int(resolution)
    dest.write_text(yaml.safe_dump(data, sort_keys=False))
    return dest


def rig_time(run: Path) -> tuple[float, int]:
    """(simulated seconds from the first record to the last frame's trigger + one transfer, frames)."""
    recs = [json.loads(x) for x in (run / "journal.jsonl").read_text().splitlines() if x.strip()]
    shots = [r for r in recs if r["type"] == "shot"]
    cfg = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    transfer = float(cfg["camera"]["transfer_time_s"])
    return max(r["sim_time_s"] + r["exposure_s"] for r in shots) + transfer, len(shots)


def _measured(run: Path) -> bool:
    try:
        recs = [json.loads(x) for x in (run / "journal.jsonl").read_text().splitlines() if x.strip()]
    except (OSError, ValueError):
        return False
    return any(r["type"] == "stop" and r.get("exit_status") == "success" for r in recs)


def _theta(d) -> float:
    d = np.asarray(d, float)
    return float(np.degrees(np.arccos(np.clip(d[2] / np.linalg.norm(d), -1, 1))))


def _angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def score(stack_path: Path, gt_path: Path, *, dir_tol_deg: float) -> dict:
    """Per (view ring, light ring): sums for the relative error, negatives, z and shot counts."""
    from btfrig.stackformat import open_stack

    st, gt = open_stack(stack_path), open_stack(gt_path)
    ok = st.shot_ok_mask()
    nv, nl = st.nominal_view_dir, st.nominal_light_dir
    out = []
    for v in range(len(nv)):
        tex, val = st.view_slot(v), st.valid_slot(v)
        sig = np.asarray(st.noise[v], np.float32) if st.has_noise else None
        gtx, gtv = gt.view_slot(v), gt.valid_slot(v)
        for li in range(len(nl)):
            tv, tl = _theta(nv[v]), _theta(nl[li])
            usable = _angle(st.view_dir[v, li], nv[v]) <= dir_tol_deg and \
                _angle(st.light_dir[v, li], nl[li]) <= dir_tol_deg and _angle(nv[v], nl[li]) > 1.0
            e = {"view": tv, "light": tl, "planned": usable, "ok": bool(ok[v, li]) and usable}
            if e["ok"]:
                m = val[li] & gtv[li]
                x, y = tex[li][m].astype(np.float64), gtx[li][m].astype(np.float64)
                e.update(n=x.size, se=float(np.sum((x - y) ** 2)), truth=float(np.sum(y)), neg=int(np.sum(x < 0)))
                if sig is not None:
                    s = sig[li][m].astype(np.float64)
                    good = s > 0
                    e.update(zz=float(np.sum(((x - y)[good] / s[good]) ** 2)), nz=int(good.sum()))
            out.append(e)
    return {"slots": out}


def by(slots, key) -> dict:
    rows = {}
    for th in ELEVATIONS:
        sel = [e for e in slots if abs(e[key] - th) < 2.0 and e["planned"]]
        got = [e for e in sel if e["ok"]]
        n = sum(e["n"] for e in got)
        if not got or n == 0:
            rows[th] = {"shots": f"0/{len(sel)}"}
            continue
        mean_truth = sum(e["truth"] for e in got) / n
        nz = sum(e.get("nz", 0) for e in got)
        rows[th] = {"rel_rmse": (sum(e["se"] for e in got) / n) ** 0.5 / max(mean_truth, 1e-12),
                    "neg": sum(e["neg"] for e in got) / n,
                    "z": (sum(e.get("zz", 0.0) for e in got) / nz) ** 0.5 if nz else float("nan"),
                    "shots": f"{len(got)}/{len(sel)}"}
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--gt-spp", type=int, default=64)
    ap.add_argument("--snr", type=float, default=20.0)
    ap.add_argument("--material", default="corduroy")
    ap.add_argument("--dir-tol-deg", type=float, default=2.0)
    ap.add_argument("--keep", default=None, help="work directory to keep (and reuse: runs are skipped when present)")
    args = ap.parse_args(argv)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="exposure_elevation_"))
    work.mkdir(parents=True, exist_ok=True)
    sampling = write_sampling(work / "rings.csv")
    t0 = time.perf_counter()
    gt = work / "gt.zarr"
    if not gt.exists():
        w, c = run_child(_btfrig("groundtruth", args.material, "--sampling", sampling, "--resolution", args.resolution,
                                 "--spp", args.gt_spp, "--overwrite", "-o", gt), work / "gt.log")
        print(f"ground truth {args.material}, {args.gt_spp} spp, {args.resolution}^2: {c:.0f} CPU-s", flush=True)
    results, refused = {}, {}
    for strategy in STRATEGIES:
        run = work / f"run_{strategy}"
        cfg = derive(work / f"{strategy}.yaml", strategy=strategy, resolution=args.resolution, snr=args.snr)
        if not (run / "normtextures_true.zarr").exists():
            if not _measured(run):
                if run.exists():
                    import shutil

                    shutil.rmtree(run)
                mw, mc = run_child(_btfrig("measure", cfg, "--out", run, "--sampling", sampling, "--quiet"),
                                   work / f"measure_{strategy}.log")
                print(f"{strategy}: measure {mc:.0f} CPU-s", flush=True)
            out = run / "truecam"
            true_camera_json(cfg, out / "camera_calibration.json")
            try:
                pw, pc = run_child(_btfrig("postprocess", run, "--resolution", args.resolution, "--out",
                                           out / "normtextures.zarr"), work / f"postprocess_{strategy}.log")
            except SystemExit:  # a refused stack (a whole view slot flagged) is a result too: say so, go on
                last = (work / f"postprocess_{strategy}.log").read_text().strip().splitlines()[-1]
                refused[strategy] = last.split("error: ", 1)[-1]
                print(f"{strategy}: postprocess refused the stack: {refused[strategy]}", flush=True)
                continue
            (run / "normtextures_true.zarr").symlink_to(out / "normtextures.zarr")
            print(f"{strategy}: postprocess {pc:.0f} CPU-s", flush=True)
        rt, frames = rig_time(run)
        results[strategy] = {"rig_s": rt, "frames": frames,
                             **score(run / "normtextures_true.zarr", gt, dir_tol_deg=args.dir_tol_deg)}
    print(f"\nmaterial {args.material}, camera 512 x 384 (configs/sim-rig.yaml), views x lights at "
          f"{'/'.join(f'{t:g}' for t in ELEVATIONS)} deg (one direction each), normtextures {args.resolution}^2, "
          f"GT {args.gt_spp} spp, SNR target {args.snr:g}; wall {time.perf_counter() - t0:.0f} s")
    print(f"{'strategy':20s} {'frames':>7s} {'rig s':>8s}")
    for s, r in results.items():
        print(f"{s:20s} {r['frames']:7d} {r['rig_s']:8.1f}")
    for strategy, why in refused.items():
        print(f"{strategy:20s} not scored: {why}")
    for key, label in (("light", "light"), ("view", "view")):
        print(f"\nby {label} elevation: relative RMS error / negative texels % / z RMS (error over the noise "
              f"estimate) / shots ok of usable")
        print(f"{label + ' deg':>10s}" + "".join(f"{s:>40s}" for s in results))
        tabs = {s: by(r["slots"], key) for s, r in results.items()}
        for th in ELEVATIONS:
            cells = []
            for s in results:
                c = tabs[s][th]
                cells.append(f"{'-':>8s} {'-':>7s} {'-':>6s} {c['shots']:>6s}" if "rel_rmse" not in c else
                             f"{c['rel_rmse']:8.4f} {100 * c['neg']:6.2f}% {c['z']:6.2f} {c['shots']:>6s}")
            print(f"{th:10g}" + "".join(f"{x:>40s}" for x in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
