"""Postprocessing streamed into a measurement: ``btfrig measure CONFIG --out RUN --postprocess``.

A *follower* process tails ``RUN/journal.jsonl`` while the rig measures. As soon as every
frame of the calibration shots is verified (the plan takes them first:
``prepare_plan(calibration_first=True)``) it calibrates (:func:`prepare_calibration`), then
hands every sample shot whose frames are all verified (the file exists with its sha256) to
single-threaded worker processes, one per core, under ``SCHED_IDLE`` (they run only on cores
the rig leaves idle, and on all of them once it has finished), which write the shot's chunk
into a resumable stack. On a simulated rig the workers and the follower keep the measuring
process's priority instead: there the rig's "exposure and transfer" are the simulator's renders on
this host's cores, which a real rig's camera does not take, so the stream shares the cores with
them rather than waiting for them (:func:`worker_policy`). When the run's ``stop`` record says
``success`` the follower writes the stack's tables and swaps it in as ``RUN/normtextures.zarr`` with
``RUN/postprocess.json``, the same way ``btfrig postprocess`` does
(:func:`~btfrig.postprocess.pipeline.finish_stack`, :func:`~btfrig.postprocess.pipeline.install_stack`),
then, with ``--compress METHOD``, writes ``RUN/sample.btfz``.

State on disk (``RUN/.stream/``)::

    normtextures.zarr   the stack being filled (chunks only; complete=false)
    state.json          what the stack was created for (resolution, dtype, shape)
    done.jsonl          one line per processed shot, appended after its chunk is written:
                        shot, view/light index, the sha256 of each frame it used, directions, ok, info

Crash contract: a SIGKILL of the measuring process ends the follower and its workers too (each
polls its parent); ``btfrig resume RUN`` starts a new follower that trusts ``done.jsonl`` only
for shots whose frames still have the sha256 it names (a retaken frame is processed again),
so the installed stack equals one postprocessed after the run. A chunk written without its
``done.jsonl`` line is simply written again.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import logging
import multiprocessing
import os
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np

from btfrig.errors import BtfrigError
from btfrig.fileio import atomic_write_bytes, fsync_dir, sha256_file

log = logging.getLogger(__name__)

__all__ = ["STREAM_DIR", "BTF_NAME", "StreamError", "JournalTail", "follow", "start_follower", "stream_pending",
           "worker_policy", "CALIBRATION_ROLES"]

STREAM_DIR = ".stream"
BTF_NAME = "sample.btfz"
CALIBRATION_ROLES = ("dark", "white", "chart", "geocal")


class StreamError(BtfrigError):
    """The stream could not finish (the message is one line)."""


# -- the journal, read as it grows ---------------------------------------------------------------
class JournalTail:
    """Incremental reader of ``RUN/journal.jsonl``: verified frames, plan, brackets, the last stop.

    Mirrors :class:`btfrig.runformat.Run`'s rules: a frame is verified when its file exists with
    the recorded sha256, the last verified record of a key wins, a ``fault`` with ``superseded``
    unverifies frames. Only whole lines are read; each frame file is hashed once.
    """

    def __init__(self, run_dir):
        self.path = Path(run_dir).resolve()
        self._fh = open(self.path / "journal.jsonl", "rb")  # noqa: SIM115 - held for the follower's life
        self._rest = b""
        self.verified: dict = {}  # (shot, bracket) -> record with "path"
        self.plan: list | None = None
        self.n_brackets: int | None = None
        self.stop: dict | None = None  # the last stop record after the last start/resume
        self.changed: set = set()  # shots whose frames changed since the caller last cleared this

    def poll(self) -> bool:
        """Read what was appended; True if anything was."""
        data = self._fh.read()
        if not data:
            return False
        data = self._rest + data
        lines = data.split(b"\n")
        self._rest = lines.pop()
        for line in lines:
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # a line cut by a crash, repaired by resume: the resumed process writes it again
            self._apply(rec)
        return bool(lines)

    def _apply(self, r: dict) -> None:
        t = r.get("type")
        if t == "plan":
            self.plan = r.get("shots") or []
        elif t == "exposure":
            self.n_brackets = len(r.get("exposures") or [None])
        elif t in ("start", "resume"):
            self.stop = None
        elif t == "stop":
            self.stop = r
        elif t == "fault" and isinstance(r.get("superseded"), list):
            for k in r["superseded"]:
                if isinstance(k, list) and len(k) == 2 and self.verified.pop((k[0], k[1]), None) is not None:
                    self.changed.add(k[0])
        elif t == "shot" and "file" in r and "shot" in r:
            rel = Path(r["file"])
            p = (self.path / rel).resolve()
            if rel.is_absolute() or ".." in rel.parts or not p.is_relative_to(self.path):
                return  # read_run refuses such a run; the final check says so
            try:
                ok = sha256_file(p) == r.get("sha256")
            except OSError:
                ok = False
            if ok:
                self.verified[(r["shot"], r.get("bracket_index", 0))] = {**r, "path": str(self.path / rel)}
                self.changed.add(r["shot"])

    def frames(self, shot: int) -> list[dict] | None:
        """The verified frames of ``shot`` sorted by bracket, or None while any is missing."""
        if self.n_brackets is None:
            return None
        fr = [self.verified.get((shot, b)) for b in range(self.n_brackets)]
        return None if any(f is None for f in fr) else [f for f in fr if f is not None]

    def close(self) -> None:
        self._fh.close()


def _signature(frames) -> list:
    return [[int(f.get("bracket_index", 0)), f["sha256"]] for f in frames]


def _calibration_signature(run) -> dict:
    return {f"{r['shot']}/{r.get('bracket_index', 0)}": r["sha256"] for r in run.shots()
            if r.get("role") in CALIBRATION_ROLES}


# -- worker processes ---------------------------------------------------------------------------
_W: dict = {}


def _watch_parent(ppid: int) -> None:
    while True:
        if os.getppid() != ppid:
            os._exit(1)  # our parent died (SIGKILL included): nothing of ours may outlive it
        time.sleep(0.5)


#: Thread pools a worker must not start: it is one of ``n`` single-threaded processes, and a BLAS pool's
#: spinning threads would take cycles from the rig (set in the follower, so spawned workers inherit it).
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def yield_to_rig() -> str:
    """Put every thread of this process under ``SCHED_IDLE`` (it runs only on a core nothing else wants).

    Linux keeps the policy per thread, so each of ``/proc/self/task`` is set. Where ``SCHED_IDLE``
    is refused or absent, each thread gets nice 19. Threads started later inherit the policy of the
    thread that starts them. Returns the policy applied: ``"idle"`` or ``"nice 19"``.
    """
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
        return "idle"
    except (AttributeError, OSError):
        for tid in tids:
            try:
                os.setpriority(os.PRIO_PROCESS, tid, 19)
            except OSError:
                pass
        return "nice 19"


def worker_policy(simulated_rig: bool) -> str:
    """How the stream's workers are scheduled: ``"idle"`` on a real rig (:func:`yield_to_rig`: the rig's own
    process comes first), ``"share"`` on a simulated one (the measuring process's priority: the simulator's
    renders stand in for the camera's exposure and transfer, which cost a real rig's host no CPU; yielding to
    them would leave the stream a backlog of most of the run at the last frame)."""
    return "share" if simulated_rig else "idle"


def _init_worker(partial: str, ppid: int, policy: str = "idle") -> None:
    """Start a worker before the calibration exists: its imports (seconds) overlap the calibration shots."""
    threading.Thread(target=_watch_parent, args=(ppid,), daemon=True).start()
    import cv2

    cv2.setNumThreads(1)
    import btfrig.postprocess.pipeline  # noqa: F401 - warm the imports
    import btfrig.stackformat  # noqa: F401

    if policy == "idle":
        yield_to_rig()  # after the imports: every thread they started is covered
    _W.update(partial=partial)


def _load_calibration(path: str, token: str):
    """The calibration pickled by this run's follower (``RUN/.stream/calibration-N.pkl``), loaded once."""
    import pickle

    if _W.get("token") != token:
        with open(path, "rb") as f:
            _W["cal"] = pickle.load(f)  # noqa: S301 - written by our own follower into the run directory
        _W["token"] = token
    return _W["cal"]


