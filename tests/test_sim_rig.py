"""SimRig: endpoints from the config, truth, targets."""

import numpy as np
import pytest

from btfrig.sim.rig import SimRig
from test_station import rig_config


def test_ports_truth_targets_and_config_fields():
    cfg = rig_config(time_scale=250.0, positioning_error={"offset_deg": 0.0, "axes": {"tilt": {"offset_deg": 0.5}}})
    with SimRig(cfg, seed=3) as sim:
        assert sim.clock.time_scale == 250.0
        assert set(sim.ports) == {"rail_ctl", "servos", "lamp"} and sim.camera is None
        truth = sim.true_positions()
        assert set(truth) == {"rail", "yaw", "tilt", "roll"}
        assert truth["yaw"] == 0.0 and truth["rail"] == 0.0  # no offset configured for them
        assert 0.0 < abs(truth["tilt"]) < 2.5  # only tilt has an (unseen) encoder offset
        view = sim.geometry().local_view_dir()
        assert view.shape == (3,) and np.isclose(np.linalg.norm(view), 1.0)
        sim.set_target("white")
        assert sim.target == "white"
        with pytest.raises(ValueError, match="unknown target 'grey'"):
            sim.set_target("grey")
    assert sim.ports  # closed but still describes what it was


def test_faults_argument_overrides_config():
    cfg = rig_config(faults=[{"device": "lamp", "kind": "error", "at": 1}])
    with SimRig(cfg, seed=0, faults=[]) as sim:
        assert sim.faults.rules == []
    with SimRig(cfg, seed=0) as sim:
        assert len(sim.faults.rules) == 1
    with pytest.raises(ValueError, match="unknown fault kind"):
        SimRig(cfg, seed=0, faults=[{"device": "lamp", "kind": "smoke", "at": 1}])
    with pytest.raises(ValueError, match=r"sim.faults\[0\].device: 'servo' is not a device of rig.devices "
                                         r"\(did you mean 'servos'\?\)"):
        SimRig(cfg, seed=0, faults=[{"device": "servo", "kind": "overload", "at": 1}])
