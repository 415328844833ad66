"""A complete synthetic run directory from the stand-in renderer (:mod:`.synthetic`), with exact truth.

For tests and benchmarks of postprocessing while (and besides) the rig simulator runs:
writes ``config.yaml``, ``journal.jsonl`` (start, plan, exposure, shot records, stop) and
DNG frames through :class:`btfrig.runformat.RunWriter`, exactly as the contract in
docs/architecture.md says acquisition does. Returns the truth: each shot's true pose
and actual directions.
"""

from __future__ import annotations

import logging

import numpy as np
import yaml

from btfrig.frames import dir_from_angles
from btfrig.testing.synthetic import SynthCamera, look_at_pose, perturb_pose, render_cfa, write_dng

log = logging.getLogger(__name__)

__all__ = ["make_synthetic_run", "small_sampling"]


def small_sampling(n_theta=(0, 30, 60), n_phi: int = 2):
    """A small sampling: directions at the given polar angles (deg), ``n_phi`` azimuths each (1 at 0 deg)."""
    out = []
    for th in n_theta:
        for k in range(1 if th == 0 else n_phi):
            out.append(dir_from_angles(np.deg2rad(th), 2 * np.pi * k / n_phi + 0.3))
    return np.array(out)


def _actual_dirs(R, t, lamp_dir_cam):
    c = -R.T @ t
    v = c / np.linalg.norm(c)
    ld = R.T @ lamp_dir_cam
    return v, ld / np.linalg.norm(ld)


class LookAtPrior:
    """The pose prior of a synthetic run, a stand-in for the rig's (:class:`btfrig.rig.kinematics.PosePrior`).

    A synthetic run has no axes: each shot's commanded pose is the nominal
    :func:`~btfrig.testing.synthetic.look_at_pose` of its view direction at ``distance`` (m), which
    :func:`make_synthetic_run` perturbs by its positioning error (``jitter_deg``, ``jitter_m``), as a
    real rig's forward kinematics gives the commanded pose that its positioning error moves.
    Picklable; returns ``(R, t)`` or None for a record without a view direction.
    """

    def __init__(self, distance: float):
        self.distance = float(distance)

    def __call__(self, record: dict):
        vd = record.get("view_dir")
        return None if vd is None else look_at_pose(np.asarray(vd, np.float64), self.distance)

    def lamp_in_camera(self, record: dict):
        """The stand-in lamp in the commanded camera frame: at infinity along the record's nominal light
        direction (homogeneous ``(x, y, z, 0)``), as :func:`make_synthetic_run` places it; None without
        directions."""
        vd, ld = record.get("view_dir"), record.get("light_dir")
        if vd is None or ld is None:
            return None
        R0, _ = look_at_pose(np.asarray(vd, np.float64), self.distance)
        return np.r_[R0 @ np.asarray(ld, np.float64), 0.0]


def synthetic_pose_prior(config_data: dict | None) -> LookAtPrior | None:
    """``pose_prior_for`` of :func:`btfrig.postprocess.pipeline.postprocess_run` for a synthetic run
    (its config's ``synthetic.distance_m``); None for any other run."""
    s = (config_data or {}).get("synthetic") or {}
    return LookAtPrior(float(s["distance_m"])) if s.get("commanded_pose") == "look-at" and "distance_m" in s else None


