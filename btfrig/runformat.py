"""The run directory: an append-only, self-describing journal plus the raw frames it names.

Layout (see docs/architecture.md)::

    RUN/
      config.yaml     the config snapshot, written once at start
      journal.jsonl   one JSON record per line: "type", "seq" (0, 1, 2, ...), "time" (unix s)
      shots/          raw frames (DNG), one file per exposure of a shot
      debug.log       raw device traffic (DEBUG), written by the engine

Crash safety: a frame is written under a temporary name, fsynced and renamed *before*
its ``shot`` record is appended; each journal line is flushed and fsynced. A crash
can therefore leave at most an unreferenced frame or a truncated last journal line;
:func:`read_run` tolerates the latter and :meth:`RunWriter.reopen` cuts it off.

One run, one process: :class:`RunWriter` (``measure``, ``resume``) and :func:`lock_run`
(``postprocess``) hold an ``fcntl.flock`` on ``RUN/.lock`` (the holder's pid written into it),
which the OS drops when the process dies, so a second process is refused with a
:class:`~btfrig.errors.RunError` naming the holder and a crash never leaves a stale lock.

Torn plan: the ``start`` record carries ``plan_sha256`` and ``plan_shots`` of the ``plan`` record
that follows it; :meth:`Run.check_plan` refuses a run whose plan record is missing or differs
(a crash while the plan was written), instead of resuming an empty plan.

A full disk while appending raises :class:`~btfrig.errors.DiskFullError` after cutting the
journal back to its last whole line, so the run stays resumable.

Frames are keyed by ``(shot, bracket_index)``; ``shot`` is the index of the shot in
the ``plan`` record. A frame is *verified* when its ``shot`` record exists and the file
it names exists with the recorded sha256. The last verified record of a key wins (a
resumed run may re-capture a frame whose file was lost). A ``fault`` record with
``superseded: [[shot, bracket_index], ...]`` (a failed capture-time pose check) unverifies
those frames until a later ``shot`` record retakes them.

Shot check: a lit sample frame's ``shot`` record carries ``check`` (the capture-time verdict of
:mod:`btfrig.acquisition.shotcheck`: ``status``, ``reasons``, ``metrics``, ``cost_s`` and ``outcome``:
``accepted``, ``retaken`` (a later record of the key retakes it), ``flagged`` (still bad after the
retakes) or ``kept``). A frame is *flagged* while its last verified record's outcome is ``flagged``
(:meth:`Run.flagged`); ``btfrig resume RUN --retake-flagged`` retakes those. Retakes get new files
(``shots/S_bB_rK.dng``): no frame and no record is ever overwritten.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import importlib.metadata
import json
import logging
import os
import platform
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, TypedDict

import numpy as np

from btfrig.fileio import atomic_write_bytes, fsync_dir, sha256_file
from btfrig.errors import BtfrigError, DiskFullError, RunError

log = logging.getLogger(__name__)

__all__ = [
    "JOURNAL",
    "CONFIG",
    "SHOTS",
    "RECORD_TYPES",
    "EXIT_STATUSES",
    "LOCK",
    "RunFormatError",
    "RunWriter",
    "lock_run",
    "plan_digest",
    "is_disk_full",
    "Run",
    "RunStatus",
    "SamplingRecord",
    "read_run",
    "read_journal",
    "JournalProgress",
    "frame_name",
    "software_versions",
    "PlanShot",
    "ExposureSetting",
    "StartRecord",
    "PlanRecord",
    "ExposureRecord",
    "ShotRecord",
    "FaultRecord",
    "PauseRecord",
    "ResumeRecord",
    "StopRecord",
    "ProgressDoc",
]

JOURNAL = "journal.jsonl"
CONFIG = "config.yaml"
SHOTS = "shots"
LOCK = ".lock"
RECORD_TYPES = ("start", "plan", "exposure", "shot", "fault", "pause", "resume", "stop")
EXIT_STATUSES = ("success", "error", "aborted", "paused")
_VERSION_PACKAGES = ("btfrig", "numpy", "scipy", "mitsuba", "drjit", "dynamixel-sdk", "pyserial",
                     "rawpy", "tifffile", "opencv-contrib-python-headless")


# -- the records, typed -------------------------------------------------------------------------
# What each journal record holds besides ``type``, ``seq`` and ``time`` (the writer adds those); the engine
# emits these as documents (``Engine.subscribe``) and :meth:`RunWriter.record` appends them. TypedDicts, not
# dataclasses: a record is the JSON object on disk, and readers index it like one. Directions are sample-local
# unit vectors, positions axis name -> degrees (or a selector's index), times seconds.
class PlanShot(TypedDict, total=False):
    """One shot of the ``plan`` record (``shot`` numbers the plan, 0..N-1, in capture order)."""

    shot: int
    role: str  # sample | white | chart | geocal | dark
    target: str | None  # what is in the holder (None: whatever is there, dark frames)
    lamp: bool
    view_index: int | None
    light_index: int | None
    view_dir: list[float] | None  # what the commanded pose achieves
    light_dir: list[float] | None
    positions: dict[str, float] | None
    requested_view_dir: list[float]  # what the sampling asked for (absent for dark frames)
    requested_light_dir: list[float]
    pose_notes: list[str]
    capture_group: int  # a camera array (dome): shots of one number are triggered together


class ExposureSetting(TypedDict):
    """One bracket exposure: seconds and the camera's gain."""

    exposure_s: float
    gain: float


