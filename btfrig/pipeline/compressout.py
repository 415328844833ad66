"""Turning distributed per-slot PCA results into one compressed BTF file, written atomically.

The batch computes ``btfrig.compress.pvpca.slot_pca`` per view slot on the workers; here the
slots are assembled into the same :class:`btfrig.compress.codecs.Encoded` that
``PerViewPCA.encode`` produces (same arrays, same storage quantization), so the file and
its decoder are the compression part's own.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np


log = logging.getLogger(__name__)

__all__ = ["assemble_pvpca", "write_compressed"]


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


def write_compressed(enc, out_dir, *, stem: str, attrs: dict | None = None) -> str:
    """Write ``enc`` as ``OUT_DIR/STEM.btfz`` (``btfrig.compress.btffile.save_btf``: temporary
    name, fsync, rename, so a crash never leaves a half-written file under the final name);
    returns the file name relative to ``out_dir``."""
    from btfrig.compress.btffile import save_btf

    final = Path(out_dir) / f"{stem}.btfz"
    save_btf(enc, final, attrs=attrs)
    return final.name