def _work(shot: dict, cal_path: str, token: str):
    from btfrig.postprocess.pipeline import process_sample_shot
    from btfrig.stackformat import open_stack

    cal = _load_calibration(cal_path, token)
    want = {} if cal.settings.get("noise", True) else None
    tex, valid, vd, ld, ok, info = process_sample_shot(shot, cal, resolution=int(cal.settings["resolution"]),
                                                       noise_out=want)
    v, l = int(shot["view_index"]), int(shot["light_index"])
    st = open_stack(_W["partial"], mode="r+")
    noise = None if want is None or not st.has_noise else want.get("noise", np.zeros_like(tex))
    st.write_shot_chunks(v, l, tex, valid, noise)  # refuses NaN/Inf texels
    return v, l, np.asarray(vd, float).tolist(), np.asarray(ld, float).tolist(), bool(ok), info


# -- the follower -------------------------------------------------------------------------------
class _State:
    """``RUN/.stream``: the partial stack and its record of done shots."""

    def __init__(self, run, settings: dict):
        from btfrig.stackformat import create_stack, open_stack

        self.dir = run.path / STREAM_DIR
        self.stack_path = self.dir / "normtextures.zarr"
        self.done_path = self.dir / "done.jsonl"
        vd, ld = run.sampling.view_dirs, run.sampling.light_dirs
        res = int(settings["resolution"])
        want = {"resolution": res, "dtype": str(settings["dtype"]), "views": len(vd), "lights": len(ld),
                "run_id": run.start.get("run_id")}
        self.done: dict = {}
        try:
            ok = json.loads((self.dir / "state.json").read_text()) == want
            open_stack(self.stack_path, mode="r+")
        except (OSError, ValueError, BtfrigError):
            ok = False
        if not ok:  # nothing resumable (first start, a different setting, a stack killed while created)
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir.mkdir()
            create_stack(self.stack_path, nominal_view_dir=vd, nominal_light_dir=ld, resolution=res,
                         dtype=settings["dtype"], pixels_per_mm=res / (run.holder.opening_size * 1000),
                         colour_space="linear sRGB (D65)", noise=bool(settings.get("noise", True)),
                         provenance={"run": str(run.path), "run_id": run.start.get("run_id"),
                                     "software": "btfrig.postprocess"})
            atomic_write_bytes(self.dir / "state.json", json.dumps(want).encode())
            fsync_dir(run.path)
        else:
            self._read_done()
        self._fh = open(self.done_path, "ab")  # noqa: SIM115

    def _read_done(self) -> None:
        try:
            lines = self.done_path.read_bytes().split(b"\n")
        except FileNotFoundError:
            return
        for line in lines:
            try:
                d = json.loads(line)
            except ValueError:
                continue  # the last line, cut by a kill
            self.done[int(d["shot"])] = d

    def record(self, shot: int, frames, result) -> None:
        v, l, vd, ld, ok, info = result
        d = {"shot": shot, "view_index": v, "light_index": l, "frames": _signature(frames), "view_dir": vd,
             "light_dir": ld, "ok": ok, "info": info}
        from btfrig.postprocess.pipeline import jsonable

        self._fh.write(json.dumps(d, default=jsonable).encode() + b"\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.done[shot] = json.loads(json.dumps(d, default=jsonable))

    def save_calibration(self, cal) -> tuple[str, str]:
        """Pickle ``cal`` for the workers; returns (path, token)."""
        import pickle

        self._n_cal = getattr(self, "_n_cal", 0) + 1
        path = self.dir / f"calibration-{self._n_cal}.pkl"
        atomic_write_bytes(path, pickle.dumps(cal, protocol=pickle.HIGHEST_PROTOCOL))
        return str(path), f"{os.getpid()}-{self._n_cal}"

    def use_calibration(self, signature: dict) -> None:
        """Shots done with other calibration frames (one retaken since) are processed again."""
        path = self.dir / "calibration.json"
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = None
        if old is not None and old != signature:
            log.warning("stream: the calibration frames changed since the last start; every shot is processed again")
            self.reset()
        if old != signature:
            atomic_write_bytes(path, json.dumps(signature).encode())

    def reset(self) -> None:
        """Forget every done shot (the calibration changed: every shot is processed again)."""
        self._fh.close()
        self.done.clear()
        self.done_path.unlink(missing_ok=True)
        self._fh = open(self.done_path, "ab")  # noqa: SIM115

    def close(self) -> None:
        self._fh.close()


def _calibrate(run, settings):
    from btfrig.postprocess.calibrate import prepare_calibration
    from btfrig.postprocess.camcal import load_camera

    from btfrig.rig.kinematics import PosePrior

    # grazing views register from the commanded pose, as `btfrig postprocess` does
    cal = prepare_calibration(run, settings=settings, out_dir=run.path,
                              pose_prior=PosePrior.from_config(run.config_data))
    cam_file = run.path / "camera_calibration.json"
    if cam_file.exists() and cal.camera is not None and cal.camera.source != "config":
        # what a postprocess after the run reads back: the same numbers (JSON round-trips float64)
        cal.camera = load_camera(cam_file)
    return cal


def follow(run_dir, *, compress: str | None = None, components: int | None = None, workers: int | None = None,
           parent_pid: int | None = None, done_event=None, poll_s: float = 0.2, progress: bool = True,
           stream=None, simulated_rig: bool = False) -> int:
    """Tail ``run_dir``'s journal and postprocess it as it is measured (module docstring).

    Parameters
    ----------
    compress : str, optional
        Codec (``btfrig.compress.codecs.BTF_ENCODING_METHODS``) of ``RUN/sample.btfz`` written after the stack.
    components : int, optional
        Its components (default 16, at most lights - 1 so that it compresses).
    workers : int, optional
        Worker processes (default: ``postprocess.workers`` when above 1, else one per core). Each is
        single-threaded and runs under ``SCHED_IDLE`` (:func:`yield_to_rig`), or, with ``simulated_rig``,
        at the caller's priority (:func:`worker_policy`).
    parent_pid : int, optional
        Exit as soon as this process (the measurement) is gone.
    done_event : multiprocessing.Event, optional
        Set by the measuring process when its engine has returned.

    Returns
    -------
    int
        0: stack (and file) installed; 3: the run ended unfinished (resume it); 1: failed.
    """
    from btfrig.postprocess.pipeline import resolve_settings
    from btfrig.runformat import read_run

    stream = sys.stderr if stream is None else stream
    run_dir = Path(run_dir).resolve()
    if parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    tail = JournalTail(run_dir)
    run = None
    while tail.plan is None:  # start and plan are written before the follower starts; be safe anyway
        tail.poll()
        if tail.plan is None:
            time.sleep(poll_s)
    run = read_run(run_dir, verify=False)
    settings = resolve_settings(run.config_data)
    state = _State(run, settings)
    # Every core: on a real rig the workers run under SCHED_IDLE, so they take only what the rig leaves, and
    # when the rig has finished they all work on the shots left (a simulated rig: worker_policy).
    n_workers = max(1, int(workers or (settings["workers"] if int(settings["workers"]) > 1 else os.cpu_count() or 1)))
    calib_shots = {int(s["shot"]) for s in tail.plan if s.get("role") in CALIBRATION_ROLES}
    sample = {int(s["shot"]): s for s in tail.plan if s.get("role") == "sample" and s.get("view_index") is not None}
    cal = cal_sig = cal_ref = None
    ctx = multiprocessing.get_context("spawn")  # never fork the measuring, threaded process
    os.environ.update(SINGLE_THREAD_ENV)  # inherited by the spawned workers
    pool = cf.ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                                  initargs=(str(state.stack_path), os.getpid(), worker_policy(simulated_rig)))
    for _ in range(n_workers):  # start them now, while the calibration shots are taken
        pool.submit(int, 0)
    pending: dict = {}  # future -> (shot, frames)
    candidates: set = set()  # sample shots whose frames changed since they were last looked at
    t_last = time.monotonic()

    def ended() -> bool:
        return tail.stop is not None or (done_event is not None and done_event.is_set())

    try:
        while True:
            tail.poll()
            if cal is None and tail.n_brackets is not None and (
                    all(tail.frames(s) is not None for s in calib_shots) or ended()):
                run = read_run(run_dir)
                cal, cal_sig = _calibrate(run, settings), _calibration_signature(run)
                state.use_calibration(cal_sig)
                cal_ref = state.save_calibration(cal)
                log.info("stream: calibrated; %d worker(s)", n_workers)
            candidates |= tail.changed & sample.keys()
            tail.changed.clear()
            if cal_ref is not None:
                busy = {s for s, _ in pending.values()}
                for s in sorted(candidates - busy):
                    if len(pending) >= 2 * n_workers:
                        break
                    candidates.discard(s)
                    fr = tail.frames(s)
                    if fr is None:
                        continue
                    d = state.done.get(s)
                    if d is not None and d["frames"] == _signature(fr):
                        continue
                    pending[pool.submit(_work, _shot_dict(sample[s], fr), *cal_ref)] = (s, fr)
            if pending:
                finished, _ = cf.wait(list(pending), timeout=poll_s, return_when=cf.FIRST_COMPLETED)
                for f in finished:
                    s, fr = pending.pop(f)
                    state.record(s, fr, f.result())
            else:
                time.sleep(poll_s)
            if progress and time.monotonic() - t_last > 10:
                t_last = time.monotonic()
                print(f"stream: {len(state.done)}/{len(sample)} shots postprocessed", file=stream, flush=True)
            if ended() and not pending:
                tail.poll()
                if tail.stop is None or tail.stop.get("exit_status") != "success":
                    if done_event is not None and not done_event.is_set():
                        continue
                    print(f"btfrig: stream: the run ended unfinished; {len(state.done)}/{len(sample)} shots "
                          f"postprocessed; btfrig resume {run_dir} continues both", file=stream)
                    return 3
                if candidates and cal_ref is not None:
                    continue  # the last shots are still to be submitted
                return _finish(run_dir, tail, state, settings, cal, cal_sig, cal_ref, pool,
                               compress=compress, components=components, stream=stream)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        state.close()
        tail.close()


