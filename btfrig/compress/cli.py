"""``btfrig compress``, ``btfrig export`` and ``btfrig inspect``.

A user's mistake (a bad count, an output path that is a directory or another kind of file, a
file that is not a BTF, a full disk, a stack without a usable shot) ends in one line naming the
path or the option (a :class:`~btfrig.errors.BtfrigError`), never a traceback. Outputs are
written atomically: a failed write leaves no partial file under the final name and an
existing output untouched.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import time
from pathlib import Path

import numpy as np

from btfrig.errors import (BtfrigError, ConfigError, DiskFullError, FileFormatError, MissingInputError,
                           OutputExistsError, UnusableOutputError)

log = logging.getLogger(__name__)

__all__ = ["register", "resolve_stack", "check_output", "writing", "check_usable"]


def resolve_stack(path) -> Path:
    """A stack path, or a run directory containing ``normtextures.zarr``."""
    p = Path(path)
    if (p / "normtextures.zarr").exists():
        return p / "normtextures.zarr"
    if not p.exists():
        raise MissingInputError(f"{p}: no such stack or run directory")
    return p


def _positive(value, option: str) -> int:
    if value is None or int(value) < 1:
        raise ConfigError(f"{option}: must be a positive integer (got {value})")
    return int(value)


def check_output(path, kind: str) -> Path:
    """Refuse an output path that exists and is not a finished output of ``kind`` ("btfz" | "ubo2014").

    A finished output of the same kind (it reads back) may be replaced: the new file is written
    beside it and renamed over it when complete.
    """
    from btfrig.compress.btffile import read_btf  # noqa: PLC0415
    from btfrig.compress.ubo2014 import read_ubo2014  # noqa: PLC0415

    p = Path(path)
    if p.is_dir():
        raise OutputExistsError(f"{p}: is a directory; -o names the output file")
    if p.exists() or p.is_symlink():
        if not p.is_file():
            raise OutputExistsError(f"{p}: exists and is not a regular file; not touched")
        try:
            (read_btf if kind == "btfz" else read_ubo2014)(p)
        except FileFormatError:
            what = "btfrig .btfz" if kind == "btfz" else "UBO2014 .btf"
            raise OutputExistsError(f"{p}: exists and is not a {what} file; not overwritten "
                                    "(remove it or choose another -o)") from None
    if not p.parent.is_dir():
        raise ConfigError(f"{p}: the output's directory {p.parent} does not exist")
    return p


@contextlib.contextmanager
def writing(path):
    """Turn an OS error while writing ``path`` into one line; ENOSPC / EDQUOT is a :class:`DiskFullError`."""
    try:
        yield
    except OSError as exc:
        if isinstance(exc, BtfrigError):  # already one line (a missing stack chunk read while streaming, ...)
            raise
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DiskFullError(f"{path}: disk full while writing; nothing was written under that name "
                                "(an existing file is untouched). Free space and rerun") from None
        raise ConfigError(f"{path}: cannot write ({exc.strerror or exc})") from None


def check_usable(stack, name) -> None:
    """Refuse a stack without a usable shot, or with a view slot none of whose shots is usable.

    Usable: not a missing slot (``missing_mask``: ok and at least one valid texel).
    """
    ok = ~np.asarray(stack.missing_mask(), bool)
    if not ok.any():
        raise UnusableOutputError(f"{name}: no usable shot (all {ok.size} shots are missing or flagged); "
                                  "check the run's postprocess.json for why, fix the rig and measure again")
    empty = np.flatnonzero(~ok.any(axis=1))
    if len(empty):
        raise UnusableOutputError(f"{name}: view slot(s) {empty.tolist()[:10]} have no usable shot "
                                  f"({len(empty)} of {ok.shape[0]}); remeasure those views (btfrig resume) first")


#: The codec options ``btfrig compress`` has a flag for.
_CODEC_FLAGS = ("components", "error_target", "dtype", "transform", "clusters")


def _flag(option: str) -> str:
    return "--" + option.replace("_", "-")


def _codec_flags(method: str, opts: dict) -> None:
    """Refuse a ``btfrig compress`` option that codec ``method`` does not take, naming the flags it does."""
    from btfrig.compress.codecs import codec_options  # noqa: PLC0415

    takes = codec_options(method)  # an unknown method is a ConfigError naming the known ones
    for name in opts:
        if name not in takes:
            flags = ", ".join(_flag(o) for o in takes if o in _CODEC_FLAGS)
            raise ConfigError(f"{_flag(name)}: --method {method} does not take it (it takes {flags})")


def cmd_compress(args) -> int:
    from btfrig.compress.btfstream import compress_to_btf  # noqa: PLC0415
    from btfrig.compress.codecs import raw_nbytes  # noqa: PLC0415
    from btfrig.fileio import clean_stale_temporaries  # noqa: PLC0415
    from btfrig.stackformat import open_stack  # noqa: PLC0415

    components = _positive(args.components, "--components")
    if args.clusters is not None:
        _positive(args.clusters, "--clusters")
    opts = {"components": components, "dtype": args.dtype}
    if args.error_target is not None:
        if not args.error_target > 0:
            raise ConfigError(f"--error-target: must be positive (got {args.error_target})")
        opts["error_target"] = args.error_target
    if args.transform:
        opts["transform"] = args.transform
    if args.clusters:
        opts["clusters"] = args.clusters
    _codec_flags(args.method, opts)
    out = check_output(args.output, "btfz")
    path = resolve_stack(args.stack)
    stack = open_stack(path, require_complete=not args.allow_incomplete)
    clean_stale_temporaries(out.parent, out.name)
    check_usable(stack, path)
    t0 = time.perf_counter()
    with writing(out):  # pvpca streams each view slot into the file as it is done (btfrig.compress.btfstream)
        compress_to_btf(stack, out, method=args.method, attrs=stack.attrs, **opts)
    size = out.stat().st_size
    print(f"{out}: {args.method}, {size} bytes, ratio {raw_nbytes(stack.shape[:4]) / size:.2f}:1 "
          f"(vs float16 stack), {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_export(args) -> int:
    from btfrig.compress.btffile import open_btf  # noqa: PLC0415
    from btfrig.compress.export import check_ubo2014_layout, export_ubo2014  # noqa: PLC0415
    from btfrig.fileio import clean_stale_temporaries  # noqa: PLC0415

    clean_stale_temporaries(Path(args.output).parent, Path(args.output).name)
    if args.format != "ubo2014":
        raise ConfigError(f"--format: unknown export format {args.format!r} (supported: ubo2014)")
    components = _positive(args.components, "--components")
    out = check_output(args.output, "ubo2014")
    btf = open_btf(args.file)
    check_ubo2014_layout(btf)  # before anything is written
    with writing(out):
        res = export_ubo2014(btf, out, colour_model=args.colour_model, components=components)
    tried = ", ".join(f"model {m}: {p:.2f} dB" for m, p in sorted(res.psnr_db.items()))
    print(f"{out}: UBO2014 DFMF, colour model {res.colour_model}, {out.stat().st_size} bytes; "
          f"PSNR against {args.file} as public readers decode it: {res.psnr_db[res.colour_model]:.2f} dB"
          + (f" ({tried})" if len(res.psnr_db) > 1 else ""))
    print("  values are stored at their true scale (rgb_scale 1): what btf-extractor / btf.hh return is the "
          "reflectance factor" + ("; model 11 readers clip values above 1" if res.colour_model == 11 else ""))
    return 0


def inspect_summary(path) -> dict:
    """What ``btfrig inspect`` prints, as a dict."""
    from btfrig.compress.btffile import open_btf  # noqa: PLC0415
    from btfrig.compress.codecs import raw_nbytes  # noqa: PLC0415

    btf = open_btf(path)
    size = Path(path).stat().st_size
    V, L, H, W = btf.shape
    p = {k: v for k, v in btf.encoded.params.items() if k not in ("view_dir", "light_dir", "missing_slots")}
    return {"missing": _missing_summary(btf), "file": str(path), "method": btf.method, "views": V, "lights": L, "height": H, "width": W,
            "bytes": size, "ratio_vs_float16": raw_nbytes(btf.shape) / size, "params": p,
            "arrays": {k: [str(a.dtype), list(a.shape)] for k, a in btf.encoded.arrays.items()},
            "meta": {k: v for k, v in btf.meta.items() if k != "provenance"},
            "provenance": btf.meta.get("provenance")}


def _missing_summary(btf) -> dict:
    """The file's missing slots for ``inspect``: count, method and, per view slot, which lights."""
    from btfrig.frames import angles_from_dir  # noqa: PLC0415

    ms = btf.missing
    if ms is None:
        return {"recorded": False, "count": None}
    views = []
    for v, ls in ms.by_view().items():
        tv, pv = np.degrees(angles_from_dir(btf.view_dir[v]))
        views.append({"view": v, "view_theta_deg": round(float(tv), 2), "view_phi_deg": round(float(pv), 2),
                      "lights": ls})
    from btfrig.compress.missing import METHOD_TEXT  # noqa: PLC0415

    return {"recorded": True, "count": ms.count, "of": int(ms.mask.size), "method": ms.method,
            "how": METHOD_TEXT, "views": views}


