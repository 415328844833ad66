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
