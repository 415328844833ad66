"""The rig's clock: how the engine and the drivers wait, and what time it is on the rig.

A bottom module: the acquisition engine and the drivers receive a :class:`Clock` and never learn
whether it is the wall clock of a real rig (:class:`WallClock`) or the virtual time of the
simulated rig (:class:`btfrig.sim.clock.SimClock`, which moves only while someone waits on it).
Only the composition root (:mod:`btfrig.assemble`) picks one.

All times are seconds. "Rig seconds" are seconds on this clock (simulated seconds for a virtual
clock); "wall seconds" are the host's.
"""

from __future__ import annotations

import time
from typing import Callable, Protocol, TypeVar, runtime_checkable

__all__ = ["Clock", "WallClock"]

T = TypeVar("T")


@runtime_checkable
class Clock(Protocol):
    """What waiting code needs of the rig's clock.

    Attributes
    ----------
    time_scale : float
        Rig seconds per wall second (1.0 for real hardware); a timeout in rig seconds is
        ``rig_s / time_scale`` wall seconds.
    virtual : bool
        True when time moves only while someone waits on the clock (the simulated rig): its readings
        are then reproducible and worth journaling, and a waiter whose device worker waits passively
        must move time itself (:meth:`idle`) instead of blocking.
    """

    time_scale: float
    virtual: bool

    def now(self) -> float:
        """Rig seconds since an arbitrary origin."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` rig seconds (settle, exposure)."""
        ...

    def idle(self, wall_s: float) -> None:
        """The host waits for the devices: let rig time move to the devices' next event, waiting at
        most about ``wall_s`` wall seconds when nothing is pending."""
        ...

    def start_worker(self, start: Callable[[], T]) -> T:
        """Call ``start()``, which starts a device worker that will wait on this clock (a camera
        download), and return its result once the worker has anchored its wait at the current rig
        time (or its result reports ``done``), so that time the caller spends next (holding still
        for the exposure) does not delay the worker."""
        ...


class WallClock:
    """The host's monotonic clock, for real hardware: time moves by itself.

    Examples
    --------
    >>> c = WallClock()
    >>> c.virtual, c.time_scale
    (False, 1.0)
    >>> c.start_worker(lambda: 42)
    42
    """

    time_scale = 1.0
    virtual = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def idle(self, wall_s: float) -> None:
        time.sleep(max(0.0, float(wall_s)))

    def start_worker(self, start: Callable[[], T]) -> T:
        return start()  # a real device's worker runs on the wall clock: nothing to anchor

    def __repr__(self) -> str:
        return "WallClock()"