class StartRecord(TypedDict, total=False):
    run_id: str
    config_fingerprint: str
    config: dict
    config_source: str
    software: dict
    seed: int
    sampling: dict  # name, view_dirs, light_dirs; view_name, light_name; pairs only for a pair list
    plan_sha256: str
    plan_shots: int


class PlanRecord(TypedDict, total=False):
    shots: list[PlanShot]
    unreachable: list[list]  # [view_index, light_index, reason]
    notes: list[str]
    predicted: dict[str, float]
    axes: list[str]


class ExposureRecord(TypedDict, total=False):
    """The auto-exposure's decision (:func:`btfrig.acquisition.exposure.choose_exposure`)."""

    exposures: list[ExposureSetting]  # shortest first
    t_short: float
    t_long: float
    t_short_by_role: dict[str, float]
    tests: list[dict]  # every test shot: config, role, exposure_s, its statistics, file, sha256
    warnings: list[str]
    policy: str  # auto | fixed
    bright_configs: list[int]
    dark_configs: list[int]
    calibration_configs: dict[str, list[int]]


class ShotRecord(TypedDict, total=False):
    """One verified frame: the plan shot's fields, its exposure and file."""

    shot: int
    role: str
    view_index: int | None
    light_index: int | None
    view_dir: list[float] | None
    light_dir: list[float] | None
    exposure_s: float
    gain: float
    bracket_index: int
    target: str | None
    lamp: bool
    file: str  # run-relative, e.g. shots/000012_b0.dng
    sha256: str
    commanded: dict[str, float] | None
    readback: dict[str, float] | None
    attempt: int
    sim_time_s: float  # the trigger's time on a virtual (simulated) clock only
    retake: int  # > 0: a retake (of a frame a pose fault superseded, a bad or a flagged frame)
    check_retake: int  # > 0: the k-th retake of a frame the shot check found bad during the run
    check: dict  # the shot check's verdict: status, reasons, metrics, cost_s, outcome (module docstring)
    requested_view_dir: list[float]
    requested_light_dir: list[float]
    pose_notes: list[str]


class FaultRecord(TypedDict, total=False):
    device: str
    kind: str  # timeout | device_fault | capture_failed | disk_full | limit | device_error | pose | rehomed | connect
    message: str
    shot: int | None
    code: int
    retry: int
    superseded: list[list[int]]  # [[shot, bracket_index], ...] (pose faults)
    bracket_index: int  # shot_check / shot_flagged faults
    reasons: list[str]  # shot_check / shot_flagged faults: lamp | sharp | markers | pose


