"""Checks that run before a run directory exists: a refused ``measure`` leaves nothing behind.

The config schemas check each field on its own; what needs more than one field, another file
(the simulated sample's material) or a command-line option is checked here, so that a setting
that would silently disable a safety check or could never take effect is refused with one
line before anything is written (:class:`btfrig.errors.ConfigError`).

:func:`predict_registration` is the dry run's look at the images to come: for every view of the
plan, the holder's markers as the configured camera will see them (forward kinematics of the
planned pose, the camera's intrinsics and distortion, the holder layout, the holder's rim standing
between the camera and the markers near it), and whether postprocessing can register such a shot
(docs/registration.md).
"""

from __future__ import annotations

import math

import numpy as np

from btfrig.errors import ConfigError
from btfrig.holder import DEFAULT_HOLDER, HolderLayout

__all__ = ["check_time_scale", "check_runnable", "all_simulated", "predict_registration", "MIN_DECODE_MODULE_PX",
           "MIN_FIT_MARKER_PX", "FIT_HIDDEN_FRACTION", "marker_hidden_fractions"]

#: ArUco decodes a marker whose module (1/6 of its side) spans at least this many pixels along its shorter
#: side (benchmarks/postprocess_accuracy.py: at the 512 x 384 camera, 75 deg (module 1.7 px) decodes 2-8 of 8).
MIN_DECODE_MODULE_PX = 1.5
#: The marker model fit (postprocess: the commanded pose refined by the marker images) needs markers at least
#: this tall along their foreshortened side (at the 512 x 384 camera, 85 deg gives 3.5 px and registers to
#: 0.2-0.4 texel at 256 x 256; docs/registration.md).
MIN_FIT_MARKER_PX = 2.5
#: A marker counts as hidden by the rim for the marker fit when the rim hides at least this fraction of it (the
#: fit masks what the rim hides and uses the rest); ArUco decodes only markers the rim hides none of.
FIT_HIDDEN_FRACTION = 0.5
#: Sample points per marker side for the fraction the rim hides.
_RIM_GRID = 12


def check_time_scale(time_scale, *, simulated: bool) -> None:
    """Refuse a ``--time-scale`` that is not a positive number, or one given for a real rig.

    ``inf`` is allowed on the simulated rig (unpaced: as fast as the host allows).
    """
    if time_scale is None:
        return
    if math.isnan(time_scale) or time_scale <= 0:
        raise ConfigError(f"--time-scale: must be > 0 (simulated seconds per wall-clock second), got {time_scale!r}")
    if not simulated:
        raise ConfigError("--time-scale: only the simulated rig has a time scale (rig.devices are real); "
                          "leave it out")


def all_simulated(cfg) -> bool:
    """Whether every device of ``cfg``'s rig is simulated (``rig.devices.*.simulate``; False without devices)."""
    devices = cfg.section("rig")["devices"]
    return bool(devices) and all(d.get("simulate") for d in devices.values())


def check_runnable(cfg, *, time_scale=None, faults=True, sim_check=None) -> None:
    """Everything about ``cfg`` that the schemas cannot check alone.

    Parameters
    ----------
    cfg : btfrig.config.Config
    time_scale : float, optional
        The ``--time-scale`` option.
    faults : bool
        Check ``sim.faults`` (``resume`` drops them unless ``--keep-faults``).
    sim_check : callable, optional
        ``sim_check(cfg, faults=...)``: the simulator's own checks (its materials and fault rules), run when
        every device is simulated. The composition root (:func:`btfrig.assemble.check_runnable`) passes
        :func:`btfrig.sim.preflight.check_sim_config`; acquisition itself knows nothing of the simulator.

    Raises
    ------
    ConfigError
        One line naming the config and the field.
    """
    simulated = all_simulated(cfg)
    check_time_scale(time_scale, simulated=simulated)
    if simulated and sim_check is not None:
        sim_check(cfg, faults=faults)


