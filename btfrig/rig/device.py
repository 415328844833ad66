"""The small device interface shared by every driver (after bluesky/ophyd ``protocols.py``).

Code above the drivers (the acquisition engine, ``btfrig check``) only sees this interface, so it
never knows whether a device is real hardware or a simulated twin on a pseudo-terminal.

- :class:`Status` tracks one asynchronous operation (a move, a warm-up, a capture): ``done``,
  ``success``, ``exception``, ``result``, ``wait(timeout)`` and progress callbacks.
- :class:`Device` is the protocol: ``name``, ``read()``, ``describe()``, ``set(value)``,
  ``trigger()``, ``stop()``, ``connect()``, ``close()``.
- :class:`Limits` is a declarative range; :meth:`Limits.check` refuses a value before anything
  is sent to the device.
- Errors: :class:`DeviceError` (base), :class:`DeviceTimeout`, :class:`DeviceFault`,
  :class:`LimitError`. Each carries the device name and a one-line human message.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

from btfrig.errors import BtfrigError

log = logging.getLogger(__name__)

#: Logger for raw device traffic (bytes on the wire), at DEBUG.
traffic_log = logging.getLogger("btfrig.rig.traffic")

__all__ = [
    "Device",
    "DeviceError",
    "DeviceFault",
    "DeviceTimeout",
    "LimitError",
    "Limits",
    "Status",
    "poll_intervals",
    "traffic_log",
    "wait_all",
]


class DeviceError(BtfrigError):
    """A device did not do what it was asked.

    Parameters
    ----------
    device : str
        The device's name as configured (e.g. ``"rail"``, ``"pos1"``, ``"lamp"``).
    message : str
        A one-line human explanation; ``str(exc)`` is ``"DEVICE: MESSAGE"``.
    """

    def __init__(self, device: str, message: str):
        self.device = str(device)
        self.message = str(message)
        super().__init__(f"{self.device}: {self.message}")

    def __reduce__(self):
        return (type(self), (self.device, self.message))


class DeviceTimeout(DeviceError):
    """No (or no timely) answer, or an operation did not finish within its timeout."""


class DeviceFault(DeviceError):
    """The device reported a fault (hardware error bits, alarm, error code, lamp failure).

    Attributes
    ----------
    code : str or int or None
        The device's own fault code or names (e.g. ``"overload"``, ``"ALARM:1"``).
    """

    def __init__(self, device: str, message: str, code: Any = None):
        super().__init__(device, message)
        self.code = code

    def __reduce__(self):
        return (type(self), (self.device, self.message, self.code))


class LimitError(DeviceError, ValueError):
    """A value was outside the device's configured limits; nothing was sent."""


@dataclass(frozen=True)
class Limits:
    """A closed, declarative range ``[low, high]`` in ``units``.

    Examples
    --------
    >>> Limits(-90.0, 90.0, "deg").check(10.0, device="pos1")
    10.0
    """

    low: float
    high: float
    units: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low <= self.high):
            raise ValueError(f"bad limits [{self.low}, {self.high}]")

    def check(self, value, *, device: str, what: str = "value") -> float:
        """Return ``value`` as float, or raise :class:`LimitError` when outside (or not finite)."""
        v = float(value)
        if not math.isfinite(v) or v < self.low or v > self.high:
            u = f" {self.units}" if self.units else ""
            raise LimitError(device, f"{what} {v:g}{u} outside limits [{self.low:g}, {self.high:g}]{u}")
        return v

    def check_index(self, value, *, device: str, what: str = "index") -> int:
        """``value`` as an int within the limits (a selector position), or :class:`LimitError`."""
        v = self.check(value, device=device, what=what)
        if v != int(v):
            raise LimitError(device, f"{what} {v:g} is not an integer")
        return int(v)

    def as_dict(self) -> dict:
        return {"low": self.low, "high": self.high, "units": self.units}


