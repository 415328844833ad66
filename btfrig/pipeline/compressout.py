"""Turning distributed per-slot PCA results into one compressed BTF file, written atomically.

The batch computes ``btfrig.compress.pvpca.slot_pca`` per view slot on the workers; here the
slots are assembled into the same :class:`btfrig.compress.codecs.Encoded` that
``PerViewPCA.encode`` produces (same arrays, same storage quantization), so the file and
its decoder are the compression part's own.
"""

from __future__ import annotations

import importlib
import io
import json
import logging
from pathlib import Path

import numpy as np

from btfrig.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

__all__ = ["assemble_pvpca", "write_compressed", "read_interim"]


def assemble_pvpca(stack, work_dir, *, components: int, transform: str = "linear",
                   dtype: str = "float16"):
    """An ``Encoded`` ("pvpca") from the slot files ``WORK/slots/slotVVV.npz`` of ``stack``."""
    from btfrig.compress.codecs import Encoded, store
    from btfrig.pipeline.shotwork import slot_path

    V, L, H, W, _ = stack.shape
    means, comps, weights, ncomp = [], [], [], []
    for v in range(V):
        with np.load(slot_path(work_dir, v)) as z:
            means.append(z["mean"])
            comps.append(z["comps"])
            weights.append(z["weights"])
        ncomp.append(len(comps[-1]))
    ncomp = np.asarray(ncomp, np.int32)
    arrays = {"ncomp": ncomp}
    store(arrays, "mean", np.stack(means), dtype, axis=1)
    allc = np.concatenate(comps) if ncomp.sum() else np.zeros((0, H * W * 3), np.float32)
    allw = np.concatenate(weights, axis=1) if ncomp.sum() else np.zeros((L, 0), np.float32)
    store(arrays, "comps", allc, dtype, axis=1)
    store(arrays, "weights", allw, dtype, axis=0)
    params = {"dtype": dtype, "transform": transform, "components": components, "error_target": None,
              "view_dir": np.asarray(stack.nominal_view_dir).tolist(),
              "light_dir": np.asarray(stack.nominal_light_dir).tolist()}
    return Encoded("pvpca", (V, L, H, W), arrays, params)


def _btffile():
    try:
        return importlib.import_module("btfrig.compress.btffile")
    except ModuleNotFoundError:
        return None


def write_compressed(enc, out_dir, *, stem: str, attrs: dict | None = None) -> str:
    """Write ``enc`` as ``OUT_DIR/STEM.btfz`` via ``btfrig.compress.btffile`` (atomically:
    temporary name, then rename); returns the file name relative to ``out_dir``.

    Until the BTF file module exists, an interim ``STEM.npz`` (arrays + ``params`` JSON)
    is written instead and a warning says so.
    """
    out_dir = Path(out_dir)
    mod = _btffile()
    writer = next((getattr(mod, n) for n in ("save_btf", "write_btf", "save") if mod and hasattr(mod, n)), None)
    if writer is not None:
        final = out_dir / f"{stem}.btfz"
        tmp = out_dir / f".{stem}.btfz.tmp"
        writer(enc, tmp, **({"attrs": attrs} if attrs else {}))
        tmp.replace(final)
        return final.name
    log.warning("btfrig.compress.btffile not available: writing an interim .npz container")
    buf = io.BytesIO()
    np.savez(buf, __method__=np.array(enc.method), __shape__=np.asarray(enc.shape),
             __params__=np.array(json.dumps(enc.params)), **enc.arrays)
    atomic_write_bytes(out_dir / f"{stem}.npz", buf.getvalue())
    return f"{stem}.npz"


def read_interim(path):
    """Read an interim ``.npz`` written by :func:`write_compressed` back into an ``Encoded``."""
    from btfrig.compress.codecs import Encoded

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("__")}
        return Encoded(str(z["__method__"]), tuple(int(x) for x in z["__shape__"]), arrays,
                       json.loads(str(z["__params__"])))