def _project(points_cam, cam: dict) -> np.ndarray:
    """Pixels (N, 2) of camera-frame points (N, 3) through the config's intrinsics and Brown-Conrady distortion."""
    i = cam["intrinsics"]
    d = cam.get("distortion") or {}
    k1, k2, p1, p2, k3 = (float(d.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3"))
    x, y = points_cam[:, 0] / points_cam[:, 2], points_cam[:, 1] / points_cam[:, 2]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([i["fx"] * xd + i["cx"], i["fy"] * yd + i["cy"]], axis=1)


def marker_hidden_fractions(eye, rim, layout: HolderLayout = DEFAULT_HOLDER) -> np.ndarray:
    """Fraction (n_markers,) of each marker's square that the holder's ``rim`` (:class:`btfrig.holder.Rim`, or
    None: zeros) hides from ``eye`` (sample frame, m: the camera's centre), on a 12 x 12 lattice of the square."""
    from btfrig.holder import rim_hidden

    corners = layout.marker_corners()
    if rim is None:
        return np.zeros(len(corners))
    g = (np.arange(_RIM_GRID) + 0.5) / _RIM_GRID
    u, v = (a.ravel() for a in np.meshgrid(g, g))
    # bilinear over each marker's corners (sample frame, plane z = 0)
    c = corners[:, :, :2]
    pts = (c[:, None, 0] * ((1 - u) * (1 - v))[None, :, None] + c[:, None, 1] * (u * (1 - v))[None, :, None]
           + c[:, None, 2] * (u * v)[None, :, None] + c[:, None, 3] * ((1 - u) * v)[None, :, None])
    return rim_hidden(pts[..., 0], pts[..., 1], eye, rim).mean(axis=1)


def predict_registration(cfg, plan, *, layout: HolderLayout = DEFAULT_HOLDER) -> dict:
    """Marker size and sharpness per planned view, and whether postprocessing can register it.

    Parameters
    ----------
    cfg : btfrig.config.Config
    plan : dict
        From :func:`btfrig.acquisition.plan.prepare_plan` (its ``rig`` and sample ``shots``).

    Returns
    -------
    dict
        ``views``: one entry per planned view (its first sample shot's pose): ``view_index``,
        ``theta_deg``, ``markers_in_frame``, ``marker_px`` (the extent of the fit's median marker along its most
        foreshortened direction, px),
        ``module_px`` (the sharpest detail a decoder must resolve: one of the marker's 6 modules
        along that side, px), ``rim_hidden`` (markers in frame that the holder's rim hides in part from the
        camera: :func:`marker_hidden_fractions`), ``decodable`` (markers the rim hides none of whose module
        reaches :data:`MIN_DECODE_MODULE_PX`), ``fit_markers`` (markers in frame the rim hides less than
        :data:`FIT_HIDDEN_FRACTION` of), ``method`` (``markers``, ``prior+markers`` or ``none``), ``shots``;
        ``warnings``: one line per elevation whose views cannot be registered; ``camera``: ``WIDTHxHEIGHT``.
        The lamp's shadow of the rim is not predicted (it changes with every light of the view).
    """
    from btfrig.rig.kinematics import holder_rim, sample_to_camera

    cam = cfg.section("camera")
    if "intrinsics" not in cam:
        return {"views": [], "warnings": ["registration not predicted: the camera section has no intrinsics"],
                "camera": None}
    W, H = int(cam.get("width", 0)), int(cam.get("height", 0))
    pp = cfg.data.get("postprocess") or {}
    min_markers = int(pp.get("min_markers", 3))
    rig = plan["rig"]
    rim = holder_rim(getattr(rig, "config", None))
    counts: dict = {}
    first: dict = {}
    for s in plan["shots"]:
        if s.get("role") == "sample" and s.get("positions") is not None:
            counts[s["view_index"]] = counts.get(s["view_index"], 0) + 1
            first.setdefault(s["view_index"], s)
    corners = layout.marker_corners().reshape(-1, 3)
    views = []
    for v in sorted(first):
        s = first[v]
        R, t = sample_to_camera(rig.forward(s["positions"]))
        pc = corners @ R.T + t
        if np.any(pc[:, 2] <= 0):
            continue
        uv = _project(pc, cam).reshape(-1, 4, 2)
        inside = np.all((uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1), axis=1)
        # the marker's extent along its most foreshortened direction: the smaller singular value of its
        # two side vectors (a side's length is no measure: seen diagonally, every side is long)
        sv = np.linalg.svd(np.stack([uv[:, 1] - uv[:, 0], uv[:, 3] - uv[:, 0]], axis=2), compute_uv=False)
        hidden = marker_hidden_fractions(-R.T @ t, rim, layout)
        fit = inside & (hidden < FIT_HIDDEN_FRACTION)
        short_all = sv[:, 1]
        marker_px = float(np.median(short_all[fit])) if fit.any() else 0.0
        sharp = short_all / layout.marker_modules >= MIN_DECODE_MODULE_PX
        decodable = int(np.sum(inside & (hidden == 0) & sharp))
        vd = np.asarray(s.get("view_dir") or (-R.T @ t), float)
        theta = math.degrees(math.acos(float(np.clip(vd[2] / np.linalg.norm(vd), -1, 1))))
        if decodable >= min_markers:
            method = "markers"
        elif int(fit.sum()) >= min_markers and marker_px >= MIN_FIT_MARKER_PX:
            method = "prior+markers"
        else:
            method = "none"
        views.append({"view_index": int(v), "theta_deg": round(theta, 2), "markers_in_frame": int(inside.sum()),
                      "marker_px": round(marker_px, 2), "module_px": round(marker_px / layout.marker_modules, 3),
                      "rim_hidden": int(np.sum(inside & (hidden > 0))), "fit_markers": int(fit.sum()),
                      "decodable": decodable, "method": method, "shots": counts[v]})
    warnings = []
    bad: dict = {}
    for e in views:
        if e["method"] == "none":
            b = bad.setdefault(round(e["theta_deg"]), [0, 0, [], [], []])
            b[0] += 1
            b[1] += e["shots"]
            b[2].append(e["marker_px"])
            b[3].append(e["markers_in_frame"])
            b[4].append(e["rim_hidden"])
    for th, (n, shots, px, inframe, hid) in sorted(bad.items()):
        rim_note = (f", the holder's rim hides {min(hid)}-{max(hid)} of them in part" if max(hid) else "")
        warnings.append(f"view theta {th} deg: {n} view(s), {shots} shots cannot be registered: markers "
                        f"{min(px):.1f}-{max(px):.1f} px along their foreshortened side at the {W}x{H} camera "
                        f"({min(inframe)}-{max(inframe)} of {layout.n_markers} in frame{rim_note}; the marker fit "
                        f"needs >= {min_markers} markers of >= {MIN_FIT_MARKER_PX:g} px, less than "
                        f"{FIT_HIDDEN_FRACTION:.0%} hidden): use a larger camera resolution or lens, larger markers, "
                        f"a lower rim, or a sampling that stops short of {th} deg")
    return {"views": views, "warnings": warnings, "camera": f"{W}x{H}"}
