"""Registration accuracy against the exact truth of synthetic renders, and the resampler."""

import numpy as np
import pytest

from btfrig.holder import DEFAULT_HOLDER as L
from btfrig.postprocess.camcal import CameraModel
from btfrig.postprocess.markers import detect_markers
from btfrig.postprocess.raw import decode_raw
from btfrig.postprocess.registration import (Registration, RegistrationError, corrected_directions,
                                             estimate_registration, image_to_plane, rectify)
from btfrig.testing.synthetic import SynthCamera, project_points
from pp_helpers import SMALL_CAM, render_dng


def _geom_error_texels(reg, R, t, cam, res=256):
    xy = L.texel_centres(res).reshape(-1, 2)[::13]
    uv = project_points(np.c_[xy, np.zeros(len(xy))], R, t, cam)
    err = (image_to_plane(reg, uv) - xy) / (L.opening_size / res)
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


@pytest.mark.parametrize("theta", [0, 45, 60])
def test_pose_registration_error_below_quarter_texel(tmp_path, theta):
    R, t = render_dng(tmp_path / "s.dng", theta_deg=theta, seed=theta)
    fr = decode_raw(tmp_path / "s.dng")
    corners = detect_markers(fr.rgb)
    assert len(corners) == 8
    cam = CameraModel(SMALL_CAM.K, np.zeros(5), (SMALL_CAM.width, SMALL_CAM.height))
    reg = estimate_registration(corners, camera=cam)
    assert _geom_error_texels(reg, R, t, SMALL_CAM) <= 0.25
    # the measured view direction is the true camera centre's direction
    true_v = -R.T @ t / np.linalg.norm(t)
    assert np.rad2deg(np.arccos(np.clip(reg.view_dir @ true_v, -1, 1))) < 0.5  # weak perspective: ~0.2 deg
    # the homography alone (no intrinsics) is almost as good
    assert _geom_error_texels(estimate_registration(corners), R, t, SMALL_CAM) <= 0.3


@pytest.mark.slow
def test_75_deg_within_half_texel_at_half_raw_size(tmp_path):
    cam = SynthCamera().scaled(0.5)
    R, t = render_dng(tmp_path / "s.dng", theta_deg=75, cam=cam, seed=3)
    corners = detect_markers(decode_raw(tmp_path / "s.dng").rgb)
    reg = estimate_registration(corners, camera=CameraModel(cam.K, np.zeros(5), (cam.width, cam.height)))
    assert _geom_error_texels(reg, R, t, cam, res=1024) <= 0.5


def test_one_marker_hidden_and_grazing_view(tmp_path):
    R, t = render_dng(tmp_path / "s.dng", theta_deg=30, seed=5)
    rgb = decode_raw(tmp_path / "s.dng").rgb
    uv = project_points(L.marker_corners()[2], R, t, SMALL_CAM)
    u0, v0 = np.floor(uv.min(0)).astype(int) - 3
    u1, v1 = np.ceil(uv.max(0)).astype(int) + 3
    rgb[v0:v1, u0:u1] = np.nan  # hidden (and NaN must not crash anything)
    corners = detect_markers(rgb)
    assert 2 not in corners and len(corners) == 7
    reg = estimate_registration(corners)
    assert _geom_error_texels(reg, R, t, SMALL_CAM) <= 0.3
    render_dng(tmp_path / "g.dng", theta_deg=85, seed=6)
    corners = detect_markers(decode_raw(tmp_path / "g.dng").rgb)
    with pytest.raises(RegistrationError):
        estimate_registration(corners, min_markers=3)
    with pytest.raises(RegistrationError):
        estimate_registration({})


def _frontal_reg(ppm=2000.0, size=240):
    """A homography that maps the opening onto a size x size image at ppm pixels per metre."""
    c = (size - 1) / 2
    H = np.array([[ppm, 0, c], [0, -ppm, c], [0, 0, 1.0]])
    return Registration(H=H)


