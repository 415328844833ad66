"""SimCamera: renders the rig's state into DNGs, deterministic per file, injects camera faults."""

import numpy as np
import pytest

from btfrig.config import Config
from btfrig.rig.camera import CaptureFailed, DiskFull
from btfrig.sim.camera import SimCamera
from btfrig.sim.dng import read_dng_raw
from btfrig.sim.faults import FaultPlan
from sim_helpers import FakeRig, shot

CFG = Config.from_dict({"sim": {"render": {"spp": 4}}})


def test_planar_capture_writes_a_deterministic_dng(tmp_path):
    rig = FakeRig(shot(30.0))
    cam = SimCamera(CFG, sim_rig=rig, renderer="planar")
    info = cam.capture(0.01, 1.0, tmp_path / "000001_b0.dng").wait(30)
    a = read_dng_raw(info["path"])
    cam.capture(0.01, 1.0, tmp_path / "000002_b0.dng").wait(30)
    again = SimCamera(CFG, sim_rig=rig, renderer="planar")
    (tmp_path / "r2").mkdir()
    b = read_dng_raw(again.capture(0.01, 1.0, tmp_path / "r2" / "000001_b0.dng").wait(30)["path"])
    c = read_dng_raw(tmp_path / "000002_b0.dng")
    assert a.shape == (384, 512) and np.array_equal(a, b) and not np.array_equal(a, c)
    assert 256 < np.median(a) < 4095  # a sensible exposure at 10 ms
    import rawpy

    with rawpy.imread(str(info["path"])) as r:  # AsShotNeutral (camera RGB of the lamp's white)
        wb = np.array(r.camera_whitebalance[:3])
    assert np.allclose(1 / wb, cam.colour_tags[1], rtol=1e-3) and cam.colour_tags[1][1] == 1.0


def test_exposure_saturates_and_lamp_off_gives_a_dark_frame(tmp_path):
    rig = FakeRig(shot(0.0), target="white")
    cam = SimCamera(CFG, sim_rig=rig, renderer="planar")
    long = read_dng_raw(cam.capture(1.0, 4.0, tmp_path / "long.dng").wait(30)["path"])
    assert (long == 4095).mean() > 0.2
    rig.lit = False
    dark = read_dng_raw(cam.capture(0.01, 1.0, tmp_path / "dark.dng").wait(30)["path"])
    assert abs(dark.mean() - 256) < 1.0


def test_camera_faults_are_injected(tmp_path):
    plan = FaultPlan([{"device": "camera", "kind": "capture_error", "at": 1},
                      {"device": "camera", "kind": "disk_full", "at": 2}])
    cam = SimCamera(CFG, sim_rig=FakeRig(shot(0.0)), faults=plan, renderer="planar")
    with pytest.raises(CaptureFailed):
        cam.capture(0.01, 1.0, tmp_path / "a.dng").wait(30)
    with pytest.raises(DiskFull):
        cam.capture(0.01, 1.0, tmp_path / "b.dng").wait(30)
    assert not (tmp_path / "b.dng").exists()
    assert cam.capture(0.01, 1.0, tmp_path / "c.dng").wait(30)["bytes"] > 0


@pytest.mark.mitsuba
def test_mitsuba_capture_follows_the_target(tmp_path):
    rig = FakeRig(shot(20.0), target="white")
    cam = SimCamera(CFG, sim_rig=rig, renderer="mitsuba")
    white = read_dng_raw(cam.capture(0.01, 1.0, tmp_path / "w.dng").wait(60)["path"]).astype(float)
    rig.target = "chart"
    chart = read_dng_raw(cam.capture(0.01, 1.0, tmp_path / "c.dng").wait(60)["path"]).astype(float)
    centre = np.s_[150:230, 200:310]
    assert white[centre].mean() > chart[centre].mean() + 200


def test_lamp_power_scales_the_frame(tmp_path):
    class Lamp:
        power_w = 75.0

    rig = FakeRig(shot(0.0), target="white")
    cam = SimCamera(CFG, sim_rig=rig, renderer="planar")
    full = cam.render_radiance(name="a")
    rig.lamp = Lamp()
    assert np.allclose(cam.render_radiance(name="a"), 0.5 * full)


@pytest.mark.mitsuba
def test_a_bracket_renders_once_and_a_fresh_camera_renders_the_same(tmp_path):
    """Frames of one state share one render (seeded by the state, not the file name), so a
    resumed run that starts mid-bracket sees the radiance the uninterrupted run saw."""
    rig = FakeRig(shot(30.0))
    cam = SimCamera(CFG, sim_rig=rig, renderer="mitsuba")
    r0 = cam.render_radiance()
    cam.capture(0.01, 1.0, tmp_path / "000001_b0.dng").wait(60)
    cam.capture(0.08, 1.0, tmp_path / "000001_b1.dng").wait(60)
    assert cam.renders == 1
    fresh = SimCamera(CFG, sim_rig=rig, renderer="mitsuba")
    # equal up to float rounding (a new scene's BVH is built anew: ~1e-6 relative on ~1 % of pixels)
    assert np.allclose(fresh.render_radiance(), r0, rtol=1e-4, atol=1e-4)
    fresh._last_render = None
    fresh.seed += 1  # another seed: Monte Carlo noise of order 10 %
    assert not np.allclose(fresh.render_radiance(), r0, rtol=1e-2, atol=1e-2)
    rig._g = shot(31.0)
    moved = cam.render_radiance()
    assert cam.renders == 2 and not np.array_equal(moved, r0)
    # the sensor noise still differs frame by frame (seeded by the file name)
    a = read_dng_raw(tmp_path / "000001_b0.dng").astype(float)
    cam2 = SimCamera(CFG, sim_rig=FakeRig(shot(30.0)), renderer="mitsuba")
    b = read_dng_raw(cam2.capture(0.01, 1.0, tmp_path / "000002_b0.dng").wait(60)["path"]).astype(float)
    assert not np.array_equal(a, b) and abs(a.mean() - b.mean()) < 2.0
