"""Exposure per configuration: each (view, light) pair exposed for its own signal, with brackets where needed.

Today one set of exposures (:func:`btfrig.acquisition.exposure.choose_exposure`) serves the whole run, so
grazing-light configurations, hundreds of times darker than the brightest, are mostly read noise. This
module plans an exposure per configuration instead (not yet wired into the engine; the trade study
``benchmarks/exposure_strategies.py`` uses it):

The engine uses it through ``acquisition.exposure.strategy`` (:func:`finish_decision`, called by
:func:`btfrig.acquisition.exposure.auto_exposure_plan` after the global decision): ``global`` (the
default: one set of exposures for the whole run, as before), ``bracket`` (the global bracket of
``max_brackets`` exposures, ratio ``bracket_ratio``, at every shot) or ``per-configuration`` (below).
The decision (the journal's ``exposure`` record) then holds ``per_shot``: the exposures of every shot
by shot number (null: the global ones), so a resumed run takes the same ones.

1. Predict each configuration's peak signal from the geometry, :func:`btfrig.acquisition.exposure.brightness_score`,
   scaled by the first shots: ``peak(c) = kappa * score(c)``, ``kappa`` the median of measured peak /
   score over the shots taken so far (:func:`calibrate_kappa`).
2. The exposure that puts the predicted peak at ``target_level`` of the raw range (saturation first:
   a clipped texel is lost, a dark one only noisy), within ``[min_s, max_s]`` (:func:`plan_exposure`).
3. After that shot, a bracket where the frame's dark end misses the signal-to-noise target: longer
   exposures by ``bracket_ratio`` until the ``dark_quantile`` of the frame's signal reaches ``snr`` or
   ``max_s`` is reached (:func:`needs_bracket`, :func:`snr_of`).
4. At a view steeper than ``markers_unsaturated_above_deg``, a shorter first exposure where the holder's
   markers would saturate at the sample's: the marker-image fit registers such views from the markers'
   luminance, and a saturated pixel carries none (docs/registration.md). Their white is predicted as a
   diffuse surface, ``kappa_markers * cos(theta_l)`` per second, ``kappa_markers`` measured on the sample
   test shots' markers (:func:`calibrate_markers`; :func:`markers_exposure`).

Units: exposures in seconds; signals in electrons per pixel (the sensor's full well is the range).
The noise model is the simulator's (:mod:`btfrig.sim.sensor`): shot noise plus read noise,
``sigma_e = sqrt(e + read_noise_e^2)``, which is also the per-texel noise estimate carried along.
"""

from __future__ import annotations

import math

import numpy as np

from btfrig.acquisition.exposure import brightness_score
from btfrig.frames import angles_from_dir

__all__ = ["calibrate_kappa", "plan_exposure", "snr_of", "needs_bracket", "noise_sigma_e", "STRATEGIES",
           "finish_decision", "plan_per_configuration", "predicted_rig_times", "DARK_FRACTION_GUESS",
           "calibrate_markers", "markers_exposure"]

#: The values of ``acquisition.exposure.strategy``.
STRATEGIES = ("global", "bracket", "per-configuration")

#: The dark end of a frame (its ``underexposed_max_frac`` quantile) over its bright end, assumed by the dry
#: run's prediction before any test shot has measured it (a run measures it on its test shots).
DARK_FRACTION_GUESS = 0.1


def noise_sigma_e(signal_e, *, read_noise_e: float) -> np.ndarray:
    """Standard deviation (electrons) of a pixel whose mean signal is ``signal_e`` electrons."""
    return np.sqrt(np.clip(np.asarray(signal_e, np.float64), 0, None) + float(read_noise_e) ** 2)


def snr_of(signal_e, *, read_noise_e: float, pixels: float = 1.0) -> np.ndarray:
    """Signal-to-noise ratio of a texel averaging ``pixels`` pixels of ``signal_e`` electrons each."""
    s = np.asarray(signal_e, np.float64)
    return s * math.sqrt(max(pixels, 1.0)) / noise_sigma_e(s, read_noise_e=read_noise_e)


