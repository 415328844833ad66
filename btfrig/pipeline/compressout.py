"""Turning distributed per-slot PCA results into one compressed BTF file, written atomically.

The batch computes ``btfrig.compress.pvpca.slot_pca`` per view slot on the workers and leaves
each slot's factors in ``WORK/slots/slotVVV.npz``; here they are streamed into the file one slot
at a time by :func:`btfrig.compress.btfstream.pvpca_slots_to_btf` (the compression part's own
writer: the same file as ``btfrig compress --method pvpca`` of the stack), so the client holds
one slot's factors, not every slot's.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["write_pvpca"]


def write_pvpca(stack, work_dir, out_dir, *, stem: str, components: int, transform: str = "linear",
                dtype: str = "float16") -> str:
    """Write the ``pvpca`` file ``OUT_DIR/STEM.btfz`` of ``stack`` from its slot files; its name.

    Temporary name, fsync, rename (:func:`btfrig.fileio.atomic_write`): a crash never leaves a
    half-written file under the final name.
    """
    from btfrig.compress.btfstream import pvpca_slots_to_btf
    from btfrig.pipeline.shotwork import slot_path

    V = stack.shape[0]

    def slots():
        for v in range(V):
            with np.load(slot_path(work_dir, v)) as z:
                yield z["mean"], z["comps"], z["weights"]

    final = Path(out_dir) / f"{stem}.btfz"
    pvpca_slots_to_btf(final, stack, slots(), components=components, transform=transform, dtype=dtype)
    return final.name


def write_compressed(enc, out_dir, *, stem: str, attrs: dict | None = None) -> str:
    """Write ``enc`` as ``OUT_DIR/STEM.btfz`` (``btfrig.compress.btffile.save_btf``, atomically);
    returns the file name relative to ``out_dir``."""
    from btfrig.compress.btffile import save_btf

    final = Path(out_dir) / f"{stem}.btfz"
    save_btf(enc, final, attrs=attrs)
    return final.name
