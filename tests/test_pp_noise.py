"""The per-texel noise estimate (btfrig.postprocess.noise) against the empirical scatter of repeated shots."""

import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.postprocess.noise import (SensorNoise, bayer_sample_gain, merged_variance, reflectance_sigma,
                                      sensor_noise)
from btfrig.postprocess.raw import demosaic_bilinear
from btfrig.postprocess.registration import texel_footprint_px
from btfrig.postprocess.shots import DEFAULT_SETTINGS, measure_shot
from btfrig.sim.sensor import expose
from btfrig.testing.synthetic import look_at_pose, render_cfa, write_dng
from pp_helpers import SMALL_CAM

CAM = SMALL_CAM
FULL_WELL_E, READ_NOISE_E = 20000.0, 3.0
SENSOR = {"black_level": CAM.black_level, "white_level": CAM.white_level, "bits": 14, "full_well_e": FULL_WELL_E,
          "read_noise_e": READ_NOISE_E, "electrons_per_unit": 1.0}
NOISE = SensorNoise((CAM.white_level - CAM.black_level) / FULL_WELL_E, READ_NOISE_E)


def _repeated(tmp_path, exposures, n, *, theta=30.0, light=(0.5, 0.0, 0.6), level=0.15):
    """``n`` shots of one configuration (one frame per exposure each), sensor noise seeded per shot."""
    R, t = look_at_pose(dir_from_angles(np.deg2rad(theta), 0.3), CAM.distance)
    mean_dn = render_cfa(CAM, R, t, target="sample", light_dir=light, exposure=1.0, noise=False,
                         supersample=2).astype(np.float64) - CAM.black_level  # DN at "exposure 1"
    dn_per_e = NOISE.dn_per_e
    shots = []
    for k in range(n):
        frames = []
        for b, ex in enumerate(exposures):
            rad = mean_dn * level / dn_per_e  # electrons per second at unit electrons_per_unit
            raw = expose(rad, exposure_s=ex, gain=1.0, sensor=SENSOR, seed=1000 * k + b, mosaic_input=True)
            p = tmp_path / f"s{k}_b{b}.dng"
            write_dng(p, raw, black_level=CAM.black_level, white_level=CAM.white_level, exposure_s=ex)
            frames.append({"path": str(p), "exposure_s": ex, "gain": 1.0, "bracket_index": b,
                           "view_dir": dir_from_angles(np.deg2rad(theta), 0.3).tolist(), "light_dir": list(light)})
        shots.append(frames)
    return shots


@pytest.mark.timeout(1800)  # a few CPU seconds; the shared workplace stretches them
@pytest.mark.parametrize("exposures", [(1.0,), (0.25, 2.0)], ids=["one exposure", "bracket"])
def test_predicted_sigma_matches_the_scatter_of_repeated_shots(tmp_path, exposures):
    shots = _repeated(tmp_path, exposures, 12)
    ref = measure_shot(shots[0], resolution=40, settings=DEFAULT_SETTINGS)  # one pose for all: noise only
    ms = [measure_shot(f, resolution=40, settings=DEFAULT_SETTINGS, registration=ref.registration, noise=NOISE)
          for f in shots]
    tex = np.stack([m.texture for m in ms])
    ok = np.logical_and.reduce([m.valid for m in ms])[2:-2, 2:-2]
    emp = tex.std(axis=0, ddof=1)[2:-2, 2:-2][ok]
    pred = np.sqrt(np.mean([m.variance for m in ms], axis=0))[2:-2, 2:-2][ok]
    assert ok.sum() > 400 and "noise" in ms[0].info["timing_s"]
    ratio = np.median(pred / emp, axis=0)
    assert np.all(np.abs(ratio - 1) < 0.2), ratio
    mean = tex.mean(axis=0)[2:-2, 2:-2][ok]
    for c in range(3):  # at the dark and the bright end of the texture alike
        lo, hi = np.quantile(mean[:, c], [1 / 3, 2 / 3])
        for sel in (mean[:, c] <= lo, mean[:, c] >= hi):
            r = np.sqrt(np.mean(pred[sel, c] ** 2) / np.mean(emp[sel, c] ** 2))
            assert abs(r - 1) < 0.2, (c, r)


