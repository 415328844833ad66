import numpy as np
import pytest

from btfrig.holder import DEFAULT_HOLDER as L
from btfrig.holder import chart_patch_centres
from btfrig.postprocess import spectra
from btfrig.postprocess.colourcal import delta_e00, fit_colour_correction, patch_means

#: Measured noise-free (D65, ColorChecker N Ohta, Nikon 5100, leave-one-out):
#: root-polynomial degree 2 mean/max dE00 = 1.00/2.99, Cheung 3 terms 1.13/3.14.
TOL = 0.02


def _chart():
    r = spectra.chart_reflectances()
    return spectra.camera_rgb(r) / spectra.camera_rgb(np.ones(31)), spectra.reference_srgb(r)


def test_loo_reproduces_the_noise_free_baseline():
    cam, ref = _chart()
    cc = fit_colour_correction(cam, ref)
    assert cc.method == "finlayson2015-rp2"
    assert abs(cc.heldout_de00.mean() - 1.00) < TOL and abs(cc.heldout_de00.max() - 2.99) < TOL
    c3 = cc.candidates["cheung2004-3"]
    assert abs(c3.mean() - 1.13) < TOL and abs(c3.max() - 3.14) < TOL
    assert "vandermonde-1" not in cc.candidates  # not scale-invariant: excluded by default
    # applied to the chart itself (in-sample) the error is small, and scale-invariant
    out = cc.apply(cam)
    assert np.mean(delta_e00(out, ref)) < 1.0
    np.testing.assert_allclose(cc.apply(0.3 * cam), 0.3 * out, rtol=1e-6)
    assert cc.apply(cam.astype(np.float32)).dtype == np.float32


def test_reference_white_and_lamps():
    np.testing.assert_allclose(spectra.reference_srgb(np.ones(31)), 1.0, atol=5e-4)
    for lamp in ("A", "5000K", "3200K-blackbody"):
        np.testing.assert_allclose(spectra.reference_srgb(np.ones(31), lamp=lamp), 1.0, atol=5e-3)
    with pytest.raises(ValueError, match="lamp"):
        spectra.lamp_spectrum("sodium")


def test_masked_and_nan_patches():
    cam, ref = _chart()
    cam = cam.copy()
    cam[3] = np.nan
    cc = fit_colour_correction(cam, ref)
    assert cc.heldout_de00.size == 23
    with pytest.raises(ValueError, match="usable"):
        fit_colour_correction(cam, ref, mask=np.arange(24) < 5)


def test_patch_means_reads_each_patch():
    res = 200
    h = L.opening_size / 2
    xy = L.texel_centres(res)
    tex = np.zeros((res, res, 3))
    for p, (px, py) in enumerate(chart_patch_centres()):
        m = (np.abs(xy[..., 0] - px) <= L.chart_patch / 2) & (np.abs(xy[..., 1] - py) <= L.chart_patch / 2)
        tex[m] = p
    got = patch_means(tex, np.ones((res, res), bool), (-h, h, L.opening_size))
    np.testing.assert_allclose(got[:, 0], np.arange(24))


@pytest.mark.parametrize("method", ["cheung2004-3", "finlayson2015-rp2"])
def test_float32_apply_matches_colour_science(method):
    import colour

    from btfrig.postprocess.colourcal import METHODS

    refl = spectra.chart_reflectances()
    cc = fit_colour_correction(spectra.camera_rgb(refl), spectra.reference_srgb(refl), methods=[method])
    assert cc.method == method
    x = np.random.default_rng(1).uniform(-0.05, 2.0, (16, 9, 3)).astype(np.float32)
    x[0, 0] = [-0.1, 0.2, 0.3]  # a negative product inside the root terms
    got = cc.apply(x)
    name, kw, _ = METHODS[method]
    ref = colour.characterisation.apply_matrix_colour_correction(x.reshape(-1, 3).astype(np.float64), cc.matrix,
                                                                 method=name, **kw).reshape(x.shape)
    assert got.dtype == np.float32 and got.shape == x.shape and got.flags.c_contiguous
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cc.apply(x.astype(np.float64)), ref, rtol=1e-12)  # float64: colour-science itself


