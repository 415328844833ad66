"""Postprocessing speed: seconds per shot per stage on one core, and run throughput with Dask.

Table 1: one shot at the seed's raw size (3032 x 2008, 45 deg view), each stage timed
alone (median of ``--repeat``), single-threaded (OpenCV and BLAS limited to one thread).
Table 2: a small synthetic run postprocessed in-process and with a Dask LocalCluster of
``--workers`` processes; seconds per shot and the extrapolation to 81 x 81 = 6561 shots.

Usage: ``python benchmarks/postprocess_speed.py [--scale 1.0] [--out-resolution 1024]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import io  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from btfrig.frames import dir_from_angles  # noqa: E402
from btfrig.postprocess.camcal import CameraModel  # noqa: E402
from btfrig.postprocess.hdr import merge_exposures  # noqa: E402
from btfrig.postprocess.markers import detect_markers  # noqa: E402
from btfrig.postprocess.pipeline import postprocess_run  # noqa: E402
from btfrig.postprocess.raw import decode_raw  # noqa: E402
from btfrig.postprocess.registration import estimate_registration, rectify  # noqa: E402
from btfrig.testing.synthetic import SynthCamera, look_at_pose, render_cfa, write_dng  # noqa: E402
from btfrig.testing.synthrun import make_synthetic_run  # noqa: E402


def _t(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def stage_table(cam, res, repeat, tmp):
    import cv2

    cv2.setNumThreads(1)
    R, t = look_at_pose(dir_from_angles(np.deg2rad(45), 0.4), cam.distance)
    cfa = render_cfa(cam, R, t, target="sample", light_dir=[0, 0, 1], exposure=1.0, rng=np.random.default_rng(0))
    write_dng(tmp / "s.dng", cfa, black_level=cam.black_level, white_level=cam.white_level)
    camm = CameraModel(cam.K, np.zeros(5), (cam.width, cam.height))
    rows = []
    for m in ("bilinear", "linear", "ahd", "dcb"):
        s, fr = _t(lambda m=m: decode_raw(tmp / "s.dng", demosaic=m), repeat)
        rows.append((f"decode + demosaic ({m})", s))
    fr = decode_raw(tmp / "s.dng")
    s, (rad, valid) = _t(lambda: merge_exposures([fr.rgb], [0.01], saturated=[fr.saturated],
                                                 full_scale=fr.full_scale), repeat)
    rows.append(("HDR merge (1 exposure)", s))
    s2, _ = _t(lambda: merge_exposures([fr.rgb, fr.rgb], [0.01, 0.08], saturated=[fr.saturated] * 2,
                                       full_scale=fr.full_scale), repeat)
    rows.append(("HDR merge (2-exposure bracket)", s2))
    s, corners = _t(lambda: detect_markers(rad), repeat)
    rows.append((f"marker detection + edge refinement ({len(corners)} markers)", s))
    s, reg = _t(lambda: estimate_registration(corners, camera=camm), repeat)
    rows.append(("pose (solvePnP IPPE + LM)", s))
    for r in sorted({res, 256}):
        s, (tex, _) = _t(lambda r=r: rectify(rad, reg, resolution=r, invalid=~valid), repeat)
        rows.append((f"resample to {r}x{r} (anti-aliased)", s))
    E = np.ones((res, res, 3), np.float32)
    from btfrig.postprocess import spectra
    from btfrig.postprocess.colourcal import fit_colour_correction

    refl = spectra.chart_reflectances()
    cc = fit_colour_correction(spectra.camera_rgb(refl), spectra.reference_srgb(refl))
    tex, _ = rectify(rad, reg, resolution=res)
    s, _ = _t(lambda: cc.apply(tex / E), repeat)
    rows.append((f"white division + colour correction ({cc.method}, {res}x{res})", s))
    print(f"\n## Seconds per shot per stage, one core, raw {cam.width}x{cam.height}, output {res}x{res}")
    print(f"{'stage':<62} {'s':>7}")
    for name, s in rows:
        print(f"{name:<62} {s:>7.3f}")
    total = rows[0][1] + rows[4][1] + rows[6][1] + rows[7][1] + [r for r in rows if str(res) in r[0]][0][1] + rows[-1][1]
    print(f"{'total, default path (bilinear, 1 exposure)':<62} {total:>7.3f}")
    return total


def throughput(cam, res, workers, tmp, n_views=3, n_lights=2):
    vd = np.array([dir_from_angles(np.deg2rad(t), 0.4) for t in (0, 30, 60)[:n_views]])
    ld = np.array([dir_from_angles(np.deg2rad(t), 2.0 + k) for k, t in enumerate((0, 45, 30, 60, 15, 50)[:n_lights])])
    d = tmp / f"run_{cam.width}"
    make_synthetic_run(d, cam=cam, view_dirs=vd, light_dirs=ld, seed=2)
    n = len(vd) * len(ld)
    rows = []
    for w in (1, workers):
        t0 = time.perf_counter()
        s = postprocess_run(d, out=tmp / f"st_{w}.zarr", resolution=res, workers=w, progress_stream=io.StringIO())
        el = time.perf_counter() - t0
        per = (el - s["timing_s"]["calibration"] - s["timing_s"]["cluster_start"]) / n
        rows.append((w, el, s["timing_s"]["calibration"], s["timing_s"]["cluster_start"], per))
    print(f"\n## Throughput, raw {cam.width}x{cam.height}, output {res}x{res}, {n} sample shots "
          f"(+ {len(vd) + len(ld) - 1} white, 1 chart, 1 dark)")
    print(f"{'workers':>7} {'total s':>8} {'calib s':>8} {'cluster s':>9} {'s/shot':>7} {'81x81 run (min)':>16}")
    for w, el, cal, clu, per in rows:
        print(f"{w:>7} {el:>8.1f} {cal:>8.1f} {clu:>9.1f} {per:>7.3f} {per * 6561 / 60:>16.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out-resolution", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-throughput", action="store_true")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="pp_speed_"))
    try:
        stage_table(SynthCamera().scaled(args.scale), args.out_resolution, args.repeat, tmp)
        if not args.skip_throughput:
            # the simulator's default camera (512 x 384) and the seed's raw size, both at 256 x 256
            throughput(SynthCamera(width=512, height=384, f_px=1666.7), 256, args.workers, tmp, n_lights=6)
            throughput(SynthCamera().scaled(args.scale), 256, args.workers, tmp, n_views=2)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
