"""Batch scaling on Dask: the same batch with 1 and 2 workers, and the full-matrix codec out of core.

Part 1 runs ``btfrig.pipeline.batch.run_batch`` on synthetic runs (tests/pipeline_synth.py:
real DNG frames, the named stand-in shot processor, per-view PCA split by view slot) with
1 worker and with 2 workers, from scratch each time, and prints wall time and speed-up.

Part 2 writes a synthetic stack larger than one worker's memory limit
(``btfrig.testing.woven``), runs the full-matrix PCA (``fullpca``, Dask
``svd_compressed`` out of core) on a 2-worker local cluster with that limit, and samples
each worker's RSS every 0.2 s to report its peak.

Usage: ``python benchmarks/batch_scaling.py [--runs 2] [--res 32] [--stack-res 96] [--limit 512MiB]``
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def part1(tmp: Path, *, n_runs: int, res: int, processor: str) -> None:
    from pipeline_synth import make_run, ring_dirs

    from btfrig.pipeline.batch import run_batch

    views = ring_dirs((0, 30, 60), (1, 6, 12))
    lights = ring_dirs((0, 30, 60), (1, 6, 12))
    (tmp / "src").mkdir()
    src = [make_run(tmp / "src" / f"run{i}", res=res, views=views, lights=lights)[0] for i in range(n_runs)]
    n_shots = n_runs * len(views) * len(lights)
    rows = []
    for workers in (1, 2):
        runs = []
        for r in src:
            dst = tmp / f"w{workers}" / r.name
            shutil.copytree(r, dst)
            runs.append(dst)
        t = time.perf_counter()
        out = run_batch(runs, processor=processor, processor_options={"resolution": res}, workers=workers,
                        memory_limit="1GiB", components=8, progress_stream=open("/dev/null", "w"))
        dt = time.perf_counter() - t
        assert all(o.status == "done" for o in out), [o.reason for o in out]
        rows.append((workers, dt))
    print(f"\nPart 1: {n_runs} runs x {len(views)}x{len(lights)} shots ({n_shots} shots, {res}x{res} DNG, "
          f"processor {processor}), postprocess + per-view PCA (c=8), local cluster incl. start-up")
    print(f"{'workers':>8} {'wall_s':>8} {'shots/s':>8} {'speed-up':>9}")
    for w, dt in rows:
        print(f"{w:>8} {dt:>8.1f} {n_shots / dt:>8.1f} {rows[0][1] / dt:>9.2f}")


def part2(tmp: Path, *, stack_res: int, limit: str) -> None:
    import numpy as np
    from dask.utils import format_bytes, parse_bytes

    from btfrig.compress.codecs import as_source, decoder, encode
    from btfrig.testing.woven import write_synthetic_stack
    from btfrig.pipeline.batch import make_client
    from btfrig.stackformat import open_stack

    path = tmp / "big.zarr"
    t = time.perf_counter()
    write_synthetic_stack(path, resolution=stack_res, sampling="h2", dtype="float32")
    t_write = time.perf_counter() - t
    st = open_stack(path)
    V, L, H, W, _ = st.shape
    nbytes = V * L * H * W * 3 * 4
    client = make_client(workers=2, memory_limit=limit)
    peaks: dict = {}
    stop = threading.Event()

    def rss():
        import psutil

        return psutil.Process().memory_info().rss

    def sample():
        while not stop.is_set():
            try:
                for w, m in client.run(rss).items():
                    peaks[w] = max(peaks.get(w, 0), m)
            except Exception:  # noqa: BLE001 - a worker restarting mid-sample
                pass
            time.sleep(0.2)

    base = client.run(rss)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t = time.perf_counter()
    enc = encode(st, method="fullpca", components=16, out_of_core=True)
    dt = time.perf_counter() - t
    stop.set()
    th.join()
    dec = decoder(enc)
    src = as_source(st)
    rng = np.random.default_rng(0)
    errs = [float(np.sqrt(np.mean((dec.texture(v, l) - src.view_slot(v)[l]) ** 2)))
            for v, l in zip(rng.integers(0, V, 8), rng.integers(0, L, 8))]
    cluster = client.cluster
    client.close()
    cluster.close()
    print(f"\nPart 2: full-matrix PCA (fullpca, c=16, dask svd_compressed) of a {V}x{L}x{H}x{W}x3 float32 stack "
          f"= {format_bytes(nbytes)} ({V * L} x {H * W * 3} matrix); 2 workers, memory limit {limit} each "
          f"({format_bytes(parse_bytes(limit))}); stack written in {t_write:.1f} s")
    print(f"{'worker':>28} {'rss_start':>10} {'rss_peak':>10} {'peak/limit':>10}")
    for w in sorted(peaks):
        print(f"{w:>28} {format_bytes(base.get(w, 0)):>10} {format_bytes(peaks[w]):>10} "
              f"{peaks[w] / parse_bytes(limit):>10.2f}")
    print(f"encode wall {dt:.1f} s; stack / limit = {nbytes / parse_bytes(limit):.2f}; "
          f"RMSE on 8 random shots {np.mean(errs):.4f} (reflectance)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--res", type=int, default=32, help="normtexture side of the batch runs")
    ap.add_argument("--processor", default="standin")
    ap.add_argument("--stack-res", type=int, default=96, help="texture side of the out-of-core stack")
    ap.add_argument("--limit", default="512MiB", help="per-worker memory limit for part 2")
    ap.add_argument("--skip", choices=("1", "2"), default=None)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="btfrig-batch-bench-") as d:
        if a.skip != "1":
            part1(Path(d), n_runs=a.runs, res=a.res, processor=a.processor)
        if a.skip != "2":
            part2(Path(d), stack_res=a.stack_res, limit=a.limit)
    return 0


if __name__ == "__main__":
    sys.exit(main())
