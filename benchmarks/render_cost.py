"""Cost of rendering a measured material: seconds per megapixel-sample, ``btfrig`` BSDF vs Mitsuba's own.

Renders the same preview scene (``btfrig.mitsuba.scenes``: sphere on a floor under the lamp, path
tracer) with the material replaced by the ``btfrig`` plugin (a BTF file), Mitsuba's ``diffuse`` and
``roughconductor``, and prints seconds per million pixel samples (render time / (width * height *
spp) * 1e6; the scene load is excluded, each material is rendered once to warm up caches, kernels
and the slot cache, then timed ``--repeat`` times, best kept) and the ratio to ``diffuse``.

The Python plugin needs Dr.Jit's evaluated (wavefront) mode in llvm; Mitsuba's native BSDFs run
in both modes, so they are timed in both: ``diffuse (wavefront)`` isolates what the mode costs,
the rest is the plugin's own evaluation.

Usage: ``python benchmarks/render_cost.py [BTF] [--scene sphere] [--resolution 128] [--spp 8]``
(no BTF: a synthetic woven 32x32 BTF on the 81 x 81 H2 directions is made in a temporary directory).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _woven(path: Path) -> Path:
    from btfrig.compress.btffile import write_btf
    from btfrig.compress.codecs import encode
    from btfrig.testing.woven import sampling_directions
    from btfrig.testing.woven import WovenMaterial

    d = sampling_directions("h2")
    x = WovenMaterial(resolution=32, periods=2, steps=24).render(d, d)
    write_btf(path, encode(x, method="pvpca", view_dir=d, light_dir=d, components=8), meta={"material": "woven"})
    return path


def _time(mi, desc, repeat: int) -> float:
    scene = mi.load_dict(desc)
    np.array(mi.render(scene, seed=0))  # warm-up: kernels, decoded slots
    best = float("inf")
    for k in range(repeat):
        t0 = time.perf_counter()
        np.array(mi.render(scene, seed=k + 1))
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("btf", nargs="?", default=None, help="BTF file (.btfz or .btf); default: synthetic woven")
    ap.add_argument("--scene", default="sphere", choices=("plane", "sphere", "cloth"))
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--backend", default=None, choices=("llvm", "scalar"))
    a = ap.parse_args(argv)

    import drjit as dr

    from btfrig.mitsuba.scenes import material_dict, scene_dict
    from btfrig.mitsuba.variants import set_variant

    with tempfile.TemporaryDirectory() as tmp:
        btf = Path(a.btf) if a.btf else _woven(Path(tmp) / "woven.btfz")
        mi = set_variant(a.backend)
        llvm = mi.variant().startswith("llvm")
        msamples = a.resolution ** 2 * a.spp / 1e6

        def desc(kind):
            bsdf = material_dict(kind, filename=btf.resolve()) if kind == "btfrig" else material_dict(kind)
            return scene_dict(mi, bsdf, scene=a.scene, resolution=a.resolution, spp=a.spp)

        rows = []
        if llvm:  # Mitsuba's default (symbolic) mode first, then the mode the plugin needs
            dr.set_flag(dr.JitFlag.SymbolicLoops, True)
            dr.set_flag(dr.JitFlag.SymbolicCalls, True)
            for kind in ("diffuse", "roughconductor"):
                rows.append((f"{kind} (symbolic)", _time(mi, desc(kind), a.repeat)))
            set_variant(a.backend)  # wavefront mode again
        for kind in ("diffuse", "roughconductor", "btfrig"):
            label = f"{kind} (wavefront)" if llvm else kind
            rows.append((label if kind != "btfrig" else f"btfrig: {btf.name}", _time(mi, desc(kind), a.repeat)))

    times = dict(rows)
    bases = [("vs diffuse", times["diffuse (wavefront)" if llvm else "diffuse"])]
    if llvm:
        bases = [("vs diffuse (wavefront)", bases[0][1]), ("vs diffuse (symbolic)", times["diffuse (symbolic)"])]
    print(f"render cost, {mi.variant()}, scene {a.scene}, {a.resolution}x{a.resolution} at {a.spp} spp "
          f"({msamples:.3f} M samples), best of {a.repeat}")
    print(f"{'material':<28} {'render s':>9} {'s / Msample':>12}" + "".join(f" {n:>23}" for n, _ in bases))
    for label, s in rows:
        print(f"{label:<28} {s:>9.3f} {s / msamples:>12.2f}" + "".join(f" {s / b:>22.1f}x" for _, b in bases))
    return 0


if __name__ == "__main__":
    sys.exit(main())
