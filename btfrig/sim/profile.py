"""Trapezoidal motion profiles of the simulated axes (servo and rail).

The simulated devices use the planner's own model, :func:`btfrig.rig.motion.trapezoid_time` and
:func:`btfrig.rig.motion.trapezoid_position`, so predicted and simulated durations agree by
construction. Here they take a signed displacement (the devices keep ``from`` and ``to``) and
also allow ``accel = inf`` (a Dynamixel with Profile Acceleration 0 steps straight to speed).
"""

from __future__ import annotations

import math

from btfrig.rig import motion

__all__ = ["trapezoid_position", "trapezoid_time"]


def trapezoid_time(distance: float, v_max: float, a_max: float) -> float:
    """Duration (s) of a rest-to-rest move over ``distance`` (units) at ``v_max`` (units/s), ``a_max`` (units/s^2).

    Examples
    --------
    >>> trapezoid_time(90.0, 30.0, 60.0)  # 0.5 s up, 2.5 s cruise, 0.5 s down
    3.5
    >>> trapezoid_time(90.0, 30.0, math.inf)
    3.0
    """
    if math.isinf(a_max) and v_max > 0:
        return abs(float(distance)) / v_max
    return motion.trapezoid_time(distance, v_max, a_max)


def trapezoid_position(t: float, distance: float, v_max: float, a_max: float) -> float:
    """Displacement (units, signed like ``distance``) at ``t`` s after the start of the move (clamped)."""
    if math.isinf(a_max) and v_max > 0:
        total = abs(float(distance)) / v_max
        return float(distance) * min(max(t / total, 0.0), 1.0) if total > 0 else float(distance)
    return motion.trapezoid_position(t, 0.0, float(distance), v_max, a_max)
