"""Reference rig: fixed lamp, camera on a circular rail, sample on a 3-joint positioner.

World frame: +z up, origin at the sample centre. The camera rides a horizontal circle of
radius ``rail_radius_m`` at height ``rail_height_m``; rail position ``a`` (deg) puts it at
world azimuth ``a + rail_zero_azimuth_deg``, looking at the origin. The lamp is fixed at
``lamp_position_m``.

Positioner chain (base first): ``R = Rz(yaw) Ry(tilt) Rz(roll)`` maps sample-local to world.
At home (all 0) the sample normal points up; ``tilt`` tips it towards the horizontal, ``yaw``
turns it about the vertical, ``roll`` spins the sample about its own normal. The chain is
singular (yaw and roll aligned) only at tilt 0 or 180, i.e. a vertical normal, which needs
both camera and lamp at 90 deg from the normal: outside any sampling (theta < 90). The
frontal view (view along the normal) is tilt 90, far from it.

Solve: the view-light angle ``psi`` is invariant under the sample rotation, so the rail
must put the camera at angle ``psi`` from the lamp: two solutions (either side of the
lamp). Then the rotation mapping the local (view, light) pair onto the world (camera,
lamp) pair is unique, and its ZYZ decomposition has two branches,
``(yaw, tilt, roll)`` and ``(yaw + 180, -tilt, roll + 180)``: four candidates.
"""

from __future__ import annotations

import math

import numpy as np

from btfrig.errors import ConfigError
from btfrig.frames import ShotGeometry, angle_between
from btfrig.rig.geometry import Unreachable, frame_from_pair, look_at, rot_y, rot_z, wrap_deg
from btfrig.rig.topologies.base import Topology

__all__ = ["Reference", "zyz_branches"]


def zyz_branches(r: np.ndarray, previous_yaw_deg: float) -> list[tuple[float, float, float]]:
    """Both ZYZ decompositions ``r = Rz(a) Ry(b) Rz(c)`` as (a, b, c) degrees.

    ``c`` is computed from ``a`` and ``b`` so the composition reproduces ``r`` to rounding
    even near the singularity; at it (``sin b < 1e-10``) ``a`` keeps ``previous_yaw_deg``.
    """
    s = math.hypot(r[0, 2], r[1, 2])
    b = math.atan2(s, r[2, 2])
    a = math.atan2(r[1, 2], r[0, 2]) if s > 1e-10 else math.radians(previous_yaw_deg)
    n = rot_y(b).T @ rot_z(a).T @ r
    c = math.atan2(n[1, 0], n[0, 0])
    one = (math.degrees(a), math.degrees(b), math.degrees(c))
    two = (one[0] + 180.0, -one[1], one[2] + 180.0)
    return [(wrap_deg(one[0]), wrap_deg(one[1]), wrap_deg(one[2])), (wrap_deg(two[0]), wrap_deg(two[1]), wrap_deg(two[2]))]


class Reference(Topology):
    name = "reference"

    def __init__(self, rig, axes):
        super().__init__(rig, axes)
        g = rig["reference"]
        self.rail = g["rail_axis"]
        self.yaw, self.tilt, self.roll = g["positioner_axes"]
        self.radius = g["rail_radius_m"]
        self.height = g["rail_height_m"]
        self.zero = math.radians(g["rail_zero_azimuth_deg"])
        self.lamp = np.asarray(g["lamp_position_m"], dtype=np.float64)
        self.aim = np.asarray(g["lamp_aim_m"], dtype=np.float64)
        if np.linalg.norm(self.lamp) == 0:
            raise ConfigError("rig.reference.lamp_position_m: the lamp cannot sit at the sample centre")
        self.lamp_dir = self.lamp / np.linalg.norm(self.lamp)

    def camera_position(self, rail_deg: float) -> np.ndarray:
        u = math.radians(rail_deg) + self.zero
        return np.array([self.radius * math.cos(u), self.radius * math.sin(u), self.height])

    def rail_solutions(self, psi: float) -> list[float]:
        """Rail positions (deg, (-180, 180]) putting the camera at angle ``psi`` (rad) from the lamp."""
        rho = math.hypot(self.radius, self.height)
        a, b = self.radius * self.lamp_dir[0], self.radius * self.lamp_dir[1]
        rr = math.hypot(a, b)
        if rr < 1e-12:
            raise Unreachable("lamp on the rail's axis: every rail position sees it at the same angle")
        c = (rho * math.cos(psi) - self.height * self.lamp_dir[2]) / rr
        if abs(c) > 1 + 1e-12:
            raise Unreachable(f"the rail circle never makes a view-light angle of {math.degrees(psi):.2f} deg "
                              "with the lamp")
        base, delta = math.atan2(b, a), math.acos(max(-1.0, min(1.0, c)))
        sols = [wrap_deg(math.degrees(base + s * delta - self.zero)) for s in (1, -1)]
        return sols[:1] if delta < 1e-12 else sols

    def candidates(self, view_dir, light_dir, previous):
        psi = float(angle_between(view_dir, light_dir))
        local = frame_from_pair(view_dir, light_dir)
        out = []
        for rail in self.rail_solutions(psi):
            cam = self.camera_position(rail)
            r = frame_from_pair(cam / np.linalg.norm(cam), self.lamp_dir) @ local.T
            for yaw, tilt, roll in zyz_branches(r, previous[self.yaw]):
                out.append({self.rail: rail, self.yaw: yaw, self.tilt: tilt, self.roll: roll})
        return out

    def sample_rotation(self, positions) -> np.ndarray:
        return (rot_z(math.radians(positions[self.yaw])) @ rot_y(math.radians(positions[self.tilt]))
                @ rot_z(math.radians(positions[self.roll])))

    def forward(self, positions):
        s2w = np.eye(4)
        s2w[:3, :3] = self.sample_rotation(positions)
        cam = look_at(self.camera_position(positions[self.rail]))
        return ShotGeometry(s2w, cam, self.lamp.copy(), self.aim.copy())
