"""Gathering the report's inputs from a run directory and its products.

Each ``*_section`` function returns either the data a figure needs or ``None`` plus the
reason it is absent, so the report can say plainly what is missing instead of failing.
Inputs: the journal (docs/architecture.md), the normtexture stack, the postprocess
summary JSON, a compressed BTF (``btfrig.open``) and a codec trade table JSON.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfrig.frames import angles_from_dir
from btfrig.pipeline.plots import STATUS_FLAGGED, STATUS_MEASURED, STATUS_MISSING
from btfrig.runformat import RunFormatError, read_journal

log = logging.getLogger(__name__)

__all__ = ["read_journal", "KINDS", "Artefacts", "find_artefacts", "shot_status", "timeline",
           "registration_residuals", "chart_delta_e", "slot_eigenvalues", "pick_slots"]

MANIFEST = "artefacts.json"


#: The products a report shows, as named in ``artefacts.json`` and on the command line.
KINDS = ("stack", "summary", "compressed", "exported", "trade", "fidelity")


@dataclass
class Artefacts:
    """Paths of a run's products; ``None`` where absent.

    ``notes`` says, one sentence each, where a listed file was missing and what was used
    instead (a product found by searching the run), for the report to show.
    """

    run: Path
    stack: Path | None = None
    summary: Path | None = None
    compressed: Path | None = None
    exported: Path | None = None
    trade: Path | None = None
    fidelity: Path | None = None
    notes: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)


def _search_run(run: Path, name: str) -> Path | None:
    """A file or directory called ``name`` in the run directory, its subdirectories (not inside
    a ``.zarr``) or beside it (the demo keeps its files one level up); nearest first."""
    if not name:
        return None
    for c in (run / name, run.parent / name):
        if c.exists():
            return c
    for depth in (1, 2):
        for c in sorted(run.glob("/".join(["*"] * depth) + "/" + name)):
            if not any(part.endswith(".zarr") for part in c.relative_to(run).parts[:-1]):
                return c
    return None


def find_artefacts(run_dir, **override) -> Artefacts:
    """Locate the products of ``run_dir``: explicit overrides, then ``RUN/artefacts.json``
    (written by ``btfrig demo`` / ``btfrig batch``), then the default names.

    A relative path in ``artefacts.json`` is relative to the run directory, whatever the
    working directory. A listed file that does not exist there (e.g. a manifest written
    with paths relative to another working directory) is searched for by its name in and
    beside the run; what was used instead is recorded in ``notes``. Overrides are taken
    as given (relative to the working directory).
    """
    run = Path(run_dir)
    found, notes = {}, []
    manifest = run / MANIFEST
    listed = {}
    if manifest.exists():
        try:
            listed = json.loads(manifest.read_text())
        except ValueError as exc:
            notes.append(f"{manifest} is not valid JSON ({exc}); using the default names")
            listed = {}
    for k, v in (listed.items() if isinstance(listed, dict) else ()):
        if v is None or k not in KINDS:
            continue
        p = Path(v)
        p = p if p.is_absolute() else Path(os.path.normpath(run / p))  # run/../sample.btfz -> sample.btfz
        if not p.exists():
            alt = _search_run(run, Path(v).name)
            if alt is not None:
                notes.append(f"{MANIFEST} lists {k} as {v}, which is not there; using {alt} found in the run")
            else:
                notes.append(f"{MANIFEST} lists {k} as {v}, which is not there (nor anywhere in the run)")
            p = alt
        found[k] = p
    defaults = {"stack": [run / "normtextures.zarr"],
                "summary": [run / "normtextures.zarr" / "summary.json", run / "postprocess.json",
                            run / "postprocess_summary.json", run / "summary.json"],
                "trade": [run / "codec_trade.json"], "fidelity": [run / "fidelity.json"]}
    for k, cands in defaults.items():
        if found.get(k) is None:
            found[k] = next((c for c in cands if c.exists()), None)
    for k, v in override.items():
        if v is not None:
            if not Path(v).exists():
                notes.append(f"{k} {v} given on the command line does not exist")
            found[k] = Path(v)
    return Artefacts(run=run, notes=notes, **{k: (v if v is not None and Path(v).exists() else None)
                                              for k, v in found.items()})


def _sampling(records):
    start = next((r for r in records if r.get("type") == "start"), None)
    if start is None:
        raise RunFormatError("journal has no start record")
    s = start.get("sampling", {})
    return start, np.asarray(s["view_dirs"], np.float64), np.asarray(s["light_dirs"], np.float64)


def shot_status(records, *, shot_ok=None):
    """Status (V, L) of every sample shot: measured, flagged (captured but not used) or missing.

    ``shot_ok`` (V, L) bool from the stack marks captured shots that postprocessing used;
    without it every captured shot counts as measured. Returns ``(view_dirs, light_dirs, status)``.
    """
    _, vd, ld = _sampling(records)
    captured = np.zeros((len(vd), len(ld)), bool)
    plan = next((r for r in reversed(records) if r.get("type") == "plan"), {}) or {}
    planned = {int(p["shot"]): p for p in plan.get("shots", []) if isinstance(p, dict) and "shot" in p}
    for r in records:
        if r.get("type") != "shot":
            continue
        p = {**planned.get(int(r.get("shot", -1)), {}), **r}  # a shot record may leave indices to the plan
        if p.get("role", "sample") == "sample" and p.get("view_index") is not None:
            captured[int(p["view_index"]), int(p["light_index"])] = True
    status = np.full(captured.shape, STATUS_MISSING, np.int8)
    status[captured] = STATUS_MEASURED
    if shot_ok is not None:
        ok = np.asarray(shot_ok, bool)
        if ok.shape == captured.shape:
            status[captured & ~ok] = STATUS_FLAGGED
    return vd, ld, status


def _plan_predictions(plan):
    """Predicted total rig time (s), per-shot predicted times if the plan has them, and the
    plan's named predictions (``plan["predicted"]``: e.g. run_s, scheduled_s, lower_bound_s)."""
    if plan is None:
        return None, None, {}
    named = {k: float(v) for k, v in (plan.get("predicted") or {}).items() if isinstance(v, (int, float))}
    total = named.get("run_s")
    for key in ("predicted_duration_s", "predicted_s", "eta_s", "duration_s"):
        if total is None and isinstance(plan.get(key), (int, float)):
            total = float(plan[key])
    per_shot = None
    shots = plan.get("shots") or []
    for key in ("t_end_s", "predicted_t_s", "t_s"):
        if shots and isinstance(shots[0], dict) and key in shots[0]:
            per_shot = np.asarray([s.get(key, np.nan) for s in shots], np.float64)
            break
    if total is None and per_shot is not None and len(per_shot):
        total = float(np.nanmax(per_shot))
    return per_shot, total, named


