"""``btfrig sim-render`` (one simulated shot) and ``btfrig groundtruth`` (the true normtexture stack).

Examples::

    btfrig sim-render configs/sim-rig.yaml --view 45,90 --light 30,0 --target chart -o shot.dng --png shot.png
    btfrig groundtruth woven --sampling h2 --resolution 64 --spp 32 -o gt.zarr
"""

from __future__ import annotations

import logging
import time

import numpy as np

from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["register", "shot_geometry"]


def register(subparsers) -> None:
    p = subparsers.add_parser("sim-render", help="render one simulated shot to a DNG (and a PNG preview)",
                              description=__doc__.splitlines()[0])
    p.add_argument("config", help="station config (YAML), e.g. configs/sim-rig.yaml")
    p.add_argument("--view", default="0,0", help="view direction THETA_DEG,PHI_DEG (sample-local)")
    p.add_argument("--light", default="30,0", help="light direction THETA_DEG,PHI_DEG (sample-local)")
    p.add_argument("--target", default="sample", choices=("sample", "white", "chart", "geocal"))
    p.add_argument("--exposure", type=float, default=0.01, help="exposure time, s")
    p.add_argument("--gain", type=float, default=1.0)
    p.add_argument("--renderer", choices=("mitsuba", "planar"), default=None, help="default: sim.renderer")
    p.add_argument("-o", "--output", required=True, help="DNG file to write")
    p.add_argument("--png", default=None, help="also write an 8-bit preview of the green radiance")
    p.set_defaults(func=_sim_render)

    g = subparsers.add_parser("groundtruth", help="render the ground-truth normtexture stack of a material")
    g.add_argument("material", help="configs/materials name or YAML path")
    g.add_argument("--sampling", default="h2", help="h1 | h2 | dome151 | CSV (views and lights)")
    g.add_argument("--resolution", type=int, default=64, help="normtexture side, texels")
    g.add_argument("--spp", type=int, default=32)
    g.add_argument("--max-depth", type=int, default=4)
    g.add_argument("--mesh-texels-per-mm", type=float, default=4.0)
    g.add_argument("--views", type=int, default=None, help="only the first N view directions")
    g.add_argument("--lights", type=int, default=None, help="only the first N light directions")
    g.add_argument("--workers", type=int, default=0, help="Dask worker processes (0: in process)")
    g.add_argument("--overwrite", action="store_true")
    g.add_argument("-o", "--output", required=True, help="zarr stack to create")
    g.set_defaults(func=_groundtruth)


def _dir(text: str, what: str) -> np.ndarray:
    from btfrig.frames import dir_from_angles

    try:
        theta, phi = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--{what}: expected THETA_DEG,PHI_DEG, got {text!r}") from None
    if not 0 <= theta < 90:
        raise ConfigError(f"--{what}: theta {theta} deg must be in [0, 90)")
    return dir_from_angles(np.radians(theta), np.radians(phi))


def shot_geometry(config, view_dir, light_dir):
    """ShotGeometry of a (view, light) pair on the configured rig (solve + forward kinematics)."""
    from btfrig.rig.kinematics import RigModel

    rig = RigModel.from_config(config)
    pose = rig.solve(view_dir, light_dir)
    return rig.forward(pose.positions)


class _StillRig:
    """A rig frozen in one pose (what SimCamera reads from a SimRig)."""

    def __init__(self, geometry, target):
        self._g, self.target, self.clock = geometry, target, None

    def geometry(self):
        return self._g

    def lamp_lit(self):
        return True


def _sim_render(args) -> int:
    from btfrig.config import load_config
    from btfrig.sim.camera import SimCamera

    cfg = load_config(args.config)
    g = shot_geometry(cfg, _dir(args.view, "view"), _dir(args.light, "light"))
    cam = SimCamera(cfg, sim_rig=_StillRig(g, args.target), renderer=args.renderer)
    t0 = time.perf_counter()
    info = cam.capture(args.exposure, args.gain, args.output).wait(600)
    print(f"{info['path']}: {info['bytes']} bytes, rendered in {time.perf_counter() - t0:.2f} s "
          f"(view {np.round(g.local_view_dir(), 4).tolist()}, light {np.round(g.local_light_dir(), 4).tolist()})")
    if args.png:
        import cv2

        grn = cam.last_radiance[..., 1]
        scale = 255.0 / max(float(np.percentile(grn, 99.5)), 1e-12)
        cv2.imwrite(args.png, np.clip(grn * scale, 0, 255).astype(np.uint8))
    return 0


def _groundtruth(args) -> int:
    from btfrig.sampling import get_sampling
    from btfrig.sim.groundtruth import groundtruth

    s = get_sampling(args.sampling)
    views, lights = s.dirs[: args.views], s.dirs[: args.lights]
    t0 = time.perf_counter()
    path = groundtruth(args.material, views, lights, args.resolution, dest=args.output, spp=args.spp,
                       max_depth=args.max_depth, mesh_texels_per_mm=args.mesh_texels_per_mm,
                       workers=args.workers, overwrite=args.overwrite)
    dt = time.perf_counter() - t0
    n = len(views) * len(lights)
    print(f"{path}: {len(views)} x {len(lights)} shots at {args.resolution}^2 in {dt:.1f} s ({dt / n:.3f} s/shot)")
    return 0
