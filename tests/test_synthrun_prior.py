"""The synthetic run's pose prior (its stand-in rig's commanded look-at pose) registers its grazing views."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.postprocess.pipeline import postprocess_run, summary_path
from btfrig.testing.synthrun import LookAtPrior, make_synthetic_run, synthetic_pose_prior
from btfrig.testing.synthetic import look_at_pose


def test_the_prior_is_the_nominal_look_at_pose_and_only_for_synthetic_runs():
    prior = synthetic_pose_prior({"synthetic": {"distance_m": 0.7, "commanded_pose": "look-at"}})
    vd = dir_from_angles(np.deg2rad(80), 0.3)
    R, t = prior({"view_dir": vd.tolist()})
    R0, t0 = look_at_pose(vd, 0.7)
    assert np.allclose(R, R0) and np.allclose(t, t0)
    assert prior({"role": "dark"}) is None
    assert pickle.loads(pickle.dumps(prior)).distance == 0.7  # travels to workers
    assert synthetic_pose_prior({"rig": {}}) is None and synthetic_pose_prior(None) is None
    assert isinstance(prior, LookAtPrior)


@pytest.mark.parametrize("with_prior", [True, False])
def test_a_grazing_synthetic_view_registers_with_the_prior(tmp_path, with_prior):
    views = np.array([dir_from_angles(0.0, 0.0), dir_from_angles(np.deg2rad(85), np.deg2rad(20))])
    lights = np.array([dir_from_angles(np.deg2rad(th), np.deg2rad(ph)) for th, ph in ((0, 0), (40, 90), (60, 200))])
    made = make_synthetic_run(tmp_path / "run", view_dirs=views, light_dirs=lights, seed=3)
    out = tmp_path / "s.zarr"
    kw = {"pose_prior_for": synthetic_pose_prior} if with_prior else {}
    try:
        postprocess_run(tmp_path / "run", out=out, resolution=64, workers=1, **kw)
    except Exception as exc:  # noqa: BLE001 - without the prior the whole grazing view slot is flagged
        assert not with_prior, exc
        assert "view" in str(exc)
    summary = json.loads(summary_path(out).read_text())
    methods = {(s["view_index"], s["light_index"]): s.get("registration_method") for s in summary["shots"]
               if s.get("role", "sample") == "sample"}
    grazing = [m for (v, _), m in methods.items() if v == 1]
    if with_prior:
        assert summary["counts"]["flagged"] == 0, summary.get("flags")
        assert grazing and all(m == "prior+markers" for m in grazing), methods
        from btfrig.stackformat import open_stack

        st = open_stack(out)
        truth = made["shots"]
        errs, offs = [], []
        for shot in truth.values():
            if shot["role"] == "sample" and shot["view_index"] == 1:
                got = np.asarray(st.view_dir[1, shot["light_index"]], np.float64)
                errs.append(np.degrees(np.arccos(np.clip(got @ shot["view_dir"], -1, 1))))
                offs.append(np.degrees(np.arccos(np.clip(np.dot(shot["nominal_view_dir"], shot["view_dir"]), -1, 1))))
        # the true actual view direction, not the nominal (the prior's) one, 0.06-0.25 deg away here
        assert max(errs) < 0.1 and np.mean(errs) < np.mean(offs) / 3, (errs, offs)
    else:
        assert not grazing or all(m != "prior+markers" for m in grazing)
