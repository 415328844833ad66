import numpy as np
import pytest

from btfrig.postprocess.normtextures import edge_blend, encode_srgb, write_preview


def test_edge_blend_makes_the_texture_wrap_seamlessly():
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:64, 0:64] / 64.0
    tex = np.stack([x + 0.1 * rng.random((64, 64)), y, x * y], -1).astype(np.float32)  # a ramp: jumps at the wrap
    jump_before = np.abs(tex[:, 0] - tex[:, -1]).mean()
    out, valid = edge_blend(tex, width=8)
    assert out.dtype == np.float32 and out.shape == tex.shape and valid.all()
    jump_after = np.abs(out[:, 0] - out[:, -1]).mean()
    inner_step = np.abs(np.diff(out, axis=1)).mean()
    assert jump_after < 0.2 * jump_before and jump_after < 3 * inner_step
    np.testing.assert_array_equal(out[8:-8, 8:-8], tex[8:-8, 8:-8])  # interior untouched
    same, _ = edge_blend(tex, width=0)
    assert same is tex
    with pytest.raises(ValueError, match="half"):
        edge_blend(tex, width=40)


def test_edge_blend_propagates_invalid_texels():
    tex = np.ones((16, 16, 3))
    valid = np.ones((16, 16), bool)
    valid[8, 8] = False  # the half-shifted copy brings it to the corner band
    _, v = edge_blend(tex, valid, width=2)
    assert set(zip(*np.nonzero(~v))) == {(8, 8), (0, 8), (8, 0), (0, 0)}


def test_previews_png_and_exr(tmp_path):
    import OpenImageIO as oiio

    tex = np.linspace(0, 1, 16 * 16 * 3, dtype=np.float32).reshape(16, 16, 3)
    for ext in ("png", "exr"):
        p = write_preview(tmp_path / f"p.{ext}", tex)
        buf = oiio.ImageBuf(str(p))
        px = buf.get_pixels(oiio.FLOAT)
        assert px.shape == (16, 16, 3)
        want = tex if ext == "exr" else np.round(encode_srgb(tex) * 255) / 255
        np.testing.assert_allclose(px, want, atol=1e-6)


def test_invalid_texels_take_their_nearest_valid_texels_value():
    """The 3-texel border that rectify's edge margin marks invalid (and a saturated texel inside)
    is filled from the nearest valid texel, so the texture has no black frame; the mask is not
    touched, and a texture without a valid texel is zeros."""
    from btfrig.postprocess.normtextures import fill_invalid

    rng = np.random.default_rng(2)
    tex = rng.uniform(0.1, 1.0, (16, 16, 3)).astype(np.float32)
    valid = np.zeros((16, 16), bool)
    valid[3:-3, 3:-3] = True
    valid[8, 8] = False
    tex[~valid] = np.nan  # what rectify may leave there
    out = fill_invalid(tex, valid)
    assert out.dtype == np.float32 and np.isfinite(out).all()
    np.testing.assert_array_equal(out[valid], tex[valid])
    np.testing.assert_array_equal(out[0, 0], tex[3, 3])  # a corner takes the valid corner
    np.testing.assert_array_equal(out[1, 9], tex[3, 9])  # an edge texel, the valid texel straight inwards
    np.testing.assert_array_equal(out[15, 9], tex[12, 9])
    assert any(np.array_equal(out[8, 8], tex[y, x]) for y, x in ((7, 8), (9, 8), (8, 7), (8, 9)))
    assert np.isnan(tex[~valid]).all()  # the input is not modified
    np.testing.assert_array_equal(fill_invalid(tex, np.zeros((16, 16), bool)), np.zeros_like(tex))
    inner = tex[3:-3, 3:-3].copy()
    inner[5, 5] = 0.5
    np.testing.assert_array_equal(fill_invalid(inner, np.ones((10, 10), bool)), inner)


@pytest.mark.parametrize("pattern", ["border", "speckle", "half"])
def test_fill_takes_a_nearest_valid_texel_on_either_path(pattern):
    """Few invalid texels go through the boundary search, many through the whole distance transform; both
    give every invalid texel the value of a valid texel at exactly the Euclidean distance to the nearest."""
    from scipy.ndimage import distance_transform_edt

    from btfrig.postprocess import normtextures
    from btfrig.postprocess.normtextures import fill_invalid

    rng = np.random.default_rng(5)
    n = 96
    valid = np.ones((n, n), bool)
    if pattern == "border":
        valid[:4] = valid[-3:] = valid[:, :2] = valid[:, -5:] = False
        valid[40:43, 50:52] = False
    elif pattern == "speckle":
        valid &= rng.random((n, n)) > 0.05
    else:
        valid[:, : n // 2 + 7] = False
    assert ((~valid).mean() > normtextures.FILL_KDTREE_MAX_FRACTION) == (pattern == "half")
    yy, xx = np.mgrid[0:n, 0:n]
    tex = np.stack([yy, xx, yy * n + xx], -1).astype(np.float32)  # each texel's value names it
    out = fill_invalid(tex, valid)
    np.testing.assert_array_equal(out[valid], tex[valid])
    sy, sx = out[..., 0].astype(int), out[..., 1].astype(int)
    assert valid[sy, sx].all()
    dist = np.hypot(sy - yy, sx - xx)
    want = distance_transform_edt(~valid)
    np.testing.assert_allclose(dist, want, atol=1e-9)
