"""Operator commands ``btfrig measure``, ``btfrig resume`` and ``btfrig status``.

``measure CONFIG --out RUN`` validates the config, solves every pose, schedules the shots,
creates the run directory (never an existing one), runs the auto-exposure, and executes
the plan with :class:`btfrig.acquisition.engine.Engine`. ``--dry-run`` stops after the
schedule and prints its summary: shots, unreachable pairs, and the predicted duration of
the lexicographic order, of the scheduled order, and a lower bound. ``resume RUN`` continues
a run from its journal (refusing a changed config, naming the fields). The composition root
:mod:`btfrig.assemble` decides real versus simulated (a config whose devices all say
``simulate: true`` runs on the simulated rig) and wires the rig and the engine; this module
parses the command, owns the run directory's life and prints.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

from btfrig import assemble
from btfrig.progress import format_eta
from btfrig.acquisition.engine import EXIT_CODES
from btfrig.acquisition.plan import plan_steps, prepare_plan, settle_function
from btfrig.acquisition.schedule import AxisModel
from btfrig.errors import BtfrigError
from btfrig.holderconfig import holder_from_config
from btfrig.rig.device import DeviceError

log = logging.getLogger(__name__)

__all__ = ["register", "measure", "resume", "run_status"]


class AcqError(BtfrigError, ValueError):
    """A refusal reported as one line (the CLI prints it without a traceback)."""


# -- commands ---------------------------------------------------------------------------------
def _load(config_path, *, sampling=None, seed=None, view_sampling=None, light_sampling=None, pairs=None):
    from btfrig.config import Config, load_config

    cfg = load_config(config_path)
    data = cfg.data
    acq = data["acquisition"]
    given = {"sampling": sampling, "view_sampling": view_sampling, "light_sampling": light_sampling, "pairs": pairs}
    if pairs is not None and (view_sampling is not None or light_sampling is not None):
        raise AcqError("--pairs fixes both views and lights: do not also give --view-sampling/--light-sampling")
    if any(v is not None for v in given.values()):  # the command line replaces the config's whole choice
        for key in ("view_sampling", "light_sampling", "pairs"):
            acq[key] = ""
    for key, spec in given.items():
        if spec is not None:  # a CSV on the command line is relative to the cwd; stored absolute
            spec = str(spec)
            acq[key] = str(Path(spec).resolve()) if spec.lower().endswith(".csv") else spec
    if seed is not None:
        data["acquisition"]["seed"] = int(seed)
        if "sim" in data:
            data["sim"]["seed"] = int(seed)
    return Config.from_dict(data, str(cfg.path))


def sensor_noise(cfg) -> tuple[float, float]:
    """``(full_well_e, read_noise_e)`` of the camera for the exposure strategy: ``acquisition.exposure``'s,
    else the simulated sensor's (``sim.sensor``), else 20000 e and 3 e."""
    ex = cfg.section("acquisition")["exposure"]
    sim = ((cfg.data.get("sim") or {}).get("sensor") or {})
    fw = ex.get("full_well_e") or sim.get("full_well_e") or 20000.0
    rn = ex.get("read_noise_e")
    rn = rn if rn is not None else sim.get("read_noise_e", 3.0)
    return float(fw), float(rn)


def _strategy_times(cfg, plan) -> dict[str, float]:
    """Predicted whole-plan seconds per exposure strategy (the dry run's lines)."""
    from btfrig.acquisition.exposure_strategy import predicted_rig_times

    cam = cfg.section("camera")
    fw, rn = sensor_noise(cfg)
    return predicted_rig_times(plan["shots"], cfg.section("acquisition")["exposure"], run_s=plan["predicted"]["run_s"],
                               transfer_s=plan["transfer_s"], latency_s=float(cam.get("trigger_latency_s", 0.0)),
                               exposure_range=tuple(cam.get("exposure_range_s", (1e-5, 60.0))), full_well_e=fw,
                               read_noise_e=rn)


