"""One shot, raw frames to a registered radiance texture: decode, dark, HDR, markers, pose, resample.

:func:`measure_shot` is the common path of sample, white and chart shots; it raises
:class:`ShotFlag` (with a one-line reason) for anything that makes the shot unusable, so
the caller records ``shot_ok = False`` with that reason instead of using it silently.

Two implementations, chosen by the ``shot_path`` setting:

``"region"`` (default)
    :mod:`btfrig.postprocess.region`: markers on a 4x-decimated HDR luminance refined at
    full resolution, then dark, demosaic, merge and resampling only in the frame window
    the normtexture reads. Needs ``demosaic: bilinear`` (the only local demosaic); any
    other demosaic uses the full-frame path.
``"full-frame"``
    Every exposure decoded, dark-subtracted and demosaiced whole, merged whole, markers
    detected on the whole merged image, then resampled. Kept as the reference the region
    path is compared with (``benchmarks/postprocess_accuracy.py``, tests/test_pp_region.py).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from btfrig.frames import angle_between
from btfrig.holder import DEFAULT_HOLDER
from btfrig.postprocess.hdr import merge_exposures
from btfrig.postprocess.markers import detect_markers, detect_markers_pyramid
from btfrig.postprocess.raw import RawDecodeError, decode_raw, read_bayer
from btfrig.postprocess.registration import (RegistrationError, TexelMaps, directions_and_rule,
                                             estimate_registration, pose_registration, rectify, texel_footprint_px)

log = logging.getLogger(__name__)

__all__ = ["ShotFlag", "Measured", "measure_shot", "register_shot", "bracket_markers", "DEFAULT_SETTINGS", "SHOT_PATHS",
           "MARKER_DECIMATION"]

SHOT_PATHS = ("region", "full-frame")
#: The region path detects markers on blocks of up to this many photosites per axis (6 MP -> 758 x 502) ...
MARKER_DECIMATION = 4
#: ... keeping at least this many blocks along the frame's shorter side (smaller frames: full resolution).
MARKER_MIN_SIDE = 480

#: A view steeper than ``pose_fit_above_deg`` keeps its decoded markers' pose (no model fit) when at least this
#: many markers were decoded and their estimated error is under half the limit.
GRAZING_KEEP_MARKERS = 6

#: Defaults of the ``postprocess`` config section (see :mod:`btfrig.postprocess.schema`).
DEFAULT_SETTINGS = {
    "resolution": 256,
    "dtype": "float32",
    "demosaic": "bilinear",
    "white_resolution": 64,
    "chart_resolution": 256,
    "min_markers": 3,
    "max_pose_error_deg": 2.0,
    "max_residual_px": 0.75,
    "max_registration_error_texels": 0.5,
    "max_samples": 8,
    "noise_floor": 0.002,
    "edge_blend_texels": 0,
    "colour_methods": [],
    "lamp_spectrum": None,
    "chart_reflectances": None,
    "workers": 1,
    "shot_path": "region",
    "pose_fit_above_deg": 65.0,
    "pose_prior_sigma_deg": 0.3,
    "noise": True,
}


class ShotFlag(Exception):
    """A shot that must not be used; ``str(exc)`` is the reason."""


@dataclass
class Measured:
    """A registered shot: radiance texture (R, R, 3) float32 in DN/s at unit gain, validity,
    actual directions (sample-local, unit), per-shot diagnostics and the :class:`Registration` used."""

    texture: np.ndarray
    valid: np.ndarray
    view_dir: np.ndarray
    light_dir: np.ndarray
    info: dict = field(default_factory=dict)
    registration: object = None
    #: (R, R, 3) float32 variance of ``texture``, (DN/s)^2 (:mod:`btfrig.postprocess.noise`); None unless asked
    variance: np.ndarray | None = None


def measure_shot(frames, *, resolution: int, settings: dict, darks: dict | None = None, camera=None,
                 layout=DEFAULT_HOLDER, check_pose: bool = True, registration=None, pose_prior=None,
                 noise=None) -> Measured:
    """Decode, merge, register and resample one shot.

    Parameters
    ----------
    frames : list of dict
        The shot's journal records (one per exposure) with absolute ``path``, ``exposure_s``,
        ``gain``, ``view_dir``, ``light_dir`` (nominal, sample-local).
    resolution : int
        Output side in texels (the sample opening).
    settings : dict
        The ``postprocess`` section (:data:`DEFAULT_SETTINGS`).
    darks : dict exposure_s -> ndarray (H, W) float32, optional
        Dark frames (raw values above black) per exposure time.
    camera : CameraModel, optional
        Enables the pose, measured directions and the pose check.
    registration : Registration, optional
        Use this instead of detecting the markers (benchmarks: the true pose).
    pose_prior : callable ``frame_record -> (R (3, 3), t (3,)) | None``, optional
        The expected sample-to-camera pose of a shot from its journal record (its commanded
        axis positions through the calibrated rig; ``btfrig postprocess`` passes
        :class:`btfrig.rig.kinematics.PosePrior`). With it (and ``camera``), a shot whose markers
        cannot be decoded, or a view steeper than ``pose_fit_above_deg``, is registered by the
        prior refined by a model fit of the marker images (:mod:`btfrig.postprocess.posefit`);
        ``info["registration_method"]`` says which.
    noise : btfrig.postprocess.noise.SensorNoise, optional
        Also estimate the texture's variance (``Measured.variance``, :mod:`btfrig.postprocess.noise`;
        timing key ``noise``).

    Raises
    ------
    ShotFlag
    """
    if settings.get("shot_path", "region") == "region" and settings["demosaic"] == "bilinear":
        return _measure_region(frames, resolution=resolution, settings=settings, darks=darks, camera=camera,
                               layout=layout, check_pose=check_pose, registration=registration,
                               pose_prior=pose_prior, noise=noise)
    t0 = time.perf_counter()
    imgs, sats, exps, gains = [], [], [], []
    full = None
    for fr in sorted(frames, key=lambda r: r.get("bracket_index", 0)):
        exp = float(fr.get("exposure_s") or 0.0)
        dark = _dark_for(darks, exp)
        try:
            raw = decode_raw(fr["path"], demosaic=settings["demosaic"], dark_cfa=dark)
        except (RawDecodeError, ValueError) as exc:
            raise ShotFlag(f"decode: {exc}") from None
        imgs.append(raw.rgb)
        sats.append(raw.saturated)
        exps.append(exp if exp > 0 else 1.0)
        gains.append(float(fr.get("gain") or 1.0))
        full = raw.full_scale
    t1 = time.perf_counter()
    rad, pix_valid = merge_exposures(imgs, exps, saturated=sats, gains=gains, full_scale=full,
                                     noise_floor=settings["noise_floor"])
    sat_frac = float(np.mean(np.logical_and.reduce(sats)))
    t2 = time.perf_counter()
    if registration is not None:
        reg = registration
        view_dir, light_dir, info = _check_registration(reg, frames, resolution, settings, layout, check_pose)
    else:
        lum = rad.mean(axis=-1)

        def luminance_at(x0, y0, x1, y1):
            x0, y0 = max(int(x0), 0), max(int(y0), 0)
            return lum[y0:max(int(y1), y0), x0:max(int(x1), x0)], (x0, y0)

        reg, (view_dir, light_dir, info) = register_shot(
            detect_markers(rad, layout=layout), frames, luminance_at=luminance_at,
            frame_size=(rad.shape[1], rad.shape[0]), resolution=resolution, settings=settings, layout=layout,
            camera=camera, check_pose=check_pose, pose_prior=pose_prior)
    t3 = time.perf_counter()
    info["saturated_fraction"] = round(sat_frac, 6)
    maps = TexelMaps()
    tex, valid = rectify(rad, reg, resolution=resolution, layout=layout, invalid=~pix_valid,
                         max_samples=settings["max_samples"], maps=maps)
    t4 = time.perf_counter()
    info["timing_s"] = {"decode": round(t1 - t0, 4), "hdr": round(t2 - t1, 4), "register": round(t3 - t2, 4),
                        "resample": round(t4 - t3, 4)}
    var = None
    if noise is not None:
        from btfrig.postprocess.raw import demosaic_bilinear, read_bayer as _rb

        bayer = _rb(sorted(frames, key=lambda r: r.get("bracket_index", 0))[0]["path"])
        var = _texture_variance(tex, frames, noise=noise, full_scale=full, settings=settings, dark=bool(darks),
                                demosaic=lambda z: demosaic_bilinear(z, bayer.channels(0, 0, *z.shape)),
                                shape=rad.shape[:2], maps=maps, reg=reg, tile=bayer.tile,
                                resample=lambda rgb: rectify(rgb, reg, resolution=resolution, layout=layout,
                                                             max_samples=settings["max_samples"], maps=maps)[0])
        info["timing_s"]["noise"] = round(time.perf_counter() - t4, 4)
    return Measured(tex, valid, view_dir, light_dir, info, reg, var)


def _texture_variance(tex, frames, *, noise, full_scale, settings, dark, demosaic, resample, shape, maps, reg,
                      tile, origin=(0, 0)):
    """Variance of a radiance texture, (DN/s)^2 (:mod:`btfrig.postprocess.noise`).

    The spatial gain is exact where the resampling took one sample per texel and the frame is a Bayer
    mosaic (:func:`~btfrig.postprocess.noise.bayer_sample_gain`), else measured with a white-noise field
    (:func:`~btfrig.postprocess.noise.spatial_gain`).
    """
    from btfrig.postprocess.noise import bayer_sample_gain, merged_variance, spatial_gain

    exposures = [(float(fr.get("exposure_s") or 1.0), float(fr.get("gain") or 1.0)) for fr in frames]
    v = merged_variance(tex, exposures, noise=noise, full_scale=full_scale, noise_floor=settings["noise_floor"],
                        dark_subtracted=dark)
    single = maps.single_sample(reg)
    gain = bayer_sample_gain(*single, tile, origin) if single is not None else None
    if gain is None:
        gain = spatial_gain(demosaic, resample, shape)
    v *= gain
    return v


def _measure_region(frames, *, resolution, settings, darks, camera, layout, check_pose, registration,
                    pose_prior=None, noise=None) -> Measured:
    """The region path (module docstring); same results and flags as the full-frame path.

    Timing keys as the full-frame path: ``decode`` reads the photosites, ``register`` is
    the decimated detection, the full-resolution marker windows and the pose, ``hdr`` the
    dark/demosaic/merge of the opening's window, ``resample`` the resampling.
    """
    from btfrig.postprocess.region import Bracket, Exposure, opening_window

    t0 = time.perf_counter()
    exposures = []
    for fr in sorted(frames, key=lambda r: r.get("bracket_index", 0)):
        exp = float(fr.get("exposure_s") or 0.0)
        dark, factor = _dark_for(darks, exp, scaled=False)
        try:
            bayer = read_bayer(fr["path"])
        except RawDecodeError as exc:
            raise ShotFlag(f"decode: {exc}") from None
        exposures.append(Exposure(bayer, (exp if exp > 0 else 1.0) * float(fr.get("gain") or 1.0), dark, factor))
    try:
        bracket = Bracket(exposures, noise_floor=settings["noise_floor"])
    except ValueError as exc:
        raise ShotFlag(f"decode: {exc}") from None
    t1 = time.perf_counter()
    if registration is not None:
        reg = registration
        view_dir, light_dir, info = _check_registration(reg, frames, resolution, settings, layout, check_pose)
    else:
        reg, (view_dir, light_dir, info) = register_shot(
            bracket_markers(bracket, layout=layout), frames, luminance_at=bracket.luminance, frame_size=bracket.size,
            resolution=resolution, settings=settings, layout=layout, camera=camera, check_pose=check_pose,
            pose_prior=pose_prior)
    t2 = time.perf_counter()
    window = opening_window(reg, frame_size=bracket.size, layout=layout)
    try:
        rad, pix_valid, sat_all, origin = bracket.radiance(*window)
    except ValueError as exc:
        raise ShotFlag(f"registration: the opening is outside the frame ({exc})") from None
    info["saturated_fraction"] = round(float(np.mean(sat_all)), 6)
    t3 = time.perf_counter()
    maps = TexelMaps()
    tex, valid = rectify(rad, reg, resolution=resolution, layout=layout, invalid=~pix_valid,
                         max_samples=settings["max_samples"], origin=origin, frame_size=bracket.size, maps=maps)
    t4 = time.perf_counter()
    info["timing_s"] = {"decode": round(t1 - t0, 4), "hdr": round(t3 - t2, 4), "register": round(t2 - t1, 4),
                        "resample": round(t4 - t3, 4)}
    var = None
    if noise is not None:
        var = _texture_variance(tex, frames, noise=noise, full_scale=bracket.full_scale, settings=settings,
                                dark=bool(darks), **_region_steps(bracket, window, reg, resolution=resolution,
                                                                  layout=layout, settings=settings, origin=origin,
                                                                  maps=maps))
        info["timing_s"]["noise"] = round(time.perf_counter() - t4, 4)
    return Measured(tex, valid, view_dir, light_dir, info, reg, var)


def _region_steps(bracket, window, reg, *, resolution, layout, settings, origin, maps=None) -> dict:
    """The region path's demosaic of the opening's window and its resampling, as linear maps of a photosite box."""
    from btfrig.postprocess.raw import demosaic_bilinear
    from btfrig.postprocess.region import _demosaic_interior

    (hx0, hy0, hx1, hy1), inner, _ = bracket._window(*window)
    W, H = bracket.size
    bayer = bracket.exposures[0].bayer
    if hx0 == 0 or hy0 == 0 or hx1 == W or hy1 == H:  # as Bracket.radiance: the edge's reflection
        ch = bayer.channels(hy0, hx0, hy1 - hy0, hx1 - hx0)

        def demosaic(z):
            return demosaic_bilinear(z, ch)[inner]
    else:
        def demosaic(z):
            return _demosaic_interior(z, bayer.tile, hy0, hx0, inner)

    def resample(rgb):
        return rectify(rgb, reg, resolution=resolution, layout=layout, max_samples=settings["max_samples"],
                       origin=origin, frame_size=bracket.size, maps=maps)[0]

    return {"demosaic": demosaic, "resample": resample, "shape": (hy1 - hy0, hx1 - hx0), "maps": maps, "reg": reg,
            "tile": bayer.tile, "origin": origin}


def bracket_markers(bracket, *, layout=DEFAULT_HOLDER) -> dict:
    """The region path's marker corners of a :class:`~btfrig.postprocess.region.Bracket` (id -> (4, 2) px).

    :func:`~btfrig.postprocess.markers.detect_markers_pyramid` from a decimation of up to
    :data:`MARKER_DECIMATION`, keeping :data:`MARKER_MIN_SIDE` blocks on the shorter side
    (a frame too small for 2x starts at full resolution).
    """
    w, h = bracket.size
    factor = max(min(MARKER_DECIMATION, min(w, h) // MARKER_MIN_SIDE), 1)

    def decimated_at(f, window):
        if f >= 2:
            return bracket.decimated_luminance(f), (0, 0)
        return bracket.luminance(*(window or (0, 0, w, h)))

    return detect_markers_pyramid(decimated_at, factor=factor, luminance_at=bracket.luminance, layout=layout)


def register_shot(corners, frames, *, luminance_at, frame_size, resolution, settings, layout, camera, check_pose,
                pose_prior):
    """``(reg, (view_dir, light_dir, info))``: the decoded markers' pose, else the prior refined by the images.

    Without a prior (or a camera model) this is the markers' registration and its checks, as
    always. With one, the markers' registration is kept when it passes the checks and the view is
    no steeper than ``pose_fit_above_deg`` (or :data:`GRAZING_KEEP_MARKERS` were decoded with an
    estimated error under half the limit); otherwise the prior (or, with 4 or more
    decoded markers, their pose) starts a model fit of the marker images
    (:func:`btfrig.postprocess.posefit.refine_pose`). A fit that fails, or lands implausibly
    far from its start, leaves the prior alone (method ``"prior"``), whose stated uncertainty
    (``pose_prior_sigma_deg``) usually flags the shot at grazing views.
    """
    from btfrig.frames import angles_from_dir

    prior = pose_prior(frames[0]) if pose_prior is not None and camera is not None else None
    lamp_at = getattr(pose_prior, "lamp_in_camera", None) if prior is not None else None
    lamp = lamp_at(frames[0]) if lamp_at is not None else None
    theta_deg = float(np.rad2deg(angles_from_dir(np.asarray(frames[0]["view_dir"], float))[0]))
    grazing = theta_deg > float(settings["pose_fit_above_deg"])
    reg, why = None, ""
    try:
        reg = estimate_registration(corners, layout=layout, camera=camera, min_markers=settings["min_markers"])
    except RegistrationError as exc:
        why = f"markers: {exc}"
        if prior is None:
            raise ShotFlag(why) from None
    if reg is not None:
        try:
            out = _check_registration(reg, frames, resolution, settings, layout, check_pose, lamp)
            # a grazing view keeps its decoded markers only when most were found and they are accurate
            # (the fit costs seconds where the markers are large: the seed's raw size)
            good = (len(reg.marker_ids) >= GRAZING_KEEP_MARKERS and out[2]["est_registration_error_texels"]
                    <= 0.5 * float(settings["max_registration_error_texels"]))
            if prior is None or not grazing or good:
                return reg, out
            why = (f"markers: {len(reg.marker_ids)} found, estimated error "
                   f"{out[2]['est_registration_error_texels']} texels")
        except ShotFlag as exc:
            if prior is None:
                raise
            why = str(exc)
    rim = getattr(pose_prior, "rim", None)
    reg = _fitted(prior, reg, luminance_at, frame_size, camera, settings, layout, rim=rim, lamp=lamp)
    out = _check_registration(reg, frames, resolution, settings, layout, check_pose, lamp)
    if why:
        out[2]["markers_reason"] = why
    return reg, out


def _prior_sigma_px(R, t, camera, settings, layout) -> float:
    """Image-position uncertainty (px) of the holder's corners for a prior off by ``pose_prior_sigma_deg``."""
    f = float(np.asarray(camera.K, float)[0, 0])
    r = layout.plate_size / np.sqrt(2.0)
    return f * r * np.deg2rad(float(settings["pose_prior_sigma_deg"])) / max(float(np.linalg.norm(t)), 1e-9)


