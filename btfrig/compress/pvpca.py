"""Per-view PCA (seed eq. 5.1): one PCA per view slot over its L light images, mean included.

For view slot ``v`` with data matrix ``X_v`` (L x D, D = H*W*3) the codec stores the
mean image ``m_v`` (D), ``c_v`` orthonormal eigen-textures ``C_v`` (c_v x D) and the
weights ``W_v = (X_v - m_v) C_v^T`` (L x c_v); a shot is ``m_v + W_v[l] @ C_v``.

The PCA is computed from the L x L Gram matrix of the centred slot (float32, or
accumulated in float64 when the wanted components span many decades, as HDR data
does), diagonalized with ``eigh`` and back-projected
to the texel space, which is about 30x faster than an SVD of the L x D matrix and
gives the same subspace (tests compare with ``numpy.linalg.svd``).

Streaming: :meth:`PerViewPCA.encode_into` (through :func:`stream_slots`) writes each view slot to a
:class:`~btfrig.compress.btfstream.BTFStreamWriter` as soon as it is done, so encoding the seed's
81 view slots at 1024^2 (8 GB of eigen-textures) holds one slot's working set; a file read
lazily (memory-mapped mean and eigen-textures) decodes per slot and per texel.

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

__all__ = ["PerViewPCA", "slot_pca", "slot_pca_svd", "pack_slots", "stream_slots"]

LOG_EPS = 1e-5
_BLOCK = 1 << 16  # columns per float64 Gram block (bounds the float64 copy to L*64k values)
F64_BELOW = 1e-4  # recompute the Gram in float64 when a wanted eigenvalue is below this x the first


def slot_pca(X, *, components=None, error_target=None, overwrite=False):
    """PCA of one slot ``X`` (L, D) float32 via its L x L Gram matrix.

    The Gram matrix is computed in float32 and, when any wanted eigenvalue is below
    ``F64_BELOW`` times the first (large dynamic range, or an error target that needs the
    tail), accumulated again in float64 blocks. ``overwrite=True`` centres a float32 ``X`` in
    place (the caller's array is then the centred data) instead of in a copy: one slot at the
    seed's 1024^2 is 1 GB in float32.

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
    if overwrite and X.flags.writeable:
        Xc = X
        Xc -= mean.astype(np.float32)  # the same float32 values as X - mean, without a second slot
    else:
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
    comps = P if keep.all() else P[keep]
    comps /= norms[keep]  # in place: one (c, D) float32 array, not three
    del P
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
    return Encoded("pvpca", (V, L, H, W), arrays, _params(dtype, transform, components, error_target))


def stream_slots(sink, shape, slots, *, dtype="float16", transform="linear", components=None,
                 error_target=None) -> None:
    """:func:`pack_slots` into a sink: the same arrays, each slot written as it arrives.

    ``sink`` has ``begin(params, arrays)``, ``write(name, rows)`` and ``put(name, array)``
    (:class:`~btfrig.compress.btfstream.BTFStreamWriter`); ``slots`` yields ``(mean (D,),
    comps (c, D), weights (L, c))`` per view slot in order. Each slot's mean row and quantized
    eigen-textures are written at once; only the weights and the scales (V x L x c values) are
    held until the end.
    """
    V, L, H, W = shape
    D = H * W * 3
    quantize(np.zeros(1, np.float32), dtype)  # refuses an unknown storage dtype before any slot is read
    scaled = dtype != "float32"
    arrays = {"ncomp": ("int32", (V,)), "mean": (dtype, (V, D))}
    if scaled:
        arrays["mean.scale"] = ("float32", (V, 1))
    arrays.update({"comps": (dtype, (None, D)), "weights": (dtype, (L, None))})
    if scaled:
        arrays.update({"comps.scale": ("float32", (None, 1)), "weights.scale": ("float32", (1, None))})
    sink.begin(_params(dtype, transform, components, error_target), arrays)
    ncomp, mscale, weights, cscale, wscale = [], [], [], [], []
    for m, C, Wt in slots:
        qm, sm = quantize(np.asarray(m)[None], dtype, axis=1)
        sink.write("mean", qm)
        qc, sc = quantize(C, dtype, axis=1)
        del C
        sink.write("comps", qc)
        qw, sw = quantize(Wt, dtype, axis=0)
        weights.append(qw)
        ncomp.append(len(qc))
        if scaled:
            mscale.append(np.atleast_1d(sm))
            cscale.append(sc)
            wscale.append(sw)
        log.debug("pvpca: view slot %d/%d: %d components", len(ncomp), V, len(qc))
    if len(ncomp) != V:
        raise ValueError(f"pvpca: {len(ncomp)} slots for {V} views")
    sink.put("ncomp", np.asarray(ncomp, np.int32))
    sink.put("weights", np.concatenate(weights, axis=1))
    if scaled:
        sink.put("mean.scale", np.concatenate(mscale).reshape(V, 1))
        sink.put("comps.scale", np.concatenate(cscale).reshape(-1, 1))
        sink.put("weights.scale", np.concatenate(wscale, axis=1).reshape(1, -1))
    log.info("pvpca: %d slots streamed, components per slot %d..%d", V, min(ncomp), max(ncomp))


def _params(dtype, transform, components, error_target) -> dict:
    return {"dtype": dtype, "transform": transform, "components": components, "error_target": error_target}


def _slot_factors(src, *, components, error_target, transform):
    """``(mean, comps, weights)`` of each view slot of ``src`` in order, one slot in memory at a time.

    ``transform="log"`` fits ``log(max(X, 0) + LOG_EPS)``, computed in place on the slot's own float32
    copy; the slot is centred in place too (``slot_pca(overwrite=True)``).
    """
    if transform not in ("linear", "log"):
        raise ConfigError(f"pvpca: transform must be 'linear' or 'log', not {transform!r}")

    def slots():
        for v in range(src.V):
            X = np.asarray(src.view_slot(v), np.float32)
            if not X.flags.owndata or not X.flags.writeable:  # a view of the caller's data: work on a copy
                X = X.copy()
            X = X.reshape(src.L, -1)
            if transform == "log":
                np.clip(X, 0, None, out=X)
                X += np.float32(LOG_EPS)
                np.log(X, out=X)
            res = slot_pca(X, components=components, error_target=error_target, overwrite=True)[:3]
            del X  # the centred slot goes before the next one is read (a generator frame keeps locals)
            yield res
    return slots()


class PerViewPCA:
    """Per-view PCA codec (see module docstring)."""

    name = "pvpca"

    def encode(self, src, *, components=16, error_target=None, dtype="float16", transform="linear") -> Encoded:
        V, L, H, W = src.V, src.L, src.H, src.W
        slots = _slot_factors(src, components=components, error_target=error_target, transform=transform)
        return pack_slots((V, L, H, W), slots, dtype=dtype, transform=transform,
                          components=components, error_target=error_target)

    def encode_into(self, src, sink, *, components=16, error_target=None, dtype="float16",
                    transform="linear") -> None:
        """:meth:`encode` streamed into ``sink`` (a :class:`~btfrig.compress.btfstream.BTFStreamWriter`).

        The same arrays, bit for bit, as :meth:`encode`; each view slot goes to the sink as soon as
        it is done (:func:`stream_slots`), so the memory held is one slot's working set (its float32
        light images, centred in place, and its eigen-textures) plus the weights and scales
        (V x L x c values), whatever the number of view slots.
        """
        V, L, H, W = src.V, src.L, src.H, src.W
        slots = _slot_factors(src, components=components, error_target=error_target, transform=transform)
        stream_slots(sink, (V, L, H, W), slots, dtype=dtype, transform=transform, components=components,
                     error_target=error_target)

    class Decoder:
        def __init__(self, enc: Encoded):
            self.shape = V, L, H, W = tuple(enc.shape)
            a = enc.arrays
            self.ncomp = np.asarray(a["ncomp"], np.int64)
            if self.ncomp.shape != (V,) or self.ncomp.min(initial=0) < 0:
                raise ValueError(f"pvpca: ncomp must be ({V},) counts >= 0, got shape {self.ncomp.shape}")
            self.offs = np.concatenate([[0], np.cumsum(self.ncomp)])
            # a file read lazily (btffile.read_btf) maps its large arrays: the mean images and the
            # eigen-textures stay in the file and are read per view slot / per texel, never whole
            self.lazy = isinstance(a["comps"], np.memmap) or isinstance(a["mean"], np.memmap)
            if self.lazy:
                self._mean_q = np.asarray(a["mean"]).reshape(V, H * W, 3)
                ms = a.get("mean.scale")
                self._mean_s = None if ms is None else np.asarray(ms, np.float32).reshape(V, 1, 1)
                if self._mean_q.dtype.kind not in "fi" or (ms is not None and np.shape(ms) != (V, 1)):
                    raise ValueError("pvpca: mean and mean.scale do not match")
                self.mean = None
            else:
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

        def _mean_at(self, v, t=None) -> np.ndarray:
            """Mean image(s) of view slot(s) ``v`` ((H*W, 3), or at texels ``t``: (N, 3)) as float32."""
            if self.mean is not None:
                return self.mean[v] if t is None else self.mean[v, t]
            q = self._mean_q[v] if t is None else self._mean_q[v, t]
            x = np.asarray(q, np.float32)
            if self._mean_s is not None:
                x = x * (self._mean_s[v] if t is None else self._mean_s[v, 0])
            return x

        def texture(self, v: int, l: int) -> np.ndarray:
            V, L, H, W = self.shape
            o0, o1 = self.offs[v], self.offs[v + 1]
            x = self._mean_at(v) + np.tensordot(self.weights[l, o0:o1], self.comps[o0:o1].astype(np.float32),
                                                axes=1)
            return self._out(x).reshape(H, W, 3).astype(np.float32)

        def view_slot(self, v: int) -> np.ndarray:
            """Every light of view slot ``v``: (L, H, W, 3) float32, one product for the slot."""
            V, L, H, W = self.shape
            o0, o1 = self.offs[v], self.offs[v + 1]
            x = self._mean_at(v).reshape(1, -1) + self.weights[:, o0:o1] @ np.asarray(
                self.comps[o0:o1], np.float32).reshape(o1 - o0, H * W * 3)  # 0 components: the mean
            return self._out(x).reshape(L, H, W, 3).astype(np.float32, copy=False)

        def texels(self, v, l, t) -> np.ndarray:
            v = np.asarray(v, np.int64)
            l = np.asarray(l, np.int64)
            t = texel_index(t, self.shape[2], self.shape[3])
            cmax = int(self.ncomp.max()) if len(self.ncomp) else 0
            out = self._mean_at(v, t)
            if cmax:
                k = np.arange(cmax)
                idx = self.offs[v][:, None] + k
                mask = k < self.ncomp[v][:, None]
                idx = np.where(mask, idx, 0)
                w = np.where(mask, self.weights[l[:, None], idx], 0.0)
                if self.lazy:  # read only the texels asked for from the mapped file (a copy would be all of it)
                    ct = self.comps[idx, t[:, None]]
                else:
                    if self._comps_t is None:
                        self._comps_t = np.ascontiguousarray(self.comps.transpose(1, 0, 2))
                    ct = self._comps_t[t[:, None], idx]
                out = out + np.einsum("nk,nkc->nc", w, np.asarray(ct, np.float32))
            return self._out(out).astype(np.float32)
