"""Registration of H1/H2 shots rendered by the rig simulator's Mitsuba camera, to 85 deg.

Used by ``benchmarks/postprocess_accuracy.py --mitsuba``. Each shot: the rig's inverse kinematics
for a view of the H1 or H2 sampling (and a few between, 70 and 80 deg) and one of the sampling's
lights; the *true* axis positions are the commanded ones plus a seeded 0.1 deg class positioning
error per axis; the simulator's camera (``sim.renderer: mitsuba``, low spp: the marker edges need
no converged shading) renders the DNG at the true pose; postprocessing sees the DNG, the frame
record with ``commanded`` and the rig config (:class:`btfrig.rig.kinematics.PosePrior`), as
``btfrig postprocess`` does. The error is that of the texel centres mapped back through the
estimated pose (256 x 256 texels unless told). Grazing shots are also fitted from the prior by the
previous fit (``refine_pose(fast=False)``) and the fast one, CPU seconds of each in the same process,
both masking what the holder's rim hides or shadows (the prior's ``rim``), as the pipeline does.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import yaml

from btfrig.config import Config
from btfrig.frames import dir_from_angles
from btfrig.holder import DEFAULT_HOLDER as L
from btfrig.postprocess.calibrate import camera_from_config
from btfrig.postprocess.posefit import refine_pose
from btfrig.postprocess.raw import read_bayer
from btfrig.postprocess.region import Bracket, Exposure
from btfrig.postprocess.registration import image_to_plane, pose_registration
from btfrig.postprocess.shots import DEFAULT_SETTINGS, ShotFlag, _prior_sigma_px, measure_shot
from btfrig.resources import resolve
from btfrig.rig.geometry import Unreachable
from btfrig.rig.kinematics import PosePrior, RigModel, sample_to_camera
from btfrig.sampling import get_sampling

#: Ring elevations (deg) of the seed's samplings, and the in-between grazing ones of issue 12.
RINGS = {"h1": (0, 17, 34, 51, 68, 85), "h2": (0, 15, 30, 45, 60, 75), "-": (70, 80)}


class _Rig:
    """What the simulated camera reads of the rig: the true geometry, the sample target, the lamp on."""

    def __init__(self, geometry):
        self._g, self.target, self.clock = geometry, "sample", None

    def geometry(self):
        return self._g

    def lamp_lit(self):
        return True


def _config(name, spp):
    data = yaml.safe_load(Path(resolve(name)).read_text())
    data["sim"]["renderer"] = "mitsuba"
    data["sim"]["render"]["spp"] = int(spp)
    return Config.from_dict(data, name)


def error_texels(reg, R, t, camera, res) -> float:
    """RMS error (texels of ``res``) of the texel centres mapped back through ``reg``; true pose (R, t)."""
    import cv2

    xy = L.texel_centres(res).reshape(-1, 2)[::37]
    uv, _ = cv2.projectPoints(np.c_[xy, np.zeros(len(xy))], cv2.Rodrigues(R)[0], t, camera.K, camera.dist)
    e = (image_to_plane(reg, uv.reshape(-1, 2)) - xy) / (L.opening_size / res)
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def _shots(rig, ring, theta, n, rng):
    """Up to ``n`` reachable (pose, true positions) at view elevation ``theta`` of ``ring``."""
    s = get_sampling("h2" if ring == "h2" else "h1")
    views = [v for v, th in zip(s.dirs, s.theta_deg) if abs(th - theta) < 0.5]
    if not views:
        views = [dir_from_angles(np.deg2rad(theta), np.deg2rad(a)) for a in np.arange(0, 360, 15) + 5]
    lights = [d for d, th in zip(s.dirs, s.theta_deg) if th < 70]  # the lamp above the rim
    out = []
    for k in range(len(views)):
        v = views[(k * 7 + 1) % len(views)]
        li = lights[int(rng.integers(len(lights)))]
        try:
            pose = rig.solve(v, li)
        except Unreachable:
            continue
        err = {a: float(rng.choice([-1, 1]) * rng.uniform(0.06, 0.12)) for a in pose.positions}
        out.append((pose, {a: p + err[a] for a, p in pose.positions.items()}))
        if len(out) == n:
            break
    return out


def mitsuba_table(config_name, *, res, rings, thetas, n_shots, spp, tmp, compare_fit=True):
    """Print the registration table of Mitsuba-rendered shots for one camera config (module docstring)."""
    from btfrig.sim.camera import SimCamera

    cfg = _config(config_name, spp)
    rig, camera, prior_of = RigModel.from_config(cfg), camera_from_config(cfg.data), PosePrior.from_config(cfg.data)
    c = cfg.data["camera"]
    print(f"\n## Registration on Mitsuba renders ({config_name}: {c['width']}x{c['height']}, {spp} spp): "
          f"error of the texel centres, texels of {res}x{res}; truth = commanded + 0.06-0.12 deg per axis")
    print(f"{'ring':>4} {'theta':>5} {'shots':>5} {'markers':>7} {'method':>26} {'rms':>6} {'max':>6} "
          f"{'prior':>6} {'est':>6} {'flag':>4} {'render s':>8} {'fit err full/fast':>17} "
          f"{'fit cpu s full/fast':>19}", flush=True)
    for ring in rings:
        for theta in RINGS[ring]:
            if thetas and theta not in thetas:
                continue
            rng = np.random.default_rng(int(theta * 10 + len(ring)))
            a = {"err": [], "perr": [], "est": [], "nm": [], "meth": {}, "flag": 0, "tr": [], "ff": [], "fq": [],
                 "cf": [], "cq": []}
            shots = _shots(rig, ring, theta, n_shots, rng)
            for k, (pose, true) in enumerate(shots):
                g = rig.forward(true)
                path = tmp / f"{ring}_{theta}_{k}.dng"
                t0 = time.process_time()
                path.write_bytes(SimCamera(cfg, sim_rig=_Rig(g))._frame_bytes(0.02, 1.0, path.name))
                a["tr"].append(time.process_time() - t0)
                frames = [{"path": str(path), "exposure_s": 0.02, "gain": 1.0, "view_dir": list(pose.view_dir),
                           "light_dir": list(pose.light_dir), "commanded": pose.positions}]
                R, t = sample_to_camera(g)
                R0, t0_ = prior_of(frames[0])
                a["perr"].append(error_texels(pose_registration(R0, t0_, camera, method="prior", sigma_px=0),
                                              R, t, camera, res))
                try:
                    m = measure_shot(frames, resolution=res, settings=DEFAULT_SETTINGS, camera=camera,
                                     pose_prior=prior_of)
                except ShotFlag as exc:
                    a["flag"] += 1
                    print(f"     flagged: {exc}")
                    continue
                a["meth"][m.info["registration_method"]] = a["meth"].get(m.info["registration_method"], 0) + 1
                a["nm"].append(m.info["markers"])
                a["err"].append(error_texels(m.registration, R, t, camera, res))
                a["est"].append(m.info["est_registration_error_texels"])
                if compare_fit and theta > DEFAULT_SETTINGS["pose_fit_above_deg"]:
                    br = Bracket([Exposure(read_bayer(path), 1.0)], noise_floor=DEFAULT_SETTINGS["noise_floor"])
                    s0 = max(_prior_sigma_px(R0, t0_, camera, DEFAULT_SETTINGS, L), 1.0)
                    for fast, ek, ck in ((False, "ff", "cf"), (True, "fq", "cq")):
                        c0 = time.process_time()
                        fit = refine_pose(br.luminance, R0, t0_, camera, frame_size=br.size, prior_sigma_px=s0,
                                          fast=fast, rim=prior_of.rim, lamp=prior_of.lamp_in_camera(frames[0]))
                        a[ck].append(time.process_time() - c0)
                        a[ek].append(error_texels(pose_registration(fit.R, fit.t, camera, method="prior+markers",
                                                                    sigma_px=fit.sigma_px), R, t, camera, res))
            meth = ",".join(f"{k} {v}" for k, v in sorted(a["meth"].items())) or "-"

            def f(v, agg=lambda x: float(np.sqrt(np.mean(np.square(x)))), w=6):
                return f"{agg(v):>{w}.3f}" if v else f"{'-':>{w}}"

            fits = f"{f(a['ff'], w=8)}/{f(a['fq'], w=8)}" if a["ff"] else f"{'-':>17}"
            cpus = f"{f(a['cf'], np.mean, 9)}/{f(a['cq'], np.mean, 9)}" if a["cf"] else f"{'-':>19}"
            print(f"{ring:>4} {theta:>5} {len(shots):>5} {f(a['nm'], np.mean, 7)} {meth:>26} {f(a['err'])} "
                  f"{f(a['err'], max)} {f(a['perr'])} {f(a['est'], max)} {a['flag']:>4} {f(a['tr'], np.mean, 8)} "
                  f"{fits} {cpus}", flush=True)
