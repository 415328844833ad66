"""The small device interfaces shared by every driver (after bluesky/ophyd ``protocols.py``).

Code above the drivers (the acquisition engine, ``btfrig check``, the :class:`~btfrig.rig.station.Station`)
only sees these interfaces, so it never knows whether a device is real hardware or a simulated
twin on a pseudo-terminal.

- :class:`Status` tracks one asynchronous operation (a move, a warm-up, a capture) with ophyd's
  semantics: it fails itself on its timeout and stops its device first, refuses a second
  completion (:class:`InvalidState`), and composes (``a & b``: :class:`AndStatus`).
- Small protocols, each a capability: :class:`Readable` (``read``, ``describe``),
  :class:`Movable` (``set(value) -> Status``, ``position``), :class:`Triggerable`
  (``trigger``), :class:`Stoppable` (``stop``), :class:`Connectable` (``connect``, ``close``);
  :class:`Device` is all of them (an axis, the lamp). A camera is readable, stoppable and
  captures; it is not movable.
- Group moves: an axis that moves together with its siblings (:class:`GroupAxis`) names its
  :class:`GroupMover`, the driver that sends all their goals in one transaction and tells when
  they are at rest. :func:`wait_until_done` is the one move-completion loop.
- :class:`Limits` is a declarative range; :meth:`Limits.check` refuses a value before anything
  is sent to the device.
- Errors: :class:`DeviceError` (base, a :class:`btfrig.errors.BtfrigError`), :class:`DeviceTimeout`,
  :class:`DeviceFault`, :class:`LimitError`. Each carries the device name, a one-line human
  message and a class attribute ``kind`` that classifies the fault for the run journal.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Protocol, Sequence, runtime_checkable

from btfrig.errors import BtfrigError

from btfrig.errors import BtfrigError

log = logging.getLogger(__name__)

#: Logger for raw device traffic (bytes on the wire), at DEBUG.
traffic_log = logging.getLogger("btfrig.rig.traffic")

__all__ = [
    "AndStatus",
    "Connectable",
    "Device",
    "DeviceError",
    "DeviceFault",
    "DeviceTimeout",
    "GroupAxis",
    "GroupMover",
    "Homing",
    "InvalidState",
    "LimitError",
    "Limits",
    "Movable",
    "Readable",
    "Status",
    "Stoppable",
    "TorqueSwitch",
    "Triggerable",
    "poll_intervals",
    "traffic_log",
    "wait_all",
    "wait_until_done",
]


class DeviceError(BtfrigError):
    """A device did not do what it was asked.

    Attributes
    ----------
    kind : str
        The class of fault, as the run journal records it: ``"device_error"`` here; each subclass
        sets its own (``"timeout"``, ``"device_fault"``, ``"limit"``, ``"capture_failed"``,
        ``"disk_full"``). Classify by ``exc.kind``, never by the class name.

    Parameters
    ----------
    device : str
        The device's name as configured (e.g. ``"rail"``, ``"pos1"``, ``"lamp"``).
    message : str
        A one-line human explanation; ``str(exc)`` is ``"DEVICE: MESSAGE"``.
    """

    kind = "device_error"

    def __init__(self, device: str, message: str):
        self.device = str(device)
        self.message = str(message)
        super().__init__(f"{self.device}: {self.message}")

    def __reduce__(self):
        return (type(self), (self.device, self.message))


class DeviceTimeout(DeviceError):
    """No (or no timely) answer, or an operation did not finish within its timeout."""

    kind = "timeout"


class DeviceFault(DeviceError):
    """The device reported a fault (hardware error bits, alarm, error code, lamp failure).

    Attributes
    ----------
    code : str or int or None
        The device's own fault code or names (e.g. ``"overload"``, ``"ALARM:1"``).
    """

    kind = "device_fault"

    def __init__(self, device: str, message: str, code: Any = None):
        super().__init__(device, message)
        self.code = code

    def __reduce__(self):
        return (type(self), (self.device, self.message, self.code))


class LimitError(DeviceError, ValueError):
    """A value was outside the device's configured limits; nothing was sent."""

    kind = "limit"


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


class InvalidState(RuntimeError):
    """A Status was completed twice (``set_finished`` / ``set_exception`` called again): a driver bug."""


