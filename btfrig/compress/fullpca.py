"""Full-matrix PCA: one PCA over all V*L images of the stack (seed 2.1.10).

The data matrix has one row per shot (V*L rows) and one column per texel value
(D = H*W*3). Small stacks are factorized exactly in memory (Gram matrix of the shorter
side, float64, ``eigh``); large ones out of core with Dask: the zarr store is read as a
lazy ``dask.array`` (one chunk per view slot) and factorized with
``dask.array.linalg.svd_compressed`` (randomized, 2 power iterations), so the matrix
never has to fit in memory.
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.compress.codecbase import Encoded, choose_components, load, store, texel_index

log = logging.getLogger(__name__)

__all__ = ["FullPCA", "truncated_svd", "IN_MEMORY_LIMIT"]

IN_MEMORY_LIMIT = 512 * 2**20  # matrix values (2 GiB of float32) factorized in memory
EXACT_SIDE = 2048  # exact Gram factorization when the shorter side is at most this


def _exact(X, *, components, error_target, center):
    """Exact truncated SVD of an in-memory matrix via the Gram matrix of its shorter side."""
    X = np.asarray(X, np.float64)
    mean = X.mean(axis=0) if center else None
    Xc = X - mean if center else X
    n, d = Xc.shape
    if n <= d:
        ev, E = np.linalg.eigh(Xc @ Xc.T)
    else:
        ev, E = np.linalg.eigh(Xc.T @ Xc)
    ev, E = np.clip(ev[::-1], 0, None), E[:, ::-1]
    k = choose_components(ev, n_values=n * d, components=components, error_target=error_target)
    if n <= d:
        U = E[:, :k]
        P = U.T @ Xc  # (k, d) = S Vt
    else:
        P = E[:, :k].T  # Vt
        U = None
    norms = np.linalg.norm(P, axis=1) if U is not None else np.ones(k)
    Vt = P / np.where(norms > 0, norms, 1)[:, None]
    US = Xc @ Vt.T
    return mean, US, Vt


def _randomized(X, *, components, error_target, center, power_iter=3, oversample=16, seed=0):
    """Randomized truncated SVD (Halko et al. 2011) of an in-memory float32 matrix."""
    X = np.asarray(X, np.float32)
    n, d = X.shape
    mean = X.mean(axis=0, dtype=np.float64).astype(np.float32) if center else None
    Xc = X - mean if center else X
    k = int(min(components or min(n, d), n, d))
    p = min(k + oversample, n, d)
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(Xc @ rng.standard_normal((d, p)).astype(np.float32))
    for _ in range(power_iter):
        Z, _ = np.linalg.qr(Xc.T @ Q)
        Q, _ = np.linalg.qr(Xc @ Z)
    Ub, S, Vt = np.linalg.svd(Q.T @ Xc, full_matrices=False)
    ev = S.astype(np.float64) ** 2
    total = float(np.einsum("ij,ij->", Xc, Xc, dtype=np.float64))
    kk = min(k, choose_components(np.concatenate([ev, [max(total - ev.sum(), 0.0)]]), n_values=n * d,
                                  components=k, error_target=error_target))
    US = (Q @ Ub[:, :kk]) * S[:kk]
    return mean, US.astype(np.float32), Vt[:kk].astype(np.float32)


def truncated_svd(X, *, components, error_target=None, center=True, out_of_core=None):
    """Rank-``components`` factorization ``X ~ mean + US @ Vt`` of a (n, d) matrix.

    Small matrices are factorized exactly (Gram + ``eigh``), medium ones with an
    in-memory randomized SVD (3 power iterations), large ones (or ``out_of_core=True``)
    with ``dask.array.linalg.svd_compressed``.

    Parameters
    ----------
    X : ndarray or dask.array
        The data matrix, float32.
    center : bool
        Subtract the column mean first (PCA) or not (plain SVD, as in DFMF).
    out_of_core : bool or None
        Force the Dask path (True) or an in-memory path (False); None picks by size.

    Returns
    -------
    mean : (d,) float32 or None; US : (n, k) float32; Vt : (k, d) float32, orthonormal rows.
    """
    import dask.array as da  # noqa: PLC0415

    n, d = X.shape
    if out_of_core is None:
        out_of_core = n * d > IN_MEMORY_LIMIT
    if not out_of_core:
        Xn = X.compute() if isinstance(X, da.Array) else np.asarray(X)
        if min(n, d) <= EXACT_SIDE:
            mean, US, Vt = _exact(Xn, components=components, error_target=error_target, center=center)
            return (None if mean is None else mean.astype(np.float32)), US.astype(np.float32), Vt.astype(np.float32)
        return _randomized(Xn, components=components, error_target=error_target, center=center)
    Xd = X if isinstance(X, da.Array) else da.from_array(np.asarray(X), chunks=(max(1, n // 8), d))
    Xd = Xd.rechunk({1: d})
    mean = Xd.mean(axis=0) if center else None
    Xc = Xd - mean if center else Xd
    k = int(min(components or min(n, d), n, d))
    U, S, Vt = da.linalg.svd_compressed(Xc, k=k, n_power_iter=2, seed=0, compute=False)
    total = (Xc ** 2).sum()
    mean_c, U, S, Vt, total = da.compute(mean if center else da.zeros(1), U, S, Vt, total)
    ev = S.astype(np.float64) ** 2
    # eigenvalues beyond k are unknown: put the remaining energy in one tail value
    tail = max(float(total) - ev.sum(), 0.0)
    kk = min(k, choose_components(np.concatenate([ev, [tail]]), n_values=n * d, components=k,
                                  error_target=error_target))
    log.info("out-of-core truncated SVD: %d x %d, k=%d", n, d, kk)
    return ((np.asarray(mean_c, np.float32) if center else None), (U[:, :kk] * S[:kk]).astype(np.float32),
            Vt[:kk].astype(np.float32))


class FullPCA:
    """Full-matrix PCA codec (see module docstring). Options as :class:`PerViewPCA`, plus ``out_of_core``."""

    name = "fullpca"

    def encode(self, src, *, components=16, error_target=None, dtype="float16", out_of_core=None) -> Encoded:
        V, L, H, W = src.V, src.L, src.H, src.W
        if out_of_core or (out_of_core is None and V * L * H * W * 3 > IN_MEMORY_LIMIT):
            src.check_finite()
            X = src.dask().reshape(V * L, H * W * 3)
        else:
            X = np.concatenate([src.view_slot(v).reshape(L, -1) for v in range(V)])
        mean, US, Vt = truncated_svd(X, components=components, error_target=error_target, center=True,
                                     out_of_core=out_of_core)
        arrays: dict[str, np.ndarray] = {}
        store(arrays, "mean", mean, dtype)
        store(arrays, "comps", Vt, dtype, axis=1)
        store(arrays, "weights", US, dtype, axis=0)
        return Encoded("fullpca", (V, L, H, W), arrays,
                       {"dtype": dtype, "components": components, "error_target": error_target})

    class Decoder:
        def __init__(self, enc: Encoded):
            self.shape = V, L, H, W = tuple(enc.shape)
            self.mean = load(enc.arrays, "mean").reshape(H * W, 3)
            self.comps = load(enc.arrays, "comps").reshape(-1, H * W, 3)
            self.weights = load(enc.arrays, "weights")
            if self.weights.shape != (V * L, len(self.comps)):
                raise ValueError(f"fullpca: weights have shape {self.weights.shape}, "
                                 f"expected ({V * L}, {len(self.comps)})")

        def texture(self, v: int, l: int) -> np.ndarray:
            V, L, H, W = self.shape
            x = self.mean + np.tensordot(self.weights[v * L + l], self.comps, axes=1)
            return x.reshape(H, W, 3).astype(np.float32)

        def texels(self, v, l, t) -> np.ndarray:
            V, L, H, W = self.shape
            t = texel_index(t, H, W)
            w = self.weights[np.asarray(v, np.int64) * L + np.asarray(l, np.int64)]  # (N, k)
            return (self.mean[t] + np.einsum("nk,knc->nc", w, self.comps[:, t])).astype(np.float32)