def calibrate_kappa(scores, peaks_per_s) -> float:
    """``kappa``: median of measured peak rate (range fraction per second) over predicted score."""
    s = np.asarray(scores, np.float64)
    p = np.asarray(peaks_per_s, np.float64)
    ok = (s > 0) & np.isfinite(p) & (p > 0)
    if not ok.any():
        raise ValueError("calibrate_kappa: no shot with a positive score and peak")
    return float(np.median(p[ok] / s[ok]))


def plan_exposure(view_dir, light_dir, *, kappa: float, target_level: float = 0.8, min_s: float = 1e-4,
                  max_s: float = 2.0) -> float:
    """Seconds that put the predicted peak of configuration (``view_dir``, ``light_dir``) at ``target_level``.

    ``kappa`` is the raw-range fraction per second per unit :func:`brightness_score` (:func:`calibrate_kappa`).
    """
    score = float(brightness_score(np.asarray(view_dir, float), np.asarray(light_dir, float)))
    if not score > 0:
        return float(max_s)
    return float(np.clip(target_level / (kappa * score), min_s, max_s))


def calibrate_markers(tests: list[dict], shots: list[dict], *, saturated_max_frac: float) -> tuple[float, str] | None:
    """``(kappa_markers, source)``: the holder markers' white, raw-range fraction per second per unit
    ``cos(theta_l)``, from the sample test shots' ``markers_q_hi`` (:func:`btfrig.acquisition.exposure.frame_stats`).

    The median over the test shots whose markers are unsaturated (``source`` ``"test shots"``); where every
    test shot saturated them, the largest of their lower bounds (``"lower bound"``: the white was at least
    the saturated level); None without a sample test shot that saw the markers.
    """
    ok: list[float] = []
    low: list[float] = []
    for t in tests:
        if t.get("role") != "sample" or not t.get("markers_q_hi", 0) > 0:
            continue
        cos_l = float(np.asarray(shots[t["config"]]["light_dir"], float)[2])
        if not cos_l > 0:
            continue
        rate = float(t["markers_q_hi"]) / (float(t["exposure_s"]) * cos_l)
        (ok if t.get("markers_saturated_frac", 1.0) <= saturated_max_frac else low).append(rate)
    if ok:
        return float(np.median(ok)), "test shots"
    if low:
        return float(max(low)), "lower bound"
    return None


def markers_exposure(light_dir, *, kappa_markers: float, target_level: float, min_s: float, max_s: float) -> float:
    """Seconds that put the holder markers' predicted white under ``light_dir`` at ``target_level`` of the range."""
    cos_l = float(np.asarray(light_dir, float)[2])
    if not cos_l > 0 or not kappa_markers > 0:
        return float(max_s)
    return float(np.clip(target_level / (kappa_markers * cos_l), min_s, max_s))


def needs_bracket(signal_e, *, exposure_s: float, max_s: float, snr: float, read_noise_e: float, pixels: float,
                  dark_quantile: float = 0.05, ratio: float = 8.0, max_brackets: int = 3) -> list[float]:
    """Longer exposures (s) to add after a shot at ``exposure_s`` whose pixels read ``signal_e`` electrons.

    Adds ``exposure_s * ratio^k`` (capped at ``max_s``) while the ``dark_quantile`` of the signal, scaled
    to that exposure, has an SNR below ``snr``; at most ``max_brackets - 1`` more. Empty: one shot suffices.
    """
    dark = float(np.quantile(np.clip(np.asarray(signal_e, np.float64), 0, None), dark_quantile))
    out: list[float] = []
    t = float(exposure_s)
    while len(out) < max_brackets - 1 and t < max_s:
        if snr_of(dark * t / exposure_s, read_noise_e=read_noise_e, pixels=pixels) >= snr:
            break
        t = min(t * ratio, max_s)
        out.append(t)
    return out


def _global_bracket(t_short: float, policy: dict, hi: float) -> list[float]:
    """``max_brackets`` exposures from ``t_short``, ratio ``bracket_ratio``, capped at ``hi`` (duplicates dropped)."""
    out: list[float] = []
    for k in range(int(policy["max_brackets"])):
        t = min(t_short * float(policy["bracket_ratio"]) ** k, hi)
        if not out or t > out[-1] * (1 + 1e-9):
            out.append(t)
    return out


