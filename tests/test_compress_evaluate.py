"""BTF evaluation: texture/eval at measured and held-out directions, all interpolations."""

import numpy as np
import pytest

from btfrig.compress.btffile import open_btf, save_btf
from btfrig.compress.codecs import encode
from btfrig.compress.evaluate import BTF, direction_weights
from btfrig.testing.woven import WovenMaterial, h2_directions


@pytest.fixture(scope="module")
def woven():
    d = h2_directions()
    mat = WovenMaterial(resolution=16, periods=2, steps=24)
    keep = np.arange(0, 81) % 9 != 4  # hold out 9 directions
    x = np.stack([mat.render_view(v, d[keep]) for v in d[keep]])
    enc = encode(x, method="pvpca", view_dir=d[keep], light_dir=d[keep], components=None, dtype="float32")  # full rank
    return BTF(enc), mat, d, keep, x


@pytest.mark.parametrize("interp", ["nearest", "nearest4", "barycentric"])
def test_weights_reproduce_measured_directions(interp):
    d = h2_directions()
    idx, w = direction_weights(d, d, interp=interp)
    np.testing.assert_allclose(w.sum(axis=1), 1)
    best = idx[np.arange(81), np.argmax(w, axis=1)]
    np.testing.assert_array_equal(best, np.arange(81))
    np.testing.assert_allclose(w.max(axis=1), 1, atol=1e-9)


def test_barycentric_outside_the_last_ring_and_linear_inside():
    d = h2_directions()
    q = np.array([[np.sin(np.radians(89)), 0, np.cos(np.radians(89))]])
    idx, w = direction_weights(q, d, interp="barycentric")
    assert np.all(w >= 0) and abs(w.sum() - 1) < 1e-9
    # inside: weights reproduce the query's disk position exactly (barycentric)
    rng = np.random.default_rng(0)
    th, ph = rng.uniform(0, np.radians(70), 50), rng.uniform(0, 2 * np.pi, 50)
    q = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1)
    idx, w = direction_weights(q, d, interp="barycentric")
    np.testing.assert_allclose(np.einsum("nk,nkj->nj", w, d[idx][:, :, :2]), q[:, :2], atol=1e-9)


def test_texture_at_measured_direction_is_the_slot(woven):
    btf, _, d, keep, x = woven
    dk = d[keep]
    for interp in ("nearest", "nearest4", "barycentric"):
        np.testing.assert_allclose(btf.texture(dk[5], dk[40], interp=interp), btf.slot_texture(5, 40), atol=1e-5)
    np.testing.assert_allclose(btf.slot_texture(5, 40), x[5, 40], atol=2e-3)


def test_eval_matches_texture_and_is_vectorized(woven):
    btf, _, d, keep, _ = woven
    rng = np.random.default_rng(0)
    n = 500
    uv = rng.uniform(0, 1, (n, 2))
    vd, ld = d[rng.integers(0, 81, n)], d[rng.integers(0, 81, n)]
    for interp in ("nearest4", "barycentric"):
        vals = btf.eval(uv, vd, ld, interp=interp)
        assert vals.shape == (n, 3) and vals.dtype == np.float32
        H, W = btf.resolution
        for i in range(0, n, 97):
            tex = btf.texture(vd[i], ld[i], interp=interp)
            row, col = min(int((1 - uv[i, 1]) * H), H - 1), min(int(uv[i, 0] * W), W - 1)
            np.testing.assert_allclose(vals[i], tex[row, col], atol=1e-5)


def test_held_out_directions_interpolation_beats_nearest(woven):
    btf, mat, d, keep, x = woven
    held = d[~keep][1:]  # the 8 held-out ring directions (not the pole)
    err = {}
    for interp in ("nearest", "nearest4", "barycentric"):
        e = []
        for vd in held[::2]:
            truth = mat.render_view(vd, held)
            for j, ld in enumerate(held):
                e.append(np.mean((btf.texture(vd, ld, interp=interp) - truth[j]) ** 2))
        err[interp] = float(np.sqrt(np.mean(e)))
    assert err["nearest4"] < err["nearest"] and err["barycentric"] < err["nearest"], err


def test_bad_directions_and_interp(woven):
    btf = woven[0]
    with pytest.raises(ValueError, match="interp"):
        btf.texture([0, 0, 1], [0, 0, 1], interp="cubic")
    with pytest.raises(ValueError, match="view_dir: zero-length"):
        btf.texture([0, 0, 0], [0, 0, 1])


def test_open_native_file(tmp_path, woven):
    btf = woven[0]
    p = tmp_path / "w.btfz"
    save_btf(btf.encoded, p, attrs={"pixels_per_mm": 3.0})
    b2 = open_btf(p)
    np.testing.assert_allclose(b2.texture([0.3, 0.1, 0.9], [0, 0.5, 0.8]), btf.texture([0.3, 0.1, 0.9], [0, 0.5, 0.8]))
