"""Rate-distortion of every codec on the hard woven synthetic material (and ground-truth stacks if given).

For each codec and setting: file size, compression ratio (vs the uncompressed stack at
float16, the seed's same-precision convention), encode time, decode time per texture
and per million texel queries, RMSE and PSNR in linear reflectance with the data range
= the stack's 99.9th percentile, and mean SSIM on tone-mapped textures. Prints a table,
writes ``compress_tradeoff.json`` and a PSNR-vs-ratio plot ``compress_tradeoff.png``.

    .venv/bin/python benchmarks/compress_tradeoff.py [--res 64] [--out DIR] [--stack GT.zarr ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from btfrig.compress.btffile import open_btf, write_btf
from btfrig.compress.codecs import blas_threads, encode, raw_nbytes
from btfrig.compress.metrics import data_range, psnr, rmse, ssim
from btfrig.testing.woven import WovenMaterial, h2_directions

SETTINGS = [
    ("pvpca", {"components": 4}), ("pvpca", {"components": 8}), ("pvpca", {"components": 16}),
    ("pvpca", {"components": 32}), ("pvpca", {"components": 32, "error_target": 0.019}),
    ("fullpca", {"components": 16}), ("fullpca", {"components": 32}), ("fullpca", {"components": 64}),
    ("clusterpca", {"clusters": 8, "components": 4}), ("clusterpca", {"clusters": 16, "components": 8}),
    ("dfmf", {"components": 16}), ("dfmf", {"components": 64}),
    ("pvcluster", {"clusters": 16, "components": 3}), ("pvcluster", {"clusters": 32, "components": 4}),
]


def evaluate(name, x, dirs, method, opts, *, truth=None, tmp: Path):
    V, L, H, W, _ = x.shape
    rng_val = data_range(x)
    t0 = time.perf_counter()
    enc = encode(x, method=method, view_dir=dirs, light_dir=dirs, **opts)
    t_enc = time.perf_counter() - t0
    f = tmp / f"{method}.btfz"
    write_btf(f, enc)
    size = f.stat().st_size
    btf = open_btf(f)
    t0 = time.perf_counter()
    rec = np.stack([np.stack([btf.slot_texture(v, l) for l in range(L)]) for v in range(V)])
    t_tex = (time.perf_counter() - t0) / (V * L)
    r = np.random.default_rng(0)
    n = 200_000
    uv = r.uniform(0, 1, (n, 2))
    vd, ld = dirs[r.integers(0, V, n)], dirs[r.integers(0, L, n)]
    t0 = time.perf_counter()
    btf.eval(uv, vd, ld, interp="nearest")
    t_q = (time.perf_counter() - t0) * 1e6 / n
    pick = r.choice(V * L, 24, replace=False)
    row = {"material": name, "method": method, **{k: v for k, v in opts.items()}, "bytes": size,
           "ratio": raw_nbytes(enc.shape) / size, "encode_s": t_enc, "decode_ms_per_texture": 1e3 * t_tex,
           "decode_s_per_Mquery_nearest": t_q, "rmse": rmse(rec, x), "psnr_db": psnr(rec, x, data_range=rng_val),
           "ssim": float(np.mean([ssim(rec.reshape(-1, H, W, 3)[i], x.reshape(-1, H, W, 3)[i], white=rng_val)
                                  for i in pick]))}
    if truth is not None:
        row["psnr_vs_truth_db"] = psnr(rec, truth, data_range=data_range(truth))
    return row


def fmt_table(rows):
    cols = ["material", "method", "components", "clusters", "error_target", "bytes", "ratio", "encode_s", "decode_ms_per_texture",
            "decode_s_per_Mquery_nearest", "rmse", "psnr_db", "ssim"]
    if any("psnr_vs_truth_db" in r for r in rows):
        cols.append("psnr_vs_truth_db")
    out = [" | ".join(cols), " | ".join("---" for _ in cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        out.append(" | ".join(cells))
    return "\n".join(out)


def plot(rows, path):
    """One panel per material, one colour per codec: PSNR vs compression ratio."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    mats = list(dict.fromkeys(r["material"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    colours = dict(zip(methods, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    fig, axes = plt.subplots(1, len(mats), figsize=(5.2 * len(mats), 4.2), squeeze=False)
    for ax, mat in zip(axes[0], mats):
        for m in methods:
            rr = sorted((r for r in rows if r["method"] == m and r["material"] == mat), key=lambda r: r["ratio"])
            if rr:
                ax.plot([r["ratio"] for r in rr], [min(r["psnr_db"], 50) for r in rr], "o-", color=colours[m],
                        label=m)
        ax.set_xscale("log")
        ax.set_title(mat, fontsize=9)
        ax.set_xlabel("compression ratio (vs float16 stack)")
        ax.set_ylabel("PSNR [dB] (range: 99.9th pct; clipped at 50)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--out", default="benchmarks/out")
    ap.add_argument("--stack", nargs="*", default=[], help="ground-truth normtexture stacks to include")
    ap.add_argument("--quick", action="store_true", help="pvpca c=16 and pvcluster only")
    ap.add_argument("--skip-woven", action="store_true", help="only the --stack materials")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="also run each --stack with Gaussian noise (sigma = NOISE x data range) as input, "
                         "scored against the clean stack as ground truth")
    ap.add_argument("--replot", default=None, help="only redraw the plot from a compress_tradeoff.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        rows = json.loads(Path(args.replot).read_text())
        plot(rows, out / "compress_tradeoff.png")
        print(fmt_table(rows))
        return 0
    dirs = h2_directions()
    materials = []
    if not args.skip_woven:
        t0 = time.perf_counter()
        x = WovenMaterial(resolution=args.res).render(dirs, dirs)
        print(f"woven {args.res}x{args.res}, 81x81: rendered in {time.perf_counter() - t0:.1f} s, "
              f"data range (99.9th pct) {data_range(x):.4f}", flush=True)
        materials.append(("woven", x, dirs, None))
    for sp in args.stack:
        from btfrig.stackformat import open_stack  # noqa: PLC0415

        st = open_stack(sp)
        xs = np.stack([st.view_slot(v) for v in range(st.shape[0])])
        if not np.allclose(st.nominal_view_dir, st.nominal_light_dir):
            raise SystemExit(f"{sp}: the benchmark expects the same view and light sampling")
        name = f"{Path(sp).stem} ({xs.shape[0]}x{xs.shape[1]} dirs, {xs.shape[2]}^2)"
        materials.append((name, xs, np.asarray(st.nominal_view_dir), None))
        if args.noise > 0:
            rs = np.random.default_rng(0)
            noisy = (xs + rs.normal(0, args.noise * data_range(xs), xs.shape)).astype(np.float32)
            materials.append((name + f" +noise {args.noise:g}", noisy, np.asarray(st.nominal_view_dir), xs))
    settings = SETTINGS if not args.quick else [s for s in SETTINGS if s[0] in ("pvcluster",)
                                                 or s == ("pvpca", {"components": 16})]
    rows = []
    with tempfile.TemporaryDirectory() as td, blas_threads():
        for name, xm, dm, truth in materials:
            for method, opts in settings:
                if method == "clusterpca" and xm.shape[2] * xm.shape[3] > 64 * 64:
                    continue
                row = evaluate(name, xm, dm, method, opts, truth=truth, tmp=Path(td))
                rows.append(row)
                print(f"  {name} {method} {opts}: ratio {row['ratio']:.1f}, {row['psnr_db']:.2f} dB, "
                      f"encode {row['encode_s']:.1f} s", flush=True)
    print()
    print(fmt_table(rows))
    (out / "compress_tradeoff.json").write_text(json.dumps(rows, indent=1))
    plot(rows, out / "compress_tradeoff.png")
    pv16 = next((r for r in rows if r["method"] == "pvpca" and r.get("components") == 16), None)
    if pv16:
        better = [r for r in rows if r is not pv16 and r["psnr_db"] >= pv16["psnr_db"] and r["material"] == "woven"]
        best = max(better, key=lambda r: r["ratio"], default=None)
        print(f"\npvpca c=16: {pv16['ratio']:.2f}:1 at {pv16['psnr_db']:.2f} dB")
        if best:
            print(f"best codec at >= that PSNR: {best['method']} {best.get('clusters', '')}x{best.get('components')}"
                  f" {best['ratio']:.2f}:1 at {best['psnr_db']:.2f} dB = {best['ratio'] / pv16['ratio']:.2f}x the ratio")
    print(f"wrote {out / 'compress_tradeoff.json'} and {out / 'compress_tradeoff.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
