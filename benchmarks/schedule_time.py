"""Predicted duration of an 81 x 81 (H2) run on the reference rig: lexicographic order, the
scheduled order (nearest neighbour + 2-opt/Or-opt on the move-time metric), and a lower bound
(exposure + in-place downloads + the MST of the step costs), and the scheduled order with every
pose re-solved along it with ``previous`` (``btfrig.acquisition.plan.chain_poses``: branch
continuity, what ``prepare_plan`` keeps when it is shorter), with the camera download
overlapping the moves (``camera.transfer_time_s``) and without downloads (motion only).

Usage: .venv/bin/python benchmarks/schedule_time.py [CONFIG] [--sampling h2] [--passes N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from btfrig.acquisition.plan import chain_poses
from btfrig.sampling import get_sampling
from btfrig.acquisition.schedule import AxisModel, lexicographic_order, lower_bound, predict_time, schedule_order
from btfrig.config import load_config
from btfrig.rig.kinematics import RigModel, Unreachable


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/sim-rig.yaml")
    ap.add_argument("--sampling", default="h2")
    ap.add_argument("--passes", type=int, default=1, help="2-opt/Or-opt passes (acquisition.schedule.max_passes)")
    ap.add_argument("--exposure", type=float, default=0.01, help="exposure per frame, s")
    args = ap.parse_args()
    cfg = load_config(args.config)
    rig = RigModel.from_config(cfg)
    samp = get_sampling(args.sampling)
    t0 = time.perf_counter()
    shots = []
    for v, vd in enumerate(samp.dirs):
        for li, ld in enumerate(samp.dirs):
            try:
                shots.append({"view_index": v, "light_index": li, "positions": rig.solve(vd, ld).positions,
                              "role": "sample", "target": "sample", "lamp": True,
                              "requested_view_dir": list(vd), "requested_light_dir": list(ld)})
            except Unreachable:
                pass
    t_solve = time.perf_counter() - t0
    model = AxisModel.from_rig(rig)
    home = np.array([rig.home()[n] for n in model.names])
    p = model.positions_array(shots)
    transfer = cfg.section("camera")["transfer_time_s"]
    ex = (args.exposure,)
    print(f"{args.config}: {rig.topology.name} rig, axes {', '.join(model.names)}; sampling {samp.name}: "
          f"{len(shots)} reachable pairs of {len(samp.dirs) ** 2} (solved in {t_solve:.1f} s); "
          f"exposure {args.exposure:g} s")
    print(f"{'transfer_s':>10} | {'lexicographic':>15} | {'scheduled':>15} | {'lower bound':>15} | "
          f"{'sched/bound':>11} | {'lex/sched':>9} | {'schedule s':>10} | {'chained':>15} | {'chain/bound':>11}")
    for tr in (transfer, 0.0):
        lex = predict_time(model, p, lexicographic_order(shots), exposures_s=ex, transfer_s=tr, start=home)
        t1 = time.perf_counter()
        sch = schedule_order(model, p, transfer_s=tr, exposures_s=ex, budget_s=120.0, start=home,
                             max_passes=args.passes)
        t_sched = time.perf_counter() - t1
        lb = lower_bound(model, p, exposures_s=ex, transfer_s=tr)
        chained = chain_poses(rig, [shots[i] for i in sch.order], start=dict(zip(model.names, map(float, home))))
        ch = predict_time(model, model.positions_array(chained, start=home), np.arange(len(chained)),
                          exposures_s=ex, transfer_s=tr, start=home)
        print(f"{tr:10.2f} | {lex:9.0f} s {lex / 3600:4.2f}h | {sch.predicted_s:9.0f} s {sch.predicted_s / 3600:4.2f}h | "
              f"{lb:9.0f} s {lb / 3600:4.2f}h | {sch.predicted_s / lb:11.3f} | {lex / sch.predicted_s:9.2f} | "
              f"{t_sched:10.1f} | {ch:9.0f} s {ch / 3600:4.2f}h | {ch / lb:11.3f}")


if __name__ == "__main__":
    main()