def _dry_run(cfg, plan, *, as_json=False) -> int:
    from btfrig.acquisition.preflight import predict_registration

    pred, shots = plan["predicted"], plan["shots"]
    reg = predict_registration(cfg, plan, layout=holder_from_config(cfg))
    roles: dict[str, int] = {}
    for s in shots:
        roles[s["role"]] = roles.get(s["role"], 0) + 1
    if as_json:
        m = plan["measurement"]
        print(json.dumps({"config": str(cfg.path), "sampling": m.name, "directions": len(m.views.dirs),
                          "views": len(m.views), "lights": len(m.lights), "pairs": len(m.pair_list()),
                          "pair_list": not m.is_product, "shots": roles, "total_shots": len(shots),
                          "unreachable": [{"view": v, "light": li, "reason": why} for v, li, why in plan["unreachable"]],
                          "notes": list(plan["notes"]), "exposure_s": plan["exposures_guess"][0],
                          "transfer_s": plan["transfer_s"], "predicted_s": pred, "registration": reg,
                          "exposure_strategy": cfg.section("acquisition")["exposure"]["strategy"],
                          **({} if plan.get("parallel") else
                             {"predicted_s_by_exposure_strategy": _strategy_times(cfg, plan)}),
                          **({"parallel": plan["parallel"]} if plan.get("parallel") else {})}, indent=1, default=str))
        return 0
    m = plan["measurement"]
    if m.is_product and m.views.name == m.lights.name:
        print(f"config: {cfg.path}  sampling: {m.name} ({len(m.views)} directions)")
    else:
        print(f"config: {cfg.path}  sampling: {m.name} ({len(m.views)} views, {len(m.lights)} lights, "
              f"{len(m.pair_list())} {'listed pairs' if not m.is_product else 'pairs'})")
    print("shots: " + ", ".join(f"{k} {v}" for k, v in roles.items()) + f" (total {len(shots)})")
    print(f"unreachable sample pairs: {len(plan['unreachable'])}")
    for v, li, why in plan["unreachable"][:50]:
        print(f"  view {v} light {li}: {why}")
    for n in plan["notes"]:
        print(f"note: {n}")
    _print_registration(reg)
    for w in reg["warnings"]:
        print(f"warning: {w}")
    print(f"predicted duration of the sample shots at {plan['exposures_guess'][0]:g} s exposure, "
          f"{plan['transfer_s']:g} s transfer:")
    if plan.get("parallel"):
        _print_parallel(plan)
        return 0
    print(f"  lexicographic order  {pred['lexicographic_s']:10.0f} s  {format_eta(pred['lexicographic_s'])}")
    print(f"  scheduled order      {pred['scheduled_s']:10.0f} s  {format_eta(pred['scheduled_s'])}")
    print(f"  lower bound          {pred['lower_bound_s']:10.0f} s  {format_eta(pred['lower_bound_s'])}")
    print(f"whole plan (scheduled, calibration included): {pred['run_s']:.0f} s  {format_eta(pred['run_s'])}")
    chosen = cfg.section("acquisition")["exposure"]["strategy"]
    print("whole plan by exposure strategy (per-configuration predicted from the geometry, before any test shot):")
    for name, t in _strategy_times(cfg, plan).items():
        print(f"  {name:20s} {t:10.0f} s  {format_eta(t)}{'  (this config)' if name == chosen else ''}")
    return 0


def _print_parallel(plan) -> None:
    """The dry run's duration lines of a camera array (:mod:`btfrig.acquisition.parallel`)."""
    pred, par = plan["predicted"], plan["parallel"]
    rows = [("one camera at a time, lexicographic", pred["lexicographic_s"]),
            ("one camera at a time, scheduled", pred["serial_s"]),
            ("parallel capture groups", pred["scheduled_s"]),
            ("lower bound (groups)", pred["lower_bound_s"])]
    for name, t in rows:
        print(f"  {name:36s} {t:10.0f} s  {format_eta(t)}")
    print(f"parallel capture: {par['capture_groups']} groups (all cameras of one lamp, up to {par['cameras']}), "
          f"{par['links']} downloads at once")
    print(f"whole plan (parallel, calibration included): {pred['run_s']:.0f} s  {format_eta(pred['run_s'])}")