def plan_per_configuration(shots: list[dict], *, kappa: float, dark_fraction: float, t_short: float, hi: float,
                           policy: dict, full_well_e: float, read_noise_e: float, kappa_markers: float | None = None,
                           lo: float | None = None) -> list[list[float] | None]:
    """Exposures (s, shortest first) of every sample shot; None for the other roles (they keep the global ones).

    Each sample shot: :func:`plan_exposure` (never shorter than ``t_short``, the global exposure that keeps
    every tested configuration unsaturated; at most ``hi``), then longer exposures (ratio
    ``bracket_ratio``, at most ``max_brackets`` in all) while the predicted dark end of the frame
    (``dark_fraction`` of its predicted peak) misses ``target_snr`` (:func:`needs_bracket`).
    ``full_well_e`` / ``read_noise_e``: the sensor, electrons at base gain. With ``kappa_markers``
    (:func:`calibrate_markers`), a view steeper than ``policy["markers_unsaturated_above_deg"]`` whose first
    exposure would take the markers' white past ``target_level`` starts with :func:`markers_exposure`
    instead (at least ``lo``); within ``max_brackets`` it keeps the longest of the sample's exposures.
    """
    gain = float(policy["gain"])
    steep_rad = math.radians(float(policy["markers_unsaturated_above_deg"]))
    out: list[list[float] | None] = []
    for s in shots:
        if s["role"] != "sample" or s.get("view_dir") is None or s.get("light_dir") is None:
            out.append(None)
            continue
        t = plan_exposure(s["view_dir"], s["light_dir"], kappa=kappa, target_level=policy["target_level"],
                          min_s=t_short, max_s=hi)
        peak = min(kappa * float(brightness_score(np.asarray(s["view_dir"], float),
                                                  np.asarray(s["light_dir"], float))) * t, 1.0)
        dark_e = np.array([dark_fraction * peak * full_well_e / gain])
        more = needs_bracket(dark_e, exposure_s=t, max_s=hi, snr=float(policy["target_snr"]),
                             read_noise_e=read_noise_e, pixels=1.0, ratio=float(policy["bracket_ratio"]),
                             max_brackets=int(policy["max_brackets"]))
        exps = [t] + [m for m in more if m > t * (1 + 1e-9)]
        if kappa_markers is not None and float(angles_from_dir(s["view_dir"])[0]) > steep_rad:
            t_m = markers_exposure(s["light_dir"], kappa_markers=kappa_markers, target_level=policy["target_level"],
                                   min_s=t_short if lo is None else lo, max_s=hi)
            if t_m < exps[0] * (1 - 1e-9):
                keep = int(policy["max_brackets"]) - 1
                exps = [t_m] + (exps[-keep:] if keep > 0 else [])
        out.append(exps)
    return out



def _dark_exposures(per_shot, global_s: list[float]) -> list[float]:
    """Dark frames: the global exposures plus the longest per-shot one (postprocessing scales the nearest)."""
    longest = max((max(e) for e in per_shot if e), default=global_s[-1])
    return sorted(set(global_s) | {longest})


