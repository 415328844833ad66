"""How faithful the demo's files are: the compressed BTF against its stack, the export against its source.

Everything is read back through the public API (:func:`btfrig.open`, which reads the
native ``.btfz`` and the Bonn ``.btf`` with btfrig's own reader), so the numbers are
those of the files a user gets, whatever colour model or scale the export chose. PSNR
uses peak 1.0 (white reflectance), as the codec trade table does; only the shots the
stack marks usable (not ``missing_mask``: ok, with a valid texel) count.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from btfrig.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

__all__ = ["compression_fidelity", "write_fidelity", "fidelity_lines", "match_slots"]


def match_slots(dirs_from, dirs_to) -> np.ndarray:
    """For each direction in ``dirs_from`` (N, 3), the index of the nearest one in ``dirs_to`` (M, 3)."""
    a = np.asarray(dirs_from, np.float64).reshape(-1, 3)
    b = np.asarray(dirs_to, np.float64).reshape(-1, 3)
    return np.argmax(a @ b.T, axis=1)


def _psnr(se: float, n: int) -> float:
    rmse = float(np.sqrt(se / max(n, 1)))
    return float(20 * np.log10(1.0 / rmse)) if rmse > 0 else float("inf")


def compression_fidelity(stack_path, compressed, exported=None) -> dict:
    """Ratio and PSNR of ``compressed`` (``.btfz``) against the stack, and of ``exported`` (``.btf``).

    Parameters
    ----------
    stack_path : path
        The normtexture stack the compressed file was made from.
    compressed : path
        The compressed BTF (any file :func:`btfrig.open` reads).
    exported : path, optional
        Its export (e.g. the Bonn ``.btf``); its slots are matched to the compressed
        file's by direction.

    Returns
    -------
    dict
        ``compressed``: {``file`` (name), ``method``, ``components``, ``bytes``, ``ratio`` (float16
        stack / file), ``rmse``, ``psnr_db``}; with ``exported`` also ``exported``: {``file``,
        ``bytes``, ``ratio``, ``psnr_db_vs_source`` (against the compressed file),
        ``psnr_db_vs_stack``, ``colour_model``}.
    """
    import btfrig
    from btfrig.compress.codecs import blas_threads, raw_nbytes
    from btfrig.stackformat import open_stack

    st = open_stack(stack_path)
    ok = ~st.missing_mask()  # a missing slot's decode is an interpolation: nothing measured to compare with
    src = btfrig.open(compressed)
    exp = btfrig.open(exported) if exported is not None else None
    V, L = src.shape[:2]
    if exp is not None:
        ev, el = match_slots(src.view_dir, exp.view_dir), match_slots(src.light_dir, exp.light_dir)
    se = {"src": 0.0, "exp_src": 0.0, "exp_stack": 0.0}
    n = 0
    def sq(x, y) -> float:
        return float(np.square(x - y, dtype=np.float64).sum())

    with blas_threads():  # one BLAS limit for the 2 V decodes of whole view slots
        for v in range(V):
            keep = ok[v]
            if not keep.any():
                continue
            slot = st.view_slot(v)[keep]
            a = src.slot_textures(v)[keep]  # one product per view slot (81 x 81: 7x faster than per shot)
            se["src"] += sq(a, slot)
            if exp is not None:
                b = exp.slot_textures(int(ev[v]))[el][keep]
                se["exp_src"] += sq(b, a)
                se["exp_stack"] += sq(b, slot)
            n += a.size
    raw = raw_nbytes(src.shape, 2)
    size = Path(compressed).stat().st_size
    params = src.encoded.params
    out = {"stack": Path(stack_path).name, "shots_compared": int(ok.sum()), "uncompressed_float16_bytes": raw,
           "compressed": {"file": Path(compressed).name, "method": src.method, "components": params.get("components"),
                          "bytes": size, "ratio": raw / size, "rmse": float(np.sqrt(se["src"] / max(n, 1))),
                          "psnr_db": _psnr(se["src"], n)}}
    if exp is not None:
        esize = Path(exported).stat().st_size
        out["exported"] = {"file": Path(exported).name, "method": exp.method, "bytes": esize, "ratio": raw / esize,
                           "psnr_db_vs_source": _psnr(se["exp_src"], n),
                           "psnr_db_vs_stack": _psnr(se["exp_stack"], n),
                           "colour_model": exp.encoded.params.get("colour_model"),
                           "components": exp.encoded.params.get("components")}
    return out


def write_fidelity(path, fid: dict) -> Path:
    """Write :func:`compression_fidelity`'s dict as JSON (atomically; inf as a string)."""
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (np.integer,)):
            return int(x)
        if isinstance(x, (float, np.floating)):
            return float(x) if np.isfinite(x) else str(float(x))
        return x
    atomic_write_bytes(path, json.dumps(clean(fid), indent=1).encode())
    return Path(path)


def _db(x) -> str:
    x = float(x)
    return "lossless" if not np.isfinite(x) else f"{x:.1f} dB"


def fidelity_lines(fid: dict) -> list[str]:
    """Plain-text sentences for the demo's output and the report."""
    c = fid["compressed"]
    comps = f", {c['components']} components" if c.get("components") is not None else ""
    lines = [f"{Path(c['file']).name}: {c['method']}{comps}, {c['bytes']} bytes, ratio {c['ratio']:.2f}:1 "
             f"vs the float16 stack, PSNR {_db(c['psnr_db'])} vs the stack ({fid['shots_compared']} shots, "
             "peak 1.0 = white)"]
    e = fid.get("exported")
    if e:
        model = f", colour model {e['colour_model']}" if e.get("colour_model") is not None else ""
        lines.append(f"{Path(e['file']).name}: {e['method']}{model}, {e['bytes']} bytes, ratio {e['ratio']:.2f}:1; "
                     f"read back with btfrig's Bonn reader: PSNR {_db(e['psnr_db_vs_source'])} vs "
                     f"{Path(c['file']).name}, {_db(e['psnr_db_vs_stack'])} vs the stack")
    return lines
