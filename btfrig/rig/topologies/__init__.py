"""Rig topologies: each turns a (view, light) pair into candidate joint positions and back.

A topology is built from the ``rig`` config section and proposes *candidates* (every
branch of its inverse kinematics, as ``{axis: position}`` dicts, angles in degrees);
:class:`btfrig.rig.kinematics.RigModel` checks limits and picks one. ``forward`` maps
positions to a :class:`btfrig.frames.ShotGeometry`. All three keep the sample's reference
plane centre at the world origin (the positioner's joint axes intersect there).

``reference``  (:mod:`.reference`) fixed lamp, camera on a rail, 3-joint positioner
``koudelka``   (:mod:`.koudelka`)  fixed camera, lamp on a 2-axis arm, pan/tilt positioner
``dome``       (:mod:`.dome`)      fixed cameras and lamps on a hemisphere, selector axes
"""

from __future__ import annotations

import math

import numpy as np

from btfrig.errors import ConfigError
from btfrig.rig.kinematics import cross3

__all__ = ["Topology", "make_topology", "frame_from_pair", "wrap_deg"]


def wrap_deg(a: float) -> float:
    """Angle in degrees wrapped to (-180, 180]."""
    w = math.fmod(a, 360.0)
    if w <= -180.0:
        w += 360.0
    elif w > 180.0:
        w -= 360.0
    return w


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


class Topology:
    """Base class; see the module docstring."""

    name = "?"
    parallel_cameras = 1

    def __init__(self, rig: dict, model):
        self.rig = rig
        self.model = model

    def candidates(self, view_dir: np.ndarray, light_dir: np.ndarray, previous: dict) -> list[dict]:
        raise NotImplementedError

    def forward(self, positions: dict):
        raise NotImplementedError


def make_topology(name: str, rig: dict, model) -> Topology:
    from btfrig.rig.topologies.dome import Dome
    from btfrig.rig.topologies.koudelka import Koudelka
    from btfrig.rig.topologies.reference import Reference

    classes = {"reference": Reference, "koudelka": Koudelka, "dome": Dome}
    if name not in classes:
        raise ConfigError(f"rig.topology: unknown topology {name!r} (use one of {sorted(classes)})")
    return classes[name](rig, model)
