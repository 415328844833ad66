"""CPU seconds per sample shot of a measured run, postprocessed as the stream does it.

    python benchmarks/run_shot_cost.py RUN [--shots 60] [--seed 0] [--profile 25]

Prepares the run's calibration once (``btfrig.pipeline.shotwork.get_processor("auto")``: the
run's own holder and pose prior), then postprocesses ``--shots`` sample shots drawn at random
(three more first, to warm up) and prints the process CPU seconds per shot and each stage's mean
wall time (``timing_s`` of the shot summaries). It runs as a stream worker does: one thread (OpenBLAS and
OpenCV limited to one, ``btfrig.pipeline.stream.SINGLE_THREAD_ENV``). ``--profile K`` adds the K
functions of the shot loop with the most own time (cProfile). The third full demo's run
(``/work/runs/full2/...``, 81x81 H2 at 256^2, 512x384 camera) gave the README's figures.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.update({"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})  # before numpy

import numpy as np  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--shots", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", type=int, default=0, metavar="K", help="print the K functions with most own time")
    args = ap.parse_args(argv)
    import cv2

    from btfrig.pipeline.stream import SINGLE_THREAD_ENV

    assert all(os.environ[k] == v for k, v in SINGLE_THREAD_ENV.items()), "keep the benchmark's env in step"
    cv2.setNumThreads(1)
    from btfrig.pipeline.shotwork import get_processor
    from btfrig.postprocess.calibrate import group_shots
    from btfrig.runformat import read_run

    sp = get_processor("auto")
    t = time.perf_counter()
    cal = sp.prepare(args.run)
    prep = time.perf_counter() - t
    shots = [s for s in group_shots(read_run(args.run, verify=False), "sample") if s.get("view_index") is not None]
    pick = [shots[i] for i in np.random.default_rng(args.seed).choice(len(shots), min(args.shots, len(shots)),
                                                                      replace=False)]
    for s in pick[:3]:
        sp.process_shot(args.run, s, cal)
    stages: dict = {}
    ok = 0
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    t = time.process_time()
    for s in pick:
        r = sp.process_shot(args.run, s, cal)
        ok += bool(r.ok)
        for k, v in r.info.get("timing_s", {}).items():
            stages[k] = stages.get(k, 0.0) + v / len(pick)
    cpu = (time.process_time() - t) / len(pick)
    if prof is not None:
        prof.disable()
    print(f"# {args.run}: calibration prepared in {prep:.1f} s wall; {len(pick)} sample shots ({ok} ok), seed {args.seed}")
    print(f"CPU-s per shot {cpu:.3f}")
    print("stage   " + "  ".join(f"{k:>9}" for k in stages))
    print("wall s  " + "  ".join(f"{v:9.4f}" for v in stages.values()))
    if prof is not None:
        import pstats

        print(f"# cProfile of the shot loop (its overhead inflates the times), top {args.profile} by own time:")
        pstats.Stats(prof).sort_stats("tottime").print_stats(args.profile)


if __name__ == "__main__":
    main()