def missing_lines(m: dict, *, max_views: int | None = None) -> list[str]:
    """``inspect``'s lines about the missing slots (``m`` from :func:`inspect_summary`)."""
    if not m["recorded"]:
        return ["  missing slots: not recorded (a file written before btfrig marked them, or a Bonn .btf)"]
    if not m["count"]:
        return [f"  missing slots: 0 of {m['of']} (every slot measured)"]
    out = [f"  missing slots: {m['count']} of {m['of']}, decoded {m['how']} ({m['method']})"]
    views = m["views"] if max_views is None else m["views"][:max_views]
    for e in views:
        out.append(f"    view {e['view']} (theta {e['view_theta_deg']:g}, phi {e['view_phi_deg']:g} deg): "
                   f"{len(e['lights'])} light{'s' if len(e['lights']) > 1 else ''} "
                   + ", ".join(map(str, e["lights"])))
    if len(views) < len(m["views"]):
        out.append(f"    ... {len(m['views']) - len(views)} more views (--json lists all)")
    return out


def cmd_inspect(args) -> int:
    s = inspect_summary(args.file)
    if args.json:
        print(json.dumps(s, indent=1, default=str))
        return 0
    print(f"{s['file']}: {s['method']}, {s['views']} views x {s['lights']} lights, "
          f"{s['height']}x{s['width']} texels, {s['bytes']} bytes ({s['ratio_vs_float16']:.2f}:1 vs float16)")
    for line in missing_lines(s["missing"], max_views=40):
        print(line)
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
    p.add_argument("--components", type=int, default=16, help="components (per slot/cluster/channel), >= 1")
    p.add_argument("--error-target", type=float, default=None,
                   help="RMSE per value (reflectance units): fewer components where the data allows")
    p.add_argument("--dtype", default="float16", choices=("float16", "float32"))
    p.add_argument("--transform", default=None, choices=("linear", "log"), help="pvpca only")
    p.add_argument("--clusters", type=int, default=None, help="clusterpca / pvcluster")
    p.add_argument("-o", "--output", required=True, help="output .btfz file (replaced only if it is one)")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="encode a stack whose writing was interrupted (its unwritten shots are filled)")
    p.set_defaults(func=cmd_compress)

    p = subparsers.add_parser("export", help="export a BTF file to another format (Bonn UBO2014 .btf)")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--format", default="ubo2014", choices=("ubo2014",))
    p.add_argument("--components", type=int, default=16, help="DFMF components per channel when transcoding")
    p.add_argument("--colour-model", default="auto", choices=("auto", "0", "11"),
                   help="UBO2014 colour model: 0 linear RGB, 11 log-luminance (clamped to [0, 1] by readers); "
                        "auto: the one with the higher PSNR against FILE")
    p.add_argument("-o", "--output", required=True, help="output .btf file (replaced only if it is one)")
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser("inspect", help="describe a BTF file (.btfz or .btf)")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_inspect)
