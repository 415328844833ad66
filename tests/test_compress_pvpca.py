"""Per-view PCA via the Gram matrix equals a reference numpy.linalg.svd."""

import numpy as np
import pytest

from btfrig.compress.pvpca import slot_pca, slot_pca_svd
from compress_helpers import small_btf


@pytest.mark.parametrize("c", [1, 5, 11])
def test_gram_pca_equals_reference_svd(c):
    x, _ = small_btf()
    X = np.asarray(x[4]).reshape(x.shape[1], -1)
    m, C, W, ev = slot_pca(X, components=c)
    mr, Cr, Wr, evr = slot_pca_svd(X, components=c)
    np.testing.assert_allclose(m, mr, atol=1e-6)
    # same reconstruction to float tolerance
    np.testing.assert_allclose(m + W @ C, mr + Wr @ Cr, atol=2e-5 * np.abs(X).max())
    # same subspace: all principal angles ~ 0 (singular values of C Cr^T are cosines)
    cos = np.linalg.svd(C @ Cr.T, compute_uv=False)
    np.testing.assert_allclose(cos, 1.0, atol=1e-4)
    np.testing.assert_allclose(ev[:c], evr[:c], rtol=1e-4)
    np.testing.assert_allclose(C @ C.T, np.eye(len(C)), atol=1e-5)


def test_hdr_slot_gram_in_float64():
    rng = np.random.default_rng(3)
    basis = rng.standard_normal((3, 500)).astype(np.float32)
    coef = 10 ** rng.uniform(-4, 4, (20, 3))
    X = (coef @ basis).astype(np.float32)
    m, C, W, _ = slot_pca(X, components=3)
    rel = np.abs(m + W @ C - X).max() / np.abs(X).max()
    assert rel < 1e-5


def test_overwrite_centres_in_place_with_the_same_result():
    X = np.random.default_rng(3).random((12, 300)).astype(np.float32)
    ref = slot_pca(X.copy(), components=4)
    Y = X.copy()
    got = slot_pca(Y, components=4, overwrite=True)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(Y, X - X.mean(axis=0, dtype=np.float64).astype(np.float32))  # centred in place
    Z = X.copy()
    slot_pca(Z, components=4)
    np.testing.assert_array_equal(Z, X)  # the default leaves the caller's array alone
