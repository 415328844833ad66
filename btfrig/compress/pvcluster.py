"""Per-view clustered PCA: a Kambhatla-Leen local PCA inside every view slot.

Per-view PCA (:mod:`btfrig.compress.pvpca`) spends its bytes on eigen-textures: c
full images per view slot. Within one view slot, however, texels with the same
local geometry (thread crest, flank, gap...) answer the 81 lights alike. This codec
treats each texel's light response in view slot ``v`` (L*3 values, index
``light * 3 + channel``) as one vector, clusters the texels of the slot into
``clusters`` groups and keeps a mean plus ``components`` principal directions per
group (seed 2.7.4, applied per view as in seed 5.4). Stored per slot: K means and
K*c basis vectors of L*3 values, and per texel one label (uint8/uint16) and c weights.

With K=32, c=4 and int8 weights the per-texel cost is 5 bytes instead of
(c_pvpca + 1) * 6 bytes per texel for per-view PCA, and the cluster bases are tiny.
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.compress.clusterpca import local_pca
from btfrig.compress.codecbase import Encoded, load, store, texel_index

log = logging.getLogger(__name__)

__all__ = ["PerViewClusterPCA"]


class PerViewClusterPCA:
    """Options: ``clusters`` per slot (32), ``components`` per cluster (4), ``iterations`` (6),
    ``dtype`` of means and bases, ``weight_dtype`` of the per-texel weights ("int8" default)."""

    name = "pvcluster"

    def encode(self, src, *, components=4, clusters=32, iterations=6, dtype="float16",
               weight_dtype="int8", seed=0) -> Encoded:
        V, L, H, W = src.V, src.L, src.H, src.W
        N, D = H * W, L * 3
        K = int(min(clusters, N))
        c = int(components)
        labels = np.empty((V, N), np.uint8 if K <= 256 else np.uint16)
        means = np.zeros((V, K, D), np.float32)
        bases = np.zeros((V, K, c, D), np.float32)
        weights = np.zeros((V, N, c), np.float32)
        for v in range(V):
            A = src.view_slot(v).reshape(L, N, 3).transpose(1, 0, 2).reshape(N, D)
            lab, M, B, Wt = local_pca(A, clusters=K, components=c, iterations=iterations, seed=seed + v)
            labels[v], means[v, :len(M)], bases[v, :len(M), :B.shape[1]], weights[v] = lab, M, B, Wt
        arrays = {"labels": labels}
        store(arrays, "means", means.reshape(V * K, D), dtype, axis=1)
        store(arrays, "bases", bases.reshape(V * K * c, D), dtype, axis=1)
        store(arrays, "weights", weights.reshape(V * N, c), weight_dtype or dtype, axis=0)
        return Encoded("pvcluster", (V, L, H, W), arrays,
                       {"dtype": dtype, "weight_dtype": weight_dtype or dtype, "components": c, "clusters": K,
                        "iterations": iterations})

    class Decoder:
        def __init__(self, enc: Encoded):
            self.shape = V, L, H, W = tuple(enc.shape)
            K, c = int(enc.params["clusters"]), int(enc.params["components"])
            N, D = H * W, L * 3
            self.labels = np.asarray(enc.arrays["labels"], np.int64)
            if self.labels.shape != (V, N) or self.labels.min(initial=0) < 0 or self.labels.max(initial=0) >= K:
                raise ValueError("pvcluster: labels do not match the BTF size or the cluster count")
            self.means = load(enc.arrays, "means").reshape(V, K, L, 3)
            self.bases = load(enc.arrays, "bases").reshape(V, K, c, L, 3)
            self.weights = load(enc.arrays, "weights").reshape(V, N, c)

        def texture(self, v: int, l: int) -> np.ndarray:
            V, L, H, W = self.shape
            lab = self.labels[v]
            x = self.means[v, lab, l] + np.einsum("nc,ncx->nx", self.weights[v], self.bases[v, lab, :, l])
            return x.reshape(H, W, 3).astype(np.float32)

        def texels(self, v, l, t) -> np.ndarray:
            V, L, H, W = self.shape
            v = np.asarray(v, np.int64)
            l = np.asarray(l, np.int64)
            t = texel_index(t, H, W)
            k = self.labels[v, t]
            x = self.means[v, k, l] + np.einsum("nc,ncx->nx", self.weights[v, t], self.bases[v, k, :, l])
            return x.astype(np.float32)