def timeline(records) -> dict:
    """Actual frame times, predicted times, events and durations from the journal (seconds).

    Without per-shot predictions in the plan, the predicted curve is the plan's total rig
    time spread evenly over the planned frames (``predicted_is_even``).
    """
    start, _, _ = _sampling(records)
    t0 = float(start["time"])
    shots = [r for r in records if r.get("type") == "shot"]
    actual = np.asarray([float(r["time"]) - t0 for r in shots], np.float64)
    plan = next((r for r in reversed(records) if r.get("type") == "plan"), None)
    predicted, predicted_total, named = _plan_predictions(plan)
    stop = next((r for r in reversed(records) if r.get("type") == "stop"), None)
    exposure = next((r for r in reversed(records) if r.get("type") == "exposure"), None)
    n_brackets = len((exposure or {}).get("exposures") or [None])
    n_frames = (stop or {}).get("frames_total") or len((plan or {}).get("shots") or []) * n_brackets
    even = predicted is None and predicted_total is not None and n_frames
    if even:
        predicted = np.linspace(predicted_total / n_frames, predicted_total, int(n_frames))
    events = [(float(r["time"]) - t0, r["type"] + (f": {r.get('kind') or r.get('reason') or ''}"
                                                   if r["type"] == "fault" else ""))
              for r in records if r.get("type") in ("fault", "pause", "resume")]
    end = float(stop["time"]) if stop else float(records[-1]["time"])
    return {"actual_t_s": actual, "predicted_t_s": predicted, "predicted_total_s": predicted_total,
            "predicted_named_s": named, "predicted_is_even": bool(even),
            "actual_total_s": end - t0, "events": events, "n_frames_planned": int(n_frames or 0),
            "exit_status": stop.get("exit_status") if stop else "(no stop record: running or crashed)",
            "time_scale": start.get("time_scale") or ((start.get("config") or {}).get("sim") or {}).get("time_scale"),
            "run_id": start.get("run_id")}


