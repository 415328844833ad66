"""Marker edge refinement: corner accuracy on synthetic markers with known corners, fast pass vs reference."""

import numpy as np
import pytest

from btfrig.postprocess import markers as M


def _marker_image(corners, size=(220, 200), blur_px=1.2, noise=0.0, seed=0):
    """A black square (the marker's border) on white, corners (4, 2) in pixel centres, edges blurred.

    Rendered by supersampling the polygon 8x per axis (box PSF of one pixel) and a Gaussian
    blur: a symmetric PSF, so the true edges are the mid-level crossings.
    """
    import cv2

    w, h = size
    s = 8
    # supersample k of a pixel has its centre at (k + 0.5) / s - 0.5: inside the convex quad when on the inner
    # side of all four edges
    u = (np.arange(w * s) + 0.5) / s - 0.5
    v = (np.arange(h * s) + 0.5) / s - 0.5
    X, Y = np.meshgrid(u.astype(np.float32), v.astype(np.float32))
    c = np.asarray(corners, np.float64)
    e0, e1 = c[1] - c[0], c[2] - c[1]
    orient = np.sign(e0[0] * e1[1] - e0[1] * e1[0])
    inside = np.ones(X.shape, bool)
    for k in range(4):
        a, b = c[k], c[(k + 1) % 4]
        inside &= orient * ((b[0] - a[0]) * (Y - a[1]) - (b[1] - a[1]) * (X - a[0])) > 0
    hi = np.where(inside, np.float32(0.05), np.float32(1.0))
    img = cv2.resize(hi, (w, h), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape).astype(np.float32)
    return img


def _quad(theta_deg, rot_deg, side=120.0, centre=(110.0, 100.0)):
    """A square's corners seen foreshortened by cos(theta) along x, rotated, in ArUco order."""
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2
    sq[:, 0] *= np.cos(np.deg2rad(theta_deg))
    a = np.deg2rad(rot_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return sq @ R.T + np.asarray(centre)


#: Corner error bound of the refinement (px) on a noise-free synthetic marker: measured up to 0.01 px
#: here (the supersampled square: 8 x 8 point samples per pixel); an edge estimator that lost its sub-pixel
#: accuracy (e.g. the mid-level crossing without interpolation) is off by up to 0.125 px.
CORNER_TOL_PX = 0.03


@pytest.mark.parametrize("theta,rot", [(0, 0), (0, 17), (45, 33), (60, -8), (70, 52)])
def test_refinement_finds_known_corners(theta, rot):
    truth = _quad(theta, rot)
    img = _marker_image(truth)
    start = truth + np.random.default_rng(1).uniform(-1.5, 1.5, truth.shape)  # rough, as a decimated level's
    got = M.refine_marker(img, start, max_shift_px=4.0)
    assert got is not None
    assert np.abs(got - truth).max() < CORNER_TOL_PX
    # and the reference (all profiles in both passes) is as accurate
    ref = M.refine_marker(img, start, max_shift_px=4.0, first_pass_rows=0)
    assert np.abs(ref - truth).max() < CORNER_TOL_PX


#: The fast first pass (FIRST_PASS_ROWS profiles a side) against two full passes: measured up to
#: 0.0005 px on the 6 MP benchmark shot (8 markers), far below the corners' noise (about 0.02-0.05 px).
FAST_VS_REFERENCE_PX = 0.005


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_first_pass_equals_the_reference(seed):
    rng = np.random.default_rng(seed)
    truth = _quad(rng.uniform(0, 65), rng.uniform(-45, 45), side=rng.uniform(90, 160))
    img = _marker_image(truth, noise=0.01, seed=seed)
    start = truth + rng.uniform(-2.0, 2.0, truth.shape)
    fast = M.refine_marker(img, start, max_shift_px=6.0)
    ref = M.refine_marker(img, start, max_shift_px=6.0, first_pass_rows=0)
    assert fast is not None and ref is not None
    assert np.abs(fast - ref).max() < FAST_VS_REFERENCE_PX
    # noise makes both err, by about the same
    assert np.abs(fast - truth).max() < 0.1


def test_first_pass_rows_only_thins_the_first_pass():
    truth = _quad(30, 10)
    img = _marker_image(truth)
    start = truth + 0.8
    one = M.refine_corners_by_edges(img, start, max_shift_px=4.0)
    few = M.refine_corners_by_edges(img, start, max_shift_px=4.0, max_rows=8)
    assert one is not None and few is not None and not np.array_equal(one, few)
    assert M.FIRST_PASS_ROWS is not None and M.FIRST_PASS_ROWS >= 8


def test_remap_sampling_equals_numpy_bilinear():
    rng = np.random.default_rng(4)
    f = rng.random((60, 90)).astype(np.float32)
    x = rng.uniform(-3, 93, 50000)  # beyond the edges too (extended), and more points than one map row
    y = rng.uniform(-3, 63, 50000)
    np.testing.assert_allclose(M._bilinear(f, x, y), M._bilinear_numpy(f, x, y), atol=2e-5)
    assert M._bilinear(f, x[:0], y[:0]).shape == (0,)


def test_too_few_edge_points_or_a_large_shift_give_none():
    truth = _quad(0, 0)
    flat = np.ones((200, 220), np.float32)
    assert M.refine_marker(flat, truth) is None
    img = _marker_image(truth)
    assert M.refine_marker(img, truth + 3.5, max_shift_px=1.0) is None