class PauseRecord(TypedDict, total=False):
    reason: str
    device: str
    kind: str
    shot: int | None


class ResumeRecord(TypedDict, total=False):
    frames_done: int
    frames_total: int
    bad_files: list[str]
    keep_faults: bool
    retake_flagged: list[list[int]]  # [[shot, bracket_index], ...] retaken by --retake-flagged


class StopRecord(TypedDict, total=False):
    exit_status: str | None  # one of EXIT_STATUSES (None only if the engine died without one)
    message: str
    frames_done: int
    frames_total: int
    signal: str
    pose_checks: dict[str, int]
    shot_checks: dict[str, Any]  # ok, unknown, bad, retaken, flagged counts; checked, median_cost_s, max_cost_s


class ProgressDoc(TypedDict):
    """The engine's ``progress`` document (not journaled): frames counted over the whole run."""

    frames_done: int
    frames_total: int
    frames_this_run: int  # taken by this process (the rate's numerator)
    elapsed_s: float  # wall seconds since this process's engine started
    final: bool


class RunFormatError(BtfrigError, ValueError):
    """A run directory or journal that cannot be used; the message names the file."""


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is a full disk or an exceeded quota (ENOSPC / EDQUOT)."""
    return isinstance(exc, DiskFullError) or (isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT))


class _RunLock:
    """An exclusive ``flock`` on ``RUN/.lock``; the OS releases it when the process dies."""

    def __init__(self, run_dir: Path):
        path = Path(run_dir) / LOCK
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise RunError(f"{path}: cannot open the run's lock file: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "?"
            os.close(fd)
            raise RunError(f"{run_dir}: in use by another btfrig process (pid {holder}); wait for it to end "
                           f"or stop it, then try again") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass  # the pid is only for the message; a full disk must not stop the lock
        self.fd: int | None = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None


@contextlib.contextmanager
def lock_run(run_dir):
    """Hold the run directory's lock (``RUN/.lock``) for the ``with`` block.

    Raises
    ------
    RunFormatError
        If ``run_dir`` is not a run directory (no journal); no lock file is created then.
    RunError
        If another process holds the lock (the message names its pid).

    Examples
    --------
    >>> with lock_run(run):  # doctest: +SKIP
    ...     postprocess_run(run)
    """
    run_dir = Path(run_dir)
    if not (run_dir / JOURNAL).is_file():
        raise RunFormatError(f"{run_dir / JOURNAL}: no journal; not a btfrig run directory")
    lock = _RunLock(run_dir)
    try:
        yield
    finally:
        lock.release()


def plan_digest(shots) -> str:
    """sha256 (hex) of the canonical JSON of a plan's ``shots`` (what the ``start`` record names)."""
    blob = json.dumps(shots, default=_jsonable, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def frame_name(shot: int, bracket_index: int, *, ext: str = "dng") -> str:
    """Run-relative file name of one frame, e.g. ``shots/000012_b0.dng``."""
    return f"{SHOTS}/{int(shot):06d}_b{int(bracket_index)}.{ext}"


def software_versions() -> dict:
    """Versions of the packages a run depends on (``None`` where not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _VERSION_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


class RunWriter:
    """Appends records to a run's journal and commits frames into ``shots/``.

    Use :meth:`create` for a new run and :meth:`reopen` to resume one. Not thread-safe.
    """

    def __init__(self, run_dir: Path, fh, next_seq: int, lock: _RunLock | None = None):
        self.run_dir = Path(run_dir)
        self._fh = fh
        self.next_seq = next_seq
        self._lock = lock

    # -- opening -------------------------------------------------------------------------
    @classmethod
    def create(cls, run_dir, *, config_text: str) -> "RunWriter":
        """Make a new run directory holding ``config_text`` as ``config.yaml``.

        Raises
        ------
        RunFormatError
            If ``run_dir`` exists already (a run is never overwritten).
        """
        run_dir = Path(run_dir)
        try:
            run_dir.mkdir(parents=False)
        except FileExistsError:
            raise RunFormatError(f"{run_dir}: exists already; a run directory is never overwritten") from None
        except FileNotFoundError:
            raise RunFormatError(f"{run_dir}: parent directory does not exist") from None
        lock = _RunLock(run_dir)  # before anything else, so no other process sees a half-made run
        try:
            (run_dir / SHOTS).mkdir()
            atomic_write_bytes(run_dir / CONFIG, config_text.encode("utf-8"))
            fh = open(run_dir / JOURNAL, "ab", buffering=0)
            fsync_dir(run_dir)
        except OSError as exc:
            shutil.rmtree(run_dir, ignore_errors=True)  # made just now by this call: nothing else is in it
            lock.release()
            if is_disk_full(exc):
                raise DiskFullError(f"{run_dir}: no space left on device creating the run; nothing was "
                                    f"left behind: free space, then measure again") from exc
            raise
        return cls(run_dir, fh, 0, lock)

    @classmethod
    def reopen(cls, run_dir) -> "RunWriter":
        """Open an existing run for appending, cutting off a truncated last journal line."""
        run_dir = Path(run_dir)
        path = run_dir / JOURNAL
        if not path.is_file():
            raise RunFormatError(f"{path}: no journal; not a btfrig run directory")
        lock = _RunLock(run_dir)  # the reading and the cutting below happen under the lock
        try:
            data = path.read_bytes()
            records, good_len = _parse(data, path)
            if good_len != len(data):
                log.warning("%s: cutting off a truncated last line (%d bytes)", path, len(data) - good_len)
                with open(path, "r+b") as f:
                    f.truncate(good_len)
                    f.flush()
                    os.fsync(f.fileno())
            next_seq = records[-1]["seq"] + 1 if records else 0
            return cls(run_dir, open(path, "ab", buffering=0), next_seq, lock)
        except BaseException:
            lock.release()
            raise

    # -- writing -------------------------------------------------------------------------
    def append(self, type: str, **fields) -> dict:  # noqa: A002 - the record field is named "type"
        """Append one record (flushed and fsynced before returning) and return it."""
        if type not in RECORD_TYPES:
            raise ValueError(f"unknown journal record type {type!r}")
        rec = {"type": type, "seq": self.next_seq, "time": time.time(), **fields}
        line = (json.dumps(rec, default=_jsonable, separators=(",", ":")) + "\n").encode("utf-8")
        fd = self._fh.fileno()
        start = os.lseek(fd, 0, os.SEEK_END)
        try:
            view = memoryview(line)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        except OSError as exc:
            with contextlib.suppress(OSError):  # cut a partial line off: the journal stays whole
                os.ftruncate(fd, start)
            if is_disk_full(exc):
                raise DiskFullError(f"{self.run_dir / JOURNAL}: no space left on device "
                                    f"(journal cut back to its last whole record)") from exc
            raise
        self.next_seq += 1
        return rec

    def record(self, name: str, doc: Mapping[str, Any]) -> None:
        """An engine subscriber (``Engine.subscribe(writer.record)``): append documents that are journal
        records (``name`` in :data:`RECORD_TYPES`), ignore the others (``progress``)."""
        if name in RECORD_TYPES:
            self.append(name, **doc)

    def temp_path(self, name: str) -> Path:
        """Absolute temporary path for a frame that will be committed as ``name`` (run-relative)."""
        final = self.run_dir / name
        return final.with_name(f".{final.name}.part")

    def commit_frame(self, tmp: Path, name: str) -> str:
        """fsync ``tmp``, rename it to ``name`` (run-relative) and return the file's sha256."""
        final = self.run_dir / name
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, final)
        fsync_dir(final.parent)
        return sha256_file(final)

    def close(self) -> None:
        """Close the journal and release the run's lock."""
        if not self._fh.closed:
            self._fh.close()
        if self._lock is not None:
            self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- reading ---------------------------------------------------------------------------------