def _print_registration(reg) -> None:
    """One line per view elevation: marker size and sharpness at the configured camera, registration method."""
    rings: dict = {}
    for e in reg["views"]:
        rings.setdefault(round(e["theta_deg"]), []).append(e)
    if not rings:
        return
    print(f"registration (predicted, {reg['camera']} camera): per view elevation, the markers' shorter side and "
          f"module in px, markers in frame / hidden in part by the rim / decodable, method")
    for th, es in sorted(rings.items()):
        px = [e["marker_px"] for e in es]
        meth: dict = {}
        for e in es:
            meth[e["method"]] = meth.get(e["method"], 0) + 1
        print(f"  theta {th:>3} deg ({len(es)} views): marker {min(px):.1f}-{max(px):.1f} px, module "
              f"{min(e['module_px'] for e in es):.2f} px, "
              f"{min(e['markers_in_frame'] for e in es)}-{max(e['markers_in_frame'] for e in es)}"
              f" in frame, {min(e['rim_hidden'] for e in es)}-{max(e['rim_hidden'] for e in es)} behind the rim, "
              f"{min(e['decodable'] for e in es)}-{max(e['decodable'] for e in es)} decodable: "
              + ", ".join(f"{m} {n}" for m, n in sorted(meth.items())))


def measure(config_path, out, *, sampling=None, seed=None, time_scale=None, dry_run=False, progress=True,
            as_json=False, postprocess=False, compress=None, components=None, calibration_first=False,
            view_sampling=None, light_sampling=None, pairs=None) -> int:
    """``btfrig measure``; returns the process exit code (``as_json``: the dry run's summary as JSON).

    ``postprocess``: plan the calibration shots first and stream the postprocessing into the run
    (:mod:`btfrig.pipeline.stream`); ``compress``: then write ``RUN/sample.btfz`` with this codec;
    ``calibration_first``: only the plan order of ``postprocess`` (benchmarks compare like with like).
    """
    from btfrig.errors import DiskFullError
    from btfrig.runformat import RunWriter, plan_digest, software_versions

    if as_json and not dry_run:
        raise AcqError("--json needs --dry-run (a running measurement reports through: btfrig status RUN --json)")
    if out is None and not dry_run:
        raise AcqError("--out RUN is required: the new run directory to write")
    if (compress or components) and not postprocess:
        raise AcqError("--compress and --components need --postprocess")
    if compress:
        from btfrig.compress.codecs import BTF_ENCODING_METHODS

        if compress not in BTF_ENCODING_METHODS:
            raise AcqError(f"--compress: unknown method {compress!r} (one of {', '.join(sorted(BTF_ENCODING_METHODS))})")
    if components is not None and components < 1:
        raise AcqError(f"--components: must be a positive integer (got {components})")
    cfg = _load(config_path, sampling=sampling, seed=seed, view_sampling=view_sampling,
                light_sampling=light_sampling, pairs=pairs)
    if not dry_run and Path(out).exists():
        raise AcqError(f"{out}: exists already; a run directory is never overwritten (choose a new --out)")
    assemble.check_runnable(cfg, time_scale=time_scale)  # before the run directory exists
    plan = prepare_plan(cfg, calibration_first=postprocess or calibration_first)
    if dry_run:
        return _dry_run(cfg, plan, as_json=as_json)
    acq = cfg.section("acquisition")
    writer = RunWriter.create(out, config_text=cfg.to_yaml())  # holds the run's lock until closed
    mset = plan["measurement"]
    try:
        writer.append("start", run_id=f"{Path(out).name}-{int(time.time())}", config_fingerprint=cfg.fingerprint(),
                      config=cfg.data, config_source=str(config_path), software=software_versions(),
                      holder=holder_from_config(cfg).to_record(),
                      seed=acq["seed"], sampling=mset.record(),
                      plan_sha256=plan_digest(plan["shots"]), plan_shots=len(plan["shots"]),
                      **({"stream": {"compress": compress, "components": components}} if postprocess else {}))
        writer.append("plan", shots=plan["shots"], unreachable=[list(u) for u in plan["unreachable"]],
                      notes=plan["notes"], predicted=plan["predicted"], axes=list(plan["model"].names))
    except DiskFullError:
        _remove_unstarted(writer)
        raise DiskFullError(f"{out}: no space left on device writing the plan; nothing was measured and the "
                            f"run directory was removed: free space, then measure again") from None
    stream = {"compress": compress, "components": components} if postprocess else None
    return _execute(cfg, writer, plan["shots"], None, set(), time_scale=time_scale, faults=None, progress=progress,
                    stream=stream)


