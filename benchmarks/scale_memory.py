"""Peak memory and seconds per slot of the full job at the seed's sizes, and their extrapolation to 81 x 81.

The seed measured 81 x 81 directions with a 6 MP camera (3032 x 2008) into 1024 x 1024
normtextures: an 81 x 81 stack at 1024^2 is 41 GB in float16, so no stage may hold it. This
script measures, each stage as its own child process (peak resident set size of that child and
its waited descendants from ``os.wait4``'s ``ru_maxrss``, wall and CPU seconds):

A. ``btfrig postprocess RUN --resolution 1024 --dtype float16`` of synthetic runs at 3032 x 2008
   (:func:`btfrig.testing.synthrun.make_synthetic_run`, H1 directions: ``--views`` picks view
   slots of H1 by index, 0 = the pole, 80 = one at 85 deg; ``--lights`` the first lights of
   H1). Postprocessing is per shot (each shot's chunks are written as it finishes), so its peak
   is the calibration plus one shot, whatever the number of shots.
B. ``btfrig compress STACK --method pvpca --components C`` of stacks of ``--pca-views`` view
   slots x 81 lights at 1024^2 float16 (smooth synthetic textures of rank > C, written through
   ``write_shot_chunks``): the peak against the number of view slots (the per-view PCA streams
   each slot into the file, :mod:`btfrig.compress.btfstream`, so it should not grow), fitted by a
   line and extrapolated to 81 slots.
C. The read side, on the largest file of B: ``btfrig.open`` (lazy: the large arrays memory-mapped,
   as for any file over ``LAZY_FILE_BYTES``) plus one ``texture`` and one ``eval`` of 16 texels, and
   the same with every array read (``lazy=False``), each its own child process.

The extrapolation to the full job (81 x 81) is printed as such: postprocess seconds per shot
x 6561, PCA seconds per view slot x 81, peak memory from the fit. Rendering 6 MP frames with the
stand-in renderer costs about a minute each on the loaded 2-core machine, so part A uses few
shots; ``--keep DIR --reuse`` keeps and reuses the runs and stacks; ``--stack-from DIR`` copies
slot 0 of a 1-slot stack another run kept there (``pca-1v-RES.zarr``; only read).

Usage::

    PYTHONPATH=. python benchmarks/scale_memory.py [--views 0] [--lights 2] [--pca-views 1,2,4]
        [--resolution 1024] [--components 16] [--keep DIR [--reuse]] [--stack-from DIR]
        [--skip-postprocess]

Writes ``benchmarks/out/scale_memory.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's btfrig

JSON_OUT = ROOT / "benchmarks" / "out" / "scale_memory.json"
FULL_VIEWS = FULL_LIGHTS = 81
GIB = 2.0 ** 30


def run_child(argv, log: Path) -> dict:
    """Run ``argv`` (output to ``log``); its wall s, CPU s and peak RSS (bytes) from ``os.wait4``."""
    t0 = time.monotonic()
    with open(log, "w") as f:
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        _, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, argv))} failed (exit {proc.returncode}); log: {log}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss_bytes": ru.ru_maxrss * 1024}


def _btfrig(*args) -> list[str]:
    return [sys.executable, "-m", "btfrig.cli", *map(str, args)]


def make_run(run: Path, *, views, lights: int) -> None:
    from btfrig.sampling import get_sampling
    from btfrig.testing.synthetic import SynthCamera
    from btfrig.testing.synthrun import make_synthetic_run

    h1 = get_sampling("h1").dirs
    make_synthetic_run(run, cam=SynthCamera(), view_dirs=h1[list(views)], light_dirs=h1[:lights], white="cross",
                       chart=True, supersample=1)


def postprocess_part(work: Path, args) -> dict:
    run = work / f"run-v{'-'.join(map(str, args.views))}-l{args.lights}"
    if not (args.reuse and (run / "journal.jsonl").exists()):
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.monotonic()
        make_run(run, views=args.views, lights=args.lights)
        print(f"synthetic run {run.name}: 3032x2008 frames rendered in {time.monotonic() - t0:.0f} s", flush=True)
    stack = work / f"pp-{run.name}.zarr"
    shutil.rmtree(stack, ignore_errors=True)
    r = run_child(_btfrig("postprocess", run, "--out", stack, "--resolution", args.resolution, "--dtype", "float16",
                          "--json"), work / f"pp-{run.name}.log")
    from btfrig.postprocess.pipeline import summary_path

    summary = json.loads(summary_path(stack).read_text()) if summary_path(stack).exists() else {}
    n = len(args.views) * args.lights
    r.update(shots=n, counts=summary.get("counts"), views=list(args.views), lights=args.lights)
    return r


def make_stack(path: Path, *, n_views: int, res: int, template: Path | None = None, seed: int = 0) -> None:
    """``n_views`` view slots x 81 lights of smooth textures (rank 24) at ``res``^2, float16.

    View slot 0 is written through ``write_shot_chunks`` (or its chunk files are copied from
    ``template``, a stack made by this function); the other slots are copies of slot 0's chunk
    files: the per-view PCA's memory and time do not depend on what the slot holds.
    """
    from btfrig.holder import DEFAULT_HOLDER
    from btfrig.sampling import get_sampling
    from btfrig.stackformat import create_stack, finalize_stack

    h1 = get_sampling("h1").dirs
    st = create_stack(path, nominal_view_dir=h1[:n_views], nominal_light_dir=h1, resolution=res, dtype="float16",
                      pixels_per_mm=res / (DEFAULT_HOLDER.opening_size * 1000))
    if template is not None:
        for arr in ("normtex", "valid"):
            shutil.copytree(template / arr / "c" / "0", path / arr / "c" / "0")
    else:
        rng = np.random.default_rng(seed)
        y, x = np.mgrid[0:res, 0:res].astype(np.float32) / res
        basis = np.stack([np.sin(2 * np.pi * (k % 5 + 1) * x + k) * np.cos(2 * np.pi * (k // 5 + 1) * y)
                          for k in range(24)]).reshape(24, -1)
        coeff = rng.normal(0, 0.05, (FULL_LIGHTS, 24, 3)).astype(np.float32)
        for l in range(FULL_LIGHTS):
            tex = 0.4 + (coeff[l].T @ basis).T.reshape(res, res, 3)
            st.write_shot_chunks(0, l, np.clip(tex, 0.0, None))
    for v in range(1, n_views):
        for arr in ("normtex", "valid"):
            shutil.copytree(path / arr / "c" / "0", path / arr / "c" / str(v))
    st.shot_ok[:] = True
    finalize_stack(st)


_READ_CHILD = """
import sys, time
import numpy as np
from btfrig.compress.btffile import open_btf, read_btf
from btfrig.compress.evaluate import BTF
path, lazy = sys.argv[1], sys.argv[2] == "lazy"
t0 = time.perf_counter()
if lazy:
    btf = open_btf(path)