def _walk(obj, names):
    """First value under any key in ``names`` anywhere in a nested dict/list."""
    if isinstance(obj, dict):
        for n in names:
            if n in obj:
                return obj[n]
        for v in obj.values():
            got = _walk(v, names)
            if got is not None:
                return got
    elif isinstance(obj, list):
        for v in obj:
            got = _walk(v, names)
            if got is not None:
                return got
    return None


def registration_residuals(summary: dict):
    """(theta_deg, residual_px) arrays from a postprocess summary, or None.

    Accepts a list of per-shot/per-elevation entries with a view elevation
    (``theta_deg``/``view_theta_deg``/``elevation_deg``) and a residual (``residual_px``,
    ``rms_px``, ``median_px``, ``mean_px``), or a mapping elevation -> residual.
    """
    reg = _walk(summary, ("registration_residuals", "registration", "residuals_per_elevation"))
    if reg is None:
        return None
    if isinstance(reg, dict):
        inner = _walk(reg, ("per_elevation", "per_view_elevation", "per_shot", "per_view", "by_elevation"))
        reg = inner if inner is not None else reg
    if isinstance(reg, dict):
        try:
            items = [(float(k), v if not isinstance(v, dict) else _walk(v, ("rms_px", "median_px", "mean_px")))
                     for k, v in reg.items()]
            items = [(t, float(r)) for t, r in items if r is not None]  # None: no shot registered there
        except (TypeError, ValueError):
            return None
        return (np.array([t for t, _ in items]), np.array([r for _, r in items])) if items else None
    th, rs = [], []
    for e in reg:
        if not isinstance(e, dict):
            continue
        t = next((e[k] for k in ("theta_deg", "view_theta_deg", "elevation_deg", "theta_v_deg") if k in e), None)
        r = next((e[k] for k in ("residual_px", "rms_px", "median_px", "mean_px", "max_px") if k in e), None)
        if t is not None and r is not None:
            th.append(float(t))
            rs.append(float(r))
    return (np.array(th), np.array(rs)) if th else None


def chart_delta_e(summary: dict):
    """(delta_e00 per patch, patch names or None) from a postprocess summary, or None."""
    ch = _walk(summary, ("colour_chart", "color_chart", "chart"))
    src = ch if ch is not None else summary
    de = _walk(src, ("heldout_de00_per_patch", "delta_e00", "ciede2000", "delta_e", "dE00", "per_patch"))
    if de is None:
        return None
    if isinstance(de, dict):
        return np.array([float(v) for v in de.values()]), list(de)
    if de and isinstance(de[0], dict):
        vals = [float(next(e[k] for k in e if k.lower() in ("delta_e00", "de00", "delta_e", "ciede2000")))
                for e in de]
        return np.array(vals), [str(e.get("name", i)) for i, e in enumerate(de)]
    names = _walk(src, ("patch_names", "names"))
    return np.asarray(de, np.float64), names


def pick_slots(view_dirs, targets_deg=((0, 0), (45, 300), (75, 45))) -> list[int]:
    """View slots nearest to the seed's Fig. 5.8 directions (theta, phi in degrees), distinct."""
    from btfrig.frames import angle_between, dir_from_angles

    out = []
    for th, ph in targets_deg:
        d = angle_between(view_dirs, dir_from_angles(np.radians(th), np.radians(ph)))
        for i in np.argsort(d):
            if int(i) not in out:
                out.append(int(i))
                break
    return out


def slot_eigenvalues(stack, slots) -> dict:
    """Eigenvalues of each chosen view slot's centred (L x 3HW) light-image matrix, largest first.

    Uses the L x L Gram matrix in float64 (the per-view PCA's own route), so it costs one
    pass over the slot.
    """
    out = {}
    nvd = stack.nominal_view_dir
    for v in slots:
        x = stack.view_slot(v).reshape(stack.shape[1], -1).astype(np.float64)
        x -= x.mean(axis=0, keepdims=True)
        ev = np.linalg.eigvalsh(x @ x.T)[::-1] / max(1, x.shape[1])
        th, ph = angles_from_dir(nvd[v])
        out[f"view {v} (theta {np.degrees(th):.0f}, phi {np.degrees(ph):.0f})"] = np.clip(ev, 0, None)
    return out