def _remove_unstarted(writer) -> None:
    """Remove the run directory this process has just created (no frame taken), then unlock it."""
    import shutil

    writer._fh.close()
    shutil.rmtree(writer.run_dir, ignore_errors=True)
    writer.close()  # releases the lock last


def _execute(cfg, writer, shots, exposure_rec, done, *, time_scale, faults, progress, superseded=(),
             stream=None, seed_records=()) -> int:
    from btfrig.acquisition.exposure import auto_exposure_plan
    from btfrig.acquisition.exposure_strategy import finish_decision
    from btfrig.rig.kinematics import RigModel

    acq = cfg.section("acquisition")
    rig_model = RigModel.from_config(cfg)
    settle = settle_function(AxisModel.from_rig(rig_model))
    debug = _debug_log(writer.run_dir)
    rig = follower = None
    rc = 1
    try:
        try:
            rig = assemble.connect(cfg, acq, time_scale=time_scale, faults=faults)
        except DeviceError as exc:
            writer.append("fault", device=exc.device, kind="connect", message=str(exc), shot=None)
            writer.append("pause", reason=f"cannot connect: {exc}", device=exc.device, kind="connect", shot=None)
            writer.append("stop", exit_status="paused", message=f"cannot connect: {exc}")
            print(f"btfrig: paused: cannot connect: {exc}; fix it, then run: btfrig resume {writer.run_dir}",
                  file=sys.stderr)
            return EXIT_CODES["paused"]
        engine = assemble.make_engine(cfg, writer, shots, rig, settle_for=settle, superseded=superseded,
                                      exposures=[] if exposure_rec is None else exposure_rec["exposures"],
                                      progress=progress, seed_records=seed_records)
        if exposure_rec is not None:  # resume: the journaled decision, per-shot exposures included
            engine.shot_exposures = exposure_rec.get("per_shot")
        engine.total_frames = sum(max(engine.brackets_of(s["shot"]), 1) for s in shots)
        engine.done_frames = len(done)
        full_well_e, read_noise_e = sensor_noise(cfg)

        def finish(decision, exposure_range):
            return finish_decision(decision, shots, acq["exposure"], exposure_range=exposure_range,
                                   full_well_e=full_well_e, read_noise_e=read_noise_e)

        def steps():
            if exposure_rec is None:  # one engine path: the auto-exposure is a plan like the shots'
                yield from auto_exposure_plan(shots, acq["exposure"], run_dir=writer.run_dir, rig_model=rig_model,
                                              camera=cfg.section("camera"), finish=finish,
                                              layout=holder_from_config(cfg))
            yield from plan_steps(shots, engine.brackets_of, settle_s=settle, done=done,
                                  parallel_axis=rig_model.parallel_axis)

        if stream is not None:  # postprocessing beside the rig, in its own processes
            from btfrig.acquisition.preflight import all_simulated
            from btfrig.pipeline.stream import start_follower

            follower = start_follower(writer.run_dir, progress=progress, **stream, simulated_rig=all_simulated(cfg))
        engine.run(steps())
        rc = _report(engine, writer)
    finally:
        if rig is not None:
            rig.close()
        writer.close()
        _close_debug_log(debug)
        if follower is not None:
            frc = follower.wait()  # it finishes the stack (and the BTF file) after the last frame
            rc = rc or frc
    return rc


