"""Encode/decode speed on a full-size 81x81 stack (default 256x256 texels), with baselines.

1. Per-view PCA of all 81 view slots (Gram float64 + eigh + back-projection), and a plain
   full ``numpy.linalg.svd`` per slot at identical components (timed on ``--svd-slots``
   slots, same thread count) - the speed-up is per slot, same work.
2. Decode: ours (native file) vs btf-extractor on the exported UBO2014 DFMF file (run in its
   own venv, in a subprocess, timing only its decode loop) on the same images.

    .venv/bin/python benchmarks/compress_speed.py [--res 256] [--components 16]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from btfrig.compress.codecs import Source, blas_threads, decoder, encode
from btfrig.compress.pvpca import slot_pca, slot_pca_svd
from btfrig.compress.ubo2014 import read_ubo2014, write_ubo2014
from btfrig.testing.woven import WovenMaterial, h2_directions

BTFX_PY = Path(__file__).resolve().parents[1] / ".venv-btfx" / "bin" / "python"
_BTFX = r"""
import sys, time, numpy as np
from btf_extractor import Ubo2014
b = Ubo2014(sys.argv[1])
pairs = [(int(a), int(c)) for a, c in (p.split(",") for p in sys.argv[2].split(";"))]
b._angleindex_to_image_unsafe(0, 0)
t = time.perf_counter()
imgs = [b._angleindex_to_image_unsafe(l, v) for v, l in pairs]
print((time.perf_counter() - t) / len(pairs))
np.save(sys.argv[3], np.stack(imgs)[..., ::-1])
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--components", type=int, default=16)
    ap.add_argument("--svd-slots", type=int, default=4)
    ap.add_argument("--dfmf-res", type=int, default=128, help="texels of the DFMF decode comparison")
    args = ap.parse_args(argv)
    dirs = h2_directions()
    t0 = time.perf_counter()
    mat = WovenMaterial(resolution=args.res)
    x = np.stack([mat.render_view(v, dirs).astype(np.float16) for v in dirs])  # float16 in memory
    print(f"rendered 81x81 x {args.res}^2 woven stack (float16, {x.nbytes / 2**30:.2f} GiB) in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    src = Source(data=x, view_dir=dirs, light_dir=dirs)
    with blas_threads():
        t0, c0 = time.perf_counter(), time.process_time()
        enc = encode(src, method="pvpca", components=args.components)
        t_all, c_all = time.perf_counter() - t0, time.process_time() - c0
        slots = np.linspace(0, 80, args.svd_slots).astype(int)
        t_gram, t_svd, dev = 0.0, 0.0, 0.0
        for v in slots:
            X = src.view_slot(v).reshape(81, -1)
            t0 = time.perf_counter()
            m, C, W, _ = slot_pca(X, components=args.components)
            t_gram += time.perf_counter() - t0
            t0 = time.perf_counter()
            mr, Cr, Wr, _ = slot_pca_svd(X, components=args.components)
            t_svd += time.perf_counter() - t0
            dev = max(dev, float(np.abs((m + W @ C) - (mr + Wr @ Cr)).max()))
    n = len(slots)
    print("\n| step | seconds | note |\n|---|---|---|")
    import os  # noqa: PLC0415

    print(f"| pvpca encode, all 81 slots (c={args.components}, incl. float16 storage) | {t_all:.2f} | "
          f"{args.res}x{args.res}, wall clock, target < 30 s; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores |")
    print(f"| same, CPU time of this process | {c_all:.2f} | 1 BLAS thread: the wall time of an idle core |")
    print(f"| per slot: Gram+eigh (ours) | {t_gram / n:.3f} | mean of {n} slots |")
    print(f"| per slot: numpy.linalg.svd | {t_svd / n:.3f} | same slots, same components |")
    print(f"| speed-up | {t_svd / t_gram:.1f}x | target >= 25x; max reconstruction difference {dev:.2e} |")

    # decode: ours vs btf-extractor on the same DFMF file (a smaller stack: DFMF needs the full matrix)
    r = args.dfmf_res
    xs = x[:, :, ::args.res // r, ::args.res // r].astype(np.float32)
    with tempfile.TemporaryDirectory() as td, blas_threads():
        denc = encode(xs, method="dfmf", view_dir=dirs, light_dir=dirs, components=args.components)
        f = Path(td) / "d.btf"
        write_ubo2014(f, denc)
        dec = decoder(read_ubo2014(f)[0])
        rng = np.random.default_rng(0)
        pairs = [(int(v), int(l)) for v, l in zip(rng.integers(0, 81, 200), rng.integers(0, 81, 200))]
        dec.texture(0, 0)
        t0 = time.perf_counter()
        ours = np.stack([dec.texture(v, l) for v, l in pairs])
        t_ours = (time.perf_counter() - t0) / len(pairs)
        line = f"| our DFMF decode per {r}x{r} texture | {1e3 * t_ours:.2f} ms | numpy, 1 BLAS thread |"
        if BTFX_PY.exists():
            out = Path(td) / "x.npy"
            p = subprocess.run([str(BTFX_PY), "-c", _BTFX, str(f), ";".join(f"{v},{l}" for v, l in pairs), str(out)],
                               capture_output=True, text=True, timeout=300)
            if p.returncode == 0:
                t_x = float(p.stdout.strip().splitlines()[-1])
                diff = float(np.abs(np.load(out) - np.clip(ours / denc.params["rgb_scale"], 0, 1)).max())
                print(line)
                print(f"| btf-extractor decode per texture | {1e3 * t_x:.2f} ms | Cython prange; max diff {diff:.1e} |")
                print(f"| ours / btf-extractor time | {t_ours / t_x:.2f} | target <= 1 |")
            else:
                print(line + f"\n| btf-extractor | failed rc {p.returncode} | {p.stderr[-200:]!r} |")
        else:
            print(line + "\n| btf-extractor | not installed | .venv-btfx missing |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
