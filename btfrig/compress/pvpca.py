"""Per-view PCA (seed eq. 5.1): one PCA per view slot over its L light images, mean included.

For view slot ``v`` with data matrix ``X_v`` (L x D, D = H*W*3) the codec stores the
mean image ``m_v`` (D), ``c_v`` orthonormal eigen-textures ``C_v`` (c_v x D) and the
weights ``W_v = (X_v - m_v) C_v^T`` (L x c_v); a shot is ``m_v + W_v[l] @ C_v``.

The PCA is computed from the L x L Gram matrix of the centred slot (float32, or
accumulated in float64 when the wanted components span many decades, as HDR data
does), diagonalized with ``eigh`` and back-projected
to the texel space, which is about 30x faster than an SVD of the L x D matrix and
gives the same subspace (tests compare with ``numpy.linalg.svd``).

Options: ``components`` (max count), ``error_target`` (RMSE per value, reflectance
units, per slot: "model only what the data requires"), ``dtype`` ("float16" |
"float32" storage; float16 is scaled per row so it cannot overflow) and
``transform`` ("linear" | "log": PCA of ``log(x + eps)``, for HDR data spanning
decades, where relative error matters).
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.compress.codecbase import Encoded, choose_components, load, quantize, store, texel_index
from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["PerViewPCA", "slot_pca", "slot_pca_svd"]

LOG_EPS = 1e-5
_BLOCK = 1 << 16  # columns per float64 Gram block (bounds the float64 copy to L*64k values)
F64_BELOW = 1e-4  # recompute the Gram in float64 when a wanted eigenvalue is below this x the first


def slot_pca(X, *, components=None, error_target=None):
    """PCA of one slot ``X`` (L, D) float32 via its L x L Gram matrix.

    The Gram matrix is computed in float32 and, when any wanted eigenvalue is below
    ``F64_BELOW`` times the first (large dynamic range, or an error target that needs the
    tail), accumulated again in float64 blocks.

    Returns
    -------
    mean : (D,) float32
    comps : (c, D) float32, orthonormal rows (eigen-textures)
    weights : (L, c) float32
    eigvals : (L,) float64, descending (energies of the centred data)
    """
    X = np.asarray(X, np.float32)
    L, D = X.shape
    mean = X.mean(axis=0, dtype=np.float64)
    Xc = X - mean.astype(np.float32)
    # float32 Gram first (one sgemm); accumulate in float64 when the components asked for are
    # small next to the first (HDR slots), where float32 rounding would distort them
    ev, E = np.linalg.eigh((Xc @ Xc.T).astype(np.float64))
    ev, E = ev[::-1], E[:, ::-1]
    want = L if components is None or error_target is not None else min(int(components), L)
    if ev[0] > 0 and ev[want - 1] < F64_BELOW * ev[0]:
        G = np.zeros((L, L), np.float64)
        for j in range(0, D, _BLOCK):
            b = Xc[:, j:j + _BLOCK].astype(np.float64)
            G += b @ b.T
        ev, E = np.linalg.eigh(G)
        ev, E = ev[::-1], E[:, ::-1]
    c = choose_components(ev, n_values=L * D, components=components, error_target=error_target)
    if c == 0:
        return mean.astype(np.float32), np.zeros((0, D), np.float32), np.zeros((L, 0), np.float32), ev
    P = (E[:, :c].T.astype(np.float32) @ Xc)  # (c, D), rows have norm sqrt(ev)
    norms = np.linalg.norm(P, axis=1, keepdims=True)
    keep = norms[:, 0] > 0
    comps = (P[keep] / norms[keep]).astype(np.float32)
    # symmetric re-orthonormalization (same subspace): removes the float32-Gram round-off
    w, Q = np.linalg.eigh((comps @ comps.T).astype(np.float64))
    if w.min() > 1e-6:
        comps = ((Q / np.sqrt(w)) @ Q.T).astype(np.float32) @ comps
    weights = (Xc @ comps.T).astype(np.float32)  # exact projection onto the kept subspace
    return mean.astype(np.float32), comps, weights, ev


def slot_pca_svd(X, *, components):
    """Reference: the same PCA with a plain full ``numpy.linalg.svd`` (slow; tests and benchmarks)."""
    X = np.asarray(X, np.float32)
    mean = X.mean(axis=0)
    U, S, Vt = np.linalg.svd(X - mean, full_matrices=False)
    c = min(int(components), int(np.sum(S > 1e-6 * S[0])) if S[0] > 0 else 0)
    return mean, Vt[:c], U[:, :c] * S[:c], S ** 2


def pack_slots(shape, slots, *, dtype="float16", transform="linear", components=None,
               error_target=None) -> Encoded:
    """The ``pvpca`` :class:`Encoded` from per-slot PCA results, in view-slot order.

    ``slots`` yields ``(mean (D,), comps (c, D), weights (L, c))`` per view slot, as
    :func:`slot_pca` returns them; ``shape`` is ``(V, L, H, W)``. Each slot is quantized as it
    arrives (per-row / per-column scales, as :func:`store` would), so no float32 concatenation
    of all eigen-textures is ever held. Shared by :class:`PerViewPCA` and the Dask batch,
    which computes the slots on workers.
    """
    V, L, H, W = shape
    means, comps, weights, cs, ws = [], [], [], [], []
    ncomp: list[int] = []
    for m, C, Wt in slots:
        qc, sc = quantize(C, dtype, axis=1)
        qw, sw = quantize(Wt, dtype, axis=0)
        means.append(m)
        comps.append(qc)
        weights.append(qw)
        cs.append(sc)
        ws.append(sw)
        ncomp.append(len(C))
    if len(ncomp) != V:
        raise ValueError(f"pvpca: {len(ncomp)} slots for {V} views")
    counts = np.asarray(ncomp, np.int32)
    arrays = {"ncomp": counts}
    store(arrays, "mean", np.stack(means), dtype, axis=1)
    arrays["comps"] = np.concatenate(comps)
    arrays["weights"] = np.concatenate(weights, axis=1)
    if dtype != "float32":
        arrays["comps.scale"] = np.concatenate(cs).reshape(-1, 1)
        arrays["weights.scale"] = np.concatenate(ws, axis=1).reshape(1, -1)
    log.info("pvpca: %d slots, components per slot %d..%d", V, counts.min(), counts.max())
    return Encoded("pvpca", (V, L, H, W), arrays,
                   {"dtype": dtype, "transform": transform, "components": components,
                    "error_target": error_target})


class PerViewPCA:
    """Per-view PCA codec (see module docstring)."""

    name = "pvpca"

    def encode(self, src, *, components=16, error_target=None, dtype="float16", transform="linear") -> Encoded:
        if transform not in ("linear", "log"):
            raise ConfigError(f"pvpca: transform must be 'linear' or 'log', not {transform!r}")
        V, L, H, W = src.V, src.L, src.H, src.W

        def slots():
            for v in range(V):
                X = src.view_slot(v).reshape(L, -1)
                if transform == "log":
                    X = np.log(np.clip(X, 0, None) + LOG_EPS)
                yield slot_pca(X, components=components, error_target=error_target)[:3]

        return pack_slots((V, L, H, W), slots(), dtype=dtype, transform=transform,
                          components=components, error_target=error_target)

    class Decoder:
        def __init__(self, enc: Encoded):
            self.shape = V, L, H, W = tuple(enc.shape)
            a = enc.arrays
            self.ncomp = np.asarray(a["ncomp"], np.int64)
            if self.ncomp.shape != (V,) or self.ncomp.min(initial=0) < 0:
                raise ValueError(f"pvpca: ncomp must be ({V},) counts >= 0, got shape {self.ncomp.shape}")
            self.offs = np.concatenate([[0], np.cumsum(self.ncomp)])
            self.mean = load(a, "mean").reshape(V, H * W, 3)
            C = np.asarray(a["comps"])
            if C.shape != (self.offs[-1], H * W * 3):
                raise ValueError(f"pvpca: comps have shape {C.shape}, expected ({self.offs[-1]}, {H * W * 3})")
            # kept in the stored dtype (float16 files stay half the size in memory); the
            # per-component storage scale is folded into the weights instead. Texel queries use
            # a texel-major copy (H*W, components, 3), built on first use, so that one query
            # reads one contiguous run
            self.comps = C.reshape(-1, H * W, 3)
            self._comps_t: np.ndarray | None = None
            sc = a.get("comps.scale")
            self.cscale = np.ones(len(C), np.float32) if sc is None else np.asarray(sc, np.float32).reshape(-1)
            self.weights = load(a, "weights") * self.cscale[None, :]
            if self.weights.shape != (L, self.offs[-1]):
                raise ValueError("pvpca: weights do not match ncomp")
            self.log = enc.params.get("transform") == "log"

        def _out(self, x):
            return np.exp(x) - LOG_EPS if self.log else x

        def texture(self, v: int, l: int) -> np.ndarray:
            V, L, H, W = self.shape
            o0, o1 = self.offs[v], self.offs[v + 1]
            x = self.mean[v] + np.tensordot(self.weights[l, o0:o1], self.comps[o0:o1].astype(np.float32), axes=1)
            return self._out(x).reshape(H, W, 3).astype(np.float32)

        def texels(self, v, l, t) -> np.ndarray:
            v = np.asarray(v, np.int64)
            l = np.asarray(l, np.int64)
            t = texel_index(t, self.shape[2], self.shape[3])
            cmax = int(self.ncomp.max()) if len(self.ncomp) else 0
            out = self.mean[v, t]
            if cmax:
                k = np.arange(cmax)
                idx = self.offs[v][:, None] + k
                mask = k < self.ncomp[v][:, None]
                idx = np.where(mask, idx, 0)
                w = np.where(mask, self.weights[l[:, None], idx], 0.0)
                if self._comps_t is None:
                    self._comps_t = np.ascontiguousarray(self.comps.transpose(1, 0, 2))
                comps_t = self._comps_t
                out = out + np.einsum("nk,nkc->nc", w, comps_t[t[:, None], idx].astype(np.float32))
            return self._out(out).astype(np.float32)