def _shot_dict(plan_entry: dict, frames: list[dict]) -> dict:
    """What :func:`btfrig.postprocess.calibrate.group_shots` makes of one shot."""
    f0 = frames[0]
    return {**plan_entry, "shot": int(plan_entry["shot"]), "role": f0.get("role", plan_entry.get("role")),
            "view_index": f0.get("view_index", plan_entry.get("view_index")),
            "light_index": f0.get("light_index", plan_entry.get("light_index")), "frames": frames}


def _finish(run_dir, tail, state, settings, cal, cal_sig, cal_ref, pool, *, compress, components, stream) -> int:
    """The run is complete: check against the final run, finish and install the stack, compress."""
    from btfrig.postprocess.calibrate import group_shots
    from btfrig.postprocess.pipeline import finish_stack, install_stack, summary_path
    from btfrig.runformat import read_run
    from btfrig.stackformat import check_stack_output, open_stack

    t0 = time.perf_counter()
    run = read_run(run_dir)
    if cal is None or _calibration_signature(run) != cal_sig:  # a calibration frame was retaken after we calibrated
        if cal is not None:
            log.warning("stream: calibration frames changed; processing every shot again")
        cal = _calibrate(run, settings)
        state.reset()
        state.use_calibration(_calibration_signature(run))
        cal_ref = state.save_calibration(cal)
    shots = [s for s in group_shots(run, "sample") if s.get("view_index") is not None]
    todo = [s for s in shots if s["shot"] not in state.done
            or state.done[s["shot"]]["frames"] != _signature(s["frames"])]
    # frames the follower has not seen verified (partial brackets, a changed calibration): as postprocess would
    futs = [pool.submit(_work, s, *cal_ref) for s in todo]
    for s, f in zip(todo, futs):
        state.record(s["shot"], s["frames"], f.result())
    out = run.path / "normtextures.zarr"
    replacing = check_stack_output(out)
    stack = open_stack(state.stack_path, mode="r+")
    flags = list(cal.summary["flags"]) + [{"file": f, "role": "?", "reason": "file missing or failed its sha256 check"}
                                          for f in run.status().bad_files]
    results = []
    for s in shots:
        d = state.done[s["shot"]]
        results.append((d["view_index"], d["light_index"], np.asarray(d["view_dir"], float),
                        np.asarray(d["light_dir"], float), d["ok"], d["info"], None))
    summary, shot_ok = finish_stack(run, stack, results, cal, flags, settings, out, t_cal=0.0, t_start=t0)
    summary["stream"] = True
    install_stack(run, out, state.stack_path, summary, shot_ok, replacing=replacing)
    state.close()
    shutil.rmtree(state.dir, ignore_errors=True)
    c = summary["counts"]
    print(f"btfrig: stream: {out} ({c['ok']} ok, {c['flagged']} flagged, {c['missing']} missing); "
          f"summary {summary_path(out)}", file=stream, flush=True)
    if compress:
        _compress(out, run.path / BTF_NAME, method=compress, components=components, stream=stream)
    return 0


