"""Per-cluster PCA of the ABRDFs (seed 2.7.4): Kambhatla-Leen local PCA.

Each texel's apparent BRDF is one vector of D = V*L*3 values (index
``(view * L + light) * 3 + channel``). Texels are clustered so that each cluster is
well described by its own mean and ``components`` principal directions: starting from
k-means-like seeds, the iteration alternates (1) a PCA per cluster and (2) reassigning
every texel to the cluster whose affine subspace reconstructs it best, until the
assignment is stable or ``iterations`` is reached.

Stored: cluster means (K, D), bases (K, c, D), the label (N,) and weights (N, c) per
texel. The ABRDF matrix (N x D) is held in memory; the encoder refuses stacks above
``max_values`` values with a clear message rather than swapping.
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.compress.codecbase import Encoded, load, store, texel_index
from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["EXACT_SIDE", "ClusterPCA", "local_pca"]


#: a cluster whose smaller side (texels or values) is at most this gets an exact
#: eigendecomposition; above it, a randomized subspace iteration (Halko et al. 2011)
EXACT_SIDE = 768
#: randomized path: extra directions and power iterations
OVERSAMPLE, POWER_ITER = 8, 4


def _cluster_pca(Xk, c, *, seed=0):
    """Mean and up to ``c`` orthonormal principal directions of rows ``Xk`` (n, D).

    The eigenproblem is solved on the smaller side: the n x n Gram matrix when the cluster
    has fewer texels than values, else the D x D covariance. A cluster of an 81 x 81 stack
    at 256^2 has thousands of texels and thousands of values: its top ``c`` directions come
    from a randomized subspace iteration (``POWER_ITER`` passes, deterministic in ``seed``)
    instead of a dense decomposition, whose cost grows with the cube of the smaller side.
    """
    m = Xk.mean(axis=0)
    Xc = Xk - m
    n, D = Xc.shape
    if n <= 1 or c == 0:
        return m, np.zeros((0, D), np.float32)
    if min(n, D) <= EXACT_SIDE or c + OVERSAMPLE >= min(n, D):
        X64 = Xc.astype(np.float64)  # a float32 Gram matrix's rounding (1e-7 of the top) would pass as rank
        ev, E = np.linalg.eigh(X64 @ X64.T if n <= D else X64.T @ X64)
        ev, E = ev[::-1], E[:, ::-1]
        k = int(min(c, np.sum(ev > 1e-10 * max(ev[0], 1e-300))))
        B = E[:, :k].T.astype(np.float32)  # the directions themselves (covariance) ...
        if n <= D:
            B = B @ Xc  # ... or the texels' weights of them (Gram)
    else:
        rng = np.random.default_rng(seed)
        Q = np.linalg.qr(Xc @ rng.standard_normal((D, c + OVERSAMPLE), dtype=np.float32))[0]
        for _ in range(POWER_ITER):
            Q = np.linalg.qr(Xc @ np.linalg.qr(Xc.T @ Q)[0])[0]
        s, Vt = np.linalg.svd((Q.T @ Xc).astype(np.float64), full_matrices=False)[1:]
        k = int(min(c, np.sum(s ** 2 > 1e-10 * max(s[0] ** 2, 1e-300))))
        B = Vt[:k].astype(np.float32)
    B /= np.maximum(np.linalg.norm(B, axis=1, keepdims=True), 1e-30)
    return m, B.astype(np.float32)


def local_pca(X, *, clusters, components, iterations=8, seed=0):
    """Kambhatla-Leen clustering of rows ``X`` (N, D) float32.

    Returns ``labels`` (N,), ``means`` (K, D), ``bases`` (K, c, D) zero-padded, ``weights`` (N, c).
    """
    X = np.asarray(X, np.float32)
    N, D = X.shape
    K = int(min(clusters, N))
    rng = np.random.default_rng(seed)
    # seeds: farthest-point (k-means++ style, deterministic rng), then one Euclidean assignment
    centres = [X[rng.integers(N)]]
    d2 = np.sum((X - centres[0]) ** 2, axis=1)
    for _ in range(1, K):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centres.append(X[rng.choice(N, p=p)])
        d2 = np.minimum(d2, np.sum((X - centres[-1]) ** 2, axis=1))
    C = np.stack(centres)
    labels = np.argmin((X ** 2).sum(1)[:, None] - 2 * X @ C.T + (C ** 2).sum(1)[None], axis=1)
    x2 = np.einsum("nd,nd->n", X, X, dtype=np.float64)
    for it in range(iterations):
        means = np.zeros((K, D), np.float32)
        bases = np.zeros((K, components, D), np.float32)
        for k in range(K):
            idx = np.flatnonzero(labels == k)
            if len(idx) == 0:  # an empty cluster restarts at a random texel
                idx = np.array([int(rng.integers(N))])
            m, B = _cluster_pca(X[idx], components, seed=seed * 1009 + k)
            means[k], bases[k, :len(B)] = m, B
        # squared residual of x in cluster k: |x - m|^2 - |B (x - m)|^2
        XM = X @ means.T  # (N, K)
        XB = (X @ bases.reshape(K * components, D).T).reshape(N, K, components)
        MB = np.einsum("kd,kcd->kc", means, bases)
        proj = XB - MB[None]
        err = x2[:, None] - 2 * XM + (means.astype(np.float64) ** 2).sum(1)[None] - (proj ** 2).sum(2)
        new = np.argmin(err, axis=1)
        changed = int(np.sum(new != labels))
        labels = new
        log.debug("local PCA iteration %d: %d texels changed cluster", it, changed)
        if changed == 0:
            break
    weights = proj[np.arange(N), labels]
    return labels.astype(np.int32), means, bases, weights.astype(np.float32)


class ClusterPCA:
    """Per-cluster PCA codec. Options: ``clusters`` (32), ``components`` per cluster (8), ``dtype``."""

    name = "clusterpca"

    max_values = 400 * 2**20

    def encode(self, src, *, components=8, clusters=32, iterations=8, dtype="float16", seed=0) -> Encoded:
        V, L, H, W = src.V, src.L, src.H, src.W
        N, D = H * W, V * L * 3
        if N * D > self.max_values:
            raise ConfigError(f"{src.name}: clusterpca holds the ABRDF matrix in memory; {N} texels x {D} "
                             f"values is above its limit of {self.max_values} (use a smaller stack)")
        X = np.empty((N, D), np.float32)
        for v in range(V):
            slot = src.view_slot(v).reshape(L, N, 3).transpose(1, 0, 2)  # (N, L, 3)
            X[:, v * L * 3:(v + 1) * L * 3] = slot.reshape(N, L * 3)
        labels, means, bases, weights = local_pca(X, clusters=clusters, components=int(components),
                                                  iterations=iterations, seed=seed)
        arrays = {"labels": labels}
        store(arrays, "means", means, dtype, axis=1)
        store(arrays, "bases", bases.reshape(-1, D), dtype, axis=1)
        store(arrays, "weights", weights, dtype, axis=0)
        return Encoded("clusterpca", (V, L, H, W), arrays,
                       {"dtype": dtype, "components": int(components), "clusters": int(len(means))})

    class Decoder:
        def __init__(self, enc: Encoded):
            self.shape = V, L, H, W = tuple(enc.shape)
            self.labels = np.asarray(enc.arrays["labels"], np.int64)
            self.means = load(enc.arrays, "means")
            K, D = self.means.shape
            c = int(enc.params["components"])
            self.bases = load(enc.arrays, "bases").reshape(K, c, D)
            self.weights = load(enc.arrays, "weights")
            if D != V * L * 3 or self.labels.shape != (H * W,) or self.weights.shape != (H * W, c) \
                    or self.labels.min(initial=0) < 0 or self.labels.max(initial=0) >= K:
                raise ValueError("clusterpca: array shapes or labels do not match the BTF size")

        def texture(self, v: int, l: int) -> np.ndarray:
            V, L, H, W = self.shape
            d = slice((v * L + l) * 3, (v * L + l) * 3 + 3)
            m = self.means[:, d][self.labels]  # (N, 3)
            b = self.bases[:, :, d][self.labels]  # (N, c, 3)
            return (m + np.einsum("nc,ncx->nx", self.weights, b)).reshape(H, W, 3).astype(np.float32)

        def texels(self, v, l, t) -> np.ndarray:
            V, L, H, W = self.shape
            t = texel_index(t, H, W)
            base = ((np.asarray(v, np.int64) * L + np.asarray(l, np.int64)) * 3)[:, None] + np.arange(3)
            k = self.labels[t]
            m = self.means[k[:, None], base]
            b = self.bases[k[:, None, None], np.arange(self.bases.shape[1])[None, :, None], base[:, None, :]]
            return (m + np.einsum("nc,ncx->nx", self.weights[t], b)).astype(np.float32)