class Status:
    """The state of one asynchronous operation (after ophyd's ``StatusBase``).

    A driver creates a Status, starts the work (often in a thread) and calls
    :meth:`set_finished` or :meth:`set_exception` exactly once; a second call raises
    :class:`InvalidState`. Callers wait with :meth:`wait`, register callbacks, or compose
    statuses: ``a & b`` (:class:`AndStatus`) finishes when both have, and fails as soon as one fails.

    With a ``timeout`` the Status fails itself with :class:`DeviceTimeout` when the work has not
    finished that many seconds after it was created, and calls ``stop()`` first (the device stops
    before any waiter learns of the failure, so a caller that retries does not race the stop).
    The driver's completion that comes after the timeout is accepted once and ignored.

    Parameters
    ----------
    device : str
        Name of the device doing the work (used in timeout messages).
    timeout : float or None
        Seconds (wall clock, from creation) after which the Status fails itself; None: never.
    stop : callable() or None
        Called once when the Status times out (normally the device's ``stop``); its errors are
        logged, not raised.
    """

    def __init__(self, device: str = "", *, timeout: float | None = None,
                 stop: Callable[[], None] | None = None):
        self.device = device
        self.timeout = None if timeout is None else float(timeout)
        self._stop = stop
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._reported = False  # set_finished / set_exception was called
        self._exception: BaseException | None = None
        self._result: Any = None
        self._callbacks: list[Callable[[Status], None]] = []
        self._progress_cbs: list[Callable[[float], None]] = []
        self._progress: float | None = None
        self.started = time.monotonic()
        self._timer: threading.Timer | None = None
        if self.timeout is not None:
            self._timer = threading.Timer(self.timeout, self._expire)
            self._timer.name, self._timer.daemon = f"status-timeout-{device}", True
            self._timer.start()

    # -- driver side -----------------------------------------------------------------------
    def set_finished(self, result: Any = None) -> None:
        """Mark success, with an optional result (e.g. file info of a capture).

        Raises
        ------
        InvalidState
            When the Status was already completed by :meth:`set_finished` or :meth:`set_exception`.
        """
        self._complete(None, result)

    def set_exception(self, exc: BaseException) -> None:
        """Mark failure with ``exc`` (normally a :class:`DeviceError`); :class:`InvalidState` on a second call."""
        if not isinstance(exc, BaseException):
            raise TypeError(f"set_exception needs an exception, got {exc!r}")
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

    def _complete(self, exc: BaseException | None, result: Any) -> None:
        with self._lock:
            if self._reported:
                raise InvalidState(f"{self!r}: set_finished() or set_exception() was already called")
            self._reported = True
            if self._event.is_set():
                return  # timed out already: the late report is accepted once, and ignored
            self._exception, self._result = exc, result
            self._event.set()
            cbs, self._callbacks = self._callbacks, []
        if self._timer is not None:
            self._timer.cancel()
        self._run_callbacks(cbs)

    def _expire(self) -> None:
        """The timeout passed: stop the device, then fail (unless the work finished meanwhile)."""
        if self._event.is_set():
            return
        log.warning("%s: operation not finished within %g s: stopping it", self.device or "status", self.timeout)
        if self._stop is not None:
            try:
                self._stop()
            except Exception:
                log.exception("%s: stop after the timeout failed", self.device)
        with self._lock:
            if self._event.is_set():
                return
            self._exception = DeviceTimeout(self.device, f"operation not finished within {self.timeout:g} s")
            self._event.set()
            cbs, self._callbacks = self._callbacks, []
        self._run_callbacks(cbs)

    def _run_callbacks(self, cbs) -> None:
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
        latest = self._progress
        if latest is not None:
            self._call_progress(cb, latest)

    def wait(self, timeout: float | None = None) -> Any:
        """Block until done; return the result or raise the operation's exception.

        Parameters
        ----------
        timeout : float or None
            Seconds to wait (wall clock, from now). None: until done, which a Status with its
            own timeout always is by then.

        Raises
        ------
        DeviceTimeout
            When not done within ``timeout`` seconds (the Status itself goes on), or when the
            Status failed itself on its own timeout.
        """
        if not self._event.wait(timeout):
            raise DeviceTimeout(self.device, f"operation not finished within {timeout:g} s")
        if self._exception is not None:
            raise self._exception
        return self._result

    def __and__(self, other: Status) -> AndStatus:
        """A Status that finishes when both have finished and fails when either fails."""
        return AndStatus(self, other)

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
    def run_in_thread(cls, device: str, fn: Callable[[Status], Any], *, timeout: float | None = None,
                      stop: Callable[[], None] | None = None) -> Status:
        """Run ``fn(status)`` in a daemon thread; its return value becomes the result.

        ``timeout`` and ``stop`` as for :class:`Status`: past the timeout the Status calls ``stop()``
        and fails; ``fn`` then still runs to its end (``stop`` should make it end soon).
        """
        st = cls(device, timeout=timeout, stop=stop)

        def target():
            try:
                result = fn(st)
            except BaseException as exc:  # noqa: BLE001 - delivered to the waiter
                st.set_exception(exc)
            else:
                st.set_finished(result)

        threading.Thread(target=target, name=f"status-{device}", daemon=True).start()
        return st

    def __repr__(self) -> str:
        state = "pending" if not self.done else ("ok" if self.success else f"failed: {self._exception}")
        return f"{type(self).__name__}({self.device!r}, {state})"