def _fitted(prior, reg, luminance_at, frame_size, camera, settings, layout, *, rim=None, lamp=None):
    """The prior (or the decoded markers' pose) refined by the marker images; the prior when that fails.

    ``rim`` (:class:`btfrig.holder.Rim`: the pose prior's ``rim``) and ``lamp`` (camera frame): the fit
    leaves out what the rim hides or shadows (:func:`btfrig.holder.rim_hidden`)."""
    import cv2

    from btfrig.postprocess.posefit import refine_pose

    R0, t0 = (np.asarray(prior[0], float), np.asarray(prior[1], float).reshape(3))
    sigma0 = _prior_sigma_px(R0, t0, camera, settings, layout)
    R_init, t_init, s_init = R0, t0, sigma0
    if (reg is not None and reg.R is not None and len(reg.marker_ids) >= 4
            and reg.residual_px <= settings["max_residual_px"]):
        R_init, t_init, s_init = reg.R, reg.t, min(sigma0, 2.0)
    fallback = pose_registration(R0, t0, camera, method="prior", sigma_px=sigma0)
    try:
        fit = refine_pose(luminance_at, R_init, t_init, camera, frame_size=frame_size, layout=layout,
                          prior_sigma_px=max(s_init, 1.0), rim=rim, lamp=lamp)
    except ValueError as exc:
        log.debug("marker model fit failed (%s): the prior alone", exc)
        return fallback
    # a fit that moved the holder much further than the prior's uncertainty found something else
    K, dist = np.asarray(camera.K, float), np.asarray(camera.dist, float)
    corners = layout.opening_corners()
    a, _ = cv2.projectPoints(corners, cv2.Rodrigues(R0)[0], t0, K, dist)
    b, _ = cv2.projectPoints(corners, cv2.Rodrigues(fit.R)[0], fit.t, K, dist)
    moved = float(np.max(np.linalg.norm(a - b, axis=-1)))
    if not (np.isfinite(fit.sigma_px) and moved <= 4.0 * sigma0 + 2.0):
        log.debug("marker model fit moved %.1f px from the prior (sigma %.1f px): the prior alone", moved, sigma0)
        return fallback
    return pose_registration(fit.R, fit.t, camera, method="prior+markers", sigma_px=fit.sigma_px,
                             marker_ids=fit.marker_ids)


