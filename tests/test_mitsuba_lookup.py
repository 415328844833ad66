"""BTFLookup (the renderer's vectorized BTF evaluation) and the shading-frame mapping, without Mitsuba."""

from __future__ import annotations

import numpy as np
import pytest

from btfrig.compress.btffile import open_btf
from btfrig.errors import ConfigError
from btfrig.frames import dir_from_angles
from btfrig.mitsuba.bsdf import _to_local, local_frame
from btfrig.mitsuba.lookup import DEFAULT_CACHE_BYTES, BTFLookup
from render_helpers import aniso_btf, woven_btf


@pytest.fixture(scope="module")
def woven(tmp_path_factory):
    return open_btf(woven_btf(tmp_path_factory.mktemp("btf") / "woven.btfz", res=8, components=4))


def _hemisphere(rng, n, max_theta_deg=89.0):
    theta = np.radians(rng.uniform(0, max_theta_deg, n))
    return np.stack([dir_from_angles(t, p) for t, p in zip(theta, rng.uniform(0, 2 * np.pi, n))])


@pytest.mark.parametrize("interp", ["nearest", "nearest4", "barycentric"])
def test_equals_btf_eval_inside_the_measured_range(woven, interp):
    rng = np.random.default_rng(1)
    n = 3000
    uv = rng.uniform(0, 1, (n, 2))
    view, light = _hemisphere(rng, n), _hemisphere(rng, n, 75.0)  # 75 deg: H2's last ring (no fade)
    want = woven.eval(uv, view, light, interp=interp)
    for cache in (DEFAULT_CACHE_BYTES, 0):  # the decoded-slot cache and the codec path
        lk = BTFLookup(woven, interp=interp, cache_bytes=cache)
        got = lk(uv, view, light)
        assert got.dtype == np.float32 and got.shape == (n, 3)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        assert lk.cached == (cache > 0) and (lk.decoded_slots > 0) == lk.cached


def test_slots_are_decoded_once_and_only_those_needed(woven):
    lk = BTFLookup(woven, interp="nearest")
    v = dir_from_angles(0.0, 0.0)[None]
    lk([[0.5, 0.5]], v, v)
    assert lk.decoded_slots == 1
    lk([[0.1, 0.9]] * 5, np.repeat(v, 5, 0), np.repeat(v, 5, 0))
    assert lk.decoded_slots == 1
    lk([[0.5, 0.5]], v, dir_from_angles(np.radians(60), 0.3)[None])
    assert lk.decoded_slots == 2


def test_any_query_gives_a_finite_non_negative_value_and_refused_ones_give_zero(woven):
    up = [0.0, 0.0, 1.0]
    uv = [[0.5, 0.5], [np.nan, 0.5], [0.5, np.inf], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5],
          [1e30, -1e30]]
    view = [up, up, up, [0, 0, -1], [0, 0, 0], [np.nan, 0, 1], up, [1, 0, 0], up]
    light = [up, up, up, up, up, up, [1e300, 1e300, 1e300], up, up]
    for interp in ("nearest", "nearest4", "barycentric"):
        out = BTFLookup(woven, interp=interp)(uv, view, light)
        assert np.all(np.isfinite(out)) and np.all(out >= 0)
        assert out[0].sum() > 0
        np.testing.assert_array_equal(out[1:8], 0)  # NaN/inf uv, below/on the horizon, zero, NaN, overflow
        assert np.isfinite(out[8]).all()  # huge uv wraps (to some texel)


def test_uv_tiles_with_uv_scale(woven):
    rng = np.random.default_rng(2)
    n = 200
    uv = rng.uniform(0.01, 0.49, (n, 2))
    d = _hemisphere(rng, n, 70)
    one = BTFLookup(woven, uv_scale=1.0)
    np.testing.assert_array_equal(one(uv + 3.0, d, d), one(uv, d, d))
    np.testing.assert_array_equal(BTFLookup(woven, uv_scale=2.0)(uv, d, d), one(2 * uv, d, d))
    assert not np.array_equal(BTFLookup(woven, uv_scale=2.0)(uv, d, d), one(uv, d, d))


def test_horizon_fade_takes_the_value_to_zero_at_the_horizon_and_is_continuous(tmp_path):
    btf = open_btf(aniso_btf(tmp_path / "a.btfz", a=0.0))  # a Lambertian: rho = 0.5 cos(theta_l)
    th = np.radians([60, 75, 80, 85, 89.9])
    light = np.stack([dir_from_angles(t, 0.0) for t in th])
    view = np.repeat([[0.0, 0.0, 1.0]], len(th), 0)
    uv = np.full((len(th), 2), 0.5)
    faded = BTFLookup(btf, interp="nearest")(uv, view, light)[:, 0]
    flat = BTFLookup(btf, interp="nearest", horizon_fade=False)(uv, view, light)[:, 0]
    c75 = np.cos(np.radians(75))
    np.testing.assert_allclose(faded[:2], flat[:2], rtol=1e-6)  # inside the measured range: untouched
    np.testing.assert_allclose(faded[2:], 0.5 * np.cos(th[2:]), rtol=1e-4)  # beyond: the cosine again
    np.testing.assert_allclose(flat[2:], 0.5 * c75, rtol=1e-4)  # what the interpolation alone gives
    assert faded[-1] < 1e-3


def test_bad_options_are_config_errors(woven):
    with pytest.raises(ConfigError, match="interp"):
        BTFLookup(woven, interp="cubic")
    for bad in (0, -1, float("nan")):
        with pytest.raises(ConfigError, match="uv_scale"):
            BTFLookup(woven, uv_scale=bad)


def _frame(angle):
    """Shading frame and uv tangents of a flat surface whose u axis is turned by ``angle`` about z."""
    n = np.array([[0.0, 0, 1]])
    s, t = np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    du = np.array([[np.cos(angle), np.sin(angle), 0]])
    dv = np.array([[-np.sin(angle), np.cos(angle), 0]])
    return n, s, t, du, dv


def test_local_frame_follows_the_uv_tangents():
    n, s, t, du, dv = _frame(np.radians(30))
    xs, xt, sign = local_frame(n, s, t, du, dv)
    # a direction along dp_du is +x of the sample, along dp_dv is +y, the normal stays z
    np.testing.assert_allclose(_to_local(du, xs, xt, sign), [[1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(_to_local(dv, xs, xt, sign), [[0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(_to_local(n, xs, xt, sign), [[0, 0, 1]], atol=1e-12)
    # a mirrored parameterization (dp_dv against n x dp_du) mirrors y
    xs, xt, sign = local_frame(n, s, t, du, -dv)
    np.testing.assert_allclose(_to_local(-dv, xs, xt, sign), [[0, 1, 0]], atol=1e-12)
    assert sign[0] == -1
    # degenerate dp_du (zero, NaN, along the normal): the shading tangent s
    for bad in ([[0.0, 0, 0]], [[np.nan, 0, 0]], [[0.0, 0, 2]]):
        xs, xt, sign = local_frame(n, s, t, np.array(bad), dv)
        assert (xs[0], xt[0]) == (1.0, 0.0)
