"""Hardware-free geometry of the rig: the leaf that kinematics and every topology import.

Nothing here knows a device or a config file beyond one axis entry: rotations about the world
axes (radians), the OpenCV ``look_at`` camera pose, the configured :class:`Axis` record (limits,
speeds, home in axis units: deg, mm or index), :class:`Unreachable`, and the small helpers the
topologies share (:func:`frame_from_pair`, :func:`wrap_deg`). It imports only numpy and the
standard library, so :mod:`btfrig.rig.kinematics` and :mod:`btfrig.rig.topologies` can both import
it without importing each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Axis", "Unreachable", "cross3", "frame_from_pair", "look_at", "rot_y", "rot_z", "wrap_deg"]


class Unreachable(Exception):
    """The rig cannot take this (view, light) pair; ``reason`` says why (axis, limit, holder...)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Axis:
    """One configured axis. Limits, speeds and home are in axis units (deg, mm or index)."""

    name: str
    kind: str  # rotary | linear | selector
    device: str
    channel: object
    lower: float
    upper: float
    max_speed: float
    accel: float
    settle: float
    home: float
    tolerance: float
    switch_time: float = 0.0

    @property
    def unit(self) -> str:
        return {"rotary": "deg", "linear": "mm", "selector": ""}[self.kind]

    @classmethod
    def from_config(cls, name: str, ax: dict) -> "Axis":
        kind = ax["kind"]
        if kind == "selector":
            return cls(name, kind, ax["device"], ax["channel"], 0, ax["count"] - 1, math.inf, math.inf,
                       ax["settle_s"], ax["home_index"], 0.0, ax["switch_time_s"])
        u = "deg" if kind == "rotary" else "mm"
        lo, hi = ax[f"limits_{u}"]
        return cls(name, kind, ax["device"], ax["channel"], lo, hi, ax[f"max_speed_{u}_s"], ax[f"accel_{u}_s2"],
                   ax["settle_s"], ax[f"home_{u}"], ax["tolerance"])

    def violation(self, x: float) -> str | None:
        """None when ``x`` is within the limits, else a one-line reason naming the axis and limit."""
        eps = 1e-9
        if self.kind == "selector" and (x != int(x) or not 0 <= x < self.upper + 1):
            return f"axis {self.name}: index {x} not in 0..{int(self.upper)}"
        if x < self.lower - eps or x > self.upper + eps:
            side = "lower" if x < self.lower else "upper"
            return f"axis {self.name}: {x:.3f} {self.unit} beyond {side} limit [{self.lower:g}, {self.upper:g}]"
        return None


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def look_at(position, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Camera-to-world (4, 4) of an OpenCV camera at ``position`` looking at ``target``.

    Image up is world +z (world +y for a camera looking straight up or down).
    """
    p = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - p
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 1 - 1e-9 else np.array([0.0, 1.0, 0.0])
    x = cross3(z, up)
    x /= np.linalg.norm(x)
    y = cross3(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, p
    return m


def cross3(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def frame_from_pair(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal frame (3, 3), columns ``[a, b_perp, a x b_perp]``; ``b_perp`` is ``b``'s part normal to ``a``.

    When ``b`` is parallel to ``a`` a fixed perpendicular is used (the rotation about ``a``
    is then arbitrary but deterministic).
    """
    e2 = b - np.dot(b, a) * a
    n = np.linalg.norm(e2)
    if n < 1e-12:
        ref = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e2 = cross3(a, ref)
        n = np.linalg.norm(e2)
    e2 = e2 / n
    return np.stack([a, e2, cross3(a, e2)], axis=1)


def wrap_deg(a: float) -> float:
    """Angle in degrees wrapped to (-180, 180]."""
    w = math.fmod(a, 360.0)
    if w <= -180.0:
        w += 360.0
    elif w > 180.0:
        w -= 360.0
    return w
