"""How long a full simulated H2 measurement takes: seconds per shot, extrapolated to 81 x 81.

Times, in this process (scene loaded once, transforms updated in place):

* ``SimCamera`` shots on the configured rig (``configs/sim-rig.yaml``: camera 512 x 384,
  the ``sim`` defaults): render + sensor + DNG write, for (view, light) pairs of H2
  taken spread over the sampling; renderers ``mitsuba`` and ``planar``;
* ground truth (:class:`btfrig.sim.groundtruth.GroundTruthRenderer`) at the normtexture
  resolution (default 256 x 256), per shot.

Usage: ``python benchmarks/sim_speed.py [--shots 24] [--resolution 256] [--gt-spp 16]``
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from btfrig.sampling import get_sampling
from btfrig.config import load_config
from btfrig.sim.camera import SimCamera
from btfrig.sim.cli import _StillRig, shot_geometry
from btfrig.sim.groundtruth import GroundTruthRenderer

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "sim-rig.yaml"))
    ap.add_argument("--material", default="corduroy")
    ap.add_argument("--shots", type=int, default=24)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--gt-spp", type=int, default=16)
    ap.add_argument("--dask-views", type=int, default=4)
    ap.add_argument("--dask-lights", type=int, default=6)
    args = ap.parse_args(argv)

    cfg = load_config(args.config)
    cfg.data.setdefault("sim", {})["material"] = args.material
    h2 = get_sampling("h2")
    rng = np.random.default_rng(0)
    pairs = [(int(v), int(l)) for v, l in zip(rng.integers(0, len(h2), args.shots), rng.integers(0, len(h2), args.shots))]
    geoms = []
    for v, l in pairs:
        try:
            geoms.append((v, l, shot_geometry(cfg, h2.dirs[v], h2.dirs[l])))
        except Exception:  # an unreachable pair (joint limits): skip it
            continue
    n_total = len(h2) ** 2
    print(f"# {os.cpu_count()} CPUs, H2 ({len(h2)} x {len(h2)} = {n_total} shots), material {args.material}, "
          f"{len(geoms)} timed shots per row, sim section: {cfg.section('sim')['render']}")
    print(f"# load average before: {os.getloadavg()[0]:.1f} (the 2 cores are shared: wall times inflate with load;"
          f" 'cpu s' is this process's CPU time per shot, all threads)")
    print("# SimCamera shots: render + sensor + DNG write, one capture per shot (a run's brackets reuse the render)")
    print(f"{'what':<48}{'s/shot':>9}{'cpu s':>8}{'81x81 min':>11}")
    with tempfile.TemporaryDirectory() as tmp:
        for renderer, label, render_change in [("planar", "planar", {}), ("mitsuba", "mitsuba (defaults)", {}),
                                               ("mitsuba", "mitsuba, crop off", {"crop": False}),
                                               ("mitsuba", "mitsuba spectral 16 spp", {"spectral": True, "spp": 16})]:
            rig = _StillRig(geoms[0][2], "sample")
            saved = dict(cfg.section("sim")["render"])
            cfg.section("sim")["render"].update(render_change)
            cam = SimCamera(cfg, sim_rig=rig, renderer=renderer)
            cfg.section("sim")["render"].clear()
            cfg.section("sim")["render"].update(saved)
            cam.capture(0.01, 1.0, Path(tmp) / "warm.dng").wait(600)  # scene load + JIT outside
            # Pass 1 meets each shot's film window for the first time in this process (Dr.Jit
            # traces and loads, or compiles, its kernels); pass 2 is the steady state of a run,
            # which revisits a few dozen windows thousands of times.
            for rep in (1, 2):
                t0, c0 = time.perf_counter(), time.process_time()
                for i, (_, _, g) in enumerate(geoms):
                    rig._g = g
                    cam.capture(0.01, 1.0, Path(tmp) / f"{rep}_{i:06d}.dng").wait(600)
                dt = (time.perf_counter() - t0) / len(geoms)
                dc = (time.process_time() - c0) / len(geoms)
                name = f"{label} shot, pass {rep}"
                print(f"{name:<48}{dt:>9.3f}{dc:>8.3f}{dt * n_total / 60:>11.1f}")
    r = GroundTruthRenderer(args.material, resolution=args.resolution, spp=args.gt_spp)
    r.render(h2.dirs[0], h2.dirs[1])
    t0, c0 = time.perf_counter(), time.process_time()
    for v, l, _ in geoms:
        r.render(h2.dirs[v], h2.dirs[l])
    dt = (time.perf_counter() - t0) / len(geoms)
    dc = (time.process_time() - c0) / len(geoms)
    name = f"ground truth {args.resolution}^2, {args.gt_spp} spp, depth 4"
    print(f"{name:<48}{dt:>9.3f}{dc:>8.3f}{dt * n_total / 60:>11.1f}")
    # In-process (llvm already threads over every core) vs a Dask local cluster, one view slot per task.
    from btfrig.sim.groundtruth import groundtruth

    views, lights = h2.dirs[: args.dask_views], h2.dirs[: args.dask_lights]
    for workers in (0, 2):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            groundtruth(args.material, views, lights, args.resolution, dest=Path(tmp) / "gt.zarr",
                        spp=args.gt_spp, workers=workers)
            dt = (time.perf_counter() - t0) / (len(views) * len(lights))
        name = f"groundtruth() {len(views)}x{len(lights)}, workers={workers} (incl. start)"
        print(f"{name:<48}{dt:>9.3f}{'':>8}{dt * n_total / 60:>11.1f}")
    print(f"# load average after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
