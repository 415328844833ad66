"""Accuracy of the ``btfrig`` BSDF against Mitsuba's ``diffuse``, and its energy balance (furnace).

Prints, for each interpolation scheme, the relative difference of the image means (per channel) of a Lambertian
BTF (albedo 0.6, 0.4, 0.2 on the 81 x 81 H2 directions, ``tests/render_helpers.py``) and ``diffuse`` of that
albedo on a sphere under a uniform sky (path tracer, independent seeds), the RMS pixel difference, and the
furnace: a white Lambertian BTF sphere in a sky of radiance 1, one bounce, mean / 1st / 99th percentile over the
sphere's pixels, with and without the horizon fade; then the noise of cosine and ABRDF direction sampling on a
glossy BTF (``glossy_btf``: a Phong lobe around the mirror direction). These are the numbers the tolerances of
``tests/test_mitsuba_render.py`` are set from.

Usage: ``python benchmarks/render_accuracy.py [--resolution 32] [--spp 64]`` (llvm_ad_rgb when it works here).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=32)
    ap.add_argument("--spp", type=int, default=64)
    a = ap.parse_args(argv)
    from render_helpers import lambert_btf
    from test_mitsuba_render import ALBEDO, _btf, _diffuse, _render

    from btfrig.mitsuba.variants import set_variant

    mi = set_variant()
    sky = {"type": "constant"}
    white_sky = {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}
    kw = {"shape": "sphere", "res": a.resolution, "spp": a.spp, "integrator": "path"}
    with tempfile.TemporaryDirectory() as tmp:
        lam, white = lambert_btf(Path(tmp) / "l.btfz", ALBEDO), lambert_btf(Path(tmp) / "w.btfz", (1, 1, 1))
        want = _render(mi, _diffuse(ALBEDO), emitter=sky, seed=2, **kw)
        mask = _render(mi, _diffuse((0, 0, 0)), emitter=white_sky, depth=2, **kw).mean(axis=2) < 0.5
        print(f"{mi.variant()}, sphere {a.resolution}x{a.resolution}, {a.spp} spp")
        print(f"{'interp':<12} {'mean rel diff vs diffuse (R, G, B)':>36} {'RMS px diff':>12}   "
              f"{'furnace mean / p1 / p99 (fade)':>32} {'(no fade)':>22}")
        for interp in ("nearest", "nearest4", "barycentric"):
            got = _render(mi, _btf(lam, interp=interp), emitter=sky, seed=1, **kw)
            rel = got.mean(axis=(0, 1)) / want.mean(axis=(0, 1)) - 1
            rms = float(np.sqrt(np.mean((got - want) ** 2)))
            f = [_render(mi, _btf(white, interp=interp, horizon_fade=fade), emitter=white_sky, depth=2, seed=3,
                         **kw).mean(axis=2)[mask] for fade in (True, False)]
            fs = ["{:.4f} / {:.3f} / {:.3f}".format(x.mean(), *np.percentile(x, [1, 99])) for x in f]
            print(f"{interp:<12} {'  '.join(f'{r:+.4f}' for r in rel):>36} {rms:>12.4f}   {fs[0]:>32} {fs[1]:>22}")
        # direction sampling on a glossy BTF (Phong lobe, exponent 40): mean and noise (RMS difference of two seeds)
        from render_helpers import glossy_btf

        glossy = glossy_btf(Path(tmp) / "g.btfz")
        print(f"\nglossy BTF, one bounce: {'sampling':<8} {'mean':>9} {'noise (RMS of 2 seeds)':>23}")
        for sampling in ("cosine", "abrdf"):
            im = [_render(mi, _btf(glossy, sampling=sampling), emitter=sky, depth=2, seed=sd, **kw) for sd in (1, 2)]
            print(f"{'':<23} {sampling:<8} {(im[0] + im[1]).mean() / 2:>9.4f} "
                  f"{np.sqrt(np.mean((im[0] - im[1]) ** 2)):>23.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
