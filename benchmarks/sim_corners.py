"""Projected marker corners vs the Mitsuba render: RMS and bias (px), per view and lens distortion.

The 32 marker corners are projected from the known camera pose through the camera model
(OpenCV pixel-centre convention) and measured in a noise-free-enough render (RGB variant,
direct light, ``--spp`` samples, box pixel filter, white target) by fitting the four edges
of each marker's black square (area estimator across each edge, see
``tests/sim_helpers.edge_fit_corners``) and intersecting them. Off-centre principal point.

Usage: ``python benchmarks/sim_corners.py [--spp 256]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from btfrig.sim.cameramodel import CameraModel  # noqa: E402
from btfrig.sim.materials import load_material  # noqa: E402
from btfrig.sim.scene import RigScene  # noqa: E402
from btfrig.sim.schema import sim_defaults  # noqa: E402
from sim_helpers import edge_fit_corners, projected_marker_corners, shot  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=256)
    args = ap.parse_args(argv)
    d = sim_defaults()
    d["render"].update(spectral=False, spp=args.spp, integrator="direct")
    print(f"{'distortion k1,k2,p1,p2':<26}{'view deg':>9}{'corners':>8}{'RMS px':>8}{'max px':>8}{'bias x':>8}{'bias y':>8}")
    for dist in [(0.0,) * 5, (-0.12, 0.03, 0.0008, -0.0005, 0.0)]:
        cam = CameraModel(512, 384, 1666.7, 1666.7, 250.3, 195.7, dist)
        rs = RigScene(load_material("flat"), cam, render=d["render"], lamp=d["lamp"])
        for theta, phi in [(0, 0), (40, 60), (60, 90)]:
            g = shot(theta, phi)
            img = rs.render(g, target="white")[..., 1]
            truth = projected_marker_corners(g, cam)
            e = np.concatenate([edge_fit_corners(img, truth[k], half_width=2.5 if theta < 50 else 1.5) - truth[k]
                                for k in range(8)])
            n = np.linalg.norm(e, axis=1)
            name = ",".join(f"{v:g}" for v in dist[:4])
            print(f"{name:<26}{theta:>9}{len(e):>8}{np.sqrt(np.mean(n ** 2)):>8.3f}{n.max():>8.3f}"
                  f"{e[:, 0].mean():>8.3f}{e[:, 1].mean():>8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
