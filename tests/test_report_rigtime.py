"""The report's schedule section on a demo-sized simulated run: prediction against the simulated clock.

The run is the demo's 13-direction scheme (169 sample shots plus calibration) on the
simulated rig with the planar stand-in renderer and a bracket of three exposures (the
auto-exposure is made to bracket by a strict underexposure limit). The plan record's own
figure ignores the brackets; :func:`btfrig.pipeline.rigtime.rig_time` counts every frame.
"""

import pytest

from acq_testing import tiny_config
from btfrig.pipeline.demo import demo_sampling_csv
from btfrig.pipeline.reportdata import read_journal, timeline
from btfrig.pipeline.rigtime import rig_time

#: The stated tolerance: predicted rig time of the frames within 2 % of the simulated clock's.
TOLERANCE = 0.02


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_prediction_counts_every_frame_and_matches_the_simulated_clock(tmp_path):
    from btfrig.cli import main

    cfg = tiny_config(tmp_path, time_scale=1e5, acquisition={
        "exposure": {"max_brackets": 3, "underexposed_level": 0.45, "underexposed_max_frac": 0.0}})
    run = tmp_path / "run"
    assert main(["measure", str(cfg), "--out", str(run), "--sampling", str(demo_sampling_csv(tmp_path / "s.csv")),
                 "--quiet"]) == 0
    records = read_journal(run)
    # every exposure of the brackets is judged (shotcheck.JUDGE_LONGER_EXPOSURES); with saturation read from
    # the quads' mean this run had 71 good frames judged bad (65 lamp, 6 sharp), and none may be
    checked = [r["check"] for r in records if r.get("type") == "shot" and r.get("check")]
    assert len(checked) >= 3 * 169 and not [c for c in checked if c["status"] == "bad"]
    rt = rig_time(run, records)
    pred = rt["predicted"]
    assert rt["clock"] == "simulated clock" and pred["n_brackets"] == 3
    assert pred["n_frames"] == len(rt["measured_t_s"]) > 3 * 169
    assert abs(rt["relative_error"]) < TOLERANCE, rt["relative_error"]
    # the plan record's own figure (one exposure per shot) is far off: what the report used to compare
    assert timeline(records)["predicted_total_s"] < 0.5 * rt["measured_frames_s"]
    assert rt["before_first_s"] > 0  # homing and auto-exposure happen before the first frame


def test_dome_run_is_predicted_with_the_dry_runs_parallel_model(tmp_path):
    """A reduced dome (btfrig.testing.dome, 4 flashes x 4 cameras plus white and dark frames): the report's
    prediction is the dry run's (the plan record's ``run_s``, :func:`btfrig.acquisition.parallel.grouped_timeline`)
    and matches the simulated clock; the serial model it used before is several times too long."""
    import math

    import numpy as np

    from btfrig.acquisition.cli import measure
    from btfrig.acquisition.schedule import AxisModel
    from btfrig.config import load_config
    from btfrig.pipeline.rigtime import frame_trigger_times
    from btfrig.rig.kinematics import RigModel
    from btfrig.testing.dome import reduced_dome

    cfg_path = reduced_dome(tmp_path, n_dirs=4)
    run = tmp_path / "run"
    assert measure(cfg_path, run, time_scale=math.inf, progress=False) == 0
    records = read_journal(run)
    rt = rig_time(run, records)
    pred = rt["predicted"]
    plan = next(r for r in records if r["type"] == "plan")
    assert pred["model"] == "parallel" and rt["clock"] == "simulated clock"
    assert pred["total_s"] == pytest.approx(plan["predicted"]["run_s"], rel=1e-9)  # one model with the dry run
    assert pred["n_frames"] == len(rt["measured_t_s"])
    assert abs(rt["relative_error"]) < TOLERANCE, rt["relative_error"]
    np.testing.assert_allclose(rt["predicted_t_s"], rt["measured_t_s"], atol=0.06)  # frame by frame
    cfg = load_config(cfg_path)
    rig = RigModel.from_config(cfg)
    model = AxisModel.from_rig(rig)
    ex = [float(e["exposure_s"]) + float(cfg.section("camera")["trigger_latency_s"])
          for e in next(r for r in records if r["type"] == "exposure")["exposures"]]
    serial = frame_trigger_times(model, plan["shots"], exposures_s=ex, transfer_s=1.5,
                                 start=np.array([rig.home()[n] for n in model.names]))
    assert serial[-1] - serial[0] > 2.5 * rt["measured_frames_s"]  # what the report predicted before