def _compress(stack_path, out, *, method: str, components: int | None, stream) -> None:
    from btfrig.compress.btfstream import compress_to_btf
    from btfrig.stackformat import open_stack

    stack = open_stack(stack_path)
    n_lights = stack.shape[1]
    k = int(components) if components else max(1, min(16, n_lights - 1))
    t0 = time.perf_counter()
    compress_to_btf(stack, out, method=method, attrs=stack.attrs, components=k)  # pvpca: one view slot at a time
    print(f"btfrig: stream: {out}: {method}, {k} components, {out.stat().st_size} bytes, "
          f"{time.perf_counter() - t0:.1f} s", file=stream, flush=True)


def stream_pending(run_dir, *, compress: str | None = None) -> bool:
    """Whether the stream of ``run_dir`` has work left (no installed stack, or no BTF file asked for)."""
    run_dir = Path(run_dir)
    if (run_dir / STREAM_DIR).exists() or not (run_dir / "normtextures.zarr").exists():
        return True
    return bool(compress) and not (run_dir / BTF_NAME).exists()


def _follower_main(run_dir, opts, parent_pid, done_event, rc_value):
    if worker_policy(opts.get("simulated_rig", False)) == "idle":
        try:
            os.nice(5)  # the measurement's own process comes first
        except OSError:
            pass
    try:
        rc_value.value = follow(run_dir, parent_pid=parent_pid, done_event=done_event, **opts)
    except BtfrigError as exc:
        print(f"btfrig: stream: {exc}", file=sys.stderr, flush=True)
        rc_value.value = 1
    except Exception as exc:  # noqa: BLE001 - one line for the operator
        log.debug("stream failed", exc_info=True)
        print(f"btfrig: stream: failed: {type(exc).__name__}: {exc}; the measurement is kept: "
              f"btfrig resume {run_dir} runs the stream again", file=sys.stderr, flush=True)
        rc_value.value = 1


