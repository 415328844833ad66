"""The Python API refuses directions it cannot evaluate (naming the argument), clamps decodes at zero,
and offers an angle form."""

import inspect

import numpy as np
import pytest

import btfrig
from btfrig.compress.codecs import encode
from btfrig.compress.evaluate import BTF, QueryError
from btfrig.errors import BtfrigError
from btfrig.frames import dir_from_angles
from compress_helpers import small_btf

UP = [0.0, 0.0, 1.0]
BELOW = [np.sqrt(1 - 0.04), 0.0, -0.2]  # unit, z = -0.2


@pytest.fixture(scope="module")
def btf():
    x, d = small_btf()
    return BTF(encode(x, method="pvpca", view_dir=d, light_dir=d, components=1))


def test_a_light_below_the_horizon_is_refused_not_lit(btf):
    with pytest.raises(QueryError, match=r"^light_dir: below the horizon \(z = -0.2\)"):
        btf.texture(UP, BELOW)
    with pytest.raises(QueryError, match=r"^view_dir: below the horizon"):
        btf.texture(BELOW, UP)


def test_eval_names_the_row(btf):
    ld = np.tile(UP, (5, 1))
    ld[3] = BELOW
    with pytest.raises(QueryError, match=r"^light_dir\[3\]: below the horizon \(z = -0.2\)"):
        btf.eval(np.full((5, 2), 0.5), UP, ld)
    with pytest.raises(QueryError, match=r"^uv\[1\]: not finite"):
        btf.eval([[0.5, 0.5], [np.nan, 0]], UP, UP)
    with pytest.raises(QueryError, match="view_dir: 2 directions for 3"):
        btf.eval(np.zeros((3, 2)), [UP, UP], UP)


@pytest.mark.parametrize("d, match", [
    ([1.0, 0.0, 0.0], "on the horizon"),
    ([0.0, np.nan, 1.0], "not finite"),
    ([0.0, 0.0, np.inf], "not finite"),
    ([0.0, 0.0, 0.0], "zero-length"),
    ([1e308, 1e308, 1e308], "length overflows"),
    ([1.0, 2.0], "expected a 3-vector"),
])
def test_bad_directions_name_the_argument(btf, d, match):
    with pytest.raises(QueryError, match=f"^light_dir: {match}") as info:
        btf.texture(UP, d)
    assert isinstance(info.value, ValueError) and isinstance(info.value, BtfrigError)
    with pytest.raises(QueryError, match=f"^view_dir: {match}"):
        btf.eval([[0.5, 0.5]], d, UP)


def test_any_positive_length_is_accepted(btf):
    np.testing.assert_allclose(btf.texture([0, 0, 1e-200], [0.3, 0, 0.9]), btf.texture(UP, [3, 0, 9]), atol=1e-6)


def test_texture_deg_matches_texture_and_refuses_the_horizon(btf):
    want = btf.texture(dir_from_angles(np.radians(20), np.radians(45)), dir_from_angles(np.radians(35), 0.0))
    np.testing.assert_array_equal(btf.texture_deg(20, 45, 35, 0), want)
    with pytest.raises(QueryError, match="light_theta: 90.0 deg is on the hemisphere"):
        btf.texture_deg(0, 0, 90, 0)
    with pytest.raises(QueryError, match="view_theta"):
        btf.texture_deg(-5, 0, 10, 0)


def test_decodes_are_clamped_at_zero_unless_asked(btf):
    # one PCA component per view decodes slightly negative texels on the woven material
    raw = np.stack([btf.slot_texture(v, l, clamp=False) for v in range(12) for l in range(12)])
    assert raw.min() < -0.01
    v, l = np.unravel_index(np.argmin(raw.reshape(144, -1).min(axis=1)), (12, 12))
    assert btf.slot_texture(v, l).min() >= 0
    vd, ld = btf.view_dir[v], btf.light_dir[l]
    assert btf.texture(vd, ld, interp="nearest").min() >= 0
    assert btf.texture(vd, ld, interp="nearest", clamp=False).min() < -0.01
    H, W = btf.resolution
    uv = np.stack(np.meshgrid((np.arange(W) + 0.5) / W, 1 - (np.arange(H) + 0.5) / H), -1).reshape(-1, 2)
    assert btf.eval(uv, vd, ld, interp="nearest").min() >= 0
    np.testing.assert_allclose(btf.eval(uv, vd, ld, interp="nearest", clamp=False).min(), raw.min(), rtol=1e-5)


def test_public_api_has_type_hints():
    assert inspect.signature(btfrig.open).return_annotation in ("BTF", BTF)
    for fn in (BTF.texture, BTF.eval, BTF.texture_deg):
        sig = inspect.signature(fn)
        assert sig.return_annotation != inspect.Signature.empty
        assert all(p.annotation != inspect.Parameter.empty for n, p in sig.parameters.items() if n != "self")