class Status:
    """The state of one asynchronous operation.

    A driver creates a Status, starts the work (often in a thread) and calls
    :meth:`set_finished` or :meth:`set_exception` once. Callers wait with :meth:`wait`, or
    register callbacks.

    Parameters
    ----------
    device : str
        Name of the device doing the work (used in timeout messages).
    timeout : float or None
        Default timeout of :meth:`wait`, seconds (wall clock).
    """

    def __init__(self, device: str = "", *, timeout: float | None = None):
        self.device = device
        self.timeout = timeout
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._exception: BaseException | None = None
        self._result: Any = None
        self._callbacks: list[Callable[[Status], None]] = []
        self._progress_cbs: list[Callable[[float], None]] = []
        self.started = time.monotonic()

    # -- driver side -----------------------------------------------------------------------
    def set_finished(self, result: Any = None) -> None:
        """Mark success, with an optional result (e.g. file info of a capture)."""
        self._complete(None, result)

    def set_exception(self, exc: BaseException) -> None:
        """Mark failure with ``exc`` (normally a :class:`DeviceError`)."""
        self._complete(exc, None)

    def report_progress(self, fraction: float) -> None:
        """Tell progress callbacks how far along the work is, ``fraction`` in [0, 1]."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        self._progress = fraction
        for cb in list(self._progress_cbs):
            self._call_progress(cb, fraction)

    @staticmethod
    def _call_progress(cb, fraction: float) -> None:
        try:
            cb(fraction)
        except Exception:  # a broken callback must not kill the driver
            log.exception("progress callback failed")

    def _complete(self, exc, result) -> None:
        with self._lock:
            if self._event.is_set():
                return
            self._exception, self._result = exc, result
            self._event.set()
            cbs = list(self._callbacks)
        for cb in cbs:
            try:
                cb(self)
            except Exception:
                log.exception("status callback failed")

    # -- caller side -----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self._event.is_set()

    @property
    def success(self) -> bool:
        return self._event.is_set() and self._exception is None

    @property
    def exception(self) -> BaseException | None:
        return self._exception

    @property
    def result(self) -> Any:
        """The value given to :meth:`set_finished` (None until done)."""
        return self._result

    def add_callback(self, cb: Callable[[Status], None]) -> None:
        """Call ``cb(status)`` once when done (at once if already done)."""
        with self._lock:
            if not self._event.is_set():
                self._callbacks.append(cb)
                return
        cb(self)

    def add_progress_callback(self, cb: Callable[[float], None]) -> None:
        """Call ``cb(fraction)`` on each progress report; at once with the latest one, if any
        (work may report before the caller subscribes, e.g. when simulated time jumps ahead)."""
        self._progress_cbs.append(cb)
        latest = getattr(self, "_progress", None)
        if latest is not None:
            self._call_progress(cb, latest)

    def wait(self, timeout: float | None = None) -> Any:
        """Block until done; return the result or raise the operation's exception.

        Raises
        ------
        DeviceTimeout
            When not done within ``timeout`` seconds (default: the Status's own timeout).
        """
        timeout = self.timeout if timeout is None else timeout
        if not self._event.wait(timeout):
            raise DeviceTimeout(self.device, f"operation not finished within {timeout:g} s")
        if self._exception is not None:
            raise self._exception
        return self._result

    @classmethod
    def finished(cls, device: str = "", result: Any = None) -> Status:
        """A Status that is already done (for operations that complete synchronously)."""
        st = cls(device)
        st.set_finished(result)
        return st

    @classmethod
    def failed(cls, device: str, exc: BaseException) -> Status:
        st = cls(device)
        st.set_exception(exc)
        return st

    @classmethod
    def run_in_thread(cls, device: str, fn: Callable[[Status], Any], *, timeout: float | None = None) -> Status:
        """Run ``fn(status)`` in a daemon thread; its return value becomes the result."""
        st = cls(device, timeout=timeout)

        def target():
            try:
                st.set_finished(fn(st))
            except BaseException as exc:  # noqa: BLE001 - delivered to the waiter
                st.set_exception(exc)

        threading.Thread(target=target, name=f"status-{device}", daemon=True).start()
        return st

    def __repr__(self) -> str:
        state = "pending" if not self.done else ("ok" if self.success else f"failed: {self._exception}")
        return f"Status({self.device!r}, {state})"


def wait_all(statuses, timeout: float | None = None) -> list:
    """Wait for every Status (all of them, even when one fails); raise the first failure.

    ``timeout`` is a shared wall-clock budget in seconds for all of them.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    results, first_exc = [], None
    for st in statuses:
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            results.append(st.wait(left if left is not None else st.timeout))
        except Exception as exc:
            results.append(None)
            first_exc = first_exc or exc
    if first_exc is not None:
        raise first_exc
    return results


def poll_intervals(first: float = 0.0005, longest: float = 0.01):
    """Sleep times (s) for polling a device until done: ``first``, doubling up to ``longest``.

    Short moves (a fast simulated clock, a small step) are seen done within a millisecond or
    two, long ones are polled at ``longest`` without loading the bus.
    """
    t = first
    while True:
        yield t
        t = min(2.0 * t, longest)


@runtime_checkable
class Device(Protocol):
    """What every device offers. Positions/values are in the device's declared ``units``.

    ``read()`` returns ``{"value": ..., ...}`` plus device-specific readings (e.g. ``moving``,
    ``hardware_error``); ``describe()`` returns at least ``model``, ``firmware``, ``units`` and
    ``limits`` (a :meth:`Limits.as_dict` or None).
    """

    name: str

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def read(self) -> dict: ...

    def describe(self) -> dict: ...

    def set(self, value) -> Status: ...

    def trigger(self) -> Status: ...

    def stop(self) -> None: ...