class Follower:
    """The follower process of one measuring process: :meth:`wait` after the engine returns."""

    def __init__(self, run_dir, **opts):
        ctx = multiprocessing.get_context("spawn")
        self.run_dir = run_dir
        self.done = ctx.Event()
        self.rc = ctx.Value("i", 1)
        self.proc = ctx.Process(target=_follower_main, args=(str(run_dir), opts, os.getpid(), self.done, self.rc),
                                name="btfrig-stream", daemon=False)
        self.proc.start()

    def wait(self) -> int:
        """Tell the follower the engine has returned, wait for it; its exit code (0, 1, 3)."""
        self.done.set()
        self.proc.join()
        if self.proc.exitcode != 0:
            print(f"btfrig: stream: the follower process died (exit {self.proc.exitcode}); "
                  f"btfrig resume {self.run_dir} runs the stream again", file=sys.stderr, flush=True)
            return 1
        return int(self.rc.value)


def start_follower(run_dir, *, compress=None, components=None, progress=True, simulated_rig=False) -> Follower:
    """Start the follower of ``run_dir`` in its own process (it dies with this one); ``simulated_rig``: every
    device of the run's rig is simulated (:func:`worker_policy`)."""
    return Follower(run_dir, compress=compress, components=components, progress=progress,
                    simulated_rig=bool(simulated_rig))
