"""What the per-texel noise estimate costs the region path: one shot with and without it, same run.

A 45 deg sample shot (:func:`btfrig.testing.synthetic.render_cfa`, ``--scale`` times the seed's 3032 x 2008
raw size) as a 2-exposure bracket with its darks, registered once (the true pose is not used: the markers
are detected as in a run), then :func:`btfrig.postprocess.shots.measure_shot` on the region path timed
without (``noise=None``, what postprocessing did before) and with the sensor model
(:mod:`btfrig.postprocess.noise`), alternating, median of ``--repeat``, single-threaded. The ratio is the
figure to quote (the machine is shared); the ``noise`` stage's own seconds are printed too.

    PYTHONPATH=. .venv/bin/python benchmarks/noise_cost.py [--scale 0.5] [--resolution 256] [--repeat 5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    import cv2

    from btfrig.frames import dir_from_angles
    from btfrig.postprocess.noise import SensorNoise
    from btfrig.postprocess.raw import read_cfa
    from btfrig.postprocess.shots import DEFAULT_SETTINGS, measure_shot
    from btfrig.testing.synthetic import SynthCamera, look_at_pose, render_cfa, write_dng

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cam = SynthCamera().scaled(args.scale)
    tmp = Path(tempfile.mkdtemp(prefix="noise_cost_"))
    vd = dir_from_angles(np.deg2rad(45), 0.4)
    R, t = look_at_pose(vd, cam.distance)
    frames, darks = [], {}
    for b, e in enumerate((1.0, 4.0)):
        cfa = render_cfa(cam, R, t, target="sample", light_dir=[0, 0, 1], exposure=e, rng=np.random.default_rng(b),
                         supersample=1)
        write_dng(tmp / f"b{b}.dng", cfa, black_level=cam.black_level, white_level=cam.white_level, exposure_s=0.01 * e)
        dark = render_cfa(cam, R, t, target="sample", light_dir=[0, 0, 1], exposure=e, lamp_on=False,
                          rng=np.random.default_rng(10 + b), supersample=1)
        write_dng(tmp / f"d{b}.dng", dark, black_level=cam.black_level, white_level=cam.white_level)
        darks[0.01 * e] = read_cfa(tmp / f"d{b}.dng")
        frames.append({"path": str(tmp / f"b{b}.dng"), "exposure_s": 0.01 * e, "gain": 1.0, "bracket_index": b,
                       "view_dir": vd.tolist(), "light_dir": [0.0, 0.0, 1.0]})
    settings = {**DEFAULT_SETTINGS, "resolution": args.resolution}
    noise = SensorNoise((cam.white_level - cam.black_level) / cam.full_well_e,
                        cam.read_noise_dn * cam.full_well_e / (cam.white_level - cam.black_level))
    times = {"without": [], "with": []}
    stage = []
    measure_shot(frames, resolution=args.resolution, settings=settings, darks=darks)  # warm caches
    for _ in range(args.repeat):
        for key, n in (("without", None), ("with", noise)):
            t0 = time.perf_counter()
            m = measure_shot(frames, resolution=args.resolution, settings=settings, darks=darks, noise=n)
            times[key].append(time.perf_counter() - t0)
            if n is not None:
                stage.append(m.info["timing_s"]["noise"])
    a, b = float(np.median(times["without"])), float(np.median(times["with"]))
    print(f"raw {cam.width} x {cam.height}, 2-exposure bracket with darks, normtexture {args.resolution}^2, "
          f"region path, one thread, median of {args.repeat}")
    print(f"measure_shot without the noise estimate {a:.3f} s, with it {b:.3f} s: ratio {b / a:.2f} "
          f"(noise stage {float(np.median(stage)):.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