@pytest.mark.timeout(1800)
def test_one_sample_texels_get_their_own_variance(tmp_path):
    """At one sample per texel (a texel under a pixel wide), the texel's noise beats with its sample's
    position among the photosites; the predicted variance follows it texel by texel: its log ratio
    to the variance of 24 repeats scatters as the repeats' own chi-square alone (a white-noise gain,
    smoothed, doubles that scatter)."""
    from scipy.special import polygamma

    shots = _repeated(tmp_path, (1.0,), 24)
    ref = measure_shot(shots[0], resolution=256, settings=DEFAULT_SETTINGS)
    (fi, fj), _ = texel_footprint_px(ref.registration, resolution=256)
    assert fi < 1 and fj < 1  # one sample per texel: the exact gain
    ms = [measure_shot(f, resolution=256, settings=DEFAULT_SETTINGS, registration=ref.registration, noise=NOISE)
          for f in shots]
    ok = np.logical_and.reduce([m.valid for m in ms])[2:-2, 2:-2]
    emp = np.stack([m.texture for m in ms]).var(axis=0, ddof=1)[2:-2, 2:-2][ok]
    pred = ms[0].variance[2:-2, 2:-2][ok]
    assert ok.sum() > 50000
    lr = np.log(emp / pred)
    k = len(ms) - 1  # log(chi2_k / k): mean psi(k/2) + log(2/k), standard deviation sqrt(trigamma(k/2))
    mean, sd = polygamma(0, k / 2) + np.log(2 / k), np.sqrt(polygamma(1, k / 2))
    assert np.all(np.abs(lr.mean(axis=0) - mean) < 0.03), (lr.mean(axis=0), mean)
    assert np.all(lr.std(axis=0) < 1.08 * sd), (lr.std(axis=0), sd)


@pytest.mark.parametrize("tile", [[[0, 1], [1, 2]], [[2, 1], [1, 0]], [[1, 0], [2, 1]], [[1, 2], [0, 1]]],
                         ids=["RGGB", "BGGR", "GRBG", "GBRG"])