def _report(engine, writer) -> int:
    st = engine.exit_status
    if st == "paused":
        print(f"btfrig: paused: {engine.message}; fix it, then run: btfrig resume {writer.run_dir}", file=sys.stderr)
    elif st != "success":
        print(f"btfrig: run {st}: {engine.message}; continue with: btfrig resume {writer.run_dir}", file=sys.stderr)
    return engine.exit_code()


class _Forward(logging.Handler):
    """Pass records on to the root handlers at the root's level (the debug log takes everything)."""

    def emit(self, record):
        root = logging.getLogger()
        if record.levelno >= root.getEffectiveLevel():
            for h in root.handlers:
                if record.levelno >= h.level:
                    h.handle(record)


class _DebugLogHandler(logging.FileHandler):
    """``RUN/debug.log``: a write error (a full disk) is reported once, not one traceback per record."""

    failed = False
    saved: tuple = ()  # the btfrig.rig logger's (level, propagate, forwarder) before the run

    def handleError(self, record):
        if not self.failed:
            self.failed = True
            print(f"btfrig: warning: cannot write {self.baseFilename} any more "
                  f"({sys.exc_info()[1]}); device traffic is no longer logged", file=sys.stderr)


def _debug_log(run_dir):
    """Log ``btfrig.rig`` (raw device traffic included) at DEBUG to ``RUN/debug.log`` during a run."""
    try:
        h = _DebugLogHandler(Path(run_dir) / "debug.log")
    except OSError as exc:  # e.g. a full disk: the run itself reports that where it matters
        print(f"btfrig: warning: cannot open {Path(run_dir) / 'debug.log'}: {exc.strerror or exc}", file=sys.stderr)
        return None
    h.setLevel(logging.DEBUG)
    h.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    lg = logging.getLogger("btfrig.rig")
    fwd = _Forward()
    h.saved = (lg.level, lg.propagate, fwd)
    lg.addHandler(h)
    lg.addHandler(fwd)
    lg.setLevel(logging.DEBUG)
    lg.propagate = False
    return h


def _close_debug_log(h):
    if h is None:
        return
    lg = logging.getLogger("btfrig.rig")
    level, propagate, fwd = h.saved
    lg.removeHandler(h)
    lg.removeHandler(fwd)
    lg.setLevel(level)
    lg.propagate = propagate
    try:
        h.close()
    except OSError:
        pass  # a full disk: already reported once by _DebugLogHandler


