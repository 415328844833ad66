"""Simulated time for the simulated rig: a virtual clock that host-side overhead does not advance.

All simulated motion, warm-up and exposure use one :class:`SimClock`. Simulated time is virtual:
it stands still while the host computes or talks to the devices, and moves only while someone
*waits* on the clock:

- :meth:`SimClock.sleep` (settle, exposure, a camera's transfer) advances it by exactly the
  requested simulated seconds;
- :meth:`SimClock.idle` (a driver polling a device that is still busy) jumps it to the next
  pending event: the end of a move, of a warm-up, a scheduled device callback, another waiter's
  deadline. Simulated devices announce their next event through :meth:`SimClock.add_source`.

A jump of ``d`` simulated seconds is paced to take ``d / time_scale`` wall-clock seconds
(``time_scale=1``: real time; ``math.inf``: as fast as possible), so the wall clock still shrinks
at high scale while driver transactions cost no simulated time at all: predicted and simulated
durations agree at any scale, and simulated times do not depend on how loaded the host is.

While an acquisition engine drives the rig (:meth:`SimClock.drive`), sleeps of other threads
(a camera's transfer in its worker thread) wait passively for the time to come; only the
driving thread's sleeps and the drivers' idles move time. Otherwise every sleep moves time.

:class:`SimClock` implements the rig's :class:`btfrig.clock.Clock` protocol (``virtual`` is True).
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from typing import Callable, TypeVar

__all__ = ["SimClock"]

T = TypeVar("T")


class SimClock:
    """Virtual simulated time, paced at ``time_scale`` simulated seconds per wall-clock second.

    Parameters
    ----------
    time_scale : float
        Simulated seconds per wall-clock second, > 0 (1.0: real time, ``math.inf``: no pacing).

    Examples
    --------
    >>> c = SimClock(1000.0)
    >>> c.to_real(2.0)  # a 2 s simulated wait takes 2 ms
    0.002
    >>> t0 = c.now(); c.sleep(0.5); c.now() - t0
    0.5
    """

    #: time moves only while someone waits on it (:class:`btfrig.clock.Clock`)
    virtual = True

    def __init__(self, time_scale: float = 1.0):
        time_scale = float(time_scale)
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = time_scale
        self._t = 0.0
        self._cond = threading.Condition()
        self._seq = itertools.count()
        self._waits: list[tuple[float, int]] = []  # (deadline, seq) of every waiting thread
        self._timers: list[tuple[float, int, object]] = []  # (time, seq, callback)
        self._sources: list = []
        self._pacer: threading.Thread | None = None  # the thread now pacing time forward
        self._driver: threading.Thread | None = None
        self.waits_started = 0  # how many waits began (see wait_for_waiter)

    # -- reading -----------------------------------------------------------------------------
    def now(self) -> float:
        """Simulated seconds since the clock was made."""
        with self._cond:
            return self._t

    def to_real(self, sim_s: float) -> float:
        """Wall-clock seconds that ``sim_s`` simulated seconds of waiting take."""
        return 0.0 if math.isinf(self.time_scale) else float(sim_s) / self.time_scale

    def to_sim(self, real_s: float) -> float:
        """Simulated seconds in ``real_s`` wall-clock seconds of waiting."""
        return float(real_s) * self.time_scale

    # -- devices -----------------------------------------------------------------------------
    def add_source(self, next_event) -> None:
        """Register ``next_event(now) -> float | None``: a device's next state change after ``now``
        (simulated s), e.g. the end of its move; :meth:`idle` jumps there. Called without the
        clock's lock held, so it may take the device's own lock."""
        self._sources.append(next_event)

    def call_at(self, sim_t: float, callback) -> None:
        """Run ``callback()`` once simulated time reaches ``sim_t`` (in the thread advancing it)."""
        with self._cond:
            heapq.heappush(self._timers, (float(sim_t), next(self._seq), callback))
            due = self._pop_due()
            self._cond.notify_all()
        for fn in due:
            fn()

    def drive(self, thread: threading.Thread | None = None) -> None:
        """Make ``thread`` (default: the caller) the one whose sleeps move time; sleeps of other
        threads then wait passively (``None`` via :meth:`undrive` restores active sleeps)."""
        self._driver = thread or threading.current_thread()

    def undrive(self) -> None:
        self._driver = None

    # -- waiting -----------------------------------------------------------------------------
    def sleep(self, sim_s: float) -> None:
        """Wait ``sim_s`` simulated seconds (``sim_s / time_scale`` wall-clock seconds when this
        thread moves time; see the module docstring)."""
        if sim_s > 0:
            with self._cond:
                target = self._t + float(sim_s)
            self._wait(target, active=self._driver is None or threading.current_thread() is self._driver)

    def wait_until(self, sim_t: float) -> None:
        """Wait until simulated time ``sim_t`` (at once when it has passed)."""
        self._wait(float(sim_t), active=self._driver is None or threading.current_thread() is self._driver)

    def wait_for_waiter(self, since: int, *, wall_s: float = 1.0, done=lambda: False) -> bool:
        """Block (wall clock, at most ``wall_s``) until a wait began after ``waits_started`` was
        ``since``, or ``done()``: a driver that just started a device worker (a camera capture) lets
        the worker anchor its sleep at the trigger's simulated time before time moves on."""
        end = time.monotonic() + wall_s
        with self._cond:
            while self.waits_started <= since and not done():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.005))
            return True

    def start_worker(self, start: Callable[[], T]) -> T:
        """:meth:`btfrig.clock.Clock.start_worker`: call ``start()`` (it starts a worker thread that
        will wait on this clock, e.g. a camera's transfer) and return its result once that worker's
        wait has begun, or the result's ``done`` is true (at most 1 s wall clock): the worker then
        anchors its wait at the trigger's simulated time, not at a later one."""
        since = self.waits_started
        result = start()
        self.wait_for_waiter(since, done=lambda: bool(getattr(result, "done", False)))
        return result

    def next_event(self) -> float | None:
        """The earliest pending event after now: a device's, a timer's or a waiter's deadline."""
        now = self.now()
        times = [t for t in (src(now) for src in list(self._sources)) if t is not None and t > now]
        with self._cond:
            times += [d for d, _ in self._waits if d > self._t] + [t for t, _, _ in self._timers if t > self._t]
        return min(times) if times else None

    def idle(self, wall_s: float = 0.002) -> None:
        """The host waits for the devices: jump to :meth:`next_event` (paced); with no event
        pending, wait at most ``wall_s`` wall-clock seconds without moving time (the host itself
        is still busy, e.g. a worker thread writing a file)."""
        target = self.next_event()
        if target is not None:
            self._wait(target, active=True)
            return
        with self._cond:
            self._cond.wait(max(0.0, float(wall_s)))

    def _pop_due(self) -> list:
        due = []
        while self._timers and self._timers[0][0] <= self._t:
            due.append(heapq.heappop(self._timers)[2])
        return due

    def _stop_time(self) -> float:
        """Where time may go next: the earliest waiter deadline or timer still ahead (lock held;
        a waiter whose deadline passed may not have woken yet, the caller's own is ahead)."""
        stops = [d for d, _ in self._waits if d > self._t]
        if self._timers:
            stops.append(self._timers[0][0])
        return min(stops)

    def _wait(self, target: float, *, active: bool) -> None:
        me = threading.current_thread()
        with self._cond:
            if target <= self._t:
                return
            entry = (target, next(self._seq))
            heapq.heappush(self._waits, entry)
            self.waits_started += 1
            self._cond.notify_all()
            try:
                while self._t < target:
                    if not active or (self._pacer is not None and self._pacer is not me):
                        self._cond.wait(0.05)
                        continue
                    self._pacer = me
                    t0, w0, stop = self._t, time.monotonic(), self._stop_time()
                    wall = self.to_real(stop - t0)
                    if wall > 0:
                        self._cond.wait(wall)  # a new, earlier waiter or timer wakes it early
                    stop = self._stop_time()
                    new = stop if wall <= 0 else min(stop, t0 + (time.monotonic() - w0) * self.time_scale)
                    if new > self._t:
                        self._t = new
                    due = self._pop_due()
                    if due:
                        self._pacer = None
                        self._cond.release()
                        try:
                            for fn in due:
                                fn()
                        finally:
                            self._cond.acquire()
                    self._cond.notify_all()
            finally:
                self._waits.remove(entry)
                heapq.heapify(self._waits)
                if self._pacer is me:
                    self._pacer = None
                self._cond.notify_all()

    def __repr__(self) -> str:
        return f"SimClock(time_scale={self.time_scale:g}, now={self.now():.3f})"
