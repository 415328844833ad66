"""btfrig.testing.standin_camera: valid DNG frames on simulated time, injected faults."""

import os

import pytest
import rawpy

from btfrig.rig.camera import CaptureFailed, DiskFull
from btfrig.rig.device import LimitError
from btfrig.rig.lamp import Lamp
from btfrig.sim.rig import SimRig
from btfrig.testing.standin_camera import StandInCamera
from test_station import rig_config


def test_standin_camera_writes_valid_dng_on_sim_time(tmp_path):
    cfg = rig_config()
    with SimRig(cfg, seed=0, time_scale=1000.0) as sim:
        cam = StandInCamera(cfg, sim_rig=sim, clock=sim.clock, faults=sim.faults, name="cam")
        assert cam.describe()["raw_format"] == "DNG"
        t0 = sim.clock.now()
        dark = cam.capture(0.01, 1.0, tmp_path / "dark.dng").wait(5.0)
        assert sim.clock.now() - t0 >= 0.01 + 1.5  # exposure + camera.transfer_time_s
        lamp = Lamp("lamp", sim.ports["lamp"])
        lamp.idle = sim.clock.idle  # waiting on the driver moves simulated time (the warm-up)
        lamp.connect()
        lamp.set(True).wait(5.0)  # through the real driver
        lamp.close()
        sim.set_target("white")
        lit = cam.capture(0.01, 1.0, tmp_path / "lit.dng").wait(5.0)
        assert lit["bytes"] == os.path.getsize(tmp_path / "lit.dng") and len(lit["sha256"]) == 64
        means = []
        for p in (dark["path"], lit["path"]):
            with rawpy.imread(p) as raw:
                means.append(raw.raw_image_visible.mean())
                assert raw.raw_pattern.shape == (2, 2)
        assert means[0] == pytest.approx(256, abs=2) and means[1] > 3000
        assert not any(n.startswith(".") for n in os.listdir(tmp_path))  # no temporary files left
        with pytest.raises(LimitError, match="exposure"):
            cam.capture(100.0, 1.0, tmp_path / "x.dng").wait(1.0)


def test_standin_camera_faults(tmp_path):
    cfg = rig_config(faults=[{"device": "camera", "kind": "capture_error", "at": 1},
                             {"device": "camera", "kind": "disk_full", "at": 2}])
    with SimRig(cfg, seed=0, time_scale=1000.0) as sim:
        cam = StandInCamera(cfg, sim_rig=sim, clock=sim.clock, faults=sim.faults, name="cam")
        with pytest.raises(CaptureFailed, match="cam: camera reported a capture error"):
            cam.capture(0.01, 1.0, tmp_path / "a.dng").wait(5.0)
        with pytest.raises(DiskFull, match="cam: no space left"):
            cam.capture(0.01, 1.0, tmp_path / "b.dng").wait(5.0)
        assert cam.capture(0.01, 1.0, tmp_path / "c.dng").wait(5.0)["path"].endswith("c.dng")
        assert sorted(os.listdir(tmp_path)) == ["c.dng"]
