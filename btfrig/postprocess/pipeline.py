"""The whole postprocessing run: calibration, every sample shot into the normtexture stack, summary.

Two entry points:

* :func:`postprocess_run` -- what ``btfrig postprocess RUN`` calls: prints progress with an
  ETA, optionally fans shots out to a Dask ``LocalCluster`` (one task writes one stack
  chunk; the shared ``shot_ok`` / direction arrays are written by the client at the end),
  writes the stack and a JSON summary (accuracy figures and every flag) next to it.
* :class:`ShotProcessor` -- the ``prepare / grid / process_shot`` interface that
  ``btfrig.pipeline.batch`` drives on its own cluster.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np

from btfrig.errors import ConfigError, DiskFullError, OutputExistsError, UnusableOutputError
from btfrig.frames import angles_from_dir
from btfrig.holder import DEFAULT_HOLDER
from btfrig.postprocess.calibrate import group_shots, prepare_calibration
from btfrig.postprocess.normtextures import edge_blend, fill_invalid, write_preview
from btfrig.postprocess.registration import nonfinite_pixels
from btfrig.postprocess.shots import DEFAULT_SETTINGS, ShotFlag, measure_shot
from btfrig.progress import ProgressLine
from btfrig.runformat import RunFormatError

log = logging.getLogger(__name__)

__all__ = ["ShotProcessor", "postprocess_run", "finish_stack", "install_stack", "process_sample_shot",
           "resolve_settings", "summary_path", "jsonable", "unusable_reason", "unusable_summary_path"]


def resolve_settings(config_data: dict | None = None, **overrides) -> dict:
    """The ``postprocess`` section of a config (plain data) over the defaults, then non-None overrides."""
    s = dict(DEFAULT_SETTINGS)
    s.update(((config_data or {}).get("postprocess") or {}))
    s.update({k: v for k, v in overrides.items() if v is not None})
    unknown = set(s) - set(DEFAULT_SETTINGS)
    if unknown:
        raise ConfigError(f"postprocess: unknown settings {sorted(unknown)}")
    return s


def process_sample_shot(shot: dict, cal, *, resolution: int, layout=None, noise_out: dict | None = None):
    """One sample shot to a finished normtexture: ``(texture, valid, view_dir, light_dir, ok, info)``.

    ``layout`` defaults to the calibration's holder (``cal.layout``: the run's own). ``noise_out``: a dict
    that receives ``"noise"``, the texture's per-texel sigma (R, R, 3) float32 in its reflectance units
    (:mod:`btfrig.postprocess.noise`, from the calibration's sensor model ``cal.noise``; 0 where the texel
    is invalid); nothing for a flagged shot or a calibration without a sensor model.

    A flagged shot comes back with ``ok`` False, zeros, no valid texel, the nominal
    directions and ``info["reason"]``.
    """
    frames = shot["frames"]
    nv, nl = np.asarray(frames[0]["view_dir"], float), np.asarray(frames[0]["light_dir"], float)
    s = cal.settings
    if layout is None:
        layout = getattr(cal, "layout", DEFAULT_HOLDER)
    try:
        sensor = getattr(cal, "noise", None) if noise_out is not None else None
        m = measure_shot(frames, resolution=resolution, settings=s, darks=cal.darks, camera=cal.camera,
                         layout=layout, pose_prior=getattr(cal, "pose_prior", None), noise=sensor)
        t0 = time.perf_counter()
        E, how = cal.white.lookup(nv, nl, resolution=resolution)
        sig = None
        if m.variance is not None and noise_out is not None:
            from btfrig.postprocess.noise import reflectance_and_sigma

            # the reflectance and its sigma in one pass (they share the colour correction's terms)
            tex, sig = reflectance_and_sigma(m.texture, m.variance, E, cal.colour)
        else:
            tex = m.texture / E
            if cal.colour is not None:
                tex = cal.colour.apply(tex)
        width = int(s["edge_blend_texels"])
        tex, valid = edge_blend(tex, m.valid, width=width)
        valid = valid & ~nonfinite_pixels(tex)
        tex = fill_invalid(tex, valid)  # invalid stays so in the mask; its value is the nearest valid texel's
        if sig is not None:
            if width > 0:  # the blend mixes two texels: their variances add (squared weights overestimated)
                sig = np.sqrt(np.clip(edge_blend(sig * sig, None, width=width)[0], 0, None))
            sig = np.asarray(sig, np.float32)  # a fresh array: set in place
            if not np.isfinite(sig).all():  # rare: the full scan only then
                np.nan_to_num(sig, copy=False)
            sig[~valid] = 0.0
            noise_out["noise"] = sig
        m.info["timing_s"]["calibrate"] = round(time.perf_counter() - t0, 4)
        m.info.update(white_rule=how, valid_fraction=round(float(valid.mean()), 6))
        return tex, valid, m.view_dir, m.light_dir, True, m.info
    except Exception as exc:  # noqa: BLE001 - one bad shot is flagged, never fatal, never used
        r = resolution
        reason = str(exc) if isinstance(exc, (ShotFlag, ValueError)) else f"{type(exc).__name__}: {exc}"
        log.debug("shot %s flagged: %s", shot.get("shot"), reason, exc_info=not isinstance(exc, ShotFlag))
        return (np.zeros((r, r, 3), np.float32), np.zeros((r, r), bool), nv / np.linalg.norm(nv),
                nl / np.linalg.norm(nl), False, {"reason": reason})


class ShotProcessor:
    """The real postprocessing behind the processor interface of :mod:`btfrig.postprocess.result`."""

    name = "postprocess"

    def __init__(self, resolution: int | None = None, *, pose_prior_for=None, **settings):
        self.overrides = {"resolution": resolution, **settings}
        self.pose_prior_for = pose_prior_for

    def prepare(self, run_dir):
        from btfrig.runformat import read_run

        run = read_run(run_dir)
        settings = resolve_settings(run.config_data, **self.overrides)
        prior = self.pose_prior_for(run.config_data) if self.pose_prior_for is not None else None
        return prepare_calibration(run, settings=settings, out_dir=None, pose_prior=prior)

    def grid(self, run_dir, calib) -> dict:
        r = int(calib.settings["resolution"])
        return {"resolution": (r, r), "pixels_per_mm": r / (calib.layout.opening_size * 1000),
                "colour_space": "linear sRGB (D65)", "noise": bool(calib.settings.get("noise", True))}

    def process_shot(self, run_dir, shot, calib):
        from btfrig.postprocess.result import ShotResult

        want = {} if calib.settings.get("noise", True) else None
        tex, valid, vd, ld, ok, info = process_sample_shot(shot, calib, resolution=int(calib.settings["resolution"]),
                                                           noise_out=want)
        noise = None if want is None else want.get("noise", np.zeros_like(tex))
        return ShotResult(tex, valid, vd, ld, ok=ok, info=info, noise=noise)


def summary_path(stack_path) -> Path:
    """Where the JSON summary goes: ``RUN/postprocess.json`` beside the default stack, else ``STEM.postprocess.json``."""
    p = Path(stack_path)
    return p.parent / "postprocess.json" if p.name == "normtextures.zarr" else p.with_name(p.stem + ".postprocess.json")


def unusable_summary_path(stack_path) -> Path:
    """Where the summary of an unusable result goes when a previous good stack keeps its own."""
    p = summary_path(stack_path)
    return p.with_name(p.stem + ".unusable.json")


def unusable_reason(shot_ok, n_missing: int, n_planned: int | None = None) -> str | None:
    """Why a stack with this ``shot_ok`` (V, L) table cannot be used, or None if it can.

    Unusable: no shot ok, a view slot without any ok shot (its BTF slice would be invented),
    or more than half of the ``n_planned`` shots (default V x L; a pair list plans fewer)
    missing from the run.
    """
    ok = np.asarray(shot_ok, bool)
    if not ok.any():
        return "no shot is usable"
    dead = [int(v) for v in np.flatnonzero(~ok.any(axis=1))]
    if dead:
        return f"every shot of view slot{'s' if len(dead) > 1 else ''} {', '.join(map(str, dead))} is flagged or missing"
    planned = ok.size if n_planned is None else int(n_planned)
    if 2 * n_missing > planned:
        return f"{n_missing} of {planned} shots are missing from the run"
    return None


def _check_settings(settings: dict, out: Path, n_views: int, n_lights: int, replacing: bool) -> None:
    """Settings that cannot work are refused before anything is written (ConfigError names the field)."""
    from btfrig.stackformat import stack_nbytes

    for key in ("resolution", "workers"):
        v = settings[key]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ConfigError(f"postprocess: {key} must be an integer >= 1, got {v!r}")
    need = stack_nbytes(n_views, n_lights, int(settings["resolution"]), settings["dtype"])
    probe = out.parent
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if need > free:
        r = int(settings["resolution"])
        raise ConfigError(f"postprocess: a {n_views} x {n_lights} stack at resolution {r} ({settings['dtype']}) "
                          f"needs up to {need / 2**30:.2f} GiB, {probe} has {free / 2**30:.2f} GiB free"
                          f"{' (the previous stack stays until the new one is complete)' if replacing else ''}; "
                          f"choose a smaller --resolution or free space")


def _check_summary_output(path: Path) -> None:
    """The summary may replace only a previous postprocess summary (a JSON object with counts)."""
    if not (path.exists() or path.is_symlink()):
        return
    try:
        old = json.loads(path.read_text()) if path.is_file() and not path.is_symlink() else None
    except (OSError, ValueError):
        old = None
    if not (isinstance(old, dict) and "counts" in old and "shots" in old):
        raise OutputExistsError(f"{path}: exists and is not a postprocess summary; refusing to touch it: "
                                f"choose another --out")


def _disk_full(exc: BaseException) -> bool:
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _write_chunk(stack_path, v, l, tex, valid, noise=None):
    from btfrig.stackformat import open_stack

    open_stack(stack_path, mode="r+").write_shot_chunks(v, l, tex, valid, noise)


def _task(shot, cal, resolution, stack_path):
    want = {} if cal.settings.get("noise", True) else None
    tex, valid, vd, ld, ok, info = process_sample_shot(shot, cal, resolution=resolution, noise_out=want)
    noise = None if want is None else want.get("noise", np.zeros_like(tex))
    _write_chunk(stack_path, int(shot["view_index"]), int(shot["light_index"]), tex, valid, noise)
    return int(shot["view_index"]), int(shot["light_index"]), vd, ld, ok, info, (tex if shot.get("_preview") else None)


def postprocess_run(run_dir, *, out=None, resolution=None, dtype=None, workers=None, previews: bool = False,
                    progress_stream=None, pose_prior_for=None, **settings) -> dict:
    """Turn a run directory into a normtexture stack plus a JSON summary; returns the summary.

    The stack is written beside its final name (``.NAME.partial-PID``) and swapped in, with its
    summary, only when complete: a killed or failed run leaves a previous stack and its summary
    as they were. Only a finished normtexture stack is ever replaced.

    Parameters
    ----------
    run_dir : path
    out : path, optional
        The stack (default ``RUN/normtextures.zarr``); an existing finished stack is replaced.
    resolution, dtype, workers : optional overrides of the ``postprocess`` section
    previews : bool
        Write PNG + EXR previews of a few shots into ``STACK_previews/``.
    pose_prior_for : callable ``config_data -> pose prior | None``, optional
        Builds the pose prior of the run's rig (``btfrig postprocess`` passes
        :meth:`btfrig.rig.kinematics.PosePrior.from_config`); grazing views need it
        (:func:`btfrig.postprocess.shots.measure_shot`). Postprocessing itself knows no rig.

    Raises
    ------
    OutputExistsError
        ``out`` (or its summary path) exists and is not a finished stack (summary).
    ConfigError
        ``resolution`` or ``workers`` below 1, or a stack that would not fit the free disk.
    DiskFullError
        The disk filled while writing (nothing left behind, the previous stack intact).
    UnusableOutputError
        No shot usable, a whole view slot flagged, or most shots missing. The stack is not
        installed; the summary is written (beside a previous stack's own, if there is one).
    """
    from btfrig.fileio import clean_stale_temporaries, remove_own, temp_path
    from btfrig.runformat import read_run
    from btfrig.stackformat import check_stack_output, create_stack, finalize_stack

    t_start = time.perf_counter()
    run = read_run(run_dir)
    out = Path(out) if out is not None else run.path / "normtextures.zarr"
    settings = resolve_settings(_cfg(run), resolution=resolution, dtype=dtype, workers=workers, **settings)
    vd, ld = run.sampling.view_dirs, run.sampling.light_dirs
    if len(vd) == 0 or len(ld) == 0:
        raise RunFormatError(f"{run.path}: the start record has no sampling directions")
    summ_path = summary_path(out)
    replacing = check_stack_output(out)
    _check_summary_output(summ_path)
    _check_settings(settings, out, len(vd), len(ld), replacing)
    res = int(settings["resolution"])
    out.parent.mkdir(parents=True, exist_ok=True)
    for name in (out.name, summ_path.name):
        clean_stale_temporaries(out.parent, name)
    partial = temp_path(out, "partial")
    try:
        prior = pose_prior_for(_cfg(run)) if pose_prior_for is not None else None
        summary, stack_ok = _write_stack(run, out, partial, settings, res, vd, ld, previews, progress_stream,
                                         t_start, create_stack, finalize_stack, prior)
        install_stack(run, out, partial, summary, stack_ok, replacing=replacing)
    except BaseException as exc:
        remove_own(partial)
        if _disk_full(exc):
            raise DiskFullError(f"{out}: the disk filled while postprocessing ({exc.strerror or exc}); nothing "
                                f"was replaced and no partial stack is left: free space and rerun") from None
        raise
    return summary


def install_stack(run, out, partial, summary: dict, shot_ok, *, replacing: bool) -> None:
    """Swap the finished stack at ``partial`` in as ``out`` with its summary, or refuse an unusable one.

    Shared by :func:`postprocess_run` and the stream of ``btfrig measure --postprocess``
    (:mod:`btfrig.pipeline.stream`), so both install a stack the same way.

    Raises
    ------
    UnusableOutputError
        :func:`unusable_reason`: ``partial`` is removed, the summary written beside the output.
    """
    from btfrig.fileio import atomic_write_bytes, fsync_dir, remove_own, swap_in, temp_path

    out = Path(out)
    summ_path = summary_path(out)
    problem = unusable_reason(shot_ok, summary["counts"]["missing"], summary["counts"].get("planned"))
    if problem is not None:
        remove_own(partial)
        where = unusable_summary_path(out) if replacing else summ_path
        summary.update(installed=False, unusable=problem)
        atomic_write_bytes(where, json.dumps(summary, indent=1, default=jsonable).encode())
        raise UnusableOutputError(
            f"{run.path}: postprocess output is unusable: {problem}; the stack was not installed"
            f"{' (the previous one is kept)' if replacing else ''}; see the flags in {where}, fix their "
            f"cause (a stalled or faulty rig: btfrig status RUN, remeasure; or loosen the postprocess "
            f"settings) and rerun")
    summ_tmp = temp_path(summ_path, "tmp")
    try:
        with open(summ_tmp, "wb") as f:
            f.write(json.dumps(summary, indent=1, default=jsonable).encode())
            f.flush()
            os.fsync(f.fileno())
        swap_in(partial, out)
        os.replace(summ_tmp, summ_path)
        fsync_dir(summ_path.parent)
    finally:
        remove_own(summ_tmp)


def _write_stack(run, out, partial, settings, res, vd, ld, previews, progress_stream, t_start, create_stack,
                 finalize_stack, pose_prior=None):
    """Calibrate, process every sample shot into the stack at ``partial``; returns (summary, shot_ok)."""
    cal = prepare_calibration(run, settings=settings, out_dir=out.parent, pose_prior=pose_prior)
    t_cal = time.perf_counter() - t_start
    stack = create_stack(partial, nominal_view_dir=vd, nominal_light_dir=ld, resolution=res,
                         dtype=settings["dtype"], pixels_per_mm=res / (cal.layout.opening_size * 1000),
                         colour_space="linear sRGB (D65)", noise=bool(settings.get("noise", True)),
                         provenance={"run": str(run.path), "run_id": run.start.get("run_id"),
                                     "software": "btfrig.postprocess", "colour_calibrated": cal.colour is not None,
                                     **({"sensor_noise": cal.noise.to_record()} if cal.noise is not None else {})})
    shots = [s for s in group_shots(run, "sample") if s.get("view_index") is not None]
    flags = list(cal.summary["flags"])
    flags += [{"file": f, "role": "?", "reason": "file missing or failed its sha256 check"}
              for f in run.status().bad_files]
    if previews and shots:
        for i in np.unique(np.linspace(0, len(shots) - 1, min(4, len(shots))).astype(int)):
            shots[i] = {**shots[i], "_preview": True}
    prog = ProgressLine("postprocess", len(shots), stream=progress_stream, every_s=1.0, unit="shots")
    results = []
    t_cluster = 0.0
    nw = int(settings["workers"])
    if nw > 1 and len(shots) > 1:
        from distributed import Client, LocalCluster, as_completed

        t_c = time.perf_counter()
        with LocalCluster(n_workers=nw, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
                Client(cl) as client:
            cal_f = client.scatter(cal, broadcast=True)
            t_cluster = time.perf_counter() - t_c
            futs = [client.submit(_task, s, cal_f, res, str(partial), pure=False) for s in shots]
            for f in as_completed(futs):
                results.append(f.result())
                prog.advance()
    else:
        for s in shots:
            results.append(_task(s, cal, res, str(partial)))
            prog.advance()
    summary, shot_ok = finish_stack(run, stack, results, cal, flags, settings, out, t_cal=t_cal, t_start=t_start,
                                    previews_dir=Path(str(out) + "_previews"))
    summary["timing_s"]["cluster_start"] = round(t_cluster, 3)
    return summary, shot_ok


def finish_stack(run, stack, results, cal, flags: list, settings: dict, out, *, t_cal: float, t_start: float,
                 previews_dir=None):
    """Write the per-shot tables of ``stack`` from ``results``, mark it complete; returns (summary, shot_ok).

    ``results`` holds one ``(v, l, view_dir, light_dir, ok, info, preview_texture | None)`` per
    processed sample shot (the chunks are already written); ``flags`` the calibration's and the
    run's own flags. Shared by :func:`postprocess_run` and :mod:`btfrig.pipeline.stream`.
    """
    from btfrig.stackformat import finalize_stack

    vd, ld = np.asarray(stack.nominal_view_dir[...]), np.asarray(stack.nominal_light_dir[...])
    flags = list(flags)
    shot_ok = np.zeros((len(vd), len(ld)), bool)
    vdir = np.broadcast_to(vd[:, None, :], (len(vd), len(ld), 3)).copy()
    ldir = np.broadcast_to(ld[None, :, :], (len(vd), len(ld), 3)).copy()
    no_texel = np.zeros_like(shot_ok)  # an ok shot whose validity mask is all False is a missing slot too
    per_shot = []
    for v, l, a, b, ok, info, tex in results:
        shot_ok[v, l], vdir[v, l], ldir[v, l] = ok, a, b
        no_texel[v, l] = ok and info.get("valid_fraction", 1) == 0
        th = float(np.rad2deg(angles_from_dir(vd[v])[0]))
        per_shot.append({"view_index": v, "light_index": l, "view_theta_deg": round(th, 3), "ok": ok, **info})
        if not ok:
            flags.append({"view_index": v, "light_index": l, "role": "sample", "reason": info["reason"]})
        if tex is not None and previews_dir is not None:
            previews_dir.mkdir(exist_ok=True)
            for ext in ("png", "exr"):
                write_preview(previews_dir / f"v{v:03d}_l{l:03d}.{ext}", tex)
    stack.shot_ok[...] = shot_ok
    stack.view_dir[...] = vdir
    stack.light_dir[...] = ldir
    pairs = getattr(run.sampling, "pairs", None)
    # a pair list's product slots outside the list were never planned: they are not "missing" shots
    n_planned = int(shot_ok.size if pairs is None else len(pairs))
    summary = _summary(run, settings, cal, per_shot, flags, shot_ok, t_cal, time.perf_counter() - t_start, out,
                       n_planned=n_planned)
    extra = {} if pairs is None else {"pairs": {"version": 1, "list": np.asarray(pairs).tolist()}}
    finalize_stack(stack, postprocess={k: summary[k] for k in ("settings", "counts", "colour_chart")},
                   missing=no_texel, **extra)
    return summary, shot_ok & ~no_texel


def _cfg(run):
    try:
        return run.config_data or {}
    except (OSError, ValueError):
        return {}


def jsonable(o):
    """``json.dumps``'s ``default`` for the summaries: arrays as lists, numpy scalars as numbers, else ``str``."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def _summary(run, settings, cal, per_shot, flags, shot_ok, t_cal, t_total, out, *, n_planned=None) -> dict:
    by_el: dict = {}
    for e in per_shot:
        d = by_el.setdefault(round(e["view_theta_deg"]), {"shots": 0, "ok": 0, "residual_px": [], "err": [],
                                                           "methods": {}})
        d["shots"] += 1
        d["ok"] += int(e["ok"])
        if "registration_method" in e:
            d["methods"][e["registration_method"]] = d["methods"].get(e["registration_method"], 0) + 1
        if "residual_px" in e:
            d["residual_px"].append(e["residual_px"])
            d["err"].append(e["est_registration_error_texels"])
    per_el = {str(k): {"shots": d["shots"], "ok": d["ok"],
                       "rms_px": float(np.sqrt(np.mean(np.square(d["residual_px"])))) if d["residual_px"] else None,
                       "est_registration_error_texels": float(np.mean(d["err"])) if d["err"] else None,
                       "registration_methods": d["methods"]}
              for k, d in sorted(by_el.items())}
    stages: dict = {}
    for e in per_shot:
        for k, t in e.get("timing_s", {}).items():
            stages.setdefault(k, []).append(t)
    return {
        "stack": str(out), "run": str(run.path), "settings": settings,
        "counts": {"sample_shots": len(per_shot), "ok": int(sum(e["ok"] for e in per_shot)),
                   "flagged": int(sum(not e["ok"] for e in per_shot)),
                   "missing": int((shot_ok.size if n_planned is None else n_planned) - len(per_shot)),
                   # a pair list plans fewer shots than its V x L slots (docs/samplings.md)
                   **({} if n_planned is None or n_planned == shot_ok.size else {"planned": int(n_planned)})},
        "camera": cal.summary.get("camera"), "white": cal.summary.get("white"),
        "colour_chart": cal.summary.get("colour_chart"), "holder": cal.layout.name,
        "registration_residuals": {"per_elevation": per_el},
        "timing_s": {"calibration": round(t_cal, 3), "total": round(t_total, 3),
                     "per_shot_stage_mean": {k: round(float(np.mean(v)), 4) for k, v in stages.items()}},
        "flags": flags, "shots": per_shot,
    }
