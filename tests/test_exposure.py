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


def test_markers_mask_covers_the_holders_markers_and_their_quiet_zones():
    from btfrig.acquisition.exposure import markers_mask, opening_mask
    from btfrig.config import load_config
    from btfrig.rig.kinematics import RigModel

    cfg = load_config("configs/sim-rig.yaml")
    rig = RigModel.from_config(cfg)
    cam = cfg.section("camera")
    shape = (cam["height"], cam["width"])
    g = rig.forward(rig.solve([0, 0, 1], dir_from_angles(np.radians(40), 0.0)).positions)
    m = markers_mask(g, cam, shape=shape)
    # 8 squares of 32 mm (24 mm marker + 4 mm quiet zone each side) at 1 m with f = 1666.7 px: 53.3 px each
    assert m.sum() == pytest.approx(8 * 53.33 ** 2, rel=0.05)
    assert not (m & opening_mask(g, cam, shape=shape, shrink=1.0)).any()  # none of the sample opening
    steep = markers_mask(rig.forward(rig.solve(dir_from_angles(np.radians(75), 0.0), [0, 0, 1]).positions), cam,
                         shape=shape)
    assert 0.15 * m.sum() < steep.sum() < 0.4 * m.sum()  # foreshortened by about cos 75 = 0.26


# -- calibration targets (white reference, chart) are tested too ----------------------------------------

def _cfg_shots():
    """Sample shots at 4 light angles, white "cross"-like shots and a chart shot (frontal views)."""
    n = [0.0, 0.0, 1.0]
    shots = []
    for th in (10, 40, 60, 80):
        shots.append({"role": "sample", "target": "sample", "lamp": True, "view_dir": n,
                      "light_dir": dir_from_angles(np.radians(th), 0.0).tolist(), "positions": None,
                      "shot": len(shots)})
    for th in (60, 5, 30):  # the white's brightest configuration (light nearest the normal) is not first
        shots.append({"role": "white", "target": "white", "lamp": True, "view_dir": n,
                      "light_dir": dir_from_angles(np.radians(th), 0.0).tolist(), "positions": None,
                      "shot": len(shots)})
    shots.append({"role": "chart", "target": "chart", "lamp": True, "view_dir": n,
                  "light_dir": dir_from_angles(np.radians(40), 0.0).tolist(), "positions": None, "shot": len(shots)})
    shots.append({"role": "dark", "target": None, "lamp": False, "view_dir": n, "light_dir": n, "positions": None,
                  "shot": len(shots)})
    return shots


def test_calibration_configurations_pick_the_brightest_white_and_the_chart():
    from btfrig.acquisition.exposure import calibration_configurations

    shots = _cfg_shots()
    assert calibration_configurations(shots, 1) == {"white": [5], "chart": [7]}
    assert calibration_configurations(shots, 2) == {"white": [5, 6], "chart": [7]}
    assert calibration_configurations([s for s in shots if s["role"] != "white"], 1) == {"chart": [4]}


def test_white_brighter_than_sample_is_not_saturated_at_the_bracket(tmp_path):
    # sample up to 1.0, white 3x brighter: the sample alone fits one exposure that saturates the white
    p = _policy(exposure_s=0.001)
    scene = LinearScene(tmp_path, {0: 1.0, 1: 0.4, 2: 3.0, 3: 1.2}, p)
    alone = choose_exposure(scene, [0], [1], policy=p, exposure_range=(1e-4, 30.0))
    assert scene(2, alone["exposures"][0]["exposure_s"])["saturated_frac"] > 0.5  # the bug this guards against
    d = choose_exposure(scene, [0], [1], policy=p, exposure_range=(1e-4, 30.0),
                        calibration={"white": [2], "chart": [3]})
    ts = [e["exposure_s"] for e in d["exposures"]]
    assert ts == sorted(ts) and len(ts) <= p["max_brackets"]
    for config in (2, 3, 0):  # every role's brightest configuration within the policy at the shortest exposure
        assert scene(config, ts[0])["saturated_frac"] <= p["saturated_max_frac"]
    assert scene(1, ts[-1])["underexposed_frac"] <= p["underexposed_max_frac"]
    assert d["t_short"] == pytest.approx(d["t_short_by_role"]["white"]) and d["t_short"] < alone["t_short"] / 2
    assert {t["role"] for t in d["tests"]} == {"white", "chart", "sample"} and not d["warnings"]


