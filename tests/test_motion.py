"""Trapezoidal profiles: duration, position, limits on speed/acceleration, concurrent move time."""

import math
from pathlib import Path

import numpy as np
import pytest

from btfrig.config import load_config
from btfrig.rig.kinematics import RigModel
from btfrig.rig.motion import axis_move_time, move_time, trapezoid_position, trapezoid_time

ROOT = Path(__file__).resolve().parents[1]


def test_trapezoid_and_triangle_times():
    assert trapezoid_time(90.0, 30.0, 60.0) == pytest.approx(3.5)  # ramps 0.5 s each, cruise 2.5 s
    assert trapezoid_time(-90.0, 30.0, 60.0) == pytest.approx(3.5)
    assert trapezoid_time(10.0, 30.0, 60.0) == pytest.approx(2 * math.sqrt(10 / 60))  # never reaches 30
    assert trapezoid_time(0.0, 30.0, 60.0) == 0.0
    d_ramp = 30.0 ** 2 / 60.0  # both branches agree where they meet
    assert trapezoid_time(d_ramp * (1 - 1e-12), 30, 60) == pytest.approx(trapezoid_time(d_ramp * (1 + 1e-12), 30, 60))
    assert trapezoid_time(90.0, 30.0, math.inf) == pytest.approx(3.0)


@pytest.mark.parametrize("start, end, v, a", [(0, 90, 30, 60), (10, -5, 30, 60), (0, 200, 15, 30), (3, 3.5, 60, 120)])
def test_position_profile_respects_limits(start, end, v, a):
    total = trapezoid_time(end - start, v, a)
    t = np.linspace(-0.1, total + 0.1, 4001)
    x = np.array([trapezoid_position(ti, start, end, v, a) for ti in t])
    assert x[0] == start and x[-1] == end
    assert trapezoid_position(total, start, end, v, a) == pytest.approx(end, abs=1e-12)
    dx = np.diff(x) * np.sign(end - start)
    assert np.all(dx >= -1e-12)  # monotonic
    dt = t[1] - t[0]
    speed = np.abs(np.diff(x)) / dt
    assert speed.max() <= v * (1 + 1e-6)
    acc = np.abs(np.diff(speed)) / dt
    assert acc.max() <= a * 1.01 + 1e-6
    # symmetric: half the distance at half the time
    assert trapezoid_position(total / 2, start, end, v, a) == pytest.approx((start + end) / 2, abs=1e-9)


def test_position_with_infinite_accel_is_linear():
    assert trapezoid_position(1.5, 0.0, 90.0, 30.0, math.inf) == pytest.approx(45.0)


@pytest.mark.parametrize("v, a", [(0, 1), (-1, 1), (1, 0), (math.inf, 1), (1, float("nan"))])
def test_bad_parameters_refused(v, a):
    with pytest.raises(ValueError):
        trapezoid_time(1.0, v, a)


def test_move_time_slowest_axis_plus_settle():
    rig = RigModel.from_config(load_config(ROOT / "configs/sim-rig.yaml"))
    a = {"rail": 0.0, "yaw": 0.0, "tilt": 0.0, "roll": 0.0}
    b = {"rail": 30.0, "yaw": 90.0, "tilt": 0.0, "roll": 10.0}
    rail = trapezoid_time(30.0, 15.0, 30.0) + 0.3
    yaw = trapezoid_time(90.0, 60.0, 120.0) + 0.2
    assert move_time(rig, a, b) == pytest.approx(max(rail, yaw))
    assert move_time(rig, a, a) == 0.0
    assert axis_move_time(rig.axes["tilt"], 5.0, 5.0) == 0.0
    pose = rig.solve([0, 0, 1.0], [0.5, 0, 0.866])
    assert move_time(rig, pose, pose) == 0.0 and move_time(rig, rig.home(), pose) > 0


def test_selector_move_time():
    rig = RigModel.from_config(load_config(ROOT / "configs/dome-rig.yaml"))
    assert move_time(rig, {"camera": 0, "lamp": 0}, {"camera": 5, "lamp": 0}) == 0.0  # camera select: free
    assert move_time(rig, {"camera": 0, "lamp": 0}, {"camera": 0, "lamp": 7}) == pytest.approx(0.05)


def test_docstring_examples():
    import doctest

    from btfrig.rig import motion

    assert doctest.testmod(motion).failed == 0
