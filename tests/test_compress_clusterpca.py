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


def _projector(B):
    Q = np.linalg.qr(B.T.astype(np.float64))[0]
    return Q @ Q.T


def test_cluster_pca_every_path_finds_the_same_subspace():
    """Gram (n <= D), covariance (n > D) and randomized (both sides large) agree on the top
    directions of data with a spectral gap; the randomized path is deterministic in its seed."""
    from btfrig.compress import clusterpca

    rng = np.random.default_rng(3)
    c = 4
    for n, D in ((300, 500), (3000, 200), (2000, 1500)):
        basis = np.linalg.qr(rng.normal(size=(D, c)))[0].T
        X = (rng.normal(0, 1, D) + (rng.normal(0, 1, (n, c)) * [8, 6, 4, 3]) @ basis
             + rng.normal(0, 0.01, (n, D))).astype(np.float32)
        m, B = clusterpca._cluster_pca(X, c, seed=1)
        assert B.shape == (c, D)
        np.testing.assert_allclose(np.linalg.norm(B, axis=1), 1, atol=1e-5)
        np.testing.assert_allclose(m, X.mean(0), atol=1e-5)
        assert np.abs(_projector(B) - _projector(basis)).max() < 1e-3, (n, D)
    assert min(n, D) > clusterpca.EXACT_SIDE  # the last case took the randomized path
    np.testing.assert_array_equal(clusterpca._cluster_pca(X, c, seed=1)[1], B)


def test_cluster_pca_of_a_rank_deficient_cluster_keeps_only_its_rank():
    from btfrig.compress import clusterpca

    rng = np.random.default_rng(4)
    for n, D in ((50, 400), (900, 1000)):  # Gram path; randomized path
        X = (rng.normal(size=(n, 2)) @ rng.normal(size=(2, D))).astype(np.float32)
        _, B = clusterpca._cluster_pca(X, 6)
        assert B.shape[0] == 2, (n, D, B.shape)
        assert np.all(np.isfinite(B))