def test_rectify_reproduces_a_smooth_image_and_masks_invalid():
    reg = _frontal_reg()
    yy, xx = np.mgrid[0:240, 0:240].astype(np.float32)
    img = np.stack([xx, yy, xx * 0 + 1], -1)
    tex, valid = rectify(img, reg, resolution=100, edge_margin_px=0)
    # texel (i, j) centre sits at x = -0.05 + (j + .5) mm -> u = 119.5 + 2 * (x mm)
    j = np.arange(100)
    np.testing.assert_allclose(tex[0, :, 0], 119.5 + 2 * (-50 + j + 0.5), atol=0.05)
    np.testing.assert_allclose(tex[:, 0, 1], 119.5 + 2 * (-50 + j + 0.5), atol=0.05)
    assert valid.all() and tex.dtype == np.float32
    bad = np.zeros((240, 240), bool)
    bad[119:121, 119:121] = True
    _, valid = rectify(img, reg, resolution=100, invalid=bad, edge_margin_px=0)
    assert 1 <= (~valid).sum() <= 9
    img2 = img.copy()
    img2[0:5] = np.inf
    _, valid2 = rectify(img2, reg, resolution=100, edge_margin_px=0)
    assert valid2.all()  # the opening does not reach the top rows
    # by default the band where interpolation reaches across the opening's edge is invalid
    _, valid3 = rectify(img, reg, resolution=100)
    assert not valid3[0].any() and not valid3[:, -1].any() and valid3[1:-1, 1:-1].all()


def test_kept_texel_maps_give_the_same_resampling():
    """A shot's second resampling (its noise field) reuses the first one's maps: bit-identical to
    recomputing them; another registration or grid recomputes them."""
    from btfrig.postprocess.registration import TexelMaps

    reg = _frontal_reg()
    rng = np.random.default_rng(4)
    a = rng.uniform(0, 1, (240, 240, 3)).astype(np.float32)
    b = rng.uniform(0, 1, (240, 240, 3)).astype(np.float32)
    maps = TexelMaps()
    for res in (60, 60, 37):
        ta, va = rectify(a, reg, resolution=res, maps=maps, max_samples=4)
        tb, vb = rectify(b, reg, resolution=res, maps=maps, max_samples=4)
        ra, rva = rectify(a, reg, resolution=res, max_samples=4)
        rb, rvb = rectify(b, reg, resolution=res, max_samples=4)
        np.testing.assert_array_equal(ta, ra)
        np.testing.assert_array_equal(tb, rb)
        np.testing.assert_array_equal(va, rva)
        np.testing.assert_array_equal(vb, rvb)
        assert maps._reg is reg and len(maps._maps) == 16  # 4 x 4 supersamples kept
    other = _frontal_reg(ppm=1900.0)  # the maps held are the first registration's
    np.testing.assert_array_equal(rectify(a, other, resolution=37, maps=maps, max_samples=4)[0],
                                  rectify(a, other, resolution=37, max_samples=4)[0])
    assert maps._reg is other


def test_rectify_antialiases_fine_detail():
    reg = _frontal_reg()
    yy, xx = np.mgrid[0:240, 0:240]
    checker = ((xx + yy) % 2).astype(np.float32)  # 1-pixel checkerboard: Nyquist
    tex, _ = rectify(checker, reg, resolution=25)  # 8 px per texel: must average, not alias
    assert abs(tex.mean() - 0.5) < 0.01 and tex.std() < 0.03


@pytest.mark.parametrize("res", [1, 4096])
def test_rectify_extreme_resolutions(res):
    reg = _frontal_reg()
    img = np.full((240, 240, 3), 0.25, np.float32)
    tex, valid = rectify(img, reg, resolution=res, max_samples=8 if res == 1 else 1, edge_margin_px=0)
    assert tex.shape == (res, res, 3) and valid.all()
    np.testing.assert_allclose(tex, 0.25, atol=1e-6)
    with pytest.raises(ValueError):
        rectify(img, reg, resolution=0)


def test_corrected_directions_rotate_light_with_view():
    R = np.eye(3)
    reg = Registration(H=np.eye(3), camera=object(), R=R, t=np.array([0, 0, -1.0]))
    # camera at +z... R = I, t = (0,0,-1): camera centre = -R^T t = (0, 0, 1)
    v, l = corrected_directions(reg, [np.sin(0.01), 0, np.cos(0.01)], [np.sin(0.5), 0, np.cos(0.5)])
    np.testing.assert_allclose(v, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(l, [np.sin(0.49), 0, np.cos(0.49)], atol=1e-9)