def resume(run_dir, *, config_path=None, time_scale=None, keep_faults=False, progress=True,
           postprocess=False, retake_flagged=False) -> int:
    """``btfrig resume``: continue from the first frame without a verified ``shot`` record.

    ``retake_flagged``: also measure again every frame the shot check flagged
    (:meth:`btfrig.runformat.Run.flagged`), under new file names; the flagged frames and their records stay.

    A run measured with ``--postprocess`` (its start record has ``stream``), or ``postprocess``,
    resumes its postprocessing stream too, also when only the stream was left unfinished.
    """
    from btfrig.config import Config, load_config
    from btfrig.runformat import CONFIG, RunFormatError, RunWriter, lock_run, read_run

    run_dir = Path(run_dir)
    writer = RunWriter.reopen(run_dir)  # takes the run's lock; cuts off a truncated last line before reading
    try:
        run = read_run(run_dir)
    except RunFormatError as exc:
        writer.close()
        if "no start record" not in str(exc):
            raise
        raise AcqError(f"{exc} (the run died before it started: remove {run_dir} and measure again)") from None
    try:
        run.check_plan()
        if not isinstance(run.start.get("config"), dict) or not isinstance(run.start.get("config_fingerprint"), str):
            raise RunFormatError(f"{run_dir / 'journal.jsonl'}: line 1: the start record has no config or "
                                 f"config_fingerprint; this run cannot be resumed")
        assemble.check_runnable(run.config, time_scale=time_scale, faults=keep_faults)
    except BaseException:
        writer.close()
        raise
    for tmp in sorted((run_dir / "shots").glob(".*")) + sorted((run_dir / "exposure").glob(".*")):
        log.info("resume: removing the stale temporary %s", tmp)  # left by a crash inside atomic_write
        tmp.unlink()
    started = Config(run.start["config"], f"{run_dir}/journal.jsonl (start record)")
    snap = load_config(run_dir / CONFIG, resolve_paths=False)  # the snapshot as the run wrote it
    for other in [snap] + ([load_config(config_path)] if config_path else []):
        if other.fingerprint() != run.start["config_fingerprint"]:
            fields = started.diff(other) or ["(defaults of this btfrig version)"]
            writer.close()
            raise AcqError(f"{other.path}: config differs from the run's start: {', '.join(fields)}; refused")
    st = run.status()
    flagged = set(st.flagged) if retake_flagged else set()
    if retake_flagged and not flagged:
        print(f"btfrig: {run_dir}: no flagged frames", file=sys.stderr)
    stream = run.start.get("stream") if isinstance(run.start.get("stream"), dict) else None
    if stream is None and postprocess:
        stream = {"compress": None, "components": None}
    if st.done == st.total and st.total > 0 and run.exposure is not None and not flagged:
        writer.close()
        from btfrig.pipeline.stream import follow, stream_pending

        if stream is not None and stream_pending(run_dir, compress=stream.get("compress")):
            with lock_run(run_dir):
                return follow(run_dir, compress=stream.get("compress"), components=stream.get("components"),
                              progress=progress)
        print(f"btfrig: {run_dir}: complete ({st.done}/{st.total} frames); nothing to resume", file=sys.stderr)
        return 0
    pending = set(run.pending_retakes())  # a bad frame whose retake a crash prevented
    done = {k for k in run.frame_keys() if run.is_verified(*k)} - flagged - pending
    try:
        writer.append("resume", frames_done=len(done), frames_total=st.total, bad_files=st.bad_files,
                      keep_faults=keep_faults,
                      **({"retake_flagged": [list(k) for k in sorted(flagged)]} if retake_flagged else {}))
    except BaseException:  # a full disk: one line, the run is untouched
        writer.close()
        raise
    faults: list | None = None if keep_faults else []
    superseded = {(k[0], k[1]) for r in run.records if r["type"] == "fault"
                  for k in (r.get("superseded") or []) if isinstance(k, list) and len(k) == 2}
    return _execute(snap, writer, run.plan, run.exposure, done, time_scale=time_scale, faults=faults,
                    progress=progress, superseded=(superseded | flagged | pending) - done, stream=stream,
                    seed_records=[r for r in run.records if r["type"] == "shot"])


def run_status(run_dir) -> dict:
    """``btfrig status`` as a dict (what ``--json`` prints)."""
    from btfrig.errors import RunError
    from btfrig.runformat import read_run

    run = read_run(run_dir)
    st = run.status()
    d = st.as_dict()
    d["missing"] = len(st.missing)
    d["first_missing"] = list(st.missing[0]) if st.missing else None
    d["faults"] = [{k: f.get(k) for k in ("device", "kind", "message", "shot")} for f in st.faults]
    d["exposures"] = run.exposure["exposures"] if run.exposure else None
    d["run_dir"] = str(run.path)
    try:
        run.check_plan()
        d["problem"] = None
    except RunError as exc:  # a torn plan: say so rather than "0/0 frames"
        d["problem"] = str(exc)
    return d