def _parse(data: bytes, path: Path) -> tuple[list[dict], int]:
    """Records and the byte length of the good prefix; only the *last* line may be broken."""
    records: list[dict] = []
    pos = 0
    lines = data.split(b"\n")
    for i, raw in enumerate(lines):
        last = i == len(lines) - 1
        if last and raw == b"":
            break
        try:
            rec = json.loads(raw)
            if not isinstance(rec, dict) or "type" not in rec or "seq" not in rec:
                raise ValueError("not a journal record")
        except (ValueError, RecursionError) as exc:
            if last or (i == len(lines) - 2 and lines[-1] == b""):
                log.warning("%s: line %d is truncated or corrupt; ignored", path, i + 1)
                break
            raise RunFormatError(f"{path}: line {i + 1}: {exc}") from None
        if last:  # parses but has no newline: the fsync of the newline never happened
            log.warning("%s: line %d has no newline; ignored", path, i + 1)
            break
        problem = _record_problem(rec)
        if problem:
            raise RunFormatError(f"{path}: line {i + 1}: {problem}")
        records.append(rec)
        pos += len(raw) + 1
    return records, pos


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


#: Keys every record of a type must have, with a check of the value (what the readers rely on).
_REQUIRED_KEYS = {
    "shot": {"shot": _is_int, "file": lambda v: isinstance(v, str)},
    "plan": {"shots": lambda v: isinstance(v, list) and all(isinstance(s, dict) and _is_int(s.get("shot"))
                                                             for s in v)},
    "exposure": {"exposures": lambda v: isinstance(v, list) and all(
        isinstance(e, dict) or (isinstance(e, (int, float)) and not isinstance(e, bool)) for e in v)},
    "stop": {"exit_status": lambda v: v is None or isinstance(v, str)},
}
_OPTIONAL_KEYS = {
    "shot": {"bracket_index": _is_int, "sha256": lambda v: v is None or isinstance(v, str),
             "role": lambda v: v is None or isinstance(v, str)},
    "start": {"sampling": lambda v: isinstance(v, dict), "holder": lambda v: isinstance(v, dict)},
}


