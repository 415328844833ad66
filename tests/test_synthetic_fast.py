"""The stand-in renderer's fast path (plate texture + cv2.remap) against its exact point-by-point path."""

import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.testing.synthetic import SynthCamera, look_at_pose, perturb_pose, render_cfa

#: Tolerances of the fast path against the exact one, as a fraction of the frame's brightest value
#: (noise-free frames). The two sample the same sub-pixel points; the fast one reads a 16/mm
#: texture bilinearly, so they differ only on edges (markers, chart, chessboard squares), by up to
#: a texel's blur: measured on a 606 x 402 frame (3 x 3 sub-pixel points, sample target, 0 deg) while
#: writing it, max 0.15 on a few edge pixels, mean 4e-4, 1.7 % of the lit pixels off by more than 1 %.
MEAN_TOL, FRAC_1PCT_TOL, FLAT_TOL = 2e-3, 0.05, 2e-3


@pytest.fixture(scope="module")
def cam():
    # the 6 MP lens (configs/sim-rig-6mp.yaml) at 0.15 x the pixels per axis (455 x 301), tangential terms too
    return SynthCamera(f_px=8888.9, dist=(-0.04, 0.01, 0.0005, -0.0003, 0.0)).scaled(0.15)


@pytest.mark.parametrize("theta, target", [(0, "sample"), (45, "chessboard"), (70, "chart"), (85, "white")])
def test_fast_render_matches_the_exact_one(cam, theta, target):
    rng = np.random.default_rng(int(theta))
    R, t = look_at_pose(dir_from_angles(np.deg2rad(theta), 0.3), 1.0)
    R, t = perturb_pose(R, t, rng, rot_deg=0.3, trans_m=0.0005)
    kw = dict(target=target, light_dir=[0.0, 0.3, 1.0], exposure=1.0, noise=False, supersample=2)
    exact = render_cfa(cam, R, t, exact=True, **kw).astype(float) - cam.black_level
    fast = render_cfa(cam, R, t, **kw).astype(float) - cam.black_level
    top = exact.max()
    assert top > 1000 and (exact > 0).sum() > 2000
    d = np.abs(fast - exact) / top
    lit = exact > 0
    assert d.mean() < MEAN_TOL, d.mean()
    assert np.mean(d[lit] > 0.01) < FRAC_1PCT_TOL, np.mean(d[lit] > 0.01)
    assert abs(fast.sum() / exact.sum() - 1) < 2e-3
    # away from edges the two agree to the DN rounding (texture bilinear on a smooth field)
    from scipy import ndimage

    flat = lit & (ndimage.maximum_filter(exact, 5) - ndimage.minimum_filter(exact, 5) < 0.05 * top)
    if theta < 80:  # at 85 deg the opening is ~9 px tall: no 5 x 5 neighbourhood is free of its edges
        assert flat.sum() > 500
        assert np.percentile(d[flat], 99) < FLAT_TOL


def test_fast_render_has_the_sensor_noise_of_the_exact_one(cam):
    R, t = look_at_pose([0.0, 0.0, 1.0], 1.0)
    kw = dict(target="white", light_dir=[0.0, 0.0, 1.0], exposure=1.0, supersample=1)
    a = render_cfa(cam, R, t, rng=np.random.default_rng(0), **kw).astype(float)
    b = render_cfa(cam, R, t, noise=False, **kw).astype(float)
    c = render_cfa(cam, R, t, rng=np.random.default_rng(1), **kw).astype(float)
    h, w = cam.height // 2, cam.width // 2
    win = (slice(h - 20, h + 20), slice(w - 20, w + 20))
    full = cam.white_level - cam.black_level
    e_per_dn = cam.full_well_e / full
    expected = np.sqrt((b[win] - cam.black_level) / e_per_dn + cam.read_noise_dn ** 2)
    ratio = np.std(a[win] - b[win]) / np.mean(expected)
    assert 0.85 < ratio < 1.15, ratio
    assert not np.array_equal(a, c)  # the rng is used


@pytest.mark.parametrize("target", ["sample", "white", "chart", "chessboard"])
def test_plate_texture_is_the_analytic_albedo_at_its_texel_centres(target):
    from btfrig.holder import DEFAULT_HOLDER as L
    from btfrig.postprocess import spectra
    from btfrig.testing import synthetic as syn

    tex = syn._plate_texture(target, L, "D65", spectra.DEFAULT_CAMERA, 4.0)
    n = tex.shape[0]
    c = -L.plate_size / 2 + (np.arange(n) + 0.5) * (L.plate_size / n)
    rng = np.random.default_rng(0)
    i, j = rng.integers(0, n, 4000), rng.integers(0, n, 4000)
    xy = np.stack([c[j], c[i]], axis=1)
    want = syn._albedo(xy, target, L, "D65", spectra.DEFAULT_CAMERA) * syn.lamp_profile(xy)[:, None]
    np.testing.assert_allclose(tex[i, j], want, rtol=1e-6, atol=1e-7)
    assert len(np.unique(tex[i, j].round(4), axis=0)) > (2 if target == "white" else 4)