def test_the_exact_gain_is_the_sum_of_squared_photosite_weights(tile):
    """Against the weights themselves: unit photosites on a lattice sparser than a texel's reach, pushed
    through the bilinear demosaic and ``cv2.remap``, squared and summed over the lattice's offsets."""
    import cv2

    tile = np.array(tile, np.int8)
    rng = np.random.default_rng(7)
    h, w, ox, oy = 40, 36, 5, 2  # the image's pixel (0, 0) is frame pixel (5, 2)
    mx = rng.uniform(2, w - 3, (20, 20)).astype(np.float32)
    my = rng.uniform(2, h - 3, (20, 20)).astype(np.float32)
    ch = np.roll(tile, (-(oy % 2), -(ox % 2)), axis=(0, 1))
    ch = np.tile(ch, (h // 2, w // 2))
    want = np.zeros((20, 20, 3))
    for a in range(6):
        for b in range(6):
            z = np.zeros((h, w), np.float32)
            z[a::6, b::6] = 1.0
            t = cv2.remap(demosaic_bilinear(z, ch), mx, my, cv2.INTER_LINEAR)
            want += np.asarray(t, np.float64) ** 2
    got = bayer_sample_gain(mx, my, tile, (ox, oy))
    np.testing.assert_allclose(got, want, rtol=1e-5)  # float32 arithmetic
    assert bayer_sample_gain(mx, my, np.array([[0, 1], [2, 1]]), (0, 0)) is None  # not a Bayer mosaic


def test_merged_variance_follows_the_merge():
    rad = np.array([[[1000.0, 1000.0, 1000.0], [1e5, 1e5, 1e5]]], np.float32)  # DN/s
    one = merged_variance(rad, [(1.0, 1.0)], noise=NOISE, full_scale=15871.0, noise_floor=0.002)
    k = NOISE.dn_per_e
    assert one[0, 0, 0] == pytest.approx(k * 1000 + k * k * 9 + 1 / 12, rel=1e-4)
    # a bracket whose long exposure saturates the bright pixel: only the short one serves it
    br = merged_variance(rad, [(0.1, 1.0), (1.0, 1.0)], noise=NOISE, full_scale=15871.0, noise_floor=0.002)
    assert br[0, 1, 0] == pytest.approx((k * 1e4 + k * k * 9 + 1 / 12) / 0.01, rel=1e-4)
    assert br[0, 0, 0] < one[0, 0, 0]  # both exposures serve the dark pixel: less variance than the long alone
    # below the floor in every exposure the merge takes the longest one; channels keep their own signal
    dark = np.array([[[0.5, 1.0, 2.0]]], np.float32)
    v = merged_variance(dark, [(0.1, 1.0), (1.0, 1.0)], noise=NOISE, full_scale=15871.0, noise_floor=0.002)
    np.testing.assert_allclose(v[0, 0], k * dark[0, 0] + k * k * 9 + 1 / 12, rtol=1e-5)


def test_reflectance_sigma_through_the_white_and_a_colour_matrix():
    class Matrix:
        M = np.array([[1.2, -0.3, 0.1], [0.0, 0.9, 0.1], [0.2, 0.0, 1.1]], np.float32)

        def apply(self, rgb):
            return (rgb @ self.M.T).astype(np.float32)

    rad = np.full((4, 4, 3), 50.0, np.float32)
    var = np.tile(np.array([4.0, 1.0, 9.0], np.float32), (4, 4, 1))
    E = np.full((4, 4, 3), 100.0, np.float32)
    s = reflectance_sigma(rad, var, E, Matrix())
    want = np.sqrt((Matrix.M ** 2) @ (np.array([4.0, 1.0, 9.0]) / 1e4))
    assert np.allclose(s[0, 0], want, rtol=1e-3)
    assert np.allclose(reflectance_sigma(rad, var, E)[0, 0], np.sqrt([4.0, 1.0, 9.0]) / 100)


def test_sensor_model_from_the_run_config():
    n = sensor_noise({"camera": {"sensor": {"black_level": 256, "white_level": 4095}},
                      "sim": {"sensor": {"full_well_e": 10000.0, "read_noise_e": 5.0}}})
    assert n.dn_per_e == pytest.approx(3839 / 10000) and n.read_noise_e == 5.0
    assert sensor_noise(None) == SensorNoise((4095 - 256) / 20000.0, 3.0)


def test_the_stack_carries_a_noise_array_and_older_stacks_read_without_it(tmp_path):
    from btfrig.stackformat import VERSION, VERSION_WITHOUT_NOISE, create_stack, finalize_stack, open_stack

    d = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, np.sqrt(0.75)]])
    kw = dict(nominal_view_dir=d, nominal_light_dir=d, resolution=8, pixels_per_mm=1.0, dtype="float16")
    with_n = create_stack(tmp_path / "n.zarr", noise=True, **kw)
    without = create_stack(tmp_path / "o.zarr", **kw)
    tex = np.full((8, 8, 3), 0.5, np.float32)
    sig = np.full((8, 8, 3), 0.01, np.float32)
    for st in (with_n, without):
        for v in range(2):
            for li in range(2):
                st.write_shot(v, li, tex, noise=sig if st is with_n else None, view_dir=d[v], light_dir=d[li])
        finalize_stack(st)
    a, b = open_stack(tmp_path / "n.zarr"), open_stack(tmp_path / "o.zarr")
    assert a.attrs["version"] == VERSION == 4 and b.attrs["version"] == VERSION_WITHOUT_NOISE == 3
    assert a.has_noise and not b.has_noise
    assert str(a.noise.dtype) == "float16" and a.noise.chunks == a.normtex.chunks
    assert np.allclose(np.asarray(a.noise[1, 0]), 0.01, rtol=1e-3)
    import json

    from btfrig.stackformat import DIMS

    meta = json.loads((tmp_path / "n.zarr" / "noise" / "zarr.json").read_text())
    assert meta["dimension_names"] == list(DIMS["noise"])
    with pytest.raises(ValueError, match="no noise array"):
        open_stack(tmp_path / "o.zarr", mode="r+").write_shot_chunks(0, 0, tex, None, sig)
    import shutil  # a version-4 stack that lost its noise array is damaged, not an older stack

    shutil.rmtree(tmp_path / "n.zarr" / "noise")
    from btfrig.errors import FileFormatError

    with pytest.raises(FileFormatError, match="noise"):
        open_stack(tmp_path / "n.zarr")
