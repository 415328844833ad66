"""Kambhatla-Leen local PCA: planted affine subspaces are found; both cluster codecs use it."""

import numpy as np

from btfrig.compress.clusterpca import local_pca


def test_recovers_planted_clusters():
    rng = np.random.default_rng(0)
    K, c, D, n = 4, 2, 60, 80
    X, truth = [], []
    for k in range(K):
        mean = rng.normal(0, 5, D)
        basis = np.linalg.qr(rng.normal(size=(D, c)))[0].T
        X.append(mean + rng.normal(0, 1, (n, c)) @ basis)
        truth += [k] * n
    X = np.concatenate(X).astype(np.float32)
    labels, means, bases, w = local_pca(X, clusters=K, components=c, iterations=10)
    rec = means[labels] + np.einsum("nc,ncd->nd", w, bases[labels])
    np.testing.assert_allclose(rec, X, atol=1e-3)
    # each planted cluster maps to one label
    truth = np.array(truth)
    for k in range(K):
        assert len(set(labels[truth == k])) == 1
