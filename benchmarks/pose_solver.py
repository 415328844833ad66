"""Pose solver over whole samplings, for every shipped rig topology.

For each (config, sampling): how many pairs solve, how many need the minimum-separation
adjustment, how many are unreachable, the worst forward-kinematics round-trip error (rad;
against the requested or documented-adjusted directions), solver time per pair, and the
predicted motion time of the view-major order (sum of ``move_time`` between consecutive
poses, axes concurrent, settle included; camera transfer not counted).

Usage: ``.venv/bin/python benchmarks/pose_solver.py [--samplings h1,h2,dome151]``
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from btfrig.acquisition.poses import solve_all
from btfrig.sampling import get_sampling
from btfrig.config import Config, load_config
from btfrig.frames import angle_between
from btfrig.rig.kinematics import RigModel, separate
from btfrig.rig.motion import move_time


def rig_for(path: str, sampling: str) -> RigModel:
    data = copy.deepcopy(load_config(path).data)
    if data["rig"]["topology"] == "dome":  # the dome's cameras sit at the sampling's directions
        n = len(get_sampling(sampling))
        data["rig"]["dome"]["sampling"] = sampling
        data["rig"]["axes"]["camera"]["count"] = data["rig"]["axes"]["lamp"]["count"] = n
    return RigModel.from_config(Config.from_dict(data, path))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samplings", default="h1,h2,dome151")
    args = ap.parse_args(argv)
    configs = ["configs/sim-rig.yaml", "configs/koudelka-rig.yaml", "configs/dome-rig.yaml"]
    print(f"{'config':<26} {'sampling':<8} {'pairs':>6} {'solved':>6} {'adjusted':>8} {'unreach':>7} "
          f"{'max err (rad)':>13} {'ms/pair':>7} {'motion (h)':>10}")
    for path in configs:
        for name in args.samplings.split(","):
            rig = rig_for(path, name)
            s = get_sampling(name)
            t0 = time.perf_counter()
            poses, unreachable = solve_all(rig, s.dirs, s.dirs)
            dt = time.perf_counter() - t0
            err, adjusted = 0.0, 0
            for (i, j), p in poses.items():
                want, note = separate(s.dirs[i], s.dirs[j], min_separation=rig.min_separation,
                                      max_theta=rig.max_theta, acceptable=lambda x: rig._direction_ok(x, "light"))
                adjusted += note is not None
                err = max(err, float(angle_between(p.achieved_view_dir, s.dirs[i])),
                          float(angle_between(p.achieved_light_dir, want)))
            seq = list(poses.values())
            motion = sum(move_time(rig, a, b) for a, b in zip([rig.home()] + seq[:-1], seq))
            print(f"{path:<26} {name:<8} {len(s) ** 2:>6} {len(poses):>6} {adjusted:>8} {len(unreachable):>7} "
                  f"{err:>13.2e} {1e3 * dt / len(s) ** 2:>7.3f} {motion / 3600:>10.2f}")


if __name__ == "__main__":
    main()