def make_synthetic_run(run_dir, *, cam: SynthCamera | None = None, view_dirs=None, light_dirs=None,
                       white: str = "cross", chart: bool = True, geocal: int = 0, brackets=(1.0,),
                       exposure_s: float = 0.01, jitter_deg: float = 0.3, jitter_m: float = 0.0005,
                       seed: int = 0, lamp: str = "D65", supersample: int = 2, noise: bool = True,
                       exposure_scale: float = 1.0) -> dict:
    """Write a synthetic run. Returns ``{"shots": {shot: {...truth...}}, "cam": cam}``.

    The lamp is fixed relative to the camera for a shot: the nominal light direction is
    expressed in the nominal camera frame and moved with the sample's positioning error,
    so the true actual light direction follows the same correction model as
    :func:`btfrig.postprocess.registration.corrected_directions` (up to roll).
    """
    from btfrig.runformat import RunWriter, frame_name

    cam = cam or SynthCamera().scaled(0.25)
    vd = small_sampling() if view_dirs is None else np.asarray(view_dirs, float)
    ld = small_sampling() if light_dirs is None else np.asarray(light_dirs, float)
    rng = np.random.default_rng(seed)  # poses
    rng_noise = np.random.default_rng(seed + 7919)  # noise: a noise-free twin run has the same poses
    cfg = {"camera": {"model": "btfrig synthetic", "width": cam.width, "height": cam.height,
                      "intrinsics": {"fx": cam.f_px, "fy": cam.f_px, "cx": float(cam.K[0, 2]), "cy": float(cam.K[1, 2])},
                      "distortion": dict(zip(("k1", "k2", "p1", "p2", "k3"), map(float, cam.dist)))},
           "sim": {"renderer": "synthetic", "lamp": {"spectrum": lamp}},
           # the stand-in rig's commanded pose: the look-at pose at this distance (synthetic_pose_prior)
           "synthetic": {"distance_m": float(cam.distance), "commanded_pose": "look-at"}}
    plan = []
    iv0 = int(np.argmax(vd[:, 2]))
    il0 = int(np.argmax(ld[:, 2]))
    for v in range(len(vd)):
        for l in range(len(ld)):
            plan.append({"role": "sample", "view_index": v, "light_index": l, "target": "sample"})
    if white == "all":
        pairs = [(v, l) for v in range(len(vd)) for l in range(len(ld))]
    elif white == "cross":
        pairs = sorted({(v, il0) for v in range(len(vd))} | {(iv0, l) for l in range(len(ld))})
    else:
        pairs = []
    plan += [{"role": "white", "view_index": v, "light_index": l, "target": "white"} for v, l in pairs]
    if chart:
        plan.append({"role": "chart", "view_dir": vd[iv0].tolist(),
                     "light_dir": dir_from_angles(np.deg2rad(40), 0.0).tolist(), "target": "chart"})
    for k in range(geocal):
        th, ph = np.deg2rad(15 + 40 * (k % 3) / 2), 2 * np.pi * k * 0.618
        plan.append({"role": "geocal", "view_dir": dir_from_angles(th, ph).tolist(),
                     "light_dir": dir_from_angles(np.deg2rad(30), ph + np.pi / 2).tolist(), "target": "chessboard"})
    plan.append({"role": "dark", "view_dir": vd[iv0].tolist(), "light_dir": ld[il0].tolist(), "target": "sample"})
    for i, p in enumerate(plan):
        p["shot"] = i
        if "view_index" in p:
            p["view_dir"], p["light_dir"] = vd[p["view_index"]].tolist(), ld[p["light_index"]].tolist()
    exps = [exposure_s * b for b in brackets]
    truth = {}
    with RunWriter.create(run_dir, config_text=yaml.safe_dump(cfg)) as w:
        w.append("start", run_id=f"synthetic-{seed}", config_fingerprint="synthetic",
                 sampling={"name": "synthetic", "view_dirs": vd.tolist(), "light_dirs": ld.tolist()})
        w.append("plan", shots=plan)
        w.append("exposure", exposures=exps, policy="fixed")
        for p in plan:
            R0, t0 = look_at_pose(p["view_dir"], cam.distance)
            R, t = perturb_pose(R0, t0, rng, rot_deg=jitter_deg, trans_m=jitter_m)
            lamp_cam = R0 @ np.asarray(p["light_dir"], float)
            v_act, l_act = _actual_dirs(R, t, lamp_cam)
            # the true actual directions replace the plan's nominal ones (kept as nominal_*)
            truth[p["shot"]] = {**p, "R": R, "t": t, "view_dir": v_act, "light_dir": l_act,
                                "nominal_view_dir": p["view_dir"], "nominal_light_dir": p["light_dir"]}
            for b, e in enumerate(exps):
                cfa = render_cfa(cam, R, t, target=p["target"], light_dir=l_act, rng=rng_noise, supersample=supersample,
                                 exposure=exposure_scale * e / exposure_s, lamp=lamp, lamp_on=p["role"] != "dark",
                                 noise=noise)
                name = frame_name(p["shot"], b)
                tmp = w.temp_path(name)
                write_dng(tmp, cfa, black_level=cam.black_level, white_level=cam.white_level, exposure_s=e)
                sha = w.commit_frame(tmp, name)
                rec = {k: p[k] for k in ("shot", "role", "view_dir", "light_dir", "target")}
                rec.update(view_index=p.get("view_index"), light_index=p.get("light_index"), exposure_s=e, gain=1.0,
                           bracket_index=b, file=name, sha256=sha)
                w.append("shot", **rec)
        w.append("stop", exit_status="success")
    return {"shots": truth, "cam": cam, "view_dirs": vd, "light_dirs": ld}
