"""Auto-exposure before a run: test shots at the predicted brightest and darkest configurations.

The brightest configurations are those with the light near the normal and near the
mirror direction of the view (diffuse term ``cos theta_l`` plus a specular lobe around the
half vector); the darkest have grazing light far from specular. The calibration targets
that the run will shoot are tested too (:func:`calibration_configurations`): the white
reference (reflectance :data:`btfrig.holder.WHITE_REFLECTANCE`, diffuse, so brightest where
``cos theta_l`` is largest) and the colour chart are usually brighter than the sample, and
every shot is taken at every bracket exposure, so the bracket's shortest exposure must keep
them unsaturated too. :func:`choose_exposure` shoots test frames there and picks

1. ``t_short``: the longest exposure at which the brightest configurations of *every* tested
   role (sample, white, chart) keep their saturated pixel fraction below
   ``saturated_max_frac`` (aiming the ``1 - saturated_max_frac`` quantile at ``target_level``
   of the raw range, assuming a linear sensor); the minimum over roles;
2. ``t_long``: the shortest exposure at which the darkest *sample* configurations keep their
   underexposed fraction below ``underexposed_max_frac``;
3. a single exposure when ``t_long <= t_short``, else a geometric bracket of at most
   ``max_brackets`` exposures from ``t_short`` to ``t_long``.

Pixel statistics are read from the raw DNG (the CFA values, black level subtracted,
normalized by ``white - black``) over the sample opening as the shot's geometry projects it
(:func:`opening_mask`), or the central ``roi_frac`` of the frame when no geometry is known.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Callable, Generator

import numpy as np

from btfrig.acquisition.plan import Step

log = logging.getLogger(__name__)

__all__ = ["read_raw", "frame_stats", "opening_mask", "markers_mask", "MARKERS_WHITE_QUANTILE", "auto_exposure_plan",
           "brightness_score", "test_configurations", "calibration_configurations", "choose_exposure"]


def read_raw(path) -> tuple[np.ndarray, float, float]:
    """The visible CFA values of a DNG as float64 (H, W), with its black and white levels (DN).

    Uses rawpy (LibRaw); falls back to tifffile for DNGs LibRaw refuses.
    """
    try:
        import rawpy

        with rawpy.imread(str(path)) as raw:
            img = np.array(raw.raw_image_visible, dtype=np.float64)
            black = float(np.mean(raw.black_level_per_channel))
            white = float(raw.white_level)
        return img, black, white
    except Exception as exc:  # LibRaw rejects some minimal DNGs
        log.debug("rawpy could not read %s (%s); trying tifffile", path, exc)
    import tifffile

    with tifffile.TiffFile(str(path)) as tif:
        page: Any = tif.pages[0]
        img = np.array(page.asarray(), dtype=np.float64)
        tags = page.tags
        black = float(np.mean(tags["BlackLevel"].value)) if "BlackLevel" in tags else 0.0
        white = float(np.max(tags["WhiteLevel"].value)) if "WhiteLevel" in tags else float(img.max())
    return img, black, white


def _plane_polygons_mask(geometry, camera: dict, polygons, *, shape) -> np.ndarray:
    """Pixels (bool (H, W)) inside plane polygons ((n, k, 2) m, sample frame, z = 0) projected into a shot
    (pinhole ``intrinsics``; distortion ignored); a polygon with a corner behind the camera is left out."""
    import cv2

    mask = np.zeros(shape, np.uint8)
    k = camera["intrinsics"]
    sx, sy = shape[1] / camera["width"], shape[0] / camera["height"]
    to_cam = np.linalg.inv(np.asarray(geometry.camera_to_world)) @ np.asarray(geometry.sample_to_world)
    for poly in np.asarray(polygons, np.float64):
        pts = np.c_[poly, np.zeros(len(poly)), np.ones(len(poly))]
        cam = pts @ to_cam.T
        if not np.all(cam[:, 2] > 0):
            continue
        u = (k["fx"] * cam[:, 0] / cam[:, 2] + k["cx"]) * sx
        v = (k["fy"] * cam[:, 1] / cam[:, 2] + k["cy"]) * sy
        cv2.fillConvexPoly(mask, np.round(np.stack([u, v], 1) * 16).astype(np.int32), 1, shift=4)
    return mask.astype(bool)


def opening_mask(geometry, camera: dict, *, shape, shrink: float = 0.8,
                 opening_size: float | None = None) -> np.ndarray:
    """Pixels (bool (H, W)) where the sample opening appears in a shot.

    Parameters
    ----------
    geometry : btfrig.frames.ShotGeometry
        World poses of the shot (``RigModel.forward(positions)``).
    camera : dict
        The ``camera`` config section (pinhole ``intrinsics``; distortion is ignored, a
        sub-pixel matter at the opening's scale).
    shape : (H, W)
        Raw frame shape.
    shrink : float
        Use the central ``shrink`` x ``shrink`` of the opening (keeps edges and rim out).
    opening_size : float, optional
        Side of the holder's opening, metres (default: the preset holder's).
    """
    from btfrig.holder import DEFAULT_HOLDER

    h = (DEFAULT_HOLDER.opening_size if opening_size is None else opening_size) / 2 * shrink
    return _plane_polygons_mask(geometry, camera, [[[-h, -h], [h, -h], [h, h], [-h, h]]], shape=shape)


def markers_mask(geometry, camera: dict, *, shape, layout=None) -> np.ndarray:
    """Pixels (bool (H, W)) where the holder's markers and their white quiet zones appear in a shot
    (``layout``: :class:`btfrig.holder.HolderLayout`, default the preset; as :func:`opening_mask`)."""
    from btfrig.holder import DEFAULT_HOLDER

    layout = DEFAULT_HOLDER if layout is None else layout
    hz = layout.marker_size / 2 + layout.marker_margin
    sq = np.array([(-hz, -hz), (hz, -hz), (hz, hz), (-hz, hz)])
    return _plane_polygons_mask(geometry, camera, [sq + c[:2] for c in np.asarray(layout.marker_centres)],
                                shape=shape)


#: The quantile of the markers' pixels taken as their white (their quiet zones and white modules are about
#: 60 % of the squares; a colour filter array's brightest channel is at least a quarter of the pixels).
MARKERS_WHITE_QUANTILE = 0.95


def frame_stats(path, *, saturation_level: float, underexposed_level: float, roi_frac: float,
                saturated_max_frac: float, underexposed_max_frac: float, mask=None, markers=None) -> dict:
    """Statistics of one raw frame, values as fractions of the raw range ``white - black``.

    Pixels: ``mask`` (bool, frame shape; e.g. :func:`opening_mask`) when it selects at
    least 64 pixels, else the central ``roi_frac`` x ``roi_frac`` of the frame.

    Returns
    -------
    dict
        ``saturated_frac``, ``underexposed_frac`` (of ROI pixels), ``q_hi`` (the
        ``1 - saturated_max_frac`` quantile), ``q_lo`` (the ``underexposed_max_frac``
        quantile), ``mean``; with ``markers`` (bool, frame shape: :func:`markers_mask`) selecting at least
        64 pixels also ``markers_q_hi`` (their :data:`MARKERS_WHITE_QUANTILE` quantile: the markers' white)
        and ``markers_saturated_frac``.
    """
    img, black, white = read_raw(path)
    h, w = img.shape[:2]
    if mask is not None and mask.shape == img.shape and mask.sum() >= 64:
        roi = img[mask]
    else:
        dh, dw = int(round(h * (1 - roi_frac) / 2)), int(round(w * (1 - roi_frac) / 2))
        roi = img[dh:h - dh or None, dw:w - dw or None]
    x = (roi - black) / max(white - black, 1.0)
    out = {
        "saturated_frac": float(np.mean(x >= saturation_level)),
        "underexposed_frac": float(np.mean(x < underexposed_level)),
        "q_hi": float(np.quantile(x, 1.0 - saturated_max_frac)),
        "q_lo": float(np.quantile(x, underexposed_max_frac)),
        "mean": float(np.mean(x)),
    }
    if markers is not None and markers.shape == img.shape and markers.sum() >= 64:
        m = (img[markers] - black) / max(white - black, 1.0)
        out.update(markers_q_hi=float(np.quantile(m, MARKERS_WHITE_QUANTILE)),
                   markers_saturated_frac=float(np.mean(m >= saturation_level)))
    return out


def brightness_score(view_dirs, light_dirs, *, lobe_rad: float = 0.25, specular: float = 4.0) -> np.ndarray:
    """Predicted relative brightness of (view, light) pairs (..., 3), sample-local unit vectors.

    ``cos theta_l * (1 + specular * exp(-(angle(h, n) / lobe_rad)^2))`` with ``h`` the half vector.
    """
    v = np.asarray(view_dirs, dtype=np.float64)
    l = np.asarray(light_dirs, dtype=np.float64)
    h = v + l
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    ang = np.arccos(np.clip(h[..., 2], -1.0, 1.0))
    return np.clip(l[..., 2], 0.0, None) * (1.0 + specular * np.exp(-((ang / lobe_rad) ** 2)))


def test_configurations(shots: list[dict], n: int) -> tuple[list[int], list[int]]:
    """Indices (into ``shots``) of the ``n`` predicted brightest and ``n`` darkest sample shots."""
    idx = [i for i, s in enumerate(shots) if s["role"] == "sample"]
    if not idx:
        return [], []
    score = brightness_score([shots[i]["view_dir"] for i in idx], [shots[i]["light_dir"] for i in idx])
    order = np.argsort(-score, kind="stable")
    bright = [idx[int(k)] for k in order[:n]]
    dark = [idx[int(k)] for k in order[::-1][:n] if idx[int(k)] not in bright]
    return bright, dark


#: Calibration roles whose brightest shots the auto-exposure tests (tested in this order,
#: before the sample, so the sample is back in the holder for the darkest-configuration tests).
CALIBRATION_ROLES = ("white", "chart")


def calibration_configurations(shots: list[dict], n: int) -> dict[str, list[int]]:
    """Indices of the ``n`` predicted brightest shots of each calibration role in ``shots``.

    ``white``: the diffuse white reference, ranked by ``cos theta_l`` (brightness_score with
    no specular lobe; ties keep plan order). ``chart``: the chart shot(s), ranked the same way.
    Roles the plan does not shoot are left out.
    """
    out = {}
    for role in CALIBRATION_ROLES:
        idx = [i for i, s in enumerate(shots) if s["role"] == role and s.get("lamp", True)]
        if not idx:
            continue
        score = brightness_score([shots[i]["view_dir"] for i in idx], [shots[i]["light_dir"] for i in idx],
                                 specular=0.0)
        out[role] = [idx[int(k)] for k in np.argsort(-score, kind="stable")[:max(n, 1)]]
    return out


def _longest_unsaturated(test, cfgs, t, *, lo, hi, policy, warnings, label) -> Generator[Any, Any, float]:
    """The longest exposure (s) in [lo, hi] at which ``cfgs`` stay within the saturation policy
    (a generator: ``test(cfgs, t)`` is one too, see :func:`_decide`)."""
    sat_max = policy["saturated_max_frac"]
    t_ok = None
    for _ in range(policy["max_iterations"]):
        st = yield from test(cfgs, t)
        sat = max(s["saturated_frac"] for s in st)
        q_hi = max(s["q_hi"] for s in st)
        if sat > sat_max:
            if t <= lo:
                warnings.append(f"{label}: brightest configurations saturate ({sat:.3%}) even at {lo:g} s")
                return lo
            t = max(t * min(0.125, policy["target_level"] / max(q_hi, 1e-6)), lo)
            continue
        t_ok = t
        want = t * policy["target_level"] / max(q_hi, 1e-6)
        if q_hi >= 0.75 * policy["target_level"] or t >= hi or want <= t * 1.05:
            break
        t = min(want, hi)
    if t_ok is None:
        warnings.append(f"{label}: brightest configurations: no unsaturated exposure found within max_iterations")
        t_ok = t
    return t_ok


def choose_exposure(shoot: Callable, bright: list[int], dark: list[int], *, policy: dict,
                    exposure_range=(1e-5, 60.0), calibration: dict[str, list[int]] | None = None) -> dict:
    """Run the test shots and decide the exposure(s).

    The decision is a closed loop (each test exposure depends on the frames before it); :func:`_decide`
    holds it as a generator of test-shot requests, which this function answers with ``shoot`` and
    :func:`auto_exposure_plan` answers with the engine's steps.

    Parameters
    ----------
    shoot : callable
        ``shoot(config_index, exposure_s) -> stats dict`` (:func:`frame_stats` of a test frame).
    bright, dark : list of int
        Sample configurations (shot indices) predicted brightest / darkest.
    policy : dict
        The ``acquisition.exposure`` config section.
    exposure_range : (float, float)
        The camera's exposure limits, seconds.
    calibration : dict, optional
        Role (``white``, ``chart``) -> its brightest configurations
        (:func:`calibration_configurations`). Each role is searched on its own (calibration
        roles first, the sample last); ``t_short`` is the shortest of the roles' results, so
        no tested role saturates at the bracket's shortest exposure.

    Returns
    -------
    dict
        ``exposures`` (list of {exposure_s, gain}, shortest first), ``t_short``, ``t_long``,
        ``t_short_by_role`` ({role: longest exposure found unsaturated, capped at the roles
        searched before it}), ``tests`` (every test shot: config, role,
        exposure_s, stats), ``warnings``, ``policy``.
    """
    gen = _decide(bright, dark, policy=policy, exposure_range=exposure_range, calibration=calibration)
    try:
        config, t = next(gen)
        while True:
            config, t = gen.send(shoot(config, t))
    except StopIteration as stop:
        return stop.value


def _decide(bright: list[int], dark: list[int], *, policy: dict, exposure_range,
            calibration: dict[str, list[int]] | None) -> Generator[tuple[int, float], dict, dict]:
    """:func:`choose_exposure` as a generator: yields ``(config_index, exposure_s)`` test-shot requests,
    receives each one's :func:`frame_stats`, returns the decision."""
    lo = max(policy["min_s"], exposure_range[0])
    hi = min(policy["max_s"], exposure_range[1])
    gain = policy["gain"]
    tests: list[dict] = []
    warnings: list[str] = []
    groups = [(role, list(c)) for role, c in (calibration or {}).items() if c]
    if bright:
        groups.append(("sample", list(bright)))

    def test(cfgs, t, role):
        stats = []
        for c in cfgs:
            s = yield (c, t)
            tests.append({"config": c, "role": role, "exposure_s": t, **s})
            stats.append(s)
        return stats

    if policy["policy"] == "fixed" or not groups:
        t = min(max(policy["exposure_s"], lo), hi)
        return {"exposures": [{"exposure_s": t, "gain": gain}], "t_short": t, "t_long": t, "tests": [],
                "warnings": [], "policy": "fixed"}

    und_max = policy["underexposed_max_frac"]
    t = min(max(policy["exposure_s"], lo), hi)
    by_role: dict[str, float] = {}
    for role, cfgs in groups:
        # later roles search only up to the shortest exposure found so far: one confirming round
        # when they are dimmer (their entry is then that cap), a shorter search when brighter
        cap = min(by_role.values()) if by_role else hi
        start = cap if by_role else t
        by_role[role] = yield from _longest_unsaturated(lambda c, x, r=role: test(c, x, r), cfgs, start, lo=lo,
                                                        hi=cap, policy=policy, warnings=warnings, label=role)
    t_short = min(by_role.values())

    t_long = t_short
    dark = dark or []
    for _ in range(policy["max_iterations"]):
        if not dark:
            break
        st = yield from test(dark, t_long, "sample")
        und = max(s["underexposed_frac"] for s in st)
        q_lo = min(s["q_lo"] for s in st)
        if und <= und_max:
            break
        if t_long >= hi:
            warnings.append(f"darkest configurations underexposed ({und:.1%}) even at {hi:g} s")
            break
        factor = 1.5 * policy["underexposed_level"] / q_lo if q_lo > 0 else 16.0
        t_long = min(t_long * min(max(factor, 2.0), 256.0), hi)

    ratio = t_long / t_short
    nmax = policy["max_brackets"]
    if ratio <= 1.0 + 1e-9:
        exposures = [t_short]
    elif nmax == 1:
        exposures = [t_short]
        warnings.append(f"one exposure allowed; darkest configurations would need {t_long:g} s")
    else:
        n = min(nmax, 1 + math.ceil(math.log(ratio) / math.log(policy["bracket_ratio"]) - 1e-9))
        n = max(n, 2)
        exposures = [t_short * ratio ** (k / (n - 1)) for k in range(n)]
    for w in warnings:
        log.warning("exposure: %s", w)
    return {"exposures": [{"exposure_s": float(e), "gain": gain} for e in exposures],
            "t_short": float(t_short), "t_long": float(t_long),
            "t_short_by_role": {r: float(v) for r, v in by_role.items()}, "tests": tests, "warnings": warnings,
            "policy": "auto", "bright_configs": list(bright), "dark_configs": list(dark),
            "calibration_configs": {r: list(c) for r, c in (calibration or {}).items()}}


def auto_exposure_plan(shots: list[dict], policy: dict, *, run_dir, rig_model=None,
                       camera: dict | None = None, finish: Callable[[dict, tuple], dict] | None = None,
                       layout=None) -> Generator[Step, Any, dict]:
    """The auto-exposure phase of a run as a plan, executed by the engine like the shots' plan.

    Switches the lamp on and shoots test frames into ``RUN/exposure/``: the brightest white and chart
    configurations the plan holds (each with its target in the holder), then the brightest and darkest
    sample configurations (the sample stays in). Frames are numbered in shooting order (so a repeated
    phase reproduces them). Its last step, ``exposure``, hands the decision to the engine (which journals
    the ``exposure`` record and takes every later frame at its exposures); the plan returns it too. With
    ``rig_model`` (RigModel) and ``camera`` (the config section) the statistics cover the sample opening only,
    and a sample test shot also measures the holder's markers (``layout``, default the preset:
    :func:`markers_mask`), which the per-configuration strategy keeps unsaturated at steep views.
    ``finish(decision, exposure_range)`` extends the decision before it is journaled (the exposure strategy,
    :func:`btfrig.acquisition.exposure_strategy.finish_decision`: per-shot exposures).

    Steps (:class:`btfrig.acquisition.plan.Step`): ``set_target``, ``lamp``, ``exposure_limits`` (its result:
    the camera's ``(low_s, high_s)``), ``test_capture`` (shot: the index into ``shots``, exposure_s, gain,
    path: a synchronous, verified frame with capture retries), ``exposure`` (the decision).
    """
    from btfrig.fileio import sha256_file

    bright, dark = test_configurations(shots, policy["test_configs"])
    calibration = calibration_configurations(shots, policy["test_configs"])
    test_dir = Path(run_dir) / "exposure"
    test_dir.mkdir(exist_ok=True)
    files: list[dict[str, str]] = []
    stat_kw = {k: policy[k] for k in ("saturation_level", "underexposed_level", "roi_frac", "saturated_max_frac",
                                      "underexposed_max_frac")}
    auto = policy["policy"] == "auto" and (bright or calibration)
    if auto:
        first = next(iter(calibration.values()), bright)[0]
        yield Step("set_target", {"target": shots[first]["target"]})
        yield Step("lamp", {"on": True})
    rng = yield Step("exposure_limits")
    masks: dict[int, np.ndarray] = {}
    marker_masks: dict[int, np.ndarray] = {}
    gen = _decide(bright, dark, policy=policy, exposure_range=tuple(rng), calibration=calibration)
    try:
        config, exposure_s = next(gen)
        while True:
            path = test_dir / f"test_{len(files):03d}.dng"
            yield Step("set_target", {"target": shots[config]["target"]})  # no-op when already in
            yield Step("test_capture", {"shot": config, "exposure_s": exposure_s, "gain": policy["gain"],
                                        "path": path})
            files.append({"file": f"exposure/{path.name}", "sha256": sha256_file(path)})
            if config not in masks and rig_model is not None and camera is not None:
                shape = read_raw(path)[0].shape
                geometry = rig_model.forward(shots[config]["positions"])
                masks[config] = opening_mask(geometry, camera, shape=shape,
                                             opening_size=2 * rig_model.opening_half_size)
                if shots[config]["role"] == "sample":
                    marker_masks[config] = markers_mask(geometry, camera, shape=shape, layout=layout)
            config, exposure_s = gen.send(frame_stats(path, **stat_kw, mask=masks.get(config),
                                                      markers=marker_masks.get(config)))
    except StopIteration as stop:
        decision = stop.value
    for t, f in zip(decision["tests"], files):
        t.update(f)
    if finish is not None:
        decision = finish(decision, tuple(rng))
    yield Step("exposure", decision)
    return decision