def register(subparsers) -> None:
    p = subparsers.add_parser("measure", help="plan and run a BTF measurement")
    p.add_argument("config", help="station config (YAML)")
    p.add_argument("--out", help="new run directory (never an existing one; not needed with --dry-run)")
    p.add_argument("--sampling", help="h1 | h2 | dome151 | CSV file (default: acquisition.sampling)")
    p.add_argument("--view-sampling", metavar="SPEC", help="the view directions (h1 | h2 | dome151 | CSV), "
                                                          "if not --sampling's")
    p.add_argument("--light-sampling", metavar="SPEC", help="the light directions (h1 | h2 | dome151 | CSV), "
                                                           "if not --sampling's")
    p.add_argument("--pairs", metavar="CSV", help="measure these (view, light) pairs only: a CSV with columns "
                                                  "theta_v_deg,phi_v_deg,theta_l_deg,phi_l_deg")
    p.add_argument("--seed", type=int, help="seed of the simulator and test shots (default: acquisition.seed)")
    p.add_argument("--time-scale", type=float, help="simulated rig: simulated seconds per wall-clock second")
    p.add_argument("--dry-run", action="store_true", help="validate, solve, schedule and summarize; move nothing")
    p.add_argument("--json", action="store_true", help="with --dry-run: the summary as JSON")
    p.add_argument("--postprocess", action="store_true",
                   help="calibration shots first, then postprocess each shot while the rig measures "
                        "(RUN/normtextures.zarr when the run ends)")
    p.add_argument("--calibration-first", action="store_true",
                   help="plan the calibration shots before the sample (implied by --postprocess)")
    p.add_argument("--compress", metavar="METHOD", help="with --postprocess: then RUN/sample.btfz with this codec")
    p.add_argument("--components", type=int, help="with --compress: components (default 16, below the lights)")
    p.set_defaults(func=lambda a: measure(a.config, a.out, sampling=a.sampling, seed=a.seed, time_scale=a.time_scale,
                                          dry_run=a.dry_run, progress=not a.quiet, as_json=a.json,
                                          postprocess=a.postprocess, compress=a.compress, components=a.components,
                                          calibration_first=a.calibration_first, view_sampling=a.view_sampling,
                                          light_sampling=a.light_sampling, pairs=a.pairs))
    r = subparsers.add_parser("resume", help="continue an interrupted or paused run")
    r.add_argument("run", help="run directory")
    r.add_argument("--config", help="refuse unless this config equals the run's")
    r.add_argument("--time-scale", type=float, help="simulated rig: time scale")
    r.add_argument("--keep-faults", action="store_true", help="simulated rig: keep the sim.faults plan")
    r.add_argument("--postprocess", action="store_true",
                   help="stream the postprocessing too (implied for a run measured with --postprocess)")
    r.add_argument("--retake-flagged", action="store_true",
                   help="measure again the frames the capture-time shot check flagged (new files; the old stay)")
    r.set_defaults(func=lambda a: resume(a.run, config_path=a.config, time_scale=a.time_scale,
                                         keep_faults=a.keep_faults, progress=not a.quiet, postprocess=a.postprocess,
                                         retake_flagged=a.retake_flagged))
    s = subparsers.add_parser("status", help="progress and faults of a run")
    s.add_argument("run", help="run directory")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=_status_cmd)


def _status_cmd(args) -> int:
    d = run_status(args.run)
    if args.json:
        print(json.dumps(d, indent=1))
        return 0
    print(f"{d['run_dir']}: {d['done']}/{d['total']} frames, {d['missing']} missing, "
          f"{len(d['faults'])} faults, {d['n_resumes']} resumes, exit status {d['exit_status'] or 'none (running or crashed)'}")
    if d["problem"]:
        print(f"  cannot resume: {d['problem']}")
    if d["first_missing"]:
        print(f"  resume starts at shot {d['first_missing'][0]} bracket {d['first_missing'][1]}")
    for f in d["faults"][-5:]:
        print(f"  fault at shot {f['shot']}: {f['message']}")
    if d["flagged"]:
        print(f"  {len(d['flagged'])} frame(s) flagged by the shot check; measure them again with: "
              f"btfrig resume {d['run_dir']} --retake-flagged")
    if d["bad_files"]:
        print(f"  files failing verification: {', '.join(d['bad_files'][:10])}")
    return 0
