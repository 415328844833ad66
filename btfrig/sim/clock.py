"""Simulated time for the simulated rig.

All simulated motion, warm-up and exposure use one :class:`SimClock`. At ``time_scale`` s the
simulation runs s times faster than the wall clock: ``time_scale=1000`` turns a 2 s move into
2 ms of real waiting, so a 6561-shot run takes minutes while predicted (simulated) durations
still match what the simulated devices do.
"""

from __future__ import annotations

import threading
import time

__all__ = ["SimClock"]


class SimClock:
    """A clock running ``time_scale`` times faster than the wall clock.

    Parameters
    ----------
    time_scale : float
        Simulated seconds per wall-clock second, > 0 (1.0: real time).

    Examples
    --------
    >>> c = SimClock(1000.0)
    >>> c.to_real(2.0)  # a 2 s simulated move waits 2 ms
    0.002
    >>> t0 = c.now(); c.sleep(0.5); c.now() - t0 >= 0.5
    True
    """

    def __init__(self, time_scale: float = 1.0):
        time_scale = float(time_scale)
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = time_scale
        self._t0_real = time.monotonic()
        self._lock = threading.Lock()

    def now(self) -> float:
        """Simulated seconds since the clock was made."""
        return (time.monotonic() - self._t0_real) * self.time_scale

    def to_real(self, sim_s: float) -> float:
        """Wall-clock seconds that ``sim_s`` simulated seconds take."""
        return float(sim_s) / self.time_scale

    def to_sim(self, real_s: float) -> float:
        """Simulated seconds in ``real_s`` wall-clock seconds."""
        return float(real_s) * self.time_scale

    def sleep(self, sim_s: float) -> None:
        """Sleep ``sim_s`` simulated seconds (``sim_s / time_scale`` wall-clock seconds)."""
        if sim_s > 0:
            time.sleep(sim_s / self.time_scale)

    def wait_until(self, sim_t: float) -> None:
        """Sleep until simulated time ``sim_t``."""
        left = sim_t - self.now()
        if left > 0:
            self.sleep(left)

    def __repr__(self) -> str:
        return f"SimClock(time_scale={self.time_scale:g})"