def _record_problem(rec: dict) -> str | None:
    """What is wrong with a parsed record (``None`` when it is usable)."""
    if rec["type"] not in RECORD_TYPES:
        return f"unknown record type {rec['type']!r}"
    if not _is_int(rec["seq"]):
        return f"seq must be an integer, got {rec['seq']!r}"
    for key, ok in _REQUIRED_KEYS.get(rec["type"], {}).items():
        if key not in rec:
            return f"{rec['type']} record (seq {rec['seq']}) has no {key!r}"
        if not ok(rec[key]):
            return f"{rec['type']} record (seq {rec['seq']}): bad {key!r}"
    for key, ok in _OPTIONAL_KEYS.get(rec["type"], {}).items():
        if key in rec and not ok(rec[key]):
            return f"{rec['type']} record (seq {rec['seq']}): bad {key!r}"
    return None


def read_journal(run_dir) -> list[dict]:
    """All complete records of ``RUN/journal.jsonl`` in order (a truncated last line is dropped)."""
    path = Path(run_dir) / JOURNAL
    if not path.is_file():
        raise RunFormatError(f"{path}: no journal; not a btfrig run directory")
    return _parse(path.read_bytes(), path)[0]


@dataclass(frozen=True)
class SamplingRecord:
    """Nominal directions of a run, sample-local unit vectors (float64).

    ``pairs`` (P, 2) int64 ``(view_index, light_index)`` when the run measured a pair list
    (docs/samplings.md), None when it measured every view x light pair.
    """

    name: str
    view_dirs: np.ndarray
    light_dirs: np.ndarray
    pairs: np.ndarray | None = None

    def pair_mask(self) -> np.ndarray:
        """(V, L) bool: the pairs the run planned to measure."""
        m = np.zeros((len(self.view_dirs), len(self.light_dirs)), bool)
        if self.pairs is None:
            m[...] = True
        else:
            m[self.pairs[:, 0], self.pairs[:, 1]] = True
        return m


