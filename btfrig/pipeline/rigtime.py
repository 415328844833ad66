"""Rig time of a run: what the journal measured against what the plan predicts, frame by frame.

The plan record's own prediction (``plan["predicted"]["run_s"]``) is made before the
auto-exposure, with one exposure per shot. Here the prediction is redone with the plan's
poses and the exposures the run actually used (the ``exposure`` record: every shot takes
every bracket), with the time model of :mod:`btfrig.acquisition.schedule`::

    step(prev -> shot) = max(move + settle, transfer) + sum(exposures) + (n_brackets - 1) * transfer

A camera array (the dome: ``RigModel.parallel_cameras`` > 1 and a plan whose shots carry
``capture_group``) is predicted with the dry run's own parallel model,
:func:`btfrig.acquisition.parallel.grouped_timeline` (every camera of a group triggered at once,
``camera.parallel_transfers`` downloads at a time), the function ``btfrig measure --dry-run`` and
the plan record's ``predicted.run_s`` use: one model, not a copy.

The measured side is rig time, not wall time: the simulated rig stamps each frame with
its simulated clock (``sim_time_s`` on the ``shot`` record, the trigger time), so a run
sped up by ``time_scale`` is compared on the rig's clock. A real rig has no
``sim_time_s``; its wall clock is the rig's clock.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["frame_trigger_times", "predicted_frames", "measured_rig_times", "rig_time"]


def frame_trigger_times(model, shots: list[dict], *, exposures_s, transfer_s: float, start) -> np.ndarray:
    """Predicted trigger time (s since the first move) of every frame, shot-major, bracket-minor.

    Parameters
    ----------
    model : btfrig.acquisition.schedule.AxisModel
        The rig's motion model.
    shots : list of dict
        The plan's shots in run order (``positions``, ``target``, ``lamp``).
    exposures_s : sequence of float
        Per bracket, the time the rig holds still for it (trigger latency + exposure).
    transfer_s : float
        Camera download time per frame.
    start : array_like (k,)
        Axis positions before the first shot.

    Returns
    -------
    ndarray (len(shots) * len(exposures_s),) float64
        The last frame's download ends ``exposures_s[-1] + transfer_s`` after its entry; the
        sum agrees with :func:`btfrig.acquisition.plan.predict_run_time`.
    """
    ex = np.asarray(exposures_s, np.float64)
    nb = len(ex)
    if not shots or nb == 0:
        return np.zeros(0)
    p = model.positions_array(shots, start=start)
    prev = np.vstack([np.asarray(start, np.float64)[None], p[:-1]])
    move = model.move_time(prev, p)
    step = np.maximum(move, transfer_s)
    step[0] = move[0]  # nothing to download before the first shot
    key = [(s.get("target"), s.get("lamp")) for s in shots]
    switch = np.array([i > 0 and key[i] != key[i - 1] for i in range(len(shots))])
    step = step + np.where(switch, np.minimum(move, transfer_s), 0.0)  # the engine downloads before a swap
    per_shot = step + ex.sum() + (nb - 1) * transfer_s
    shot_start = np.concatenate([[0.0], np.cumsum(per_shot)[:-1]])
    within = np.concatenate([[0.0], np.cumsum(ex[:-1] + transfer_s)])  # bracket b after b exposures+downloads
    return ((shot_start + step)[:, None] + within[None, :]).ravel()


def predicted_frames(run_dir, records) -> dict | None:
    """The plan's frames re-predicted with the measured exposures, or None where it cannot be.

    Returns a dict with ``trigger_s`` (per frame in the engine's capture order, see
    :func:`frame_trigger_times`; a capture group's frames bracket by bracket, each bracket's frames
    sharing one trigger time), ``total_s`` (first move to last download), ``n_frames``,
    ``n_brackets``, ``last_frame_s`` (the last trigger to the last download), ``model``
    (``"serial"`` or ``"parallel"``: :func:`btfrig.acquisition.parallel.grouped_timeline`); None for
    a run without poses in its plan (a synthetic run) or without an ``exposure`` record.
    """
    from btfrig.acquisition.parallel import ParallelCapture, grouped_timeline
    from btfrig.acquisition.schedule import AxisModel
    from btfrig.config import load_config
    from btfrig.rig.kinematics import RigModel

    plan = next((r for r in reversed(records) if r.get("type") == "plan"), None)
    exposure = next((r for r in reversed(records) if r.get("type") == "exposure"), None)
    if plan is None or exposure is None or not exposure.get("exposures"):
        return None
    shots = plan.get("shots") or []
    if not any(isinstance(s, dict) and s.get("positions") for s in shots):
        return None
    cfg_path = Path(run_dir) / "config.yaml"
    try:
        cfg = load_config(cfg_path)
        rig = RigModel.from_config(cfg)
    except Exception as exc:  # noqa: BLE001 - a report of a run whose config no longer loads still renders
        log.info("rig-time prediction skipped: %s: %s", cfg_path, exc)
        return None
    model = AxisModel.from_rig(rig)
    cam = cfg.section("camera")
    transfer = float(cam.get("transfer_time_s", 0.0))
    latency = float(cam.get("trigger_latency_s", 0.0))
    ex = [float(e["exposure_s"]) + latency for e in exposure["exposures"]]
    home = np.array([rig.home()[n] for n in model.names], np.float64)
    pc = ParallelCapture.from_rig(rig, cam)
    if pc is not None and any(isinstance(s, dict) and s.get("capture_group") is not None for s in shots):
        triggers, total = grouped_timeline(model, shots, exposures_s=ex, transfer_s=transfer, pc=pc, start=home)
        trig = np.asarray([t for ids, _, t in triggers for _ in ids], np.float64)
        return {"trigger_s": trig, "total_s": float(total), "n_frames": len(trig), "n_brackets": len(ex),
                "last_frame_s": float(total - triggers[-1][2]) if triggers else 0.0, "model": "parallel"}
    trig = frame_trigger_times(model, shots, exposures_s=ex, transfer_s=transfer, start=home)
    total = float(trig[-1] + ex[-1] + transfer) if len(trig) else 0.0
    return {"trigger_s": trig, "total_s": total, "n_frames": len(trig), "n_brackets": len(ex),
            "last_frame_s": ex[-1] + transfer, "model": "serial"}


def measured_rig_times(records) -> tuple[np.ndarray, str]:
    """Rig time (s) of each journaled frame's trigger and where it comes from.

    ``("simulated clock")`` from the frames' ``sim_time_s`` (the simulated rig); a resumed
    run restarts its clock, so a backwards step counts as zero. Otherwise the wall clock
    (``time`` since the start record): ``"wall clock"``.
    """
    shots = [r for r in records if r.get("type") == "shot"]
    sim = [r.get("sim_time_s") for r in shots]
    if shots and all(isinstance(t, (int, float)) for t in sim):
        t = np.asarray(sim, np.float64)
        steps = np.diff(t, prepend=0.0)
        return np.cumsum(np.where(steps < 0, 0.0, steps)), "simulated clock"
    start = next((r for r in records if r.get("type") == "start"), None)
    t0 = float(start["time"]) if start else (float(shots[0]["time"]) if shots else 0.0)
    return np.asarray([float(r["time"]) - t0 for r in shots], np.float64), "wall clock"


def rig_time(run_dir, records) -> dict:
    """Measured against predicted rig time of a run's frames.

    Returns
    -------
    dict
        ``measured_t_s`` (per frame trigger, rig time since the run started), ``clock``
        (``"simulated clock"`` or ``"wall clock"``), ``before_first_s`` (homing, lamp
        warm-up, auto-exposure: rig time before the first frame), ``measured_frames_s`` (first
        trigger to the last frame's download), ``predicted`` (:func:`predicted_frames` or
        None), ``predicted_t_s`` (its trigger times shifted to start at the first measured
        frame), ``relative_error`` (predicted / measured - 1, or None), ``comparable`` (False for a
        sped-up simulated run whose frames carry no ``sim_time_s``: its wall time is not rig time).
    """
    t, clock = measured_rig_times(records)
    pred = predicted_frames(run_dir, records)
    start = next((r for r in records if r.get("type") == "start"), {}) or {}
    scaled = clock == "wall clock" and start.get("time_scale") not in (None, 1, 1.0)
    out = {"measured_t_s": t, "clock": clock, "before_first_s": float(t[0]) if len(t) else None,
           "measured_frames_s": None, "predicted": pred, "predicted_t_s": None, "relative_error": None,
           "comparable": not scaled}  # a sped-up simulation without sim_time_s: wall time is not rig time
    if len(t):
        tail = pred["last_frame_s"] if pred else 0.0
        out["measured_frames_s"] = float(t[-1] - t[0] + tail)
    if pred is not None and len(pred["trigger_s"]):
        out["predicted_t_s"] = pred["trigger_s"] - pred["trigger_s"][0] + (t[0] if len(t) else 0.0)
        if out["measured_frames_s"] and len(t) == pred["n_frames"] and not scaled:
            out["relative_error"] = (pred["total_s"] - pred["trigger_s"][0]) / out["measured_frames_s"] - 1.0
    return out
