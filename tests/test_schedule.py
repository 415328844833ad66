"""Tests for btfrig.acquisition.schedule: motion model, prediction, tour, lower bound."""

import itertools
import time

import numpy as np
import pytest

from btfrig.sampling import get_sampling
from btfrig.acquisition.schedule import (
    AxisModel,
    lexicographic_order,
    lower_bound,
    predict_time,
    schedule_order,
)
from btfrig.config import load_config
from btfrig.rig.kinematics import RigModel
from btfrig.rig.motion import move_time

CONFIG = "configs/sim-rig.yaml"


@pytest.fixture(scope="module")
def rig():
    return RigModel.from_config(load_config(CONFIG))


@pytest.fixture(scope="module")
def h1_subset(rig):
    s = get_sampling("h1")
    shots = []
    for v in range(0, 81, 9):
        for li in range(0, 81, 7):
            pos = rig.solve(s.dirs[v], s.dirs[li]).positions
            shots.append({"view_index": v, "light_index": li, "positions": pos})
    return shots


def test_move_time_matches_rig_motion_model(rig):
    model = AxisModel.from_rig(rig)
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = {n: float(rng.uniform(-90, 90)) for n in model.names}
        b = {n: (a[n] if rng.random() < 0.3 else float(rng.uniform(-90, 90))) for n in model.names}
        pa = np.array([a[n] for n in model.names])
        pb = np.array([b[n] for n in model.names])
        assert model.move_time(pa, pb) == pytest.approx(move_time(rig, a, b), rel=1e-12, abs=1e-12)
    assert model.move_time(pa, pa) == 0.0


def test_predict_time_matches_step_by_step(rig, h1_subset):
    model = AxisModel.from_rig(rig)
    p = model.positions_array(h1_subset)
    order = np.arange(len(p))[::-1]
    ex, tr = (0.01, 0.08), 1.5
    expect = 0.0
    for k, i in enumerate(order):
        m = 0.0 if k == 0 else move_time(rig, h1_subset[order[k - 1]]["positions"], h1_subset[i]["positions"])
        expect += (m if k == 0 else max(m, tr)) + sum(ex) + tr  # one in-place download between brackets
    expect += tr
    assert predict_time(model, p, order, exposures_s=ex, transfer_s=tr) == pytest.approx(expect)


@pytest.mark.parametrize("transfer_s", [0.0, 1.5])
def test_tour_beats_lexicographic_and_respects_bound(rig, h1_subset, transfer_s):
    model = AxisModel.from_rig(rig)
    p = model.positions_array(h1_subset)
    ex = (0.01,)
    t0 = time.perf_counter()
    sched = schedule_order(model, p, transfer_s=transfer_s, exposures_s=ex, budget_s=2.0)
    assert time.perf_counter() - t0 < 10.0
    assert sorted(sched.order.tolist()) == list(range(len(p)))
    lex = predict_time(model, p, lexicographic_order(h1_subset), exposures_s=ex, transfer_s=transfer_s)
    lb = lower_bound(model, p, exposures_s=ex, transfer_s=transfer_s)
    assert sched.predicted_s == pytest.approx(predict_time(model, p, sched.order, exposures_s=ex,
                                                           transfer_s=transfer_s))
    assert lb <= sched.predicted_s + 1e-9
    assert sched.predicted_s < lex if transfer_s == 0.0 else sched.predicted_s <= lex


def test_lower_bound_is_below_brute_force_optimum():
    rng = np.random.default_rng(7)
    model = AxisModel(("a", "b"), np.array([10.0, 30.0]), np.array([20.0, 60.0]), np.array([0.1, 0.2]),
                      np.zeros(2))
    for trial in range(5):
        p = rng.uniform(-90, 90, (7, 2))
        best = min(predict_time(model, p, perm, exposures_s=(0.01,), transfer_s=0.5)
                   for perm in itertools.permutations(range(7)))
        lb = lower_bound(model, p, exposures_s=(0.01,), transfer_s=0.5)
        tour = schedule_order(model, p, transfer_s=0.5, exposures_s=(0.01,), budget_s=1.0).predicted_s
        assert lb <= best + 1e-9 <= tour + 2e-9
        assert tour <= 1.2 * best  # 2-opt/Or-opt lands close to optimal on tiny instances


def test_positions_array_names_the_missing_axis():
    model = AxisModel(("a", "b"), np.ones(2), np.ones(2), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="shot 0: positions lack axis 'b'"):
        model.positions_array([{"positions": {"a": 1.0}}])
    # a shot without positions (a dark frame) stays where the previous one was
    np.testing.assert_array_equal(model.positions_array([{"positions": {"a": 1.0, "b": 2.0}}, {"positions": None}]),
                                  [[1.0, 2.0], [1.0, 2.0]])
