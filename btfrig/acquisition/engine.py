"""The run engine: executes a plan's steps on a station, journals every frame, always cleans up.

State machine (after bluesky's RunEngine)::

    idle --run()--> running --(all steps)--------------------> idle  stop: success
                       |--(device fault, retries exhausted)--> paused -> idle  stop: paused
                       |--(SIGINT / SIGTERM)-----------------> aborting -> idle  stop: aborted
                       '--(unexpected exception)-------------> aborting -> idle  stop: error

Whatever happens, the cleanup runs: axes stopped (on abort/error), the pending camera
download finished and journaled if it succeeded, lamp off, servo torque per
``acquisition.torque_off_at_end``, and the ``stop`` record written. A ``paused`` run is
continued by ``btfrig resume RUN`` (:mod:`btfrig.acquisition.cli`).

Overlap: a capture returns once the exposure is over (trigger latency + exposure, on the
rig's clock); the download then continues while the next move runs, and the frame's
``shot`` record is written when the download has finished, the file is renamed into place
and it parses as a TIFF/DNG. The camera is single-buffered: a capture waits for the
previous download. A camera array (the dome) takes a ``capture_group`` step: every camera of the
group triggered at once under one lamp, their downloads overlapping the next lamp switch
(:mod:`btfrig.acquisition.parallel` has the time model).

Faults no device reports (an open-loop axis that lost steps): an injected ``shot_check``
(:class:`ShotCheck`; the program wires the holder-marker pose check of
:mod:`btfrig.postprocess.posecheck`, the engine imports no postprocessing) looks at every
``acquisition.pose_check.every_n``-th lit frame, and at the last lit frame before the target,
the lamp or the run ends. A failed check journals a ``pose`` fault naming the shot, the
commanded and measured view directions, the error and the frames taken since the last good
check (``superseded``: :mod:`btfrig.runformat` no longer counts them as taken). The engine
then re-homes the open-loop axes (``station.home_open_loop()``), retakes those frames (new
files, ``retake`` in their records; the last record of a frame wins) and checks again; when
nothing can be re-homed or the check fails again the run pauses, and ``resume`` retakes them.

Shot check (:mod:`btfrig.acquisition.shotcheck`): an injected ``quality_check`` judges every
downloaded lit sample frame before its ``shot`` record is written (lamp level, sharpness, markers,
pose), while the camera is idle anyway. A ``bad`` frame is journaled with its verdict (``check``,
outcome ``retaken``; the file is kept) and taken again at once under a new name (``check_retake``
counts), at most ``acquisition.shot_check.max_retakes`` times (once when only the pose failed: the
pose path below, re-homing, takes over). A frame still bad after that is journaled with outcome
``flagged`` and a ``shot_check`` fault; ``btfrig resume RUN --retake-flagged`` measures the flagged
frames again.

Documents (after bluesky's RunEngine): the engine writes nothing and prints nothing itself. Every
journal record (``shot``, ``fault``, ``pause``, ``exposure``, ``stop``) and a ``progress`` document
after each step go to its subscribers (:meth:`Engine.subscribe`): the journal
(:meth:`btfrig.runformat.RunWriter.record`) and the progress line (:class:`ProgressPrinter`), wired by
:func:`btfrig.assemble.make_engine`. The engine waits on the rig's :class:`btfrig.clock.Clock` and
never learns whether the rig is simulated.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol

from btfrig.clock import Clock, WallClock
from btfrig.progress import format_eta
from btfrig.fileio import sha256_file
from btfrig.runformat import ExposureSetting, PlanShot, RunWriter, ShotRecord, StopRecord, is_disk_full
from btfrig.rig.device import DeviceError, DeviceTimeout

log = logging.getLogger(__name__)

__all__ = ["Engine", "RigHandles", "PauseRun", "ShotCheck", "EXIT_CODES", "ProgressPrinter", "Subscriber",
           "format_progress"]

#: An engine subscriber: ``fn(name, doc)`` (see :meth:`Engine.subscribe`).
Subscriber = Callable[[str, Mapping[str, Any]], None]

#: Process exit codes by exit status (SIGINT/SIGTERM use 130/143).
EXIT_CODES = {"success": 0, "error": 1, "paused": 3, "aborted": 130}


class PauseRun(Exception):
    """A fault the operator must fix; the run stops with exit status ``paused``."""

    def __init__(self, message: str, *, device: str = "", kind: str = "fault", shot: int | None = None):
        super().__init__(message)
        self.message, self.device, self.kind, self.shot = message, device, kind, shot


class ShotCheck(Protocol):
    """What the engine asks of a frame it has journaled: ``check(path, view_dir) -> result``.

    ``result`` has ``status`` (``"ok"``, ``"failed"`` or ``"unknown"``: no verdict, never an
    alarm), ``error_deg`` and ``as_dict()`` (JSON-ready fields for the journal, with
    ``commanded_view_dir`` and ``measured_view_dir``), as
    :class:`btfrig.postprocess.posecheck.PoseCheck` has.
    """

    def __call__(self, path, view_dir): ...


class _Abort(BaseException):
    """Raised inside the engine when SIGINT/SIGTERM arrived."""


@dataclass
class RigHandles:
    """What the engine drives, as the composition root (:mod:`btfrig.assemble`) wired it.

    ``clock`` is the rig's :class:`btfrig.clock.Clock` (settle and exposure waits, the trigger/download
    hand-off, timeouts scaled by its ``time_scale``; a ``virtual`` clock's trigger times are journaled as
    ``sim_time_s``); ``set_target(name)`` puts a target in the holder (the operator, or the simulated rig);
    ``trigger_latency_s`` is how long after the trigger the exposure starts (rig seconds); ``close()``
    releases everything."""

    station: Any
    camera: Any
    set_target: Callable[[str], None]
    clock: Clock = field(default_factory=WallClock)
    trigger_latency_s: float = 0.0
    close: Callable[[], None] = lambda: None


def _fault_kind(exc: BaseException) -> str:
    """The journal's fault ``kind`` of ``exc``: the ``kind`` class attribute of the DeviceError family
    (``timeout``, ``device_fault``, ``capture_failed``, ``disk_full``, ``limit``, ``device_error``);
    ``"device_error"`` for anything else."""
    kind = getattr(exc, "kind", None)
    return kind if isinstance(kind, str) and kind else "device_error"


def _check_frame(path) -> None:
    """Raise ValueError unless ``path`` parses as a TIFF/DNG with image data."""
    import tifffile

    with tifffile.TiffFile(str(path)) as tif:
        page = tif.pages[0]
        if not page.shape or page.dataoffsets[0] + sum(page.databytecounts) > path.stat().st_size:
            raise ValueError("truncated image data")


@dataclass
class _Pending:
    shot: PlanShot
    bracket_index: int
    exposure: ExposureSetting
    status: Any
    file: str
    commanded: dict | None
    readback: dict | None
    attempt: int = 0
    sim_time_s: float | None = None  # trigger time on a virtual clock (the simulated rig only)
    retake: int = 0  # > 0: a retake of a superseded frame (after a failed pose check)
    check_retake: int = 0  # > 0: the k-th retake of a frame the shot check found bad
    group_axis: str | None = None  # a frame of a capture group: the camera-selector axis (its retakes go together)


@dataclass
class Engine:
    """Execute steps for one run.

    Parameters
    ----------
    writer : btfrig.runformat.RunWriter
    shots : list of dict
        The plan's shots by shot number (``shots[i]["shot"] == i``).
    exposures : list of dict
        ``{"exposure_s", "gain"}`` per bracket index.
    rig : RigHandles
    acq : dict
        The ``acquisition`` config section (retries, tolerance, torque policy, progress).
    total_frames, done_frames : int
        For the progress line (frames already verified count as done).
    settle_for : callable
        ``settle_for(prev_positions, positions) -> seconds`` after a move (rig clock).
    shot_check : ShotCheck, optional
        Checks lit frames (module docstring); ``acq["pose_check"]["every_n"]`` sets how often.
    superseded : set of (shot, bracket_index)
        Frames a pose fault superseded before this process (``resume``), or flagged frames
        (``resume --retake-flagged``): taken again as retakes.
    quality_check : callable, optional
        :class:`btfrig.acquisition.shotcheck.ShotChecker`: judges lit sample frames before they are
        journaled (module docstring); ``acq["shot_check"]["max_retakes"]`` bounds the retakes.
    shot_exposures : list, optional
        Per shot number, that shot's ``{"exposure_s", "gain"}`` list (None: ``exposures``), from the
        ``exposure`` decision's ``per_shot`` (``acquisition.exposure.strategy: per-configuration``).
    subscribers : list of callable
        ``fn(name, doc)`` for every document (:meth:`subscribe`); without the journal's subscriber
        nothing is journaled.
    """

    writer: RunWriter  # the frames' run directory (``writer.run_dir``); records go to subscribers
    shots: list[PlanShot]
    exposures: list[ExposureSetting]
    rig: RigHandles
    acq: dict
    total_frames: int = 0
    done_frames: int = 0
    settle_for: Callable = lambda prev, pos: 0.0
    shot_check: Callable | None = None
    superseded: set = field(default_factory=set)
    quality_check: Callable | None = None
    shot_exposures: list | None = None
    state: str = "idle"
    _prev_pos: dict | None = None
    _pending: _Pending | None = None
    _pos: dict | None = None
    _readback: dict | None = None
    _lamp: bool | None = None
    _target: str | None = None
    _abort_sig: int | None = None
    _t0: float = 0.0
    _n0: int = 0
    subscribers: list = field(default_factory=list)
    _stopped: bool = False
    exit_status: str | None = None
    message: str = ""
    _old_handlers: dict = field(default_factory=dict)
    _window: list = field(default_factory=list)  # lit frames (shot, bracket, file) since the last good check
    _unchecked: int = 0  # frames of the window not yet checked
    _retaking: bool = False
    _last_file: str | None = None  # the frame journaled last
    pose_checks: dict = field(default_factory=lambda: {"ok": 0, "failed": 0, "unknown": 0})
    _group: list = field(default_factory=list)  # frames of a parallel capture still downloading (_Pending)
    shot_checks: dict = field(default_factory=lambda: {"ok": 0, "unknown": 0, "bad": 0, "retaken": 0, "flagged": 0})
    _pose_cache: dict = field(default_factory=dict)  # frame file -> the quality check's pose result
    _group_bad: list | None = None  # while a capture group is journaled: its bad frames, retaken together

    # -- documents ---------------------------------------------------------------------------
    def subscribe(self, fn: Subscriber) -> Subscriber:
        """Send every document to ``fn(name, doc)`` from now on (bluesky's ``RunEngine.subscribe``).

        Names: the journal record types (``shot``, ``fault``, ``pause``, ``exposure``, ``stop``; ``doc`` is the
        record's fields, :mod:`btfrig.runformat`'s TypedDicts) and ``progress``
        (:class:`btfrig.runformat.ProgressDoc`). Subscribers run in order, synchronously: a record is on disk
        when the engine goes on (the crash contract), and a subscriber's exception is the engine's (a full
        disk pauses the run). Returns ``fn`` (for :meth:`unsubscribe`).
        """
        self.subscribers.append(fn)
        return fn

    def unsubscribe(self, fn: Subscriber) -> None:
        self.subscribers.remove(fn)

    def _emit(self, name: str, doc: Mapping[str, Any]) -> None:
        for fn in list(self.subscribers):
            fn(name, doc)

    def _record(self, type: str, **fields) -> None:  # noqa: A002 - the record field is named "type"
        """Emit a journal record's document (the journal subscriber appends it)."""
        self._emit(type, fields)

    # -- signals -----------------------------------------------------------------------------
    def _on_signal(self, signum, frame):
        self._abort_sig = signum
        self.state = "aborting"

    def _install_signals(self):
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def _restore_signals(self):
        for sig, h in self._old_handlers.items():
            signal.signal(sig, h)
        self._old_handlers.clear()

    def _signal_name(self) -> str:
        return signal.Signals(self._abort_sig).name if self._abort_sig is not None else "?"

    def _check_abort(self):
        if self._abort_sig is not None:
            raise _Abort()

    def _wait(self, status, timeout: float | None, what: str, *, advance: bool = False):
        """Wait for a Status in short slices so that a signal aborts promptly. ``advance``: the
        Status's worker waits passively on the simulated clock (a camera's transfer), so the
        engine's wait moves simulated time (``clock.idle`` of a virtual clock); drivers' workers move
        it themselves."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._check_abort()
            if status.done:
                return status.wait(0)
            if deadline is not None and time.monotonic() > deadline:
                raise DeviceTimeout(getattr(status, "device", "") or what, f"{what} not finished within {timeout:g} s")
            if advance and self.rig.clock.virtual:
                self.rig.clock.idle(0.002)
                continue
            try:
                return status.wait(0.05)
            except DeviceTimeout:
                pass  # either not done yet, or done with its own timeout: the loop's next turn tells

    # -- running -----------------------------------------------------------------------------
    def run(self, steps) -> str:
        """Execute ``steps`` (an iterable of :class:`btfrig.acquisition.plan.Step`); return the exit status.

        A generator plan receives each step's result as the value of its ``yield`` (the auto-exposure's
        ``exposure_limits`` step returns the camera's limits, :func:`btfrig.acquisition.exposure.auto_exposure_plan`).
        """
        self.state = "running"
        self._t0, self._n0 = time.monotonic(), self.done_frames
        self._install_signals()
        it = iter(steps)
        send = getattr(it, "send", None)  # a generator plan receives each step's result (``r = yield step``)
        result = None
        try:
            while True:
                try:
                    step = next(it) if send is None else send(result)
                except StopIteration:
                    break
                self._check_abort()
                result = getattr(self, f"_do_{step.kind}")(step.args)
                self._report_progress()
            self._finish_pending()
            self._close_window()
            self.exit_status = "success"
        except PauseRun as exc:
            self.state = "paused"
            self.exit_status = "paused"
            self.message = exc.message
            self._safe(self._finish_pending_quietly)
            self._append_unless_disk_full("pause", reason=exc.message, device=exc.device, kind=exc.kind,
                                          shot=exc.shot)
        except _Abort:
            self.exit_status = "aborted"
            self.message = f"aborted by signal {self._signal_name()}"
            self._safe(self.rig.station.stop_all)
            self._safe(self._finish_pending_quietly)
        except Exception as exc:  # noqa: BLE001 - every failure must still close the run
            if is_disk_full(exc):  # journal, frame or exposure file: nothing lost, the run is resumable
                self._pause_disk_full(exc)
                return "paused"  # (after the cleanup below)
            log.exception("run failed")
            self.exit_status = "error"
            self.message = f"{type(exc).__name__}: {exc}"
            self._safe(self.rig.station.stop_all)
            self._safe(self._finish_pending_quietly)
        finally:
            self._cleanup()
            self._restore_signals()
            self.state = "idle"
        self._report_progress(final=True)
        return self.exit_status or "error"

    def _pause_disk_full(self, exc):
        self.state = self.exit_status = "paused"
        self.message = f"disk full: {exc}"
        self._safe(self._finish_pending_quietly)
        self._append_unless_disk_full("pause", reason=self.message, device="", kind="disk_full", shot=None)

    def _append_unless_disk_full(self, type, **fields):  # noqa: A002
        """Journal a closing record; on a full disk the run ends without it (``resume`` needs none)."""
        try:
            self._record(type, **fields)
        except Exception as exc:  # noqa: BLE001
            if not is_disk_full(exc):
                raise
            log.info("%s record not written: %s", type, exc)

    def _safe(self, fn, *a):
        try:
            fn(*a)
        except Exception as exc:  # noqa: BLE001 - cleanup goes on
            log.warning("cleanup: %s failed: %s", getattr(fn, "__name__", fn), exc)

    def _cleanup(self):
        self._safe(self.rig.station.lamp_off)
        if self.acq.get("torque_off_at_end"):
            self._safe(self.rig.station.torque, False)
        rec: StopRecord = {"exit_status": self.exit_status, "message": self.message,
                           "frames_done": self.done_frames, "frames_total": self.total_frames}
        if self._abort_sig is not None:
            rec["signal"] = self._signal_name()
        if self.shot_check is not None:
            rec["pose_checks"] = dict(self.pose_checks)
        if self.quality_check is not None:
            rec["shot_checks"] = {**self.shot_checks, **getattr(self.quality_check, "summary", dict)()}
            if self.pose_checks["unknown"] and not (self.pose_checks["ok"] or self.pose_checks["failed"]):
                log.warning("pose check: none of %d checked frames gave a verdict (markers too few or too small "
                            "in the images): this run's poses are unverified", self.pose_checks["unknown"])
        self._append_unless_disk_full("stop", **rec)

    def exit_code(self) -> int:
        if self.exit_status == "aborted" and self._abort_sig == signal.SIGTERM:
            return 143
        return EXIT_CODES.get(self.exit_status or "error", 1)

    # -- steps -------------------------------------------------------------------------------
    def _do_set_target(self, a):
        if a["target"] == self._target:
            return
        self._finish_pending()
        self._close_window()
        self.rig.set_target(a["target"])
        self._target = a["target"]

    def _do_lamp(self, a):
        if a["on"] == self._lamp:
            return  # e.g. already on since the auto-exposure (a second ON would restart an HMI warm-up)
        self._finish_pending()
        self._close_window()
        if a["on"]:
            try:
                self._wait(self.rig.station.lamp_on(), None, "lamp warm-up")
            except DeviceError as exc:
                self._fault(exc, None)
                raise PauseRun(f"lamp: {exc}", device=exc.device, kind=_fault_kind(exc)) from exc
        else:
            self.rig.station.lamp_off()
        self._lamp = a["on"]

    def _do_move(self, a):
        self._move(a["positions"], a["shot"])

    def _do_settle(self, a):
        self.rig.clock.sleep(a["seconds"])

    def step(self, kind: str, **args):
        """Execute one step now and return its result."""
        self._check_abort()
        return getattr(self, f"_do_{kind}")(args)

    def _do_exposure_limits(self, a):
        """The camera's exposure limits ``(low_s, high_s)`` (``(1e-5, 60.0)`` when it states none)."""
        lim = getattr(self.rig.camera, "exposure_limits", None)
        return (lim.low, lim.high) if lim is not None else (1e-5, 60.0)

    def _do_test_capture(self, a):
        self.test_capture(self.shots[a["shot"]], a["exposure_s"], a["gain"], a["path"])

    def _do_exposure(self, a):
        """The auto-exposure's decision: journal it and take every later frame at its exposures (a shot's own
        where the decision has ``per_shot``)."""
        self._record("exposure", **a)
        self.exposures = list(a["exposures"])
        self.shot_exposures = a.get("per_shot")
        self.total_frames = sum(self.brackets_of(s["shot"]) for s in self.shots)

    def exposures_of(self, shot: int) -> list:
        """The exposures (``{"exposure_s", "gain"}``, shortest first) shot number ``shot`` is taken at."""
        per = self.shot_exposures
        if per is not None and 0 <= shot < len(per) and per[shot]:
            return list(per[shot])
        return self.exposures

    def brackets_of(self, shot: int) -> int:
        """How many exposures shot number ``shot`` takes (the plan's ``n_brackets``)."""
        return len(self.exposures_of(shot))

    def test_capture(self, shot: PlanShot, exposure_s: float, gain: float, path):
        """One synchronous test frame at ``shot``'s pose (auto-exposure), with capture retries."""
        self._finish_pending()
        if shot["positions"] is not None and shot["positions"] != self._pos:
            self._move(shot["positions"], shot["shot"])
            self.rig.clock.sleep(self._settle_for(shot["positions"]))
        for attempt in range(self.acq["capture_retries"] + 1):
            try:
                self._wait(self.rig.camera.capture(exposure_s, gain, path), 60.0 + 10 * exposure_s, "test capture",
                           advance=True)
                _check_frame(path)
                return
            except _Abort:
                raise
            except Exception as exc:  # noqa: BLE001
                if not isinstance(exc, DeviceError):
                    exc = DeviceError(getattr(self.rig.camera, "name", "camera"), f"bad test frame {path}: {exc}")
                last = attempt >= self.acq["capture_retries"] or _fault_kind(exc) == "disk_full"
                self._fault(exc, shot["shot"], retry=None if last else attempt + 1)
                if last:
                    raise PauseRun(f"{exc} (auto-exposure test shot)", device=exc.device, kind=_fault_kind(exc),
                                   shot=shot["shot"]) from exc

    def _do_checkpoint(self, a):
        pass  # every frame is journaled as it completes; nothing else to save

    def _do_capture(self, a):
        shot = self.shots[a["shot"]]
        self._finish_pending()  # may retry the previous frame, moving back to its pose
        if shot["positions"] is not None and shot["positions"] != self._pos:
            self._move(shot["positions"], shot["shot"])
            self.rig.clock.sleep(self._settle_for(shot["positions"]))
        self._capture(shot, a["bracket_index"], attempt=0)

    # -- parallel capture (a camera array: the dome) ---------------------------------------------
    def _do_capture_group(self, a):
        """Trigger the cameras of a capture group together under the selected lamp (one bracket).

        ``a``: ``shots`` (shot numbers), ``bracket_index``, ``axis`` (the camera selector; each shot's
        position on it names its camera) and ``positions`` (the group's pose without that axis). The
        downloads then run while the next group's lamp is selected, as one frame's download overlaps the
        next move; every frame is journaled, retried and pose-checked like a single capture. A camera
        backend without ``capture_group`` takes the frames one after the other.
        """
        shots = [self.shots[s] for s in a["shots"]]
        b, axis = a["bracket_index"], a["axis"]
        group = getattr(self.rig.camera, "capture_group", None)
        if group is None:
            for s in shots:
                self._do_capture({"shot": s["shot"], "bracket_index": b})
            return
        self._finish_pending()  # the previous frames' downloads (a camera is single-buffered)
        retakes = [1 if (s["shot"], b) in self.superseded else 0 for s in shots]
        self._trigger_group(shots, b, axis, a.get("positions"), retakes=retakes)

    def _trigger_group(self, shots, b: int, axis: str, pos: dict | None, *, retakes, check_retakes=None):
        """Move to the group's pose ``pos`` (without the camera selector), trigger the cameras of ``shots``
        together at bracket ``b`` and hold still for the exposure; the downloads go on (``self._group``)."""
        group = self.rig.camera.capture_group
        self._check_abort()
        if pos is not None and pos != self._pos:
            self._move(pos, shots[0]["shot"])
            self.rig.clock.sleep(self._settle_for(pos))
        if shots[0]["lamp"] and getattr(self.rig.station, "lamp", None) is not None:
            try:
                self.rig.station.lamp.check_lit()
            except DeviceError as exc:
                self._fault(exc, shots[0]["shot"])
                raise PauseRun(f"lamp: {exc}", device=exc.device, kind=_fault_kind(exc),
                               shot=shots[0]["shot"]) from exc
        exp = self.exposures_of(shots[0]["shot"])[b]  # one trigger: the group's first shot's exposure
        names = [self._frame_file(s["shot"], b, r) for s, r in zip(shots, retakes)]
        cams = [int(s["positions"][axis]) for s in shots]
        clock = self.rig.clock
        statuses = clock.start_worker(lambda: group(cams, exp["exposure_s"], exp["gain"],
                                                    [self.writer.run_dir / n for n in names]))
        t = round(clock.now(), 6) if clock.virtual else None
        ks = check_retakes or [0] * len(shots)
        self._group = [_Pending(s, b, exp, st, n, dict(s["positions"]), self._readback, 0, t, r, k, axis)
                       for s, st, n, r, k in zip(shots, statuses, names, retakes, ks)]
        clock.sleep(self.rig.trigger_latency_s + exp["exposure_s"])  # the rig holds still for the exposure

    def _finish_group(self, *, quietly: bool = False):
        """Journal a capture group's frames in order, each as :meth:`_finish_pending` does (retries included);
        then trigger the cameras of the frames the shot check found bad again, together (:meth:`_retake_group`)."""
        group, self._group = self._group, []
        if not group:
            return
        outer, self._group_bad = self._group_bad, (None if quietly else [])
        try:
            for i, p in enumerate(group):
                self._pending = p
                try:
                    if quietly:
                        self._finish_pending_quietly()
                    else:
                        self._finish_pending()
                except BaseException:
                    if not quietly:  # the rest are still downloading: keep them for the cleanup
                        self._group = group[i + 1:] + self._group
                    raise
        finally:
            bad, self._group_bad = self._group_bad, outer
        if bad:
            self._retake_group(bad)

    def _retake_group(self, bad: list):
        """Retake a capture group's bad frames (journaled ``retaken``) in one trigger of their cameras under the
        same lamp, which is still selected: a flash's flicker or a knock during the common exposure spoils
        several cameras at once, and one trigger costs one exposure and ``ceil(k / links)`` downloads where
        ``k`` retakes one camera after another would cost ``k`` of each. The retakes are judged again and, while
        still bad, retaken together again, up to ``max_retakes`` times per frame (:meth:`_retake_bad`)."""
        axis = bad[0].group_axis
        for b in sorted({p.bracket_index for p in bad}):  # one bracket per group: a single trigger
            ps = [p for p in bad if p.bracket_index == b]
            pos = {k: v for k, v in ps[0].shot["positions"].items() if k != axis}
            self._trigger_group([p.shot for p in ps], b, axis, pos, retakes=[max(p.retake, 1) for p in ps],
                                check_retakes=[p.check_retake + 1 for p in ps])
            self._finish_group()

    # -- motion ------------------------------------------------------------------------------
    def _settle_for(self, positions):
        return self.settle_for(self._prev_pos, positions)

    def _move(self, positions: dict, shot: int):
        """Move to absolute ``positions``; a timeout (late or lost reply) or a read-back off target
        re-issues the same move, which is safe because the goals are absolute, at most
        ``read_retries`` times."""
        st = self.rig.station
        retries = self.acq["read_retries"]
        for attempt in range(retries + 1):
            try:
                status = st.move(positions)
                predicted = getattr(st, "predicted_move_s", lambda p: 0.0)(positions)
                timeout = self.acq["move_timeout_s"] + 2.0 * predicted / max(self.rig.clock.time_scale, 1e-9)
                readback = dict(self._wait(status, timeout, "move") or {})
                if self._within(positions, readback):
                    break
                raise DeviceTimeout("station", f"axes off target after move: {self._offsets(positions, readback)}")
            except DeviceTimeout as exc:
                last = attempt == retries
                self._fault(exc, shot, retry=None if last else attempt + 1)
                if last:
                    self._safe(st.stop_all)
                    raise PauseRun(f"{exc} (after {retries} retries)", device=exc.device, kind="timeout",
                                   shot=shot) from exc
            except DeviceError as exc:
                self._fault(exc, shot)
                self._safe(st.stop_all)
                raise PauseRun(str(exc), device=exc.device, kind=_fault_kind(exc), shot=shot) from exc
        self._prev_pos, self._pos, self._readback = self._pos, dict(positions), readback

    def _within(self, positions, readback) -> bool:
        tol = self.acq["position_tolerance"]
        return all(n in readback and abs(readback[n] - v) <= tol for n, v in positions.items())

    @staticmethod
    def _offsets(positions, readback) -> str:
        return ", ".join(f"{n} {readback.get(n, float('nan')) - v:+.3f}" for n, v in positions.items())

    # -- capture -----------------------------------------------------------------------------
    def _frame_file(self, shot: int, b: int, retake: int) -> str:
        """The frame's run-relative name: ``shots/S_bB.dng``; a retake of a superseded frame gets the
        first free ``shots/S_bB_rK.dng``, so the superseded frame is kept, never overwritten (the same
        name otherwise: a retried or resumed capture repeats an uninterrupted run exactly)."""
        from btfrig.runformat import frame_name

        name = frame_name(shot, b)
        k = 0
        while retake and (self.writer.run_dir / name).exists():
            k += 1
            stem, ext = frame_name(shot, b).rsplit(".", 1)
            name = f"{stem}_r{k}.{ext}"
        return name

    def _capture(self, shot: PlanShot, b: int, *, attempt: int, retake: int = 0, check_retake: int = 0):
        self._check_abort()
        if shot["lamp"] and hasattr(self.rig.station, "lamp") and self.rig.station.lamp is not None:
            try:
                self.rig.station.lamp.check_lit()
            except DeviceError as exc:
                self._fault(exc, shot["shot"])
                raise PauseRun(f"lamp: {exc}", device=exc.device, kind=_fault_kind(exc), shot=shot["shot"]) from exc
        exp = self.exposures_of(shot["shot"])[b]
        if not retake and (shot["shot"], b) in self.superseded:
            retake = 1  # superseded before a pause: resume retakes it
        name = self._frame_file(shot["shot"], b, retake)
        clock = self.rig.clock
        # the camera's worker starts its transfer at the trigger, not later
        status = clock.start_worker(lambda: self.rig.camera.capture(exp["exposure_s"], exp["gain"],
                                                                    self.writer.run_dir / name))
        self._pending = _Pending(shot, b, exp, status, name, self._pos, self._readback, attempt,
                                 round(clock.now(), 6) if clock.virtual else None, retake, check_retake)
        # the rig must hold still until the exposure is over; the download may overlap the next move
        self.rig.clock.sleep(self.rig.trigger_latency_s + exp["exposure_s"])
        if status.done and not status.success:
            self._finish_pending()

    def _finish_pending_quietly(self):
        """Journal the pending frame if its download succeeds; never retry (used while stopping)."""
        self._finish_group(quietly=True)
        p, self._pending = self._pending, None
        if p is None:
            return
        try:
            self._wait(p.status, 30.0 + 10 * p.exposure["exposure_s"], "capture", advance=True)
            self._journal(p)
        except BaseException as exc:  # noqa: BLE001
            log.info("pending frame %s not kept: %s", p.file, exc)

    def _finish_pending(self):
        self._finish_group()
        p, self._pending = self._pending, None
        if p is None:
            return
        sid = p.shot["shot"]
        try:
            self._wait(p.status, 60.0 + 10 * p.exposure["exposure_s"], "capture", advance=True)
            _check_frame(self.writer.run_dir / p.file)
        except _Abort:
            raise
        except Exception as exc:  # noqa: BLE001 - CaptureFailed, DiskFull, DeviceTimeout, a corrupt file
            if not isinstance(exc, DeviceError):
                exc = DeviceError(getattr(self.rig.camera, "name", "camera"), f"bad frame {p.file}: {exc}")
            kind = _fault_kind(exc)
            retry = kind != "disk_full" and p.attempt < self.acq["capture_retries"]
            self._fault(exc, sid, retry=p.attempt + 1 if retry else None)
            if not retry:
                extra = "" if kind == "disk_full" else f" (after {p.attempt} retries)"
                raise PauseRun(f"{exc}{extra}", device=exc.device, kind=kind, shot=sid) from exc
            if p.shot["positions"] is not None and p.shot["positions"] != self._pos:
                self._move(p.shot["positions"], sid)
                self.rig.clock.sleep(self._settle_for(p.shot["positions"]))
            self._capture(p.shot, p.bracket_index, attempt=p.attempt + 1, retake=p.retake,
                          check_retake=p.check_retake)
            self._finish_pending()
            return
        verdict = self._judge(p)
        if verdict is not None and verdict.status == "bad" and self._retake_bad(p, verdict):
            return
        self._journal(p, check=verdict)
        self._after_frame(p)

    def _journal(self, p: _Pending, check=None, outcome: str | None = None):
        s = p.shot
        path = self.writer.run_dir / p.file
        info = p.status.result or {}
        sha = info.get("sha256") or sha256_file(path)
        rec: ShotRecord = {
            "shot": s["shot"], "role": s["role"], "view_index": s["view_index"], "light_index": s["light_index"],
            "view_dir": s["view_dir"], "light_dir": s["light_dir"], "exposure_s": p.exposure["exposure_s"],
            "gain": p.exposure["gain"], "bracket_index": p.bracket_index, "target": s["target"], "lamp": s["lamp"],
            "file": p.file, "sha256": sha, "commanded": p.commanded, "readback": p.readback, "attempt": p.attempt}
        if p.sim_time_s is not None:
            rec["sim_time_s"] = p.sim_time_s
        if p.retake or p.check_retake:
            rec["retake"] = max(p.retake, 1)
        if p.check_retake:
            rec["check_retake"] = p.check_retake
        if check is not None:  # outcome: accepted | retaken | flagged | kept (bad for the pose alone: the pose path decides)
            rec["check"] = {**check.as_dict(), "outcome": outcome or (
                "accepted" if check.status != "bad" else "kept" if check.pose_only else "flagged")}
        if "requested_view_dir" in s:
            rec["requested_view_dir"] = s["requested_view_dir"]
        if "requested_light_dir" in s:
            rec["requested_light_dir"] = s["requested_light_dir"]
        if "pose_notes" in s:
            rec["pose_notes"] = s["pose_notes"]
        self._emit("shot", rec)
        self.done_frames += 1
        self._last_file = p.file

    # -- pose check (faults no device reports) -------------------------------------------------
    def _checkable(self, shot: PlanShot) -> bool:
        return self.shot_check is not None and bool(shot.get("lamp")) and shot.get("view_dir") is not None

    def _after_frame(self, p: _Pending):
        """Add a journaled lit frame to the window; check it when ``every_n`` frames are unchecked."""
        if self._retaking or not self._checkable(p.shot):
            return
        self._window.append((p.shot, p.bracket_index, p.file))
        self._unchecked += 1
        if self._unchecked >= int((self.acq.get("pose_check") or {}).get("every_n", 1)):
            self._check_window()

    def _close_window(self):
        """Check the window's last frame before the target or the lamp changes (or the run ends):
        the frames of a window share both, so a retake needs no target or lamp change."""
        if self._window and self._unchecked:
            self._check_window()

    def _check_window(self):
        shot, _, file = self._window[-1]
        self._unchecked = 0
        res = self._shot_check(file, shot)
        if res.status == "ok":
            self._window.clear()
        elif res.status == "failed":
            self._pose_failed(res)
        else:
            log.debug("pose check of %s: no verdict (%s)", file, getattr(res, "reason", ""))

    def _shot_check(self, file: str, shot: dict):
        check = self.shot_check
        assert check is not None  # _checkable() said so
        res = self._pose_cache.pop(file, None) or check(self.writer.run_dir / file, shot["view_dir"])
        self.pose_checks[res.status] = self.pose_checks.get(res.status, 0) + 1
        return res

    def _pose_fault(self, res, frames) -> str:
        """Journal a ``pose`` fault superseding ``frames``; return what was wrong, for the pause line."""
        sid = frames[-1][0]["shot"]
        d = res.as_dict()
        fmt = (lambda v: "(" + ", ".join(f"{x:.3f}" for x in v) + ")")
        what = (f"shot {sid} was taken {res.error_deg:.1f} deg off the commanded view "
                f"{fmt(d['commanded_view_dir'])} (measured {fmt(d['measured_view_dir'])}, limit "
                f"{d['tolerance_deg']:g} deg)")
        msg = f"pose check: {what}; {len(frames)} frame(s) since the last good check superseded"
        log.warning("%s", msg)
        self._record("fault", device="pose_check", kind="pose", message=msg, shot=sid,
                           superseded=[[s["shot"], b] for s, b, _ in frames], **d)
        self.done_frames -= len(frames)
        return what

    def _pose_failed(self, res):
        """Re-home the open-loop axes, retake the window's frames and check again (else pause)."""
        frames, self._window = list(self._window), []
        sid = frames[-1][0]["shot"]
        what = self._pose_fault(res, frames)
        later = f"resume retakes {len(frames)} frame(s)"
        home = getattr(self.rig.station, "home_open_loop", None)
        homed = []
        if home is not None:
            try:
                homed = home()
            except DeviceError as exc:
                self._fault(exc, sid)
                raise PauseRun(f"pose check: {what}; re-homing failed ({exc}): check the axes ({later})",
                               device=exc.device, kind="pose", shot=sid) from exc
        if not homed:
            raise PauseRun(f"pose check: {what}; no axis can be re-homed: check the axes' positions ({later})",
                           device="pose_check", kind="pose", shot=sid)
        self._pos = self._prev_pos = None  # where the axes are is known again only after the next move
        self._record("fault", device=",".join(homed), kind="rehomed", shot=sid,
                           message=f"re-homed {', '.join(homed)} after the pose check; retaking {len(frames)} frame(s)")
        retaken = self._retake(frames)
        shot, _, file = retaken[-1]
        res2 = self._shot_check(file, shot)
        if res2.status == "failed":
            what2 = self._pose_fault(res2, retaken)
            raise PauseRun(f"pose check: {what2} again after re-homing {', '.join(homed)} and retaking "
                           f"{len(retaken)} frame(s): the axes lose position; check the rail for a stall or an "
                           f"obstruction ({later})", device="pose_check", kind="pose", shot=sid)
        if res2.status == "ok":
            self._window.clear()
        else:
            self._window = retaken  # no verdict: the next good check vouches for them

    def _retake(self, frames) -> list:
        """Capture ``frames`` (shot, bracket, file) again, in order, as retakes; return the new ones."""
        out = []
        self._retaking = True
        try:
            for shot, b, _ in frames:
                if shot["positions"] is not None and shot["positions"] != self._pos:
                    self._move(shot["positions"], shot["shot"])
                    self.rig.clock.sleep(self._settle_for(shot["positions"]))
                self._capture(shot, b, attempt=0, retake=1)
                self._finish_pending()  # retries a failed download like any frame
                out.append((shot, b, self._last_file))
        finally:
            self._retaking = False
        return out

    # -- shot check (lamp, sharpness, markers, pose of each sample frame) ------------------------
    def _judge(self, p: _Pending):
        """The quality check's verdict on a downloaded frame, or None (not checked)."""
        from btfrig.acquisition.shotcheck import checkable

        qc = self.quality_check
        if qc is None or not checkable(p.shot):
            return None
        # every exposure of a bracket: the checker judges each for what it shows (the lamp level where the
        # plate is not clipped; sharpness, markers and pose on the one with the most unclipped signal)
        bracket = [(float(e["exposure_s"]), float(e["gain"])) for e in self.exposures_of(p.shot["shot"])]
        try:
            v = qc(self.writer.run_dir / p.file, p.shot, exposure_s=p.exposure["exposure_s"], gain=p.exposure["gain"],
                   bracket_index=p.bracket_index, exposures=bracket if len(bracket) > 1 else None)
        except Exception as exc:  # noqa: BLE001 - a check that cannot judge never stops the run
            log.warning("shot check of %s failed to run: %s", p.file, exc)
            return None
        if v.pose is not None:
            if len(self._pose_cache) > 16:
                self._pose_cache.clear()
            self._pose_cache[p.file] = v.pose
        self.shot_checks[v.status] = self.shot_checks.get(v.status, 0) + 1
        return v

    def _retake_bad(self, p: _Pending, v) -> bool:
        """A bad frame: journal it and retake it (True), or leave it to the caller to journal as flagged
        (False) once ``max_retakes`` are spent (or one retake, when only the pose failed). A frame of a capture
        group is journaled and left to :meth:`_finish_group`, which retakes the group's bad frames together."""
        sid, b = p.shot["shot"], p.bracket_index
        limit = int((self.acq.get("shot_check") or {}).get("max_retakes", 2))
        if v.pose_only:
            limit = min(limit, 1)
        why = ", ".join(v.reasons)
        if p.check_retake < limit:
            self._journal(p, check=v, outcome="retaken")  # the bad frame stays, with its verdict
            self.done_frames -= 1  # the retake's record counts, not this one
            self.shot_checks["retaken"] += 1
            msg = f"shot check: {p.file} is bad ({why}); retake {p.check_retake + 1} of at most {limit}"
            log.warning("%s", msg)
            self._record("fault", device="shot_check", kind="shot_check", message=msg, shot=sid, bracket_index=b,
                         reasons=list(v.reasons), retry=p.check_retake + 1)
            if self._group_bad is not None and p.group_axis is not None:
                self._group_bad.append(p)  # retaken with the group's other bad frames (_finish_group)
                return True
            if p.shot["positions"] is not None and p.shot["positions"] != self._pos:
                self._move(p.shot["positions"], sid)
                self.rig.clock.sleep(self._settle_for(p.shot["positions"]))
            self._capture(p.shot, b, attempt=0, retake=max(p.retake, 1), check_retake=p.check_retake + 1)
            self._finish_pending()
            return True
        if not v.pose_only:
            self.shot_checks["flagged"] += 1
            msg = (f"shot check: {p.file} is still bad ({why}) after {p.check_retake} retake(s); flagged "
                   f"(btfrig resume RUN --retake-flagged measures it again)")
            log.warning("%s", msg)
            self._record("fault", device="shot_check", kind="shot_flagged", message=msg, shot=sid, bracket_index=b,
                         reasons=list(v.reasons))
        return False

    def _fault(self, exc: BaseException, shot, *, retry=None):
        rec = {"device": getattr(exc, "device", ""), "kind": _fault_kind(exc), "message": str(exc), "shot": shot}
        code = getattr(exc, "code", None)
        if code is not None:
            rec["code"] = code
        if retry is not None:
            rec["retry"] = retry
        log.warning("fault at shot %s: %s%s", shot, exc, f" (retry {retry})" if retry else "")
        self._record("fault", **rec)

    # -- progress ----------------------------------------------------------------------------
    def _report_progress(self, final: bool = False):
        now = time.monotonic()
        self._emit("progress", {"frames_done": self.done_frames, "frames_total": self.total_frames,
                                "frames_this_run": self.done_frames - self._n0, "elapsed_s": now - self._t0,
                                "final": final})


def format_progress(doc: Mapping[str, Any]) -> str:
    """The progress line of a ``progress`` document."""
    rate = doc["frames_this_run"] / max(doc["elapsed_s"], 1e-9)
    left = doc["frames_total"] - doc["frames_done"]
    eta = left / rate if rate > 0 else float("inf")
    pct = 100.0 * doc["frames_done"] / max(doc["frames_total"], 1)
    return (f"btfrig: {doc['frames_done']}/{doc['frames_total']} frames ({pct:.1f}%), "
            f"{rate:.1f} frames/s, ETA {format_eta(eta)}")


class ProgressPrinter:
    """An engine subscriber: prints the progress line (:func:`format_progress`, its ETA by
    :func:`btfrig.progress.format_eta`) to stderr at most every ``every_s`` wall seconds (and at the
    end), overwriting itself on a terminal."""

    def __init__(self, every_s: float = 2.0):
        self.every_s = float(every_s)
        self._last = 0.0

    def __call__(self, name: str, doc: Mapping[str, Any]) -> None:
        if name != "progress":
            return
        now = time.monotonic()
        if not doc["final"] and now - self._last < self.every_s:
            return
        self._last = now
        end = "\n" if doc["final"] or not sys.stderr.isatty() else "\r"
        print(format_progress(doc), file=sys.stderr, end=end, flush=True)