class AndStatus(Status):
    """Two statuses as one (``left & right``, after ophyd's ``AndStatus``).

    Fails with the first failure of either (without waiting for the other), finishes when both
    have finished. Its :attr:`result` is the list of the results of its parts (:attr:`parts`,
    flattened: ``(a & b & c).result == [a.result, b.result, c.result]``).
    """

    def __init__(self, left: Status, right: Status):
        super().__init__(f"{left.device} & {right.device}")
        self.left, self.right = left, right
        self.parts: list[Status] = [*_parts(left), *_parts(right)]
        self._decide_lock = threading.Lock()
        left.add_callback(self._child_done)
        right.add_callback(self._child_done)

    def _child_done(self, _child: Status) -> None:
        with self._decide_lock:
            if self._reported:
                return
            failed = next((p for p in self.parts if p.done and not p.success), None)
            if failed is not None:
                self.set_exception(failed.exception)  # type: ignore[arg-type]
            elif all(p.done for p in self.parts):
                self.set_finished([p.result for p in self.parts])

    def __contains__(self, status: Status) -> bool:
        return any(p is status for p in self.parts)


def _parts(st: Status) -> list[Status]:
    return list(st.parts) if isinstance(st, AndStatus) else [st]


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


def wait_until_done(checks: Iterable[Callable[[], bool]], idle: Callable[[float], None], *,
                    longest: float = 0.01) -> None:
    """The move-completion loop: poll every ``check()`` until each has returned True once.

    Each driver supplies its own check (one Sync Read of the servos' ``moving`` flags, one GRBL
    ``?`` report); a check raises (:class:`DeviceFault` on an alarm) to end the wait with that
    error. Between rounds the loop waits ``idle(seconds)`` (:func:`poll_intervals`, up to
    ``longest`` s); the simulated rig's ``idle`` moves simulated time to the devices' next event.
    """
    pending = list(checks)
    sleeps = poll_intervals(longest=longest)
    while pending:
        pending = [check for check in pending if not check()]
        if pending:
            idle(next(sleeps))


@runtime_checkable
class Readable(Protocol):
    """A device that reports readings.

    ``read()`` returns ``{"value": ..., ...}`` plus device-specific readings (e.g. ``moving``,
    ``hardware_error``); ``describe()`` returns at least ``model``, ``firmware`` and, for a
    positioner, ``units`` and ``limits`` (a :meth:`Limits.as_dict` or None).
    """

    name: str

    def read(self) -> dict: ...

    def describe(self) -> dict: ...


@runtime_checkable
class Movable(Protocol):
    """A device with a set-point: ``set(value)`` goes there (the Status finishes on arrival)."""

    def set(self, value: Any) -> Status: ...

    def position(self) -> Any: ...


@runtime_checkable
class Triggerable(Protocol):
    """A device that acquires on request (the Status result is its reading)."""

    def trigger(self) -> Status: ...


@runtime_checkable
class Stoppable(Protocol):
    """A device that can be stopped where it is (motion) or put in its safe state (lamp off)."""

    def stop(self) -> None: ...


@runtime_checkable
class Connectable(Protocol):
    """A device with a connection to open and release."""

    def connect(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class Device(Readable, Movable, Triggerable, Stoppable, Connectable, Protocol):
    """A positioner-like device: all of the small protocols (an axis, a selector, the lamp).
    Positions/values are in the device's declared ``units``."""


@runtime_checkable
class GroupMover(Protocol):
    """A driver that moves several of its axes in one transaction (a Dynamixel bus: one Sync Write).

    ``start_move({axis: goal})`` sends the goals (from :meth:`GroupAxis.goal`) and returns the
    completion check for :func:`wait_until_done`: ``check() -> bool``, True once they are all at
    rest, raising :class:`DeviceError` on a fault. ``positions(axes)`` reads them all,
    ``{axis name: position}``. Errors name the axis, not only the driver.
    """

    name: str

    def start_move(self, goals: Mapping[Any, Any]) -> Callable[[], bool]: ...

    def positions(self, axes: Sequence[Any]) -> dict: ...


@runtime_checkable
class GroupAxis(Device, Protocol):
    """An axis that moves together with the other axes of its :attr:`mover`.

    ``goal(value)`` validates a target and turns it into what the mover sends (ticks, a G-code
    line, an index); it raises :class:`LimitError` and sends nothing.
    """

    limits: Limits

    @property
    def mover(self) -> GroupMover: ...

    def goal(self, value: Any) -> Any: ...


@runtime_checkable
class TorqueSwitch(Protocol):
    """A mover whose axes hold only with their motor power on (servo torque)."""

    def set_torque(self, axes: Sequence[Any], on: bool) -> None: ...


@runtime_checkable
class Homing(Protocol):
    """An open-loop driver that re-references its axes on their home switches (GRBL ``$H``)."""

    name: str

    def home(self) -> None: ...