def _check_registration(reg, frames, resolution, settings, layout, check_pose, lamp=None):
    """Measured directions and the registration diagnostics; ShotFlag where a limit is exceeded.

    ``lamp``: the lamp in the camera frame (homogeneous, the pose prior's ``lamp_in_camera``);
    the light direction then comes from the measured pose and it (``light_from``: ``"lamp"``),
    else from turning the nominal light with the view (``"view"``), else it is nominal.
    """
    nominal_v = np.asarray(frames[0]["view_dir"], float)
    nominal_l = np.asarray(frames[0]["light_dir"], float)
    view_dir, light_dir, light_from = directions_and_rule(reg, nominal_v, nominal_l, lamp)
    (fi, fj), (mi, mj) = texel_footprint_px(reg, resolution=resolution, layout=layout)
    if reg.method == "markers":
        est_err = reg.residual_px * np.sqrt(8.0 / max(reg.n_corners, 1)) / max(min(mi, mj), 1e-9)
    else:  # a pose from the prior or the marker model fit states its own image-position uncertainty
        est_err = reg.sigma_px / max(min(mi, mj), 1e-9)
    info = {"registration_method": reg.method, "markers": len(reg.marker_ids), "marker_ids": reg.marker_ids,
            "n_corners": reg.n_corners,
            "residual_px": round(reg.residual_px, 4), "est_registration_error_texels": round(float(est_err), 4),
            "light_from": light_from,
            "texel_footprint_px": [round(float(min(mi, mj)), 4), round(float(max(fi, fj)), 4)]}
    if reg.view_dir is not None:
        info["pose_error_deg"] = round(float(np.rad2deg(angle_between(view_dir, nominal_v))), 4)
        info["light_correction_deg"] = round(float(np.rad2deg(angle_between(light_dir, nominal_l))), 4)
    if check_pose and "pose_error_deg" in info and info["pose_error_deg"] > settings["max_pose_error_deg"]:
        raise ShotFlag(f"pose: measured view is {info['pose_error_deg']:.2f} deg from the commanded one "
                       f"(limit {settings['max_pose_error_deg']})")
    if reg.method == "markers" and reg.residual_px > settings["max_residual_px"]:
        raise ShotFlag(f"registration: marker residual {reg.residual_px:.2f} px > {settings['max_residual_px']}")
    if est_err > settings["max_registration_error_texels"]:
        raise ShotFlag(f"registration ({reg.method}): estimated error {est_err:.2f} texels > "
                       f"{settings['max_registration_error_texels']} (grazing view)")
    return view_dir, light_dir, info


def _dark_for(darks, exposure_s, *, scaled: bool = True):
    """The dark frame for an exposure: the nearest one, scaled by the exposure ratio when not within 2 %.

    ``scaled=False`` returns ``(dark, factor)`` instead, so a caller that needs only a window
    scales only the window.
    """
    if not darks:
        return None if scaled else (None, 1.0)
    best = min(darks, key=lambda e: abs(np.log(max(e, 1e-9) / max(exposure_s, 1e-9))))
    factor = 1.0
    if abs(best - exposure_s) > 0.02 * max(exposure_s, 1e-9):
        log.debug("no dark frame at %.4g s; using %.4g s scaled", exposure_s, best)
        factor = exposure_s / best if best > 0 else 1.0
    if not scaled:
        return darks[best], factor
    return darks[best] * factor if factor != 1.0 else darks[best]
