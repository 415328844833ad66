"""The codec trade table of one stack: size, error and time of each registered codec setting.

Numbers are measured on the stack itself (every shot decoded and compared), so the table
in the report is the data's own, not a typed-in figure. A stack larger than the in-memory
cache (an 81 x 81 run at 256^2 is 5 GiB in float32) is measured on view slots spread over
elevation (:data:`LARGE_STACK_VIEW_SLOTS` of them, every light): the table says which, and the
ratios of the codecs that share one basis across views (fullpca, clusterpca, dfmf) are then
those of the subset, smaller than the full stack's.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from btfrig.compress.source import ViewSubset, spread_view_slots
from btfrig.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_SETTINGS", "LARGE_STACK_VIEW_SLOTS", "CACHE_BYTES", "codec_trade", "stack_errors", "trade_progress",
           "trade_view_slots"]

#: (method, options) rows of the default table.
DEFAULT_SETTINGS = (
    ("pvpca", {"components": 4}), ("pvpca", {"components": 8}), ("pvpca", {"components": 16}),
    ("fullpca", {"components": 16}), ("fullpca", {"components": 64}),
    ("clusterpca", {"clusters": 8, "components": 4}), ("dfmf", {"components": 16}),
)

#: view slots a stack too large for :data:`CACHE_BYTES` is measured on
LARGE_STACK_VIEW_SLOTS = 9
#: the stack (float32) is read into memory once when it fits in this
CACHE_BYTES = 2**30


def trade_view_slots(src, view_slots="auto") -> np.ndarray:
    """The view slots the table is measured on: all of them when the float32 stack fits in
    :data:`CACHE_BYTES`, else :data:`LARGE_STACK_VIEW_SLOTS` spread over elevation
    (``view_slots="auto"``); an int asks for that many spread slots, a sequence names them."""
    if isinstance(view_slots, str):
        if view_slots != "auto":
            raise ValueError(f"view_slots: 'auto', a count or a list of slots, not {view_slots!r}")
        fits = src.V * src.L * src.H * src.W * 3 * 4 <= CACHE_BYTES
        return np.arange(src.V) if fits else spread_view_slots(src.view_dir, LARGE_STACK_VIEW_SLOTS)
    if np.ndim(view_slots) == 0:
        return spread_view_slots(src.view_dir, int(view_slots))
    return np.asarray(view_slots, np.int64)


def stack_errors(source, dec) -> dict:
    """RMSE, max abs error and PSNR (peak 1.0 = white reflectance) of a decoder over all shots.

    Only measured shots count (not the source's missing slots, whose fill is not data). Each
    view slot is decoded whole (:func:`btfrig.compress.codecbase.slot_textures`).
    """
    from btfrig.compress.codecbase import slot_textures

    ok = ~source.missing_slots().mask
    se, n, mx = 0.0, 0, 0.0
    for v in range(source.V):
        if not ok[v].any():
            continue
        d = (slot_textures(dec, v)[ok[v]] - source.view_slot(v)[ok[v]]).astype(np.float64)
        se += float(np.sum(d * d))
        n += d.size
        mx = max(mx, float(np.abs(d).max()))
    rmse = float(np.sqrt(se / max(n, 1)))
    return {"rmse": rmse, "max_abs": mx, "psnr_db": float(20 * np.log10(1.0 / rmse)) if rmse > 0 else float("inf")}


def _earlier_rows(out, stack_path, views) -> dict:
    """Rows of an earlier (possibly interrupted) table at ``out`` measured on the same stack and
    slots, by (codec, options); anything unreadable or different is ignored (and later replaced)."""
    try:
        old = json.loads(Path(out).read_bytes())
        if old.get("stack") != str(stack_path) or old.get("view_slots") != views.tolist():
            return {}
        return {(r["codec"], r["options"]): r for r in old.get("rows", []) if "error" not in r}
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return {}


def codec_trade(stack_path, *, out=None, settings=None, view_slots="auto", progress=None,
                resume: bool = False) -> list[dict]:
    """Encode the stack with each setting, decode every shot, and tabulate; optionally write JSON.

    Parameters
    ----------
    stack_path : path
        A normtexture stack.
    out : path, optional
        Write the table as JSON (atomically, after every row, so an interrupted table keeps
        the rows it measured): ``rows``, ``complete`` (false until the last row),
        ``view_slots`` (the slots measured), ``stack_view_slots`` (V of the stack) and the
        uncompressed float16 size of the slots measured.
    settings : sequence of (method, options), optional
        The rows (default :data:`DEFAULT_SETTINGS`); every one is checked before anything is encoded.
    view_slots : "auto", int or sequence of int
        Which view slots to measure on (:func:`trade_view_slots`; "auto": all of a stack that
        fits in memory, else 9 spread over elevation).
    progress : callable, optional
        ``progress(done, total, row)`` after each setting.
    resume : bool
        Keep the rows of an earlier table at ``out`` measured on the same stack and view slots
        (an interrupted ``btfrig trade`` or demo goes on where it stopped).

    Returns
    -------
    list of dict
        Rows with ``codec``, ``options``, ``bytes`` (the codec's arrays), ``ratio`` (float16
        uncompressed / compressed, of the slots measured), ``rmse``, ``max_abs``, ``psnr_db``,
        ``encode_s``; a setting that fails has ``error`` instead.
    """
    from btfrig.compress import codecs
    from btfrig.stackformat import open_stack

    settings = DEFAULT_SETTINGS if settings is None else settings
    for method, opts in settings:  # a typo in the table is refused before hours of encoding
        codecs.check_options(method, opts)
    full = codecs.as_source(open_stack(stack_path))
    views = trade_view_slots(full, view_slots)
    src = full if len(views) == full.V and np.array_equal(views, np.arange(full.V)) else ViewSubset(full, views)
    if src is not full:
        log.info("codec trade table on %d of %d view slots (%s), every light", src.V, full.V, views.tolist())
    src.enable_cache(CACHE_BYTES)  # every setting reads the stack twice: from memory when it fits in 1 GiB
    raw = codecs.raw_nbytes((src.V, src.L, src.H, src.W), 2)
    earlier = _earlier_rows(out, stack_path, views) if resume and out is not None else {}
    rows = []

    def write(complete: bool):
        if out is not None:
            table = {"stack": str(stack_path), "uncompressed_float16_bytes": raw, "view_slots": views.tolist(),
                     "stack_view_slots": full.V, "complete": complete, "settings": len(settings), "rows": rows}
            atomic_write_bytes(out, json.dumps(table, indent=1).encode())

    for i, (method, opts) in enumerate(settings):
        key = (method, json.dumps(opts, sort_keys=True))
        if key in earlier:
            rows.append(earlier[key])
        else:
            t = time.perf_counter()
            try:
                enc = codecs.encode(src, method=method, **opts)
            except Exception as exc:  # noqa: BLE001 - one codec failing must not lose the table
                rows.append({"codec": method, "options": key[1], "error": f"{type(exc).__name__}: {exc}"})
            else:
                dt = time.perf_counter() - t
                err = stack_errors(src, codecs.decoder(enc))
                rows.append({"codec": method, "options": key[1], "bytes": enc.nbytes,
                             "ratio": round(raw / max(enc.nbytes, 1), 1), **err, "encode_s": round(dt, 2)})
            write(complete=False)
        if progress is not None:
            progress(i + 1, len(settings), rows[-1])
    write(complete=True)
    return rows


def trade_progress(path):
    """``poll()`` -> (rows written, rows planned) of a table being written at ``path`` (for the
    demo's progress line); (0, 1) before the first row."""
    def poll():
        try:
            t = json.loads(Path(path).read_bytes())
        except (OSError, ValueError):
            return 0, 1
        rows = len(t.get("rows", []))
        return rows, max(rows, int(t.get("settings", rows + (0 if t.get("complete") else 1))))
    return poll
