"""Direction interpolation measured against held-out directions (woven synthetic material).

Every 9th H2 direction is held out of both the view and the light sampling; the other 72
are encoded (per-view PCA, all components: pure interpolation error, and c = 16). For
held-out view and/or light directions the interpolated textures are compared with the
rendered truth: RMSE and PSNR (data range = 99.9th percentile of the encoded stack), and
the time of ``BTF.eval`` per million queries.

    .venv/bin/python benchmarks/compress_interp.py [--res 32]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from btfrig.compress.codecs import encode
from btfrig.compress.evaluate import BTF, INTERPOLATIONS
from btfrig.compress.metrics import data_range, psnr, rmse
from btfrig.testing.woven import WovenMaterial, h2_directions


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=32)
    args = ap.parse_args(argv)
    d = h2_directions()
    held = np.arange(81) % 9 == 4
    dk, dh = d[~held], d[held]
    mat = WovenMaterial(resolution=args.res)
    x = np.stack([mat.render_view(v, dk) for v in dk])
    rng_val = data_range(x)
    cases = {"held-out light": [(v, l) for v in dk[::8] for l in dh],
             "held-out view": [(v, l) for v in dh for l in dk[::8]],
             "both held out": [(v, l) for v in dh for l in dh]}
    truth = {}
    for name, pairs in cases.items():
        truth[name] = np.stack([mat.render_view(v, l[None])[0] for v, l in pairs])
    print("| encoding | case | interp | RMSE | PSNR dB |\n|---|---|---|---|---|")
    for label, comps in (("pvpca all", None), ("pvpca c=16", 16)):
        btf = BTF(encode(x, method="pvpca", view_dir=dk, light_dir=dk, components=comps, dtype="float32"))
        for name, pairs in cases.items():
            for interp in INTERPOLATIONS:
                rec = np.stack([btf.texture(v, l, interp=interp) for v, l in pairs])
                print(f"| {label} | {name} | {interp} | {rmse(rec, truth[name]):.4f} | "
                      f"{psnr(rec, truth[name], data_range=rng_val):.2f} |")
    r = np.random.default_rng(0)
    n = 200_000
    uv, vd, ld = r.uniform(0, 1, (n, 2)), d[r.integers(0, 81, n)], d[r.integers(0, 81, n)]
    print("\n| interp | eval seconds per million queries (pvpca c=16) |\n|---|---|")
    for interp in INTERPOLATIONS:
        t0 = time.perf_counter()
        btf.eval(uv, vd, ld, interp=interp)
        print(f"| {interp} | {(time.perf_counter() - t0) * 1e6 / n:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