class StandInEngine:
    """Stand-in for the engine executing the auto-exposure plan (its steps set_target, lamp, exposure_limits,
    test_capture, exposure): a linear camera whose radiance is the reflectance of the target *in the holder*
    x cos theta_l."""

    REFLECTANCE = {"sample": 0.25, "white": 0.95, "chart": 0.6}

    def __init__(self, tmp_path, shots):
        from types import SimpleNamespace

        self.shots, self.target, self.lamp, self.log = shots, None, False, []
        self.camera = SimpleNamespace(exposure_limits=SimpleNamespace(low=1e-4, high=30.0))
        self.texture = np.random.default_rng(2).uniform(0.3, 1.0, (64, 64))
        self.journaled = []

    def run(self, plan):
        """Execute a generator plan as the engine does: each step's result is sent back into it."""
        result = None
        try:
            while True:
                step = plan.send(result)
                result = self.execute(step.kind, **step.args)
        except StopIteration as stop:
            return stop.value

    def execute(self, kind, **a):
        if kind == "exposure_limits":
            return self.camera.exposure_limits.low, self.camera.exposure_limits.high
        if kind == "test_capture":
            return self.test_capture(self.shots[a["shot"]], a["exposure_s"], a["gain"], a["path"])
        if kind == "exposure":
            self.journaled.append(a)
            return None
        return self.step(kind, **a)

    def step(self, kind, **a):
        if kind == "set_target":
            self.target = a["target"]
        elif kind == "lamp":
            self.lamp = a["on"]

    def radiance(self, shot, target):
        return self.REFLECTANCE[target] * max(shot["light_dir"][2], 0.0) * self.lamp

    def write(self, shot, target, exposure_s, path):
        dn = BLACK + self.radiance(shot, target) * self.texture * exposure_s * 4e4
        write_dng(path, np.clip(np.round(dn), 0, WHITE).astype(np.uint16), black_level=BLACK, white_level=WHITE)

    def test_capture(self, shot, exposure_s, gain, path):
        self.log.append((shot["role"], self.target))
        self.write(shot, self.target, exposure_s, path)


def test_auto_exposure_plan_covers_the_white_target_with_it_in_the_holder(tmp_path):
    from btfrig.acquisition.exposure import auto_exposure_plan

    p = _policy(exposure_s=0.01, test_configs=1)
    shots = _cfg_shots()
    eng = StandInEngine(tmp_path, shots)
    rec = eng.run(auto_exposure_plan(shots, p, run_dir=tmp_path))
    assert eng.journaled == [rec]  # the plan's last step hands the decision to the engine (which journals it)
    assert [t["file"] for t in rec["tests"]] == [f"exposure/test_{i:03d}.dng" for i in range(len(rec["tests"]))]
    assert all(role == target for role, target in eng.log)  # each test frame with its own target in
    assert {r for r, _ in eng.log} == {"white", "chart", "sample"} and eng.target == "sample"
    assert rec["calibration_configs"] == {"white": [5], "chart": [7]}
    t0, t1 = rec["exposures"][0]["exposure_s"], rec["exposures"][-1]["exposure_s"]
    path = tmp_path / "check.dng"
    for config in (5, 7, 0):  # brightest white, chart, brightest sample: unsaturated at the shortest exposure
        eng.write(shots[config], shots[config]["target"], t0, path)
        assert frame_stats(path, **_stats_kw(p))["saturated_frac"] <= p["saturated_max_frac"], shots[config]["role"]
    eng.write(shots[3], "sample", t1, path)  # darkest sample exposed at the longest
    assert frame_stats(path, **_stats_kw(p))["underexposed_frac"] <= p["underexposed_max_frac"]