else:
    enc, header = read_btf(path, lazy=False)
    btf = BTF(enc, meta=header, path=path)
t1 = time.perf_counter()
img = btf.texture([0, 0, 1], [0.3, 0.2, 0.93])
t2 = time.perf_counter()
rgb = btf.eval(np.random.default_rng(0).random((16, 2)), [0, 0, 1], [0.3, 0.2, 0.93])
t3 = time.perf_counter()
dec = getattr(btf._dec, "dec", btf._dec)  # under a FilledDecoder when slots are missing
print(f"{'memory-mapped' if getattr(dec, 'lazy', False) else 'in memory'}: "
      f"open {t1 - t0:.2f} s, texture {t2 - t1:.2f} s {img.shape}, eval 16 texels {t3 - t2:.3f} s")
"""


def read_part(work: Path, path: Path, n_views: int) -> list[dict]:
    rows = []
    for mode in ("lazy", "eager"):
        r = run_child([sys.executable, "-c", _READ_CHILD, str(path), mode], work / f"read-{mode}.log")
        r.update(mode=mode, view_slots=n_views, file_bytes=path.stat().st_size,
                 output=(work / f"read-{mode}.log").read_text().strip().splitlines()[-1])
        rows.append(r)
        print(f"read {mode} ({'memory-mapped' if mode == 'lazy' else 'every array read'}) of the {n_views}-slot "
              f"file ({r['file_bytes'] / 1e6:.0f} MB): open + 1 texture + eval of 16 texels: peak RSS "
              f"{r['peak_rss_bytes'] / GIB:.2f} GiB, {r['wall_s']:.1f} s wall; {r['output']}", flush=True)
    return rows


def pca_part(work: Path, args) -> list[dict]:
    from btfrig.stackformat import is_finished_stack

    rows = []
    template = None
    kept = Path(args.stack_from) / f"pca-1v-{args.resolution}.zarr" if args.stack_from else None
    if kept is not None and is_finished_stack(kept):
        template = kept  # only its slot-0 chunk files are read (copied)
    for nv in args.pca_views:
        stack = work / f"pca-{nv}v-{args.resolution}.zarr"
        if not (args.reuse and is_finished_stack(stack)):
            shutil.rmtree(stack, ignore_errors=True)
            t0 = time.monotonic()
            make_stack(stack, n_views=nv, res=args.resolution, template=template)
            print(f"stack {stack.name}: {nv} x 81 at {args.resolution}^2 written in {time.monotonic() - t0:.0f} s",
                  flush=True)
        template = stack
        out = work / f"pca-{nv}v.btfz"
        r = run_child(_btfrig("compress", stack, "--method", "pvpca", "--components", args.components, "-o", out),
                      work / f"pca-{nv}v.log")
        r.update(view_slots=nv, file_bytes=out.stat().st_size)
        if nv == max(args.pca_views) and not args.skip_read:
            args.read_rows = read_part(work, out, nv)
        out.unlink()
        rows.append(r)
        print(f"pvpca {nv} view slot(s): peak RSS {r['peak_rss_bytes'] / GIB:.2f} GiB, {r['wall_s']:.1f} s wall, "
              f"{r['cpu_s']:.1f} CPU-s, file {r['file_bytes'] / 1e6:.0f} MB", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", default="0", help="H1 view slots of the postprocess run (indices, comma-separated)")
    ap.add_argument("--lights", type=int, default=2, help="the first N lights of H1 in the postprocess run")
    ap.add_argument("--pca-views", default="1,2,4", help="view-slot counts of the PCA stacks")
    ap.add_argument("--stack-from", default=None,
                    help="copy slot 0 from DIR/pca-1v-RES.zarr (a kept stack; only read) instead of writing it")
    ap.add_argument("--skip-read", action="store_true", help="skip part C (open + one texture)")
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--components", type=int, default=16)
    ap.add_argument("--keep", default=None, help="keep the runs and stacks here")
    ap.add_argument("--reuse", action="store_true", help="with --keep: reuse what is there")
    ap.add_argument("--skip-postprocess", action="store_true")
    ap.add_argument("--json", default=str(JSON_OUT))
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="print the summary and extrapolation of the PCA rows of these JSON outputs (runs of "
                         "single --pca-views counts made in parallel) instead of measuring")
    args = ap.parse_args(argv)
    args.views = [int(v) for v in args.views.split(",")]
    args.pca_views = [int(v) for v in args.pca_views.split(",")]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="scale_memory-"))
    work.mkdir(parents=True, exist_ok=True)
    res: dict = {"resolution": args.resolution, "components": args.components, "load_before": os.getloadavg()}
    try:
        if not args.skip_postprocess and not args.merge:
            pp = postprocess_part(work, args)
            res["postprocess"] = pp
            per_shot = pp["wall_s"] / pp["shots"]
            print(f"postprocess {pp['shots']} shot(s) of 3032x2008 frames (H1 views {pp['views']}, "
                  f"{pp['lights']} light(s)) to {args.resolution}^2 float16: peak RSS "
                  f"{pp['peak_rss_bytes'] / GIB:.2f} GiB, {pp['wall_s']:.1f} s wall ({per_shot:.1f} s per shot, "
                  f"calibration included), {pp['cpu_s']:.1f} CPU-s; counts {pp['counts']}", flush=True)
        args.read_rows = []
        if args.merge:
            parts = [json.loads(Path(j).read_text()) for j in args.merge]
            rows = sorted((r for pt in parts for r in pt["pca"]), key=lambda r: r["view_slots"])
            for r in rows:
                print(f"pvpca {r['view_slots']} view slot(s): peak RSS {r['peak_rss_bytes'] / GIB:.2f} GiB, "
                      f"{r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} CPU-s, file {r['file_bytes'] / 1e6:.0f} MB "
                      "(from " + ", ".join(args.merge) + ")", flush=True)
            args.read_rows = [r for pt in parts for r in pt.get("read", [])]
            res["load_before"] = parts[0]["load_before"]
        else:
            rows = pca_part(work, args)
        res["pca"] = rows
        res["read"] = args.read_rows
        nv = np.array([r["view_slots"] for r in rows], float)
        peak = np.array([r["peak_rss_bytes"] for r in rows], float)
        wall = np.array([r["wall_s"] for r in rows], float)
        cpu = np.array([r["cpu_s"] for r in rows], float)
        print("pvpca CPU seconds per view slot: " + ", ".join(f"{int(n)}: {c / n:.1f}" for n, c in zip(nv, cpu)),
              flush=True)
        if len(rows) >= 2:
            slope, icpt = np.polyfit(nv, peak, 1)
            s_slope, _ = np.polyfit(nv, wall, 1)
        else:
            slope, icpt, s_slope = 0.0, peak[0], wall[0] / nv[0]
        full_peak = icpt + slope * FULL_VIEWS
        res["extrapolation"] = {"pca_peak_bytes_per_view_slot": slope, "pca_peak_intercept_bytes": icpt,
                                "pca_peak_81_bytes": full_peak, "pca_s_per_view_slot": s_slope,
                                "pca_81_s": s_slope * FULL_VIEWS}
        c_slope = (np.polyfit(nv, [r["cpu_s"] for r in rows], 1)[0] if len(rows) >= 2
                   else rows[0]["cpu_s"] / nv[0])
        res["extrapolation"]["pca_cpu_s_per_view_slot"] = c_slope
        print("pvpca peak RSS by view slots: " + ", ".join(f"{int(n)}: {b / GIB:.2f} GiB" for n, b in zip(nv, peak))
              + f" (spread {(peak.max() - peak.min()) / 2**20:.0f} MiB; fitted slope {slope / 2**20:.0f} MiB "
              "per view slot)", flush=True)
        print(f"extrapolated, not measured: pvpca of 81 view slots at {args.resolution}^2: peak RSS "
              f"{full_peak / GIB:.2f} GiB (line through the measured peaks: {slope / 2**20:.0f} MiB per view slot "
              f"over {icpt / GIB:.2f} GiB), {s_slope * FULL_VIEWS / 60:.0f} min wall at {s_slope:.1f} s per view "
              f"slot ({c_slope:.1f} CPU-s per view slot: {c_slope * FULL_VIEWS / 60:.0f} CPU-min), file "
              f"{rows[-1]['file_bytes'] / rows[-1]['view_slots'] * FULL_VIEWS / 1e9:.1f} GB", flush=True)
        if "postprocess" in res:
            pp = res["postprocess"]
            n_full = FULL_VIEWS * FULL_LIGHTS
            res["extrapolation"]["postprocess_6561_cpu_s"] = pp["cpu_s"] / pp["shots"] * n_full
            print(f"extrapolated, not measured: postprocess of 6561 shots at {pp['cpu_s'] / pp['shots']:.1f} CPU-s "
                  f"per shot (calibration included, an upper bound): "
                  f"{res['extrapolation']['postprocess_6561_cpu_s'] / 3600:.1f} CPU-h; peak RSS stays "
                  f"{pp['peak_rss_bytes'] / GIB:.2f} GiB per worker (one shot at a time)", flush=True)
        res["load_after"] = os.getloadavg()
        print(f"load average before {res['load_before'][0]:.1f}, after {res['load_after'][0]:.1f} (2 cores)")
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=1))
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