@pytest.mark.parametrize("method", ["cheung2004-3", "finlayson2015-rp2", "finlayson2015-rp3"])
def test_step_sigma_is_the_four_corrections_finite_step(method):
    """The noise's colour step (one sigma per channel) equals its definition, four corrections in float64
    through colour-science, also across a root term's sign change; rp3 takes the generic path."""
    import colour

    from btfrig.postprocess.colourcal import METHODS

    refl = spectra.chart_reflectances()
    cc = fit_colour_correction(spectra.camera_rgb(refl), spectra.reference_srgb(refl), methods=[method])
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.05, 1.5, (12, 7, 3)).astype(np.float32)
    x[0, 0] = [-0.1, 0.2, 0.3]
    x[0, 1] = [0.0, 0.0, 0.0]
    sig = rng.uniform(0.0, 0.05, x.shape).astype(np.float32)
    sig[0, 2] = [0.3, 0.0, 0.0]  # a step that crosses zero
    x[0, 2] = [-0.1, 0.4, 0.2]
    name, kw, _ = METHODS[method]

    def apply64(v):
        return colour.characterisation.apply_matrix_colour_correction(
            v.reshape(-1, 3).astype(np.float64), cc.matrix, method=name, **kw).reshape(v.shape)

    base = apply64(x)
    var = np.zeros(x.shape)
    for c in range(3):
        step = x.astype(np.float64)
        step[..., c] += sig[..., c]
        var += (apply64(step) - base) ** 2
    want = np.sqrt(var)
    got = cc.step_sigma(x, sig)
    assert got.flags.c_contiguous  # a strided view would slow every later step
    assert got.dtype == np.float32 and got.shape == x.shape
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-6)


def test_near_singular_fit_is_refused_with_a_message():
    from btfrig.postprocess.colourcal import ColourFitError, design_conditioning

    cam, ref = _chart()
    grey = np.repeat(cam.mean(axis=1, keepdims=True), 3, axis=1)  # a chart of greys: rank-1 camera RGB
    grey = grey * (1 + 1e-9 * np.arange(24))[:, None]
    assert design_conditioning("cheung2004-3", grey)["condition"] > 1e6
    with pytest.raises(ColourFitError, match="near-singular") as exc:
        fit_colour_correction(grey, ref)
    assert "\n" not in str(exc.value)
    # a well-spread chart: every default candidate accepted, conditioning reported
    cc = fit_colour_correction(cam, ref)
    assert cc.refused == {} and cc.conditioning["cheung2004-3"]["condition"] < 1e3
    # one candidate with too many terms for the patches is refused, the others still fit
    cc = fit_colour_correction(cam[:16], ref[:16], methods=["cheung2004-3", "finlayson2015-rp3"])
    assert "finlayson2015-rp3" in cc.refused and cc.method == "cheung2004-3"


def test_leave_patches_out_folds_on_a_large_chart():
    from btfrig.postprocess.colourcal import MAX_FOLDS

    rng = np.random.default_rng(3)
    cam, ref = _chart()
    big_cam = np.concatenate([cam * s for s in rng.uniform(0.5, 1.0, 6)])  # 144 patches
    big_ref = np.concatenate([ref * (big_cam[i * 24:(i + 1) * 24] / cam).mean() for i in range(6)])
    cc = fit_colour_correction(big_cam, big_ref, methods=["cheung2004-3"], patch_names=[f"P{i}" for i in range(144)])
    assert cc.heldout_de00.shape == (144,) and MAX_FOLDS == 24 and cc.summary()["patch_names"][-1] == "P143"


def test_the_root_terms_signed_square_root_with_and_without_negatives():
    """``_spow_half`` takes the plain square root for a block with no negative value: the same values and signs
    (``-0.0`` too) as ``sign(p) sqrt(|p|)``, and a block with a negative or a NaN takes the signed path."""
    from btfrig.postprocess.colourcal import _spow_half

    rng = np.random.default_rng(0)
    for p in (rng.uniform(0, 2, 1000), rng.uniform(-1, 2, 1000), [0.0, -0.0, 4.0], [np.nan, 1.0, -4.0], []):
        p = np.asarray(p, np.float32)
        want = np.copysign(np.sqrt(np.abs(p)), p)
        got = _spow_half(p, out=np.empty_like(p))
        assert np.array_equal(want, got, equal_nan=True) and np.array_equal(np.signbit(want), np.signbit(got)), p
