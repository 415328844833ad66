"""Shared fixtures for the simulated camera's tests (rig stand-in geometry, edge-fit corners)."""

from __future__ import annotations

import numpy as np

from btfrig.frames import ShotGeometry, dir_from_angles
from btfrig.holder import DEFAULT_HOLDER
from btfrig.sim.scene import look_at_camera


def shot(view_theta_deg, view_phi_deg=90.0, *, light_theta_deg=30.0, light_phi_deg=0.0, distance=1.0,
         sample_to_world=None):
    """A ShotGeometry: camera at ``distance`` along the view direction, lamp 2 m away."""
    v = dir_from_angles(np.radians(view_theta_deg), np.radians(view_phi_deg))
    s2w = np.eye(4) if sample_to_world is None else np.asarray(sample_to_world)
    cam = s2w @ look_at_camera(v * distance)
    lamp = (s2w @ np.append(dir_from_angles(np.radians(light_theta_deg), np.radians(light_phi_deg)) * 2.0, 1))[:3]
    return ShotGeometry(s2w, cam, lamp, lamp_aim_world=s2w[:3, 3].copy())


class FakeRig:
    """The part of SimRig the camera reads: geometry(), target, lamp state (a test stand-in)."""

    def __init__(self, geometry, target="sample", lit=True):
        self._g, self.target, self.lit = geometry, target, lit
        self.clock = None

    def geometry(self):
        return self._g

    def lamp_lit(self):
        return self.lit


def projected_marker_corners(geometry, camera, layout=DEFAULT_HOLDER):
    """OpenCV pixel coordinates (N, 4, 2) of every marker's corners."""
    to_cam = np.linalg.inv(np.linalg.inv(geometry.sample_to_world) @ geometry.camera_to_world)
    c = layout.marker_corners().reshape(-1, 3)
    pc = (to_cam[:3, :3] @ c.T).T + to_cam[:3, 3]
    return camera.project(pc).reshape(-1, 4, 2)


def edge_fit_corners(img, approx, *, half_width=2.5, step=0.05):
    """Refine a dark square's 4 corners (4, 2) by fitting its edges' 50 % crossings.

    For points along each edge (20-80 % of its length), the bilinearly interpolated
    profile across the edge (dark inside, bright outside) gives the edge position as
    ``half_width - integral of the normalised profile``; a line is fitted through these
    points and adjacent lines are intersected.
    """
    import cv2

    img = np.asarray(img, np.float32)
    lines = []
    for k in range(4):
        p, q = approx[k], approx[(k + 1) % 4]
        t = (q - p) / np.linalg.norm(q - p)
        n = np.array([t[1], -t[0]])  # points outward for image-clockwise corners
        pts = []
        for a in np.linspace(0.2, 0.8, 25):
            c = p + a * (q - p)
            s = np.arange(-half_width, half_width + 1e-9, step)
            xy = c[None] + s[:, None] * n[None]
            prof = cv2.remap(img, xy[:, 0:1].astype(np.float32), xy[:, 1:2].astype(np.float32),
                             cv2.INTER_LINEAR).ravel()
            lo, hi = prof[:5].mean(), prof[-5:].mean()
            if not hi - lo > 1e-6:
                continue
            # Area estimator: the integral of the normalised profile is the bright length,
            # exact for a box-filtered step (a 50 % crossing of the interpolant is biased
            # by up to 0.09 px for box-filtered pixels).
            frac = np.clip((prof - lo) / (hi - lo), -0.5, 1.5)
            bright = np.sum((frac[1:] + frac[:-1]) / 2) * step
            pts.append(c + (half_width - bright) * n)
        pts = np.array(pts)
        m = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - m)
        lines.append((m, vt[0]))
    out = []
    for k in range(4):
        (m1, d1), (m2, d2) = lines[k - 1], lines[k]
        a = np.array([d1, -d2]).T
        s = np.linalg.solve(a, m2 - m1)
        out.append(m1 + s[0] * d1)
    return np.array(out)
