"""Tests for btfrig.acquisition.exposure: DNG statistics, brightness prediction, exposure choice.

Test frames are real DNGs (btfrig.sim.dng) of a stand-in linear scene: pixel values
proportional to exposure x the configuration's radiance, with a fixed spatial texture.
"""

import numpy as np
import pytest

from btfrig.acquisition.exposure import (
    brightness_score,
    choose_exposure,
    frame_stats,
    read_raw,
    test_configurations as pick_test_configurations,
)
from btfrig.config import Config
from btfrig.frames import dir_from_angles
from btfrig.sim.dng import write_dng

BLACK, WHITE = 256, 4095


def _policy(**kw):
    p = Config.from_dict({"acquisition": {"exposure": kw}}).section("acquisition")["exposure"]
    return p


def _stats_kw(p):
    return {k: p[k] for k in ("saturation_level", "underexposed_level", "roi_frac", "saturated_max_frac",
                              "underexposed_max_frac")}


class LinearScene:
    """Stand-in camera: DN = black + radiance[config] * texture * exposure_s * 1e5, clipped."""

    def __init__(self, tmp_path, radiance, policy):
        self.tmp, self.radiance, self.policy = tmp_path, radiance, policy
        rng = np.random.default_rng(1)
        self.texture = rng.uniform(0.3, 1.0, (64, 64))
        self.n = 0

    def __call__(self, config, exposure_s):
        dn = BLACK + self.radiance[config] * self.texture * exposure_s * 1e5
        raw = np.clip(np.round(dn), 0, WHITE).astype(np.uint16)
        path = self.tmp / f"t{self.n}.dng"
        self.n += 1
        write_dng(path, raw, black_level=BLACK, white_level=WHITE)
        return frame_stats(path, **_stats_kw(self.policy))


def test_read_raw_roundtrip(tmp_path):
    raw = np.arange(64 * 32, dtype=np.uint16).reshape(32, 64) % 4000 + 100
    write_dng(tmp_path / "a.dng", raw, black_level=BLACK, white_level=WHITE)
    img, black, white = read_raw(tmp_path / "a.dng")
    np.testing.assert_array_equal(img, raw)
    assert (black, white) == (BLACK, WHITE)


def test_frame_stats_fractions(tmp_path):
    raw = np.full((40, 40), BLACK, np.uint16)
    raw[:, :10] = WHITE  # a quarter saturated
    write_dng(tmp_path / "a.dng", raw, black_level=BLACK, white_level=WHITE)
    p = _policy()
    s = frame_stats(tmp_path / "a.dng", **{**_stats_kw(p), "roi_frac": 1.0})
    assert s["saturated_frac"] == pytest.approx(0.25)
    assert s["underexposed_frac"] == pytest.approx(0.75)


def test_brightness_prediction_orders_geometry():
    n = np.array([0.0, 0.0, 1.0])
    near_specular = brightness_score(dir_from_angles(np.radians(10), 0.0), dir_from_angles(np.radians(10), np.pi))
    grazing = brightness_score(n, dir_from_angles(np.radians(80), 0.0))
    off = brightness_score(dir_from_angles(np.radians(60), 0.0), dir_from_angles(np.radians(30), 0.0))
    assert near_specular > off > grazing
    shots = [{"role": "sample", "view_dir": n.tolist(), "light_dir": dir_from_angles(np.radians(t), 0.0).tolist()}
             for t in (10, 80, 40, 70)]
    bright, dark = pick_test_configurations(shots, 1)
    assert bright == [0] and dark == [1]


def test_single_exposure_when_range_is_small(tmp_path):
    p = _policy(exposure_s=0.001)
    scene = LinearScene(tmp_path, {0: 1.0, 1: 0.5}, p)
    d = choose_exposure(scene, [0], [1], policy=p, exposure_range=(1e-4, 30.0))
    assert len(d["exposures"]) == 1
    t = d["exposures"][0]["exposure_s"]
    assert scene(0, t)["saturated_frac"] <= p["saturated_max_frac"]
    assert scene(1, t)["underexposed_frac"] <= p["underexposed_max_frac"]
    assert d["tests"] and not d["warnings"]


def test_bracket_when_range_is_large(tmp_path):
    p = _policy(exposure_s=0.01, bracket_ratio=8.0, max_brackets=3)
    scene = LinearScene(tmp_path, {0: 1.0, 1: 0.002}, p)
    d = choose_exposure(scene, [0], [1], policy=p, exposure_range=(1e-4, 30.0))
    ts = [e["exposure_s"] for e in d["exposures"]]
    assert 2 <= len(ts) <= 3 and ts == sorted(ts)
    assert scene(0, ts[0])["saturated_frac"] <= p["saturated_max_frac"]   # shortest: brightest unsaturated
    assert scene(1, ts[-1])["underexposed_frac"] <= p["underexposed_max_frac"]  # longest: darkest exposed


def test_fixed_policy_takes_no_test_shots(tmp_path):
    p = _policy(policy="fixed", exposure_s=0.02)
    d = choose_exposure(lambda c, t: pytest.fail("no test shots under policy fixed"), [0], [1], policy=p)
    assert d["exposures"] == [{"exposure_s": 0.02, "gain": 1.0}] and d["tests"] == []


def test_saturating_even_at_minimum_warns(tmp_path):
    p = _policy(exposure_s=0.001, min_s=0.001)
    scene = LinearScene(tmp_path, {0: 1000.0, 1: 1.0}, p)
    d = choose_exposure(scene, [0], [1], policy=p, exposure_range=(1e-4, 30.0))
    assert d["exposures"][0]["exposure_s"] == pytest.approx(0.001)
    assert any("saturate" in w for w in d["warnings"])


def test_opening_mask_follows_the_geometry():
    from btfrig.acquisition.exposure import opening_mask
    from btfrig.config import load_config
    from btfrig.rig.kinematics import RigModel

    cfg = load_config("configs/sim-rig.yaml")
    rig = RigModel.from_config(cfg)
    cam = cfg.section("camera")
    shape = (cam["height"], cam["width"])
    frontal = opening_mask(rig.forward(rig.solve([0, 0, 1], dir_from_angles(np.radians(40), 0.0)).positions),
                           cam, shape=shape)
    oblique = opening_mask(rig.forward(rig.solve(dir_from_angles(np.radians(60), 0.0), [0, 0, 1]).positions),
                           cam, shape=shape)
    # 80 mm of the 100 mm opening at 1 m with f = 1666.7 px: about 133 px square when frontal
    assert frontal.sum() == pytest.approx(133.3 ** 2, rel=0.05)
    assert frontal[shape[0] // 2, shape[1] // 2]
    assert oblique.sum() == pytest.approx(0.5 * frontal.sum(), rel=0.08)  # foreshortened by cos 60
