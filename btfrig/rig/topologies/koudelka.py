"""Koudelka-style rig: fixed camera, lamp on a two-axis arm, sample on a pan/tilt positioner.

World frame: +z up, origin at the sample centre. The camera sits at ``camera_distance_m``
on world +x looking at the origin. The arm carries the lamp on a sphere of radius
``arm_radius_m``: ``lamp_az`` about world z from +x, ``lamp_el`` above the horizontal.

Positioner: ``R = Rz(pan) Ry(tilt) R0`` maps sample-local to world; ``R0`` (home) faces the
sample frontally to the camera, upright (local x -> world +y, y -> +z, z -> +x). Given the
view, ``pan = -asin(w_y)`` and ``tilt = atan2(w_z, w_x)`` with ``w = R0 view`` (second branch:
``pan' = 180 - pan``, ``tilt' = tilt + 180``); the lamp then goes to ``R light``, where
``lamp_az = atan2(L_y, L_x)``, ``lamp_el = asin(L_z)`` (second branch ``az + 180``, ``180 - el``).

Singular points: the positioner at ``|w_y| = 1`` (a grazing 90 deg view, outside any
sampling) and the arm with the lamp straight overhead (``lamp_el = 90``, e.g. view (30, 270)
with light (60, 90)): there the undefined angle keeps its previous value.
"""

from __future__ import annotations

import math

import numpy as np

from btfrig.frames import ShotGeometry
from btfrig.rig.geometry import look_at, rot_y, rot_z, wrap_deg
from btfrig.rig.topologies.base import Topology

__all__ = ["Koudelka", "R0"]

#: Home orientation: sample-local x -> world +y, y -> world +z, z (normal) -> world +x (the camera).
R0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class Koudelka(Topology):
    name = "koudelka"

    def __init__(self, rig, axes):
        super().__init__(rig, axes)
        g = rig["koudelka"]
        self.az, self.el = g["arm_axes"]
        self.pan, self.tilt = g["positioner_axes"]
        self.arm_radius = g["arm_radius_m"]
        self.camera = np.array([g["camera_distance_m"], 0.0, 0.0])

    def sample_rotation(self, positions) -> np.ndarray:
        return rot_z(math.radians(positions[self.pan])) @ rot_y(math.radians(positions[self.tilt])) @ R0

    def lamp_position(self, positions) -> np.ndarray:
        az, el = math.radians(positions[self.az]), math.radians(positions[self.el])
        return self.arm_radius * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def candidates(self, view_dir, light_dir, previous):
        w = R0 @ view_dir
        h = math.hypot(w[0], w[2])
        pan = math.degrees(math.atan2(-w[1], h))
        tilt = math.degrees(math.atan2(w[2], w[0])) if h > 1e-10 else previous[self.tilt]
        out = []
        for p, t in ((pan, tilt), (180.0 - pan, tilt + 180.0)):
            pos = {self.pan: wrap_deg(p), self.tilt: wrap_deg(t)}
            lamp = self.sample_rotation(pos) @ light_dir
            rho = math.hypot(lamp[0], lamp[1])
            el = math.degrees(math.atan2(lamp[2], rho))
            az = math.degrees(math.atan2(lamp[1], lamp[0])) if rho > 1e-10 else previous[self.az]
            for a, e in ((az, el), (az + 180.0, 180.0 - el)):
                out.append({**pos, self.az: wrap_deg(a), self.el: wrap_deg(e)})
        return out

    def forward(self, positions):
        s2w = np.eye(4)
        s2w[:3, :3] = self.sample_rotation(positions)
        return ShotGeometry(s2w, look_at(self.camera), self.lamp_position(positions), np.zeros(3))
