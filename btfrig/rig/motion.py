"""Trapezoidal motion profiles: one model for the scheduler's predictions and the simulated axes.

An axis accelerates at ``accel`` up to ``max_speed``, cruises, and decelerates at ``accel``
to rest at the target (a triangle profile when the distance is too short to reach
``max_speed``). Units are the axis's (deg or mm; per second and per second squared).
Both the acquisition scheduler and the simulated devices call these functions, so a
predicted move and a simulated move take the same time.

Examples
--------
>>> trapezoid_time(90.0, max_speed=30.0, accel=60.0)   # 0.5 s up, 2.5 s cruise, 0.5 s down
3.5
>>> round(trapezoid_position(1.75, 0.0, 90.0, max_speed=30.0, accel=60.0), 6)
45.0
"""

from __future__ import annotations

import logging
import math

__all__ = ["trapezoid_time", "trapezoid_position", "axis_move_time", "move_time"]

log = logging.getLogger(__name__)


def _check(max_speed, accel):
    if not (max_speed > 0 and math.isfinite(max_speed)):
        raise ValueError(f"trapezoid: max_speed must be positive and finite, got {max_speed}")
    if not accel > 0:  # inf is allowed: the axis steps straight to max_speed (no ramps)
        raise ValueError(f"trapezoid: accel must be positive (or inf), got {accel}")


def trapezoid_time(distance: float, max_speed: float, accel: float) -> float:
    """Duration (s) of a rest-to-rest move over ``|distance|`` (axis units).

    Parameters
    ----------
    distance : float
        Signed or unsigned travel; only its magnitude matters.
    max_speed : float
        Cruise speed, units/s (> 0).
    accel : float
        Acceleration and deceleration, units/s^2 (> 0; ``inf``: no ramps).
    """
    _check(max_speed, accel)
    d = abs(float(distance))
    if math.isinf(accel):
        return d / max_speed
    d_ramp = max_speed * max_speed / accel  # distance spent accelerating plus decelerating
    if d <= d_ramp:
        return 2.0 * math.sqrt(d / accel)
    return d / max_speed + max_speed / accel


def trapezoid_position(t: float, start: float, end: float, max_speed: float, accel: float) -> float:
    """Position at time ``t`` (s after the move began) of the move ``start`` -> ``end``.

    Clamped: ``start`` for ``t <= 0``, ``end`` once the move is over.
    """
    _check(max_speed, accel)
    d = abs(end - start)
    sign = 1.0 if end >= start else -1.0
    total = trapezoid_time(d, max_speed, accel)
    if t <= 0 or d == 0:
        return float(start) if t <= 0 else float(end)
    if t >= total:
        return float(end)
    if math.isinf(accel):
        return float(start + sign * max_speed * t)
    v_peak = min(max_speed, math.sqrt(d * accel))
    t_ramp = v_peak / accel
    if t < t_ramp:
        s = 0.5 * accel * t * t
    elif t <= total - t_ramp:
        s = 0.5 * accel * t_ramp * t_ramp + v_peak * (t - t_ramp)
    else:
        r = total - t
        s = d - 0.5 * accel * r * r
    return float(start + sign * s)


def axis_move_time(axis, start: float, end: float) -> float:
    """Time (s) for one axis (a :class:`btfrig.rig.kinematics.Axis`) to move and settle.

    Zero when the axis does not move. Selector axes take ``switch_time`` plus ``settle``.
    """
    if start == end:
        return 0.0
    if axis.kind == "selector":
        return axis.switch_time + axis.settle
    return trapezoid_time(end - start, axis.max_speed, axis.accel) + axis.settle


def _positions(p) -> dict:
    return p.positions if hasattr(p, "positions") else dict(p)


def move_time(rig, from_pose, to_pose) -> float:
    """Time (s) from ``from_pose`` to ``to_pose``: axes move concurrently, the slowest decides.

    Parameters
    ----------
    rig : btfrig.rig.kinematics.RigModel
    from_pose, to_pose : Pose or dict
        Poses or ``{axis: position}`` dicts (axis units). Axes missing from either stay put.
    """
    a, b = _positions(from_pose), _positions(to_pose)
    t = 0.0
    for name, axis in rig.axes.items():
        if name in a and name in b:
            t = max(t, axis_move_time(axis, a[name], b[name]))
    return t
