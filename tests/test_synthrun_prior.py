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


class _NoLampPrior(LookAtPrior):
    """The prior without the lamp: the light then turns with the view's least rotation (no roll)."""

    lamp_in_camera = None


@pytest.mark.parametrize("prior_cls", [LookAtPrior, _NoLampPrior])
def test_the_light_direction_comes_from_the_measured_pose_and_the_lamp(tmp_path, prior_cls):
    """The stack's light direction against the synthetic run's true one (its pose perturbed by up to
    0.5 deg, roll included): from the measured pose and the prior's lamp it is as good as the measured
    view, shot by shot; turning the nominal light with the view's least rotation leaves the roll's error.
    (At this 758x502 camera the frontal view's markers leave 0.14-0.28 deg of tilt, so the view is the bar.)"""
    views = np.array([dir_from_angles(np.deg2rad(th), np.deg2rad(ph)) for th, ph in ((0, 0), (45, 30), (70, 200))])
    lights = np.array([dir_from_angles(np.deg2rad(th), np.deg2rad(ph)) for th, ph in ((0, 0), (40, 90), (60, 200))])
    made = make_synthetic_run(tmp_path / "run", view_dirs=views, light_dirs=lights, seed=5, jitter_deg=0.5)
    out = tmp_path / "s.zarr"
    postprocess_run(tmp_path / "run", out=out, resolution=64, workers=1,
                    pose_prior_for=lambda cfg: prior_cls(synthetic_pose_prior(cfg).distance))
    from btfrig.stackformat import open_stack

    st = open_stack(out)
    summary = json.loads(summary_path(out).read_text())
    froms = {s.get("light_from") for s in summary["shots"] if s.get("role", "sample") == "sample" and s["ok"]}
    def angle(a, b):
        return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))

    err_l, err_v, off = [], [], []
    for shot in made["shots"].values():
        if shot["role"] != "sample":
            continue
        v, lt = shot["view_index"], shot["light_index"]
        err_l.append(angle(np.asarray(st.light_dir[v, lt], np.float64), shot["light_dir"]))
        err_v.append(angle(np.asarray(st.view_dir[v, lt], np.float64), shot["view_dir"]))
        off.append(angle(shot["nominal_light_dir"], shot["light_dir"]))
    err_l, err_v, off = np.array(err_l), np.array(err_v), np.array(off)
    if prior_cls is LookAtPrior:
        assert froms == {"lamp"}, froms
        assert np.all(err_l <= err_v + 0.01), (err_l, err_v)
    else:
        assert froms == {"view"}, froms
        assert err_l.mean() > err_v.mean() + 0.05 and err_l.mean() > off.mean() / 2, (err_l, err_v, off)
