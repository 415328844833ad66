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

Frames are keyed by ``(shot, bracket_index)``; ``shot`` is the index of the shot in
the ``plan`` record. A frame is *verified* when its ``shot`` record exists and the file
it names exists with the recorded sha256. The last verified record of a key wins (a
resumed run may re-capture a frame whose file was lost). A ``fault`` record with
``superseded: [[shot, bracket_index], ...]`` (a failed capture-time pose check) unverifies
those frames until a later ``shot`` record retakes them.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from btfrig.fileio import atomic_write_bytes, fsync_dir, sha256_file
from btfrig.errors import BtfrigError

log = logging.getLogger(__name__)

__all__ = [
    "JOURNAL",
    "CONFIG",
    "SHOTS",
    "RECORD_TYPES",
    "EXIT_STATUSES",
    "RunFormatError",
    "RunWriter",
    "Run",
    "RunStatus",
    "SamplingRecord",
    "read_run",
    "read_journal",
    "frame_name",
    "software_versions",
]

JOURNAL = "journal.jsonl"
CONFIG = "config.yaml"
SHOTS = "shots"
RECORD_TYPES = ("start", "plan", "exposure", "shot", "fault", "pause", "resume", "stop")
EXIT_STATUSES = ("success", "error", "aborted", "paused")
_VERSION_PACKAGES = ("btfrig", "numpy", "scipy", "mitsuba", "drjit", "dynamixel-sdk", "pyserial",
                     "rawpy", "tifffile", "opencv-contrib-python-headless")


class RunFormatError(BtfrigError, ValueError):
    """A run directory or journal that cannot be used; the message names the file."""


def frame_name(shot: int, bracket_index: int, *, ext: str = "dng") -> str:
    """Run-relative file name of one frame, e.g. ``shots/000012_b0.dng``."""
    return f"{SHOTS}/{int(shot):06d}_b{int(bracket_index)}.{ext}"


def software_versions() -> dict:
    """Versions of the packages a run depends on (``None`` where not installed)."""
    out = {"python": platform.python_version()}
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

    def __init__(self, run_dir: Path, fh, next_seq: int):
        self.run_dir = Path(run_dir)
        self._fh = fh
        self.next_seq = next_seq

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
        (run_dir / SHOTS).mkdir()
        atomic_write_bytes(run_dir / CONFIG, config_text.encode("utf-8"))
        fh = open(run_dir / JOURNAL, "ab")
        fsync_dir(run_dir)
        return cls(run_dir, fh, 0)

    @classmethod
    def reopen(cls, run_dir) -> "RunWriter":
        """Open an existing run for appending, cutting off a truncated last journal line."""
        run_dir = Path(run_dir)
        path = run_dir / JOURNAL
        if not path.is_file():
            raise RunFormatError(f"{path}: no journal; not a btfrig run directory")
        data = path.read_bytes()
        records, good_len = _parse(data, path)
        if good_len != len(data):
            log.warning("%s: cutting off a truncated last line (%d bytes)", path, len(data) - good_len)
            with open(path, "r+b") as f:
                f.truncate(good_len)
                f.flush()
                os.fsync(f.fileno())
        next_seq = records[-1]["seq"] + 1 if records else 0
        return cls(run_dir, open(path, "ab"), next_seq)

    # -- writing -------------------------------------------------------------------------
    def append(self, type: str, **fields) -> dict:  # noqa: A002 - the record field is named "type"
        """Append one record (flushed and fsynced before returning) and return it."""
        if type not in RECORD_TYPES:
            raise ValueError(f"unknown journal record type {type!r}")
        rec = {"type": type, "seq": self.next_seq, "time": time.time(), **fields}
        line = json.dumps(rec, default=_jsonable, separators=(",", ":")) + "\n"
        self._fh.write(line.encode("utf-8"))
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.next_seq += 1
        return rec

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
        if not self._fh.closed:
            self._fh.close()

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
        except ValueError as exc:
            if last or (i == len(lines) - 2 and lines[-1] == b""):
                log.warning("%s: line %d is truncated or corrupt; ignored", path, i + 1)
                break
            raise RunFormatError(f"{path}: line {i + 1}: {exc}") from None
        if last:  # parses but has no newline: the fsync of the newline never happened
            log.warning("%s: line %d has no newline; ignored", path, i + 1)
            break
        records.append(rec)
        pos += len(raw) + 1
    return records, pos


def read_journal(run_dir) -> list[dict]:
    """All complete records of ``RUN/journal.jsonl`` in order (a truncated last line is dropped)."""
    path = Path(run_dir) / JOURNAL
    if not path.is_file():
        raise RunFormatError(f"{path}: no journal; not a btfrig run directory")
    return _parse(path.read_bytes(), path)[0]


@dataclass(frozen=True)
class SamplingRecord:
    """Nominal directions of a run, sample-local unit vectors (float64)."""

    name: str
    view_dirs: np.ndarray
    light_dirs: np.ndarray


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

    def as_dict(self) -> dict:
        return {"done": self.done, "total": self.total, "missing": [list(k) for k in self.missing],
                "faults": self.faults, "exit_status": self.exit_status, "n_resumes": self.n_resumes,
                "bad_files": self.bad_files}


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
        self.sampling = SamplingRecord(
            name=s.get("name", "?"),
            view_dirs=np.asarray(s.get("view_dirs", []), dtype=np.float64).reshape(-1, 3),
            light_dirs=np.asarray(s.get("light_dirs", []), dtype=np.float64).reshape(-1, 3),
        )
        self._verified, self._bad = self._collect(verify)

    def _collect(self, verify: bool):
        verified: dict = {}
        bad: dict = {}
        for r in self.records:
            if r["type"] == "fault" and isinstance(r.get("superseded"), list):
                # a failed pose check: these frames were taken at a wrong pose; a later record retakes them
                for k in r["superseded"]:
                    if isinstance(k, list) and len(k) == 2:
                        verified.pop((k[0], k[1]), None)
                continue
            if r["type"] != "shot":
                continue
            key = (r["shot"], r.get("bracket_index", 0))
            path = self.path / r["file"]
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

        return load_config(self.path / CONFIG)

    def n_brackets(self) -> int:
        """Exposures per shot (1 until the ``exposure`` record says otherwise)."""
        if self.exposure is None:
            return 1
        return len(self.exposure.get("exposures", [None]))

    def frame_keys(self) -> list[tuple[int, int]]:
        """Every planned ``(shot, bracket_index)`` in capture order."""
        nb = self.n_brackets()
        return [(s["shot"], b) for s in self.plan for b in range(nb)]

    def is_verified(self, shot: int, bracket_index: int = 0) -> bool:
        return (shot, bracket_index) in self._verified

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