@dataclass
class RunStatus:
    """Progress of a run counted in frames (one per exposure of a planned shot).

    ``missing`` lists the ``(shot, bracket_index)`` keys not yet verified; ``exit_status``
    is that of the last ``stop`` record, or ``None`` while running or after a crash.
    """

    done: int
    total: int
    missing: list
    faults: list
    exit_status: str | None
    n_resumes: int = 0
    bad_files: list = field(default_factory=list)
    flagged: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"done": self.done, "total": self.total, "missing": [list(k) for k in self.missing],
                "faults": self.faults, "exit_status": self.exit_status, "n_resumes": self.n_resumes,
                "bad_files": self.bad_files, "flagged": [list(k) for k in self.flagged]}


class Run:
    """A run directory opened for reading. Use :func:`read_run`.

    Attributes
    ----------
    path : Path
    records : list of dict   every journal record
    start : dict             the ``start`` record
    plan : list of dict      the planned shots in capture order (the ``plan`` record's ``shots``)
    exposure : dict or None  the last ``exposure`` record
    sampling : SamplingRecord
    """

    def __init__(self, path: Path, records: list[dict], *, verify: bool = True):
        self.path = Path(path).resolve()
        self.records = records
        starts = [r for r in records if r["type"] == "start"]
        if not starts:
            raise RunFormatError(f"{self.path / JOURNAL}: no start record")
        self.start = starts[0]
        plans = [r for r in records if r["type"] == "plan"]
        self.plan = plans[-1]["shots"] if plans else []
        exps = [r for r in records if r["type"] == "exposure"]
        self.exposure = exps[-1] if exps else None
        s = self.start.get("sampling", {})
        try:
            self.sampling = SamplingRecord(
                name=str(s.get("name", "?")),
                view_dirs=np.asarray(s.get("view_dirs", []), dtype=np.float64).reshape(-1, 3),
                light_dirs=np.asarray(s.get("light_dirs", []), dtype=np.float64).reshape(-1, 3),
                pairs=None if s.get("pairs") is None else np.asarray(s["pairs"], dtype=np.int64).reshape(-1, 2),
            )
            p = self.sampling.pairs
            if p is not None and (p.min(initial=0) < 0 or p[:, 0].max(initial=-1) >= len(self.sampling.view_dirs)
                                  or p[:, 1].max(initial=-1) >= len(self.sampling.light_dirs)):
                raise ValueError("a pair indexes a view or light that is not listed")
        except (TypeError, ValueError) as exc:
            raise RunFormatError(f"{self.path / JOURNAL}: line {records.index(self.start) + 1}: start record: "
                                 f"bad sampling ({exc})") from None
        self._verified, self._bad = self._collect(verify)

    def _frame_path(self, line: int, rec: dict) -> Path:
        """The absolute path of a ``shot`` record's file; refuses one that leaves the run directory."""
        name = rec["file"]
        rel = Path(name)
        path = (self.path / rel).resolve()
        if "\0" in name or rel.is_absolute() or ".." in rel.parts or not path.is_relative_to(self.path):
            raise RunFormatError(f"{self.path / JOURNAL}: line {line}: shot record (seq {rec['seq']}): file "
                                 f"{name!r} is outside the run directory; refused")
        return self.path / rel

    def check_plan(self) -> None:
        """Refuse a run whose plan record is missing or torn (a crash while it was written).

        Runs written before ``plan_sha256`` existed are accepted when they have a plan record.

        Raises
        ------
        RunError
        """
        journal = self.path / JOURNAL
        plans = [r for r in self.records if r["type"] == "plan"]
        what = ("the run died while its plan was being written (a torn or missing plan record); nothing "
                f"was measured: remove {self.path} and measure again")
        if not plans:
            raise RunError(f"{journal}: no plan record: {what}")
        want = self.start.get("plan_sha256")
        if want is not None and plan_digest(plans[-1]["shots"]) != want:
            raise RunError(f"{journal}: line {self.records.index(plans[-1]) + 1}: the plan record does not match "
                           f"the start record's plan_sha256: {what}")

    def _collect(self, verify: bool):
        verified: dict = {}
        bad: dict = {}
        for i, r in enumerate(self.records):
            if r["type"] == "fault" and isinstance(r.get("superseded"), list):
                # a failed pose check: these frames were taken at a wrong pose; a later record retakes them
                for k in r["superseded"]:
                    if isinstance(k, list) and len(k) == 2:
                        verified.pop((k[0], k[1]), None)
                continue
            if r["type"] != "shot":
                continue
            key = (r["shot"], r.get("bracket_index", 0))
            path = self._frame_path(i + 1, r)
            ok = path.is_file() and (not verify or sha256_file(path) == r.get("sha256"))
            if ok:
                verified[key] = {**r, "path": str(path)}
                bad.pop(key, None)
            elif key not in verified:
                bad[key] = r["file"]
        return verified, bad

    @property
    def config_text(self) -> str:
        return (self.path / CONFIG).read_text(encoding="utf-8")

    @property
    def config_data(self) -> dict:
        """The config snapshot as plain data (``yaml.safe_load`` of ``config.yaml``)."""
        import yaml

        return yaml.safe_load(self.config_text)

    @property
    def config(self):
        """The config snapshot as a validated :class:`btfrig.config.Config`."""
        from btfrig.config import load_config

        return load_config(self.path / CONFIG, resolve_paths=False)

    @property
    def holder(self):
        """The :class:`btfrig.holder.HolderLayout` the run was measured with.

        The start record's ``holder`` (written by ``btfrig measure``), else the config
        snapshot's ``holder`` section, else the preset :data:`btfrig.holder.DEFAULT_HOLDER`
        (runs recorded before runs kept their holder). Raises :class:`RunFormatError` for a
        malformed record.
        """
        from btfrig.holder import HolderLayout
        from btfrig.holderconfig import holder_from_config

        rec = self.start.get("holder")
        if rec is None:
            return holder_from_config(self.config_data)
        try:
            return HolderLayout.from_record(rec)
        except (KeyError, TypeError, ValueError) as exc:
            raise RunFormatError(f"{self.path / JOURNAL}: line {self.records.index(self.start) + 1}: start record: "
                                 f"bad holder ({type(exc).__name__}: {exc})") from None

    def n_brackets(self) -> int:
        """Exposures per shot (1 until the ``exposure`` record says otherwise)."""
        if self.exposure is None:
            return 1
        return len(self.exposure.get("exposures", [None]))

    def brackets_of(self, shot: int) -> int:
        """Exposures of shot number ``shot``: its own (the ``exposure`` record's ``per_shot``, written by the
        per-configuration exposure strategy) where it has them, else :meth:`n_brackets`."""
        per = (self.exposure or {}).get("per_shot")
        if isinstance(per, list) and 0 <= shot < len(per) and per[shot]:
            return len(per[shot])
        return self.n_brackets()

    def frame_keys(self) -> list[tuple[int, int]]:
        """Every planned ``(shot, bracket_index)`` in capture order."""
        return [(s["shot"], b) for s in self.plan for b in range(self.brackets_of(s["shot"]))]

    def is_verified(self, shot: int, bracket_index: int = 0) -> bool:
        return (shot, bracket_index) in self._verified

    def flagged(self) -> list[tuple[int, int]]:
        """Planned ``(shot, bracket_index)`` keys whose last verified record the shot check flagged, plan order."""
        return [k for k in self.frame_keys() if k in self._verified
                and (self._verified[k].get("check") or {}).get("outcome") == "flagged"]

    def pending_retakes(self) -> list[tuple[int, int]]:
        """Planned keys whose last verified record is a bad frame waiting for its retake (outcome ``retaken``:
        the process died before the retake landed); ``resume`` retakes them."""
        return [k for k in self.frame_keys() if k in self._verified
                and (self._verified[k].get("check") or {}).get("outcome") == "retaken"]

    def shots(self, role: str | None = None) -> list[dict]:
        """Verified ``shot`` records (``role`` filters), plan order, each with absolute ``path``."""
        keys = self.frame_keys()
        planned = set(keys)
        out = [self._verified[k] for k in keys if k in self._verified]
        out += [v for k, v in self._verified.items() if k not in planned]
        return [r for r in out if role is None or r.get("role") == role]

    def status(self) -> RunStatus:
        keys = self.frame_keys()
        missing = [k for k in keys if k not in self._verified]
        stops = [r for r in self.records if r["type"] == "stop"]
        last_stop = stops[-1]["seq"] if stops else -1
        last_resume = max((r["seq"] for r in self.records if r["type"] in ("start", "resume")), default=-1)
        exit_status = stops[-1]["exit_status"] if stops and last_stop > last_resume else None
        return RunStatus(
            done=len(keys) - len(missing),
            total=len(keys),
            missing=missing,
            faults=[r for r in self.records if r["type"] == "fault"],
            exit_status=exit_status,
            n_resumes=sum(r["type"] == "resume" for r in self.records),
            bad_files=sorted(self._bad.values()),
            flagged=self.flagged(),
        )


