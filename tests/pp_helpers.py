"""Shared fixtures of the postprocessing tests: small synthetic renders with exact truth."""

from __future__ import annotations

import numpy as np

from btfrig.frames import dir_from_angles
from btfrig.testing.synthetic import SynthCamera, look_at_pose, perturb_pose, render_cfa, write_dng

#: 606 x 402 px, plate about 325 px across: small but every marker has > 40 px
SMALL_CAM = SynthCamera().scaled(0.2)


def render_dng(path, *, theta_deg=0.0, phi=0.3, target="sample", cam=SMALL_CAM, seed=0, light_dir=(0, 0, 1),
               exposure=1.0, jitter=True, supersample=2, noise=True):
    """Render one shot to a DNG; returns (R, t) of the true sample-to-camera pose."""
    rng = np.random.default_rng(seed)
    R, t = look_at_pose(dir_from_angles(np.deg2rad(theta_deg), phi), cam.distance)
    if jitter:
        R, t = perturb_pose(R, t, rng, rot_deg=0.3, trans_m=0.0005)
    cfa = render_cfa(cam, R, t, target=target, light_dir=light_dir, exposure=exposure, rng=rng,
                     supersample=supersample, noise=noise)
    write_dng(path, cfa, black_level=cam.black_level, white_level=cam.white_level)
    return R, t
