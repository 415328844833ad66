"""DFMF of a BTF too large for memory, every colour model at once, in passes over its view slots.

:class:`~btfrig.compress.dfmf.DFMF` factorizes each of the three channel matrices
(``V*L`` rows x ``H*W`` columns) on its own; out of core (an 81 x 81 BTF at 256^2 is 430 M
values per channel) each goes through Dask's randomized SVD, which reads the whole source six
times per channel: 36 decodes of the BTF to export both colour models. Here one pass over the
view slots feeds every channel of every colour model: each slot is decoded once per pass
(``slot_fn(v)``, (L, H, W, 3) float32), converted to each model's channels, and multiplied
into all the sketches. The algorithm is the randomized range finder with power iterations of
Halko, Martinsson & Tropp (2011, Alg. 4.4), ``2 * power_iter + 2`` passes in all:

``Y = X Omega`` -> ``Q = qr(Y)``; ``power_iter`` times ``Z = qr(X^T Q)``, ``Q = qr(X Z)``; then
``B = Q^T X`` (the last pass) and ``B = U_b S V^T`` gives ``X ~ (Q U_b) S V^T``.

Memory: the sketches (``V*L`` x ``p`` and ``H*W`` x ``p`` float64 per matrix, ``p = k +
oversample``; 6 matrices, 81 x 81 at 256^2: 75 MiB each side) and two decoded slots per worker.
Time: one slot decode, colour conversion and 6 thin products per slot and pass, on ``workers``
threads (numpy releases the GIL in them).
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

from btfrig.compress.codecbase import Encoded, blas_threads
from btfrig.compress.dfmf import COLOUR_MODELS, EPS, RGB_TO_YUV
from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["encode_dfmf_models", "map_slots", "default_workers", "POWER_ITER", "OVERSAMPLE"]

#: power iterations of the range finder (2: the top 16 singular vectors of BTF channels to
#: float16 precision, measured in ``tests/test_compress_dfmfstream.py``)
POWER_ITER = 2
#: extra sketch columns beyond the components kept
OVERSAMPLE = 8


def _channels(rgb: np.ndarray, model: int) -> np.ndarray:
    """(L, H*W, 3) float32 RGB -> (3, L, H*W) float32 channels of colour ``model``, contiguous per channel.

    Model 11 is :func:`~btfrig.compress.dfmf.rgb_to_model11` computed in float32, channel by channel
    (10x faster than the float64 reference for a 81 x 256^2 slot; equal to it within float32 rounding).
    """
    planes = np.moveaxis(rgb, -1, 0)
    if model == 0:
        return np.ascontiguousarray(planes, dtype=np.float32)
    pos = np.maximum(planes, np.float32(0))  # (3, L, d): negative channels to 0, as the reference does
    m = RGB_TO_YUV.astype(np.float32)
    out = np.empty(pos.shape, np.float32)
    for row in range(3):
        o = out[row]
        np.multiply(pos[0], m[row, 0], out=o)
        o += m[row, 1] * pos[1]
        o += m[row, 2] * pos[2]
    y = np.maximum(out[0], np.float32(0), out=out[0])
    den = np.maximum(y, np.float32(EPS))
    for row in (1, 2):
        out[row] -= np.float32(EPS)
        out[row] /= den
    np.log(y + np.float32(EPS), out=out[0])
    return out


def encode_dfmf_models(slot_fn: Callable[[int], np.ndarray], shape, *, models=COLOUR_MODELS, components=16,
                       dtype="float16", power_iter: int = POWER_ITER, oversample: int = OVERSAMPLE, seed: int = 0,
                       workers: int | None = None, progress=None, view_dir=None, light_dir=None
                       ) -> dict[int, Encoded]:
    """DFMF encodings (``rgb_scale`` 1) of one BTF in each colour model, in shared passes.

    Parameters
    ----------
    slot_fn : callable
        ``slot_fn(v) -> (L, H, W, 3)`` float32 linear RGB of view slot ``v`` (reflectance factor,
        finite; negative values are allowed: model 11 clips them, model 0 keeps them).
    shape : (V, L, H, W)
    models : sequence of int
        Colour models (:data:`~btfrig.compress.dfmf.COLOUR_MODELS`).
    components : int
        Components per channel (the same for every channel and model).
    dtype : "float16" or "float32"
        Storage of ``u`` and ``sxv``. A model whose float16 factors would overflow is stored in
        float32 and logged (UBO2014 readers read either).
    power_iter, oversample, seed : int
        Range finder settings (module docstring); ``seed`` makes the result reproducible.
    workers : int, optional
        Threads decoding and multiplying slots (default: the CPUs this process may use, at most 4).
    progress : callable, optional
        Called as ``progress(done_passes, total_passes)`` after each pass.
    view_dir, light_dir : (V, 3), (L, 3) arrays, optional
        The slots' unit directions, stored in the params as :func:`~btfrig.compress.codecs.encode` does.

    Returns
    -------
    dict
        ``{model: Encoded("dfmf", ...)}`` with the arrays and params :class:`~btfrig.compress.dfmf.DFMF` writes.
    """
    V, L, H, W = (int(x) for x in shape)
    n, d = V * L, H * W
    models = [int(m) for m in models]
    if not models or any(m not in COLOUR_MODELS for m in models):
        raise ConfigError(f"dfmf: colour models must be among {COLOUR_MODELS}, not {models!r}")
    if dtype not in ("float16", "float32"):
        raise ConfigError(f"dfmf: dtype must be float16 or float32, not {dtype!r}")
    k = int(components)
    if not 1 <= k <= min(n, d):
        raise ConfigError(f"dfmf: components must be 1..{min(n, d)}, not {components!r}")
    p = min(k + int(oversample), n, d)
    workers = int(workers or default_workers())
    mats = [(m, ch) for m in models for ch in range(3)]
    # Omega per matrix from (seed, model, channel): a model's factors do not depend on the others asked for
    right = [np.random.default_rng([seed, m, ch]).standard_normal((d, p)) for m, ch in mats]
    total = 2 * int(power_iter) + 2
    done = [0]

    def slot_channels(v):
        rgb = np.asarray(slot_fn(v), np.float32).reshape(L, d, 3)
        if rgb.shape != (L, d, 3):
            raise ValueError(f"dfmf: view slot {v} has shape {rgb.shape}, expected ({L}, {H}, {W}, 3)")
        return {m: _channels(rgb, m) for m in models}

    def sketch(rs):  # Y = X R: (n, p) per matrix
        rs32 = [r.astype(np.float32) for r in rs]

        def one(v):
            c = slot_channels(v)
            return v, [c[m][ch] @ rs32[i] for i, (m, ch) in enumerate(mats)]

        ys = [np.empty((n, p)) for _ in mats]
        for v, parts in map_slots(one, V, workers):
            for i, y in enumerate(parts):
                ys[i][v * L:(v + 1) * L] = y
        _tick()
        return ys

    def adjoint(qs):  # Z = X^T Q: (d, p) per matrix, summed over slots
        qs32 = [q.astype(np.float32) for q in qs]

        def one(v):
            c = slot_channels(v)
            return v, [c[m][ch].T @ qs32[i][v * L:(v + 1) * L] for i, (m, ch) in enumerate(mats)]

        zs = [np.zeros((d, p)) for _ in mats]
        for _, parts in map_slots(one, V, workers):
            for i, z in enumerate(parts):
                zs[i] += z
        _tick()
        return zs

    def _tick():
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    with blas_threads():  # many thin products on a few threads: one BLAS thread each
        qs = [np.linalg.qr(y)[0] for y in sketch(right)]
        for _ in range(int(power_iter)):
            zs = [np.linalg.qr(z)[0] for z in adjoint(qs)]
            qs = [np.linalg.qr(y)[0] for y in sketch(zs)]
        bts = adjoint(qs)  # B^T = X^T Q: (d, p)
    out: dict[int, Encoded] = {}
    arrays: dict[int, dict] = {m: {} for m in models}
    for i, (m, ch) in enumerate(mats):
        ub, s, vt = np.linalg.svd(bts[i].T, full_matrices=False)  # B = Q^T X = ub s vt
        U = qs[i] @ ub[:, :k]
        S = s[:k]
        SxV = vt[:k].T * S
        arrays[m][ch] = (U, S, SxV)
    for m in models:
        store = dtype
        if dtype == "float16" and any(max(np.abs(U).max(initial=0), np.abs(SxV).max(initial=0)) > 6e4
                                      for U, _, SxV in arrays[m].values()):
            log.warning("dfmf model %d: factors overflow float16; writing float32 factors", m)
            store = "float32"
        sd = np.float16 if store == "float16" else np.float32
        a = {}
        for ch, (U, S, SxV) in arrays[m].items():
            a[f"u{ch}"], a[f"s{ch}"], a[f"sxv{ch}"] = U.astype(sd), S.astype(np.float32), SxV.astype(sd)
        params = {"dtype": store, "components": [k] * 3, "rgb_scale": 1.0, "colour_model": m}
        for key, dirs, count in (("view_dir", view_dir, V), ("light_dir", light_dir, L)):
            if dirs is not None:
                dirs = np.asarray(dirs, np.float64)
                if dirs.shape != (count, 3):
                    raise ValueError(f"dfmf: {key} has shape {dirs.shape}, expected ({count}, 3)")
                params[key] = dirs.tolist()
        out[m] = Encoded("dfmf", (V, L, H, W), a, params)
    return out


def default_workers() -> int:
    """Threads for slot passes: the CPUs this process may use, at most 4."""
    return min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def map_slots(fn, count, workers):
    """``fn(v)`` for v in 0..count-1 on ``workers`` threads, results as they complete (bounded queue)."""
    if workers <= 1:
        for v in range(count):
            yield fn(v)
        return
    with ThreadPoolExecutor(workers) as pool:
        pending = []
        for v in range(count):
            pending.append(pool.submit(fn, v))
            if len(pending) >= 2 * workers:  # at most 2 slots per worker in memory
                yield pending.pop(0).result()
        for f in pending:
            yield f.result()

