"""Per-run calibration from the run's calibration shots: darks, camera model, white reference, colour.

Everything a sample shot needs, computed once per run (:func:`prepare_calibration`) and
small enough to ship to Dask workers: dark frames per exposure, the camera model (Zhang
from ``geocal`` shots, else the config's ``camera`` intrinsics, else none), the white
reference maps and the colour correction fitted on the ``chart`` shot.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfrig.charts import chart_grid, load_chart
from btfrig.errors import BtfrigError
from btfrig.holder import DEFAULT_HOLDER, HolderLayout
from btfrig.postprocess import spectra
from btfrig.postprocess.camcal import CameraModel, calibrate_camera, find_chessboard, load_camera, save_camera
from btfrig.postprocess.colourcal import fit_colour_correction, patch_means
from btfrig.postprocess.radiometry import WhiteReference, normal_irradiance
from btfrig.postprocess.raw import RawDecodeError, decode_raw, read_cfa
from btfrig.postprocess.shots import ShotFlag, measure_shot

log = logging.getLogger(__name__)

__all__ = ["Calibration", "prepare_calibration", "group_shots", "lamp_from_config", "chart_from_config",
           "camera_from_config"]


@dataclass
class Calibration:
    settings: dict
    darks: dict = field(default_factory=dict)
    camera: CameraModel | None = None
    white: WhiteReference = field(default_factory=WhiteReference)
    colour: object = None
    summary: dict = field(default_factory=dict)
    #: The holder the run was measured with (:attr:`btfrig.runformat.Run.holder`): its markers register every shot.
    layout: HolderLayout = DEFAULT_HOLDER
    #: ``frame_record -> (R, t) | None``: the expected sample-to-camera pose from the commanded one
    #: (see :func:`btfrig.postprocess.shots.measure_shot`); None: markers only.
    pose_prior: object = None
    #: The sensor's noise model (:func:`btfrig.postprocess.noise.sensor_noise` of the run's config): the
    #: per-texel noise estimate of the stack's ``noise`` array.
    noise: object = None


def group_shots(run, role=None) -> list[dict]:
    """Verified frames grouped per planned shot: plan entry + ``frames`` (sorted by bracket)."""
    frames: dict = {}
    for r in run.shots(role):
        frames.setdefault(int(r["shot"]), []).append(r)
    plan = {int(p["shot"]): p for p in run.plan}
    out = []
    for s, fr in frames.items():
        fr = sorted(fr, key=lambda r: r.get("bracket_index", 0))
        p = plan.get(s, {})
        out.append({**p, "shot": s, "role": fr[0].get("role", p.get("role")),
                    "view_index": fr[0].get("view_index", p.get("view_index")),
                    "light_index": fr[0].get("light_index", p.get("light_index")), "frames": fr})
    return out


def lamp_from_config(cfg: dict, settings: dict):
    """The lamp spectrum for the chart reference: postprocess override, else the sim lamp, else D65."""
    if settings.get("lamp_spectrum"):
        return settings["lamp_spectrum"]
    lamp = ((cfg or {}).get("sim") or {}).get("lamp") or {}
    if lamp.get("spectrum") == "blackbody":
        return f"{float(lamp.get('temperature_k', 6000.0))}K-blackbody"
    return lamp.get("spectrum", "D65")


def chart_from_config(cfg: dict, settings: dict) -> str:
    """The chart reference: the postprocess setting, else the chart the simulator rendered, else N Ohta."""
    if settings.get("chart_reflectances"):
        return settings["chart_reflectances"]
    return ((cfg or {}).get("sim") or {}).get("chart") or spectra.DEFAULT_CHART


def camera_from_config(cfg: dict):
    """A CameraModel from the config's ``camera`` section (source='config'), or None."""
    cam = (cfg or {}).get("camera")
    if not cam or "intrinsics" not in cam:
        return None
    i = cam["intrinsics"]
    d = cam.get("distortion") or {}
    K = np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1.0]])
    dist = np.array([d.get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")], float)
    return CameraModel(K, dist, (int(cam.get("width", 0)), int(cam.get("height", 0))), source="config")


def _darks(run, flags) -> dict:
    acc: dict = {}
    for r in run.shots("dark"):
        try:
            cfa = read_cfa(r["path"])
        except RawDecodeError as exc:
            flags.append({"shot": r.get("shot"), "role": "dark", "reason": str(exc)})
            continue
        acc.setdefault(float(r.get("exposure_s") or 0.0), []).append(cfa)
    return {e: np.mean(v, axis=0).astype(np.float32) for e, v in acc.items()}


def _camera(run, cfg, out_dir, flags, summary, layout=DEFAULT_HOLDER):
    path = Path(out_dir) / "camera_calibration.json" if out_dir else None
    if path is not None and path.exists():
        cam = load_camera(path)
        summary["camera"] = {**cam.to_json(), "reused": str(path)}
        return cam
    boards = []
    size = None
    # One view per chessboard pose: a bracketed pose gives several frames of the same board, and
    # counting them as separate views weights that pose several times over. The longest exposure
    # that shows the board wins (its corners are least noisy; measured 0.09 px RMS vs 0.63 px for
    # the shortest of a two-frame bracket).
    for pose in group_shots(run, "geocal"):
        found, reasons = None, []
        for r in sorted(pose["frames"], key=lambda r: float(r.get("exposure_s") or 0.0), reverse=True):
            try:
                raw = decode_raw(r["path"])
            except RawDecodeError as exc:
                reasons.append(str(exc))
                continue
            size = (raw.rgb.shape[1], raw.rgb.shape[0])
            found = find_chessboard(raw.rgb.mean(-1), layout=layout)
            if found is not None:
                break
            reasons.append("chessboard not found")
        if found is None:
            flags.append({"shot": pose["shot"], "role": "geocal", "reason": "; ".join(reasons) or "no frame"})
        else:
            boards.append(found)
    if len(boards) >= 3:
        cam = calibrate_camera(boards, image_size=size, layout=layout)
        if path is not None:
            save_camera(path, cam)
    else:
        cam = camera_from_config(cfg)
        if boards or run.shots("geocal"):
            log.warning("camera calibration: %d chessboards found; using %s", len(boards),
                        "the config's intrinsics" if cam else "homographies only")
    summary["camera"] = cam.to_json() if cam else None
    return cam


def prepare_calibration(run, *, settings: dict, out_dir=None, layout: HolderLayout | None = None,
                        pose_prior=None) -> Calibration:
    """Darks, camera, white reference and colour correction of a run (module docstring).

    ``layout`` defaults to the run's own holder (:attr:`btfrig.runformat.Run.holder`). ``pose_prior`` (kept as
    :attr:`Calibration.pose_prior`) registers grazing views; see :func:`btfrig.postprocess.shots.measure_shot`.
    """
    cfg = _config_data(run)
    flags: list = []
    if layout is None:
        layout = getattr(run, "holder", DEFAULT_HOLDER)
    summary: dict = {"flags": flags}
    cal = Calibration(settings=settings, summary=summary, layout=layout, pose_prior=pose_prior)
    cal.darks = _darks(run, flags)
    from btfrig.postprocess.noise import sensor_noise

    cal.noise = sensor_noise(cfg)
    cal.camera = _camera(run, cfg, out_dir, flags, summary, layout)
    # whites: registered at a low resolution; the pose check is skipped (calibration targets
    # are taken at poses the sampling does not contain) but residual limits still apply
    n_white = 0
    for shot in group_shots(run, "white"):
        try:
            m = measure_shot(shot["frames"], resolution=settings["white_resolution"], settings=settings,
                             darks=cal.darks, camera=cal.camera, layout=layout, check_pose=False,
                             pose_prior=cal.pose_prior)
            if m.valid.mean() < 0.5:
                raise ShotFlag(f"white: {np.count_nonzero(~m.valid)} of {m.valid.size} texels invalid (saturated?)")
            m.texture = _fill_invalid(m.texture, m.valid)
            f0 = shot["frames"][0]  # keyed by the nominal directions, which sample shots look up
            cal.white.add(f0["view_dir"], f0["light_dir"], normal_irradiance(m.texture, m.light_dir))
            n_white += 1
        except (ShotFlag, ValueError) as exc:
            flags.append({"shot": shot["shot"], "role": "white", "reason": str(exc)})
    summary["white"] = {"shots_used": n_white}
    cal.colour = _colour(run, cal, cfg, layout, flags, summary)
    return cal


def _colour(run, cal, cfg, layout, flags, summary):
    settings = cal.settings
    lamp = lamp_from_config(cfg, settings)
    try:
        chart_name = chart_from_config(cfg, settings)
        chart = load_chart(chart_name)
        ref = spectra.chart_reference_srgb(chart_name, lamp=str(lamp))
    except (BtfrigError, ValueError) as exc:
        flags.append({"role": "chart", "reason": str(exc)})
        summary["colour_chart"] = None
        log.warning("colour chart reference unusable (%s): output stays in white-balanced camera RGB", exc)
        return None
    centres, side = chart_grid(chart, layout)
    for shot in group_shots(run, "chart"):
        try:
            res = settings["chart_resolution"]
            m = measure_shot(shot["frames"], resolution=res, settings=settings, darks=cal.darks,
                             camera=cal.camera, layout=layout, check_pose=False, pose_prior=cal.pose_prior)
            f0 = shot["frames"][0]
            E, how = cal.white.lookup(f0["view_dir"], f0["light_dir"], resolution=res)
            cos_l = m.light_dir[2] / np.linalg.norm(m.light_dir)
            albedo = m.texture / E / cos_l
            h = layout.opening_size / 2
            cam_rgb = patch_means(albedo, m.valid, (-h, h, layout.opening_size), layout=layout,
                                  centres=centres, patch_size=side)
            cc = fit_colour_correction(cam_rgb, ref, methods=settings["colour_methods"] or None,
                                       patch_names=chart.patch_names)
            summary["colour_chart"] = {**cc.summary(), "lamp_spectrum": str(lamp), "white_rule": how,
                                       "delta_e00": cc.summary()["heldout_de00_per_patch"],
                                       "reference": chart_name, "reference_source": chart.source,
                                       "reference_kind": "spectral" if chart.reflectance is not None
                                       else f"colorimetric ({chart.illuminant})", "shot": shot["shot"]}
            return cc
        except (ShotFlag, ValueError) as exc:
            flags.append({"shot": shot["shot"], "role": "chart", "reason": str(exc)})
    summary["colour_chart"] = None
    log.warning("no usable colour chart shot: output stays in white-balanced camera RGB")
    return None


def _fill_invalid(tex, valid):
    """Invalid texels (the opening's edge band, saturated spots) take their nearest valid neighbour's value.

    The white's irradiance map is smooth, so this extrapolation costs little accuracy.
    """
    if valid.all():
        return tex
    from scipy.ndimage import distance_transform_edt

    _, (ii, jj) = distance_transform_edt(~valid, return_indices=True)
    return tex[ii, jj]


def _config_data(run) -> dict:
    try:
        return run.config_data or {}
    except (OSError, ValueError) as exc:
        log.warning("%s: config snapshot unreadable (%s); defaults used", run.path, exc)
        return {}
