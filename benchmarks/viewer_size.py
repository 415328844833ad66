"""Size and build time of the ``btfrig view`` page: for BTF files given on the command line, and for
a synthetic full-size file (81 x 81 H2 directions, 256 x 256 texels, per-view PCA).

The page's size depends only on the shape (V, L, H, W) and the subsampling rule
(:func:`btfrig.pipeline.viewer.choose_stride`), not on the texture content or the codec's component
count, so the full-size file is built with 2 components per view (about 95 MB instead of a real
16-component file's 540 MB). The build time includes decoding every slot.

Usage: ``python benchmarks/viewer_size.py [FILE ...] [--no-full] [--max-mb 24]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def full_size_btf(path: Path, *, res: int = 256, components: int = 2) -> Path:
    from btfrig.compress.btffile import write_btf
    from btfrig.compress.pvpca import pack_slots
    from btfrig.testing.woven import h2_directions

    d = h2_directions()
    V = L = len(d)
    rng = np.random.default_rng(0)
    D = res * res * 3

    def slots():
        for _ in range(V):
            mean = rng.uniform(0.05, 0.5, D).astype(np.float32)
            comps = rng.normal(0, 0.01, (components, D)).astype(np.float32)
            yield mean, comps, rng.normal(0, 1, (L, components)).astype(np.float32)

    enc = pack_slots((V, L, res, res), slots(), components=components)
    enc.params.update(view_dir=d.tolist(), light_dir=d.tolist())
    return write_btf(path, enc)


def measure(path: Path, out: Path, max_mb: float) -> None:
    import btfrig
    from btfrig.pipeline.viewer import build_viewer, choose_stride

    btf = btfrig.open(path)
    t0 = time.perf_counter()
    build_viewer(path, out, max_bytes=int(max_mb * 1e6))
    dt = time.perf_counter() - t0
    s = choose_stride(btf.shape, int(max_mb * 1e6))
    V, L, H, W = btf.shape
    print(f"{path.name}: {V}x{L} slots, {H}x{W} texels -> stride {s} ({-(-H // s)}x{-(-W // s)} on the page); "
          f"file {path.stat().st_size / 1e6:.1f} MB, page {out.stat().st_size / 1e6:.2f} MB, built in {dt:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--no-full", action="store_true", help="skip the synthetic 81x81 256x256 file")
    ap.add_argument("--max-mb", type=float, default=24.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for f in args.files:
            measure(f, tmp / f"{f.stem}.html", args.max_mb)
        if not args.no_full:
            t0 = time.perf_counter()
            p = full_size_btf(tmp / "full81x81-256.btfz")
            print(f"(synthetic full-size file written in {time.perf_counter() - t0:.1f} s)")
            measure(p, tmp / "full.html", args.max_mb)


if __name__ == "__main__":
    main()
