"""``btfrig compress``, ``btfrig export`` and ``btfrig inspect``."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["register", "resolve_stack"]


def resolve_stack(path) -> Path:
    """A stack path, or a run directory containing ``normtextures.zarr``."""
    p = Path(path)
    if (p / "normtextures.zarr").exists():
        return p / "normtextures.zarr"
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such stack or run directory")
    return p


def cmd_compress(args) -> int:
    from btfrig.compress.btffile import save_btf  # noqa: PLC0415
    from btfrig.compress.codecs import encode, raw_nbytes  # noqa: PLC0415
    from btfrig.stackformat import open_stack  # noqa: PLC0415

    from btfrig.fileio import clean_stale_temporaries  # noqa: PLC0415

    stack = open_stack(resolve_stack(args.stack), require_complete=not args.allow_incomplete)
    clean_stale_temporaries(Path(args.output).parent, Path(args.output).name)
    opts = {"components": args.components, "dtype": args.dtype}
    if args.error_target is not None:
        opts["error_target"] = args.error_target
    if args.transform:
        opts["transform"] = args.transform
    if args.clusters:
        opts["clusters"] = args.clusters
    t0 = time.perf_counter()
    enc = encode(stack, method=args.method, **opts)
    out = Path(args.output)
    save_btf(enc, out, attrs=stack.attrs)
    size = out.stat().st_size
    print(f"{out}: {args.method}, {size} bytes, ratio {raw_nbytes(enc.shape) / size:.2f}:1 "
          f"(vs float16 stack), {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_export(args) -> int:
    from btfrig.compress.btffile import open_btf  # noqa: PLC0415
    from btfrig.compress.codecs import DecodedSource, encode  # noqa: PLC0415
    from btfrig.compress.ubo2014 import write_ubo2014  # noqa: PLC0415

    from btfrig.fileio import clean_stale_temporaries  # noqa: PLC0415

    clean_stale_temporaries(Path(args.output).parent, Path(args.output).name)
    if args.format != "ubo2014":
        raise ValueError(f"unknown export format {args.format!r} (supported: ubo2014)")
    btf = open_btf(args.file)
    enc = btf.encoded
    if enc.method != "dfmf":
        # UBO2014 holds DFMF only: transcode the decoded textures, view slot by view slot
        log.info("transcoding %s -> dfmf (%d components per channel)", enc.method, args.components)
        src = DecodedSource(btf._dec, view_dir=btf.view_dir, light_dir=btf.light_dir, name=str(args.file))
        enc = encode(src, method="dfmf", components=args.components, dtype="float16")
    write_ubo2014(args.output, enc, meta=btf.meta)
    print(f"{args.output}: UBO2014 DFMF, {Path(args.output).stat().st_size} bytes")
    return 0


def inspect_summary(path) -> dict:
    """What ``btfrig inspect`` prints, as a dict."""
    from btfrig.compress.btffile import open_btf  # noqa: PLC0415
    from btfrig.compress.codecs import raw_nbytes  # noqa: PLC0415

    btf = open_btf(path)
    size = Path(path).stat().st_size
    V, L, H, W = btf.shape
    p = {k: v for k, v in btf.encoded.params.items() if k not in ("view_dir", "light_dir")}
    return {"file": str(path), "method": btf.method, "views": V, "lights": L, "height": H, "width": W,
            "bytes": size, "ratio_vs_float16": raw_nbytes(btf.shape) / size, "params": p,
            "arrays": {k: [str(a.dtype), list(a.shape)] for k, a in btf.encoded.arrays.items()},
            "meta": {k: v for k, v in btf.meta.items() if k != "provenance"},
            "provenance": btf.meta.get("provenance")}


def cmd_inspect(args) -> int:
    s = inspect_summary(args.file)
    if args.json:
        print(json.dumps(s, indent=1, default=str))
        return 0
    print(f"{s['file']}: {s['method']}, {s['views']} views x {s['lights']} lights, "
          f"{s['height']}x{s['width']} texels, {s['bytes']} bytes ({s['ratio_vs_float16']:.2f}:1 vs float16)")
    print("  params: " + json.dumps(s["params"], default=str))
    for k, (dt, shp) in s["arrays"].items():
        print(f"  {k:16s} {dt:8s} {shp}")
    for k, v in s["meta"].items():
        print(f"  {k}: {v}")
    if s["provenance"]:
        print("  provenance: " + json.dumps(s["provenance"], default=str)[:400])
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("compress", help="compress a normtexture stack into a BTF file")
    p.add_argument("stack", metavar="STACK_OR_RUN", help="normtexture stack (.zarr) or run directory")
    p.add_argument("--method", default="pvpca", help="pvpca | fullpca | clusterpca | pvcluster | dfmf")
    p.add_argument("--components", type=int, default=16, help="components (per slot/cluster/channel)")
    p.add_argument("--error-target", type=float, default=None,
                   help="RMSE per value (reflectance units): fewer components where the data allows")
    p.add_argument("--dtype", default="float16", choices=("float16", "float32"))
    p.add_argument("--transform", default=None, choices=("linear", "log"), help="pvpca only")
    p.add_argument("--clusters", type=int, default=None, help="clusterpca / pvcluster")
    p.add_argument("-o", "--output", required=True, help="output .btfz file")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="encode a stack whose writing was interrupted (its unwritten shots are filled)")
    p.set_defaults(func=cmd_compress)

    p = subparsers.add_parser("export", help="export a BTF file to another format (Bonn UBO2014 .btf)")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--format", default="ubo2014", choices=("ubo2014",))
    p.add_argument("--components", type=int, default=16, help="DFMF components when transcoding")
    p.add_argument("-o", "--output", required=True)
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser("inspect", help="describe a BTF file (.btfz or .btf)")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_inspect)