def read_run(run_dir, *, verify: bool = True) -> Run:
    """Open a run directory for reading.

    Parameters
    ----------
    run_dir : path
    verify : bool
        Check each frame's sha256 (otherwise only that the file exists).

    Raises
    ------
    RunFormatError
        If the directory has no journal or no start record, or a line other than the
        last is corrupt.
    """
    run_dir = Path(run_dir)
    return Run(run_dir, read_journal(run_dir), verify=verify)


class JournalProgress:
    """How many planned frames the journal holds so far, read incrementally (for progress lines).

    Each :meth:`poll` parses only the lines appended since the last one, so following a long run
    costs what it writes, not its whole journal every time (re-reading a 6736-shot journal every
    5 s took about a fifth of a core). It counts as :meth:`Run.status` of ``read_run(verify=False)``
    does (the last record of a planned ``(shot, bracket_index)`` counts, a ``fault`` with
    ``superseded`` uncounts), except that it does not look at the frame files: use
    :func:`read_run` for anything but progress.
    """

    def __init__(self, run_dir):
        self.run_dir = Path(run_dir)
        self._offset = 0
        self._rest = b""
        self._meta: list[dict] = []  # start, plan and exposure records: what the planned keys depend on
        self._journaled: set = set()
        self._keys: set | None = None
        self.total = 0
        #: the run's plan (the last ``plan`` record's shots), once read
        self.plan: list = []

    def poll(self) -> tuple[int, int]:
        """``(frames journaled, frames planned)`` now. Raises :class:`RunFormatError` until the
        journal has its start record."""
        with open(self.run_dir / JOURNAL, "rb") as fh:
            fh.seek(self._offset)
            data = fh.read()
        self._offset += len(data)
        lines = (self._rest + data).split(b"\n")
        self._rest = lines.pop()
        for line in lines:
            try:
                r = json.loads(line)
            except ValueError:
                continue  # a line cut by a crash; resume writes it again
            t = r.get("type") if isinstance(r, dict) else None
            if t == "shot" and "shot" in r:
                self._journaled.add((r["shot"], r.get("bracket_index", 0)))
            elif t == "fault" and isinstance(r.get("superseded"), list):
                for k in r["superseded"]:
                    if isinstance(k, list) and len(k) == 2:
                        self._journaled.discard((k[0], k[1]))
            elif t in ("start", "plan", "exposure"):
                self._meta.append(r)
                self._keys = None
        if self._keys is None:
            run = Run(self.run_dir, self._meta, verify=False)
            keys = run.frame_keys()
            self._keys, self.total, self.plan = set(keys), len(keys), run.plan
        return len(self._journaled & self._keys), self.total