def finish_decision(decision: dict, shots: list[dict], policy: dict, *, exposure_range, full_well_e: float,
                    read_noise_e: float) -> dict:
    """The auto-exposure's decision extended by ``policy["strategy"]`` (module docstring).

    ``bracket``: ``exposures`` becomes the global bracket. ``per-configuration``: ``kappa`` from the
    sample test shots (their ``q_hi`` per second over the geometric score, unsaturated ones only),
    ``dark_fraction`` (median ``q_lo / q_hi`` of those shots), and ``per_shot`` (one list of
    ``{exposure_s, gain}`` per shot number, null where the global exposures serve: calibration shots;
    dark frames get the global exposures and the longest per-shot one), ``kappa_markers`` and its source
    (:func:`calibrate_markers`; ``guess``: the sample's ``kappa`` where no test shot was taken, which adds no
    markers' frame). Without a usable sample test shot (a ``fixed`` policy) the prediction assumes
    ``exposure_s`` puts the brightest sample configuration at ``target_level`` and the dark end at
    :data:`DARK_FRACTION_GUESS`.
    """
    strategy = policy.get("strategy", "global")
    out = dict(decision, strategy=strategy)
    if strategy == "global":
        return out
    lo = max(policy["min_s"], exposure_range[0])
    hi = min(policy["max_s"], exposure_range[1])
    gain = float(policy["gain"])
    t_short = float(decision["exposures"][0]["exposure_s"])
    if strategy == "bracket":
        out["exposures"] = [{"exposure_s": t, "gain": gain} for t in _global_bracket(t_short, policy, hi)]
        return out
    tests = [t for t in decision.get("tests", []) if t.get("role") == "sample"
             and t["saturated_frac"] <= policy["saturated_max_frac"] and t["q_hi"] > 0]
    if tests:
        scores = [float(brightness_score(np.asarray(shots[t["config"]]["view_dir"], float),
                                         np.asarray(shots[t["config"]]["light_dir"], float))) for t in tests]
        kappa = calibrate_kappa(scores, [t["q_hi"] / t["exposure_s"] for t in tests])
        dark_fraction = float(np.median([max(t["q_lo"], 0.0) / t["q_hi"] for t in tests]))
        source = "test shots"
    else:
        kappa, dark_fraction, source = _kappa_guess(shots, policy), DARK_FRACTION_GUESS, "guess"
    markers = calibrate_markers(decision.get("tests", []), shots, saturated_max_frac=policy["saturated_max_frac"])
    if markers is None and not tests:  # no test shot (the dry run, a fixed policy): white as bright as the sample
        markers = (kappa, "guess")
    kappa_m = markers[0] if markers is not None else None
    per = plan_per_configuration(shots, kappa=kappa, dark_fraction=dark_fraction, t_short=max(t_short, lo), hi=hi,
                                 policy=policy, full_well_e=full_well_e, read_noise_e=read_noise_e,
                                 kappa_markers=kappa_m, lo=lo)
    dark = _dark_exposures(per, [float(e["exposure_s"]) for e in decision["exposures"]])
    per = [dark if s["role"] == "dark" else p for s, p in zip(shots, per)]
    out.update(kappa=kappa, dark_fraction=dark_fraction, kappa_source=source, target_snr=float(policy["target_snr"]),
               kappa_markers=kappa_m, kappa_markers_source=markers[1] if markers is not None else None,
               per_shot=[None if p is None else [{"exposure_s": float(t), "gain": gain} for t in p] for p in per])
    return out


def _kappa_guess(shots, policy) -> float:
    """``kappa`` assuming ``exposure_s`` puts the brightest sample configuration at ``target_level``."""
    sample = [s for s in shots if s["role"] == "sample" and s.get("view_dir") is not None]
    if not sample:
        return 1.0
    top = float(np.max(brightness_score(np.array([s["view_dir"] for s in sample], float),
                                        np.array([s["light_dir"] for s in sample], float))))
    return float(policy["target_level"]) / (float(policy["exposure_s"]) * max(top, 1e-12))


def predicted_rig_times(shots: list[dict], policy: dict, *, run_s: float, transfer_s: float, latency_s: float,
                        exposure_range, full_well_e: float, read_noise_e: float) -> dict[str, float]:
    """The dry run's predicted whole-plan seconds per strategy, from ``run_s`` (one exposure of ``exposure_s``).

    Moves are the same for every strategy; each frame adds its exposure plus the trigger latency, each
    frame after a shot's first adds one transfer (:func:`btfrig.acquisition.schedule.predict_time`'s model).
    ``per-configuration`` uses :func:`_kappa_guess` and :data:`DARK_FRACTION_GUESS` (no test shot yet).
    """
    t0 = float(policy["exposure_s"])
    base = run_s - len(shots) * (t0 + latency_s)
    hi = min(policy["max_s"], exposure_range[1])

    def frames_cost(exps) -> float:
        return sum(exps) + len(exps) * latency_s + (len(exps) - 1) * transfer_s

    out = {"global": run_s}
    br = _global_bracket(t0, policy, hi)
    out["bracket"] = base + len(shots) * frames_cost(br)
    dec = finish_decision({"exposures": [{"exposure_s": t0, "gain": policy["gain"]}], "tests": []}, shots,
                          {**policy, "strategy": "per-configuration"}, exposure_range=exposure_range,
                          full_well_e=full_well_e, read_noise_e=read_noise_e)
    out["per-configuration"] = base + sum(frames_cost([e["exposure_s"] for e in p] if p else [t0])
                                          for p in dec["per_shot"])
    return out
