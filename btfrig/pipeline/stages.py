"""The demo's child stages: each one of the project's own commands in a child process.

:func:`run_stages` runs a list of :class:`Stage` in order, each with its progress line, a
watchdog that stops a stage whose progress on disk has stalled, one retry for a stage that died
of a signal (Dr.Jit's LLVM backend once segfaulted), and its CPU seconds (user + system of its
whole process tree, from ``os.wait4``). Stages that do not need each other's output run
``parallel`` at a time: after the measurement, the export, the codec trade table, the material
preview, the fidelity check and the viewer each use one or two cores; on 2 cores the full demo's
five took 400 s side by side against 511 s one after the other (docs/full-job.md, fifth run).

A signal (:class:`DemoSignal`, ``KeyboardInterrupt``) while stages run is passed on to every
running child, which is waited for (outputs are only ever written whole, so nothing half-written
is left), and then raised again. A stage that fails or stalls stops the others the same way and
raises :class:`StageFailed`, naming the stage and its log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from btfrig.errors import BtfrigError
from btfrig.progress import ProgressLine

__all__ = ["Stage", "run_stages", "StageFailed", "DemoSignal", "STALL_S", "POLL_EVERY_S"]

#: A stage whose progress (``poll``) has not moved for this long is stopped as stalled.
STALL_S = 600.0

#: Seconds between two progress polls. A poll once re-read the run's whole journal (6736 shots for
#: ``--full``): every second that cost ~40 % of the measurement's CPU time, every 5 s still ~20 % of a core;
#: it now reads only the appended lines (:class:`btfrig.runformat.JournalProgress`).
POLL_EVERY_S = 5.0

#: Seconds a stopped stage may take to end before it is killed.
STOP_GRACE_S = 120.0


class StageFailed(BtfrigError):
    """A demo stage exited non-zero or stalled; the message names the stage and its log."""


class DemoSignal(BaseException):
    """SIGTERM arrived (raised by the demo's handler; not an ``Exception``, so no stage's error
    handling swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@dataclass
class Stage:
    """One child command of the demo.

    Parameters
    ----------
    name : str
        The stage's name: its progress line, its log ``LOGS/NAME.log``, its timing.
    argv : list of str
        The command.
    needs : tuple of str
        Stages (of the same :func:`run_stages` call) whose outputs it reads; it starts after them.
    poll : callable, optional
        ``poll() -> (done, total)`` from disk, for the progress line and the stall watchdog.
    unit : str
        What ``poll`` counts.
    stall_s : float
        With ``poll``: stop the stage when ``done`` has not moved for this many seconds.
    signal_retries : int
        Run a stage that died of a signal (not one that exited with an error) again, at most this
        often, saying so; the earlier attempt's log is kept as ``NAME.N.log``.
    poll_every_s : float
        Least seconds between two polls.
    total : int
        The progress line's total before the first poll.
    """

    name: str
    argv: list
    needs: tuple = ()
    poll: Callable | None = None
    unit: str = "steps"
    stall_s: float = STALL_S
    signal_retries: int = 0
    poll_every_s: float = POLL_EVERY_S
    total: int = 1


class _Child:
    """One running attempt of a stage."""

    def __init__(self, stage: Stage, logs: Path, stream, whole_lines: bool):
        self.stage = stage
        logs.mkdir(exist_ok=True)
        self.log_path = logs / f"{stage.name}.log"
        if self.log_path.exists():  # a retry or a resumed demo: keep the earlier attempt's log
            n = 1
            while (logs / f"{stage.name}.{n}.log").exists():
                n += 1
            os.replace(self.log_path, logs / f"{stage.name}.{n}.log")
        self.prog = ProgressLine(stage.name, stage.total, stream=stream, unit=stage.unit, every_s=10.0)
        if whole_lines:  # two stages at once: one rewritten terminal line would mix them
            self.prog.tty = False
        self.cpu_s = 0.0
        with open(self.log_path, "w") as lf:
            lf.write("$ " + " ".join(map(str, stage.argv)) + "\n")
            lf.flush()
            self.proc = subprocess.Popen(stage.argv, stdout=lf, stderr=subprocess.STDOUT, env={**os.environ})
        now = time.monotonic()
        self.last_done, self.last_move, self.last_poll = -1, now, -float("inf")

    def reaped(self) -> bool:
        """Whether the child has ended; if so its exit status and CPU seconds are set."""
        if self.proc.returncode is not None:
            return True
        pid, status, ru = os.wait4(self.proc.pid, os.WNOHANG)
        if pid == 0:
            return False
        self.proc.returncode = os.waitstatus_to_exitcode(status)
        self.cpu_s = ru.ru_utime + ru.ru_stime  # its whole tree: wait4 counts the descendants it reaped
        return True

    def watch(self) -> None:
        """Update the progress line; kill the child and raise :class:`StageFailed` when it has stalled."""
        st = self.stage
        if st.poll is None:
            self.prog.update(0)
            return
        now = time.monotonic()
        if now - self.last_move > st.stall_s:
            self.proc.kill()
            self.proc.wait()
            raise StageFailed(f"stage {st.name} stalled: no progress for {st.stall_s:.0f} s "
                              f"({max(self.last_done, 0)} {st.unit} done); stopped it. Log: {self.log_path}")
        if now - self.last_poll < st.poll_every_s:
            return
        self.last_poll = now
        try:
            done, total = st.poll()
        except Exception:  # noqa: BLE001 - progress is best effort while the stage starts up
            return
        if done is not None:
            if done != self.last_done:
                self.last_done, self.last_move = done, now
            self.prog.total = max(1, total)
            self.prog.update(done)


def _stop(children, signum: int, grace_s: float = STOP_GRACE_S) -> None:
    """Pass ``signum`` to every running child, then wait for each (a measurement stops at a shot
    boundary and leaves a resumable run); kill one that takes longer than ``grace_s``."""
    import logging

    live = [c for c in children if c.proc.poll() is None]
    for c in live:
        try:
            c.proc.send_signal(signum)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + grace_s
    for c in live:
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            logging.getLogger(__name__).warning("stage %s did not stop within %.0f s of signal %d; killed (log: %s)",
                                                c.stage.name, grace_s, signum, c.log_path)
            c.proc.kill()
            c.proc.wait()


def _last_line(log_path: Path) -> str:
    """The stage's own last word: its last line that is not a progress line, cut to 300 characters."""
    lines = [ln.strip() for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
    for ln in reversed(lines):
        if not ln.startswith("$ ") and " ETA " not in ln:
            return ln[:300]
    return "no output"


def _cpu_note(cpu_s: float, wall_s: float) -> str:
    """``CPU 812 s = 1.84 cores``: what a stage's wall time bought, for the done line."""
    return f"CPU {cpu_s:.0f} s = {cpu_s / max(wall_s, 1e-9):.2f} cores"


def run_stages(stages, *, logs, stream, parallel: int = 1, on_running=None, cpu_s: dict | None = None,
               tick_s: float = 1.0) -> dict:
    """Run ``stages`` in order, at most ``parallel`` at once, each after the stages it ``needs``.

    Parameters
    ----------
    stages : list of Stage
    logs : path
        Directory of the stages' logs.
    stream : text stream
        Progress and done lines.
    parallel : int
        Most stages running at once (1: one after the other).
    on_running : callable, optional
        Called with the names of the running stages whenever they change (the demo's stop line
        names them).
    cpu_s : dict, optional
        Each finished stage's CPU seconds are added to it under its name.
    tick_s : float
        Seconds between two looks at the running stages.

    Returns
    -------
    dict
        Each stage's wall seconds (its last attempt's).

    Raises
    ------
    StageFailed
        A stage exited non-zero (or died of a signal more often than it may be retried) or stalled;
        the stages still running were stopped with SIGTERM first.
    DemoSignal, KeyboardInterrupt
        Passed on to every running stage, which was waited for.
    """
    names = [s.name for s in stages]
    for s in stages:
        unknown = [n for n in s.needs if n not in names[:names.index(s.name)]]
        if unknown:
            raise ValueError(f"stage {s.name} needs {unknown}, which do not run before it")
    pending, running, done, walls = list(stages), [], set(), {}
    retries = {s.name: s.signal_retries for s in stages}
    whole_lines = parallel > 1
    running_names = None
    try:
        while pending or running:
            for s in list(pending):
                if len(running) >= max(1, parallel):
                    break
                if all(n in done for n in s.needs):
                    pending.remove(s)
                    running.append(_Child(s, Path(logs), stream, whole_lines))
            if on_running is not None and [c.stage.name for c in running] != running_names:
                running_names = [c.stage.name for c in running]
                on_running(running_names)
            time.sleep(tick_s)
            for c in list(running):
                if not c.reaped():
                    c.watch()
                    continue
                running.remove(c)
                st, rc = c.stage, c.proc.returncode
                if cpu_s is not None:
                    cpu_s[st.name] = cpu_s.get(st.name, 0.0) + c.cpu_s
                if rc < 0 and retries[st.name] > 0:
                    retries[st.name] -= 1
                    stream.write(f"btfrig demo: stage {st.name} died of signal {-rc}; running it once more "
                                 f"(log of the failed attempt kept beside {c.log_path})\n")
                    running.append(_Child(st, Path(logs), stream, whole_lines))
                    continue
                if rc != 0:
                    raise StageFailed(f"stage {st.name} failed (exit {rc}): {_last_line(c.log_path)}; "
                                      f"log: {c.log_path}")
                walls[st.name] = c.prog.finish(_cpu_note(c.cpu_s, time.monotonic() - c.prog.t0))
                done.add(st.name)
    except DemoSignal as sig:
        _stop(running, sig.signum)
        raise
    except KeyboardInterrupt:
        _stop(running, signal.SIGINT)
        raise
    except BaseException:  # a failed or stalled stage, or a child that could not start: none is left running
        _stop(running, signal.SIGTERM)
        raise
    return walls
