"""The lamp's power supply through pyserial, SCPI-like line protocol (docs/protocols.md).

Every setting command is followed by ``SYST:ERR?`` so a refused command fails at once, with the
device's own error text. ``set(True)`` switches on and finishes when the lamp reports ``READY``
(after its warm-up); progress is reported on the Status while it warms up.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Mapping, Sequence

from btfrig.rig.device import DeviceError, DeviceFault, DeviceTimeout, Limits, Status
from btfrig.rig.serialline import SerialLine

log = logging.getLogger(__name__)

__all__ = ["Lamp", "LampSelector"]


class Lamp(SerialLine):
    """The lamp as a :class:`~btfrig.rig.device.Device` (value: output on/off).

    Parameters
    ----------
    name : str
    port : str
        Serial device path or pyserial URL.
    power_w : float or None
        Power set on connect, watts, within ``power_limits``.
    power_limits : Limits
    warmup_timeout_s : float
        Wall-clock seconds ``set(True)`` waits for ``READY``.
    """

    #: How poll loops wait for the device (``Station.from_config(..., idle=...)`` replaces it).
    idle: Callable[[float], None] = staticmethod(time.sleep)

    def __init__(self, name: str, port: str, *, baudrate: int = 9600, power_w: float | None = None,
                 power_limits: Limits = Limits(0.0, 250.0, "W"), warmup_timeout_s: float = 600.0,
                 timeout: float = 1.0, poll_s: float = 0.02, idle: Callable[[float], None] | None = None):
        self.name, self.port_name, self.baudrate = name, port, int(baudrate)
        if idle is not None:
            self.idle = idle
        self.power_w, self.power_limits = power_w, power_limits
        self.warmup_timeout_s, self.timeout, self.poll_s = warmup_timeout_s, float(timeout), poll_s
        self._ser = None
        self._lock = threading.RLock()
        self.idn: list[str] = []

    def connect(self) -> None:
        if not self._open():
            return
        self._ser.reset_input_buffer()
        self.idn = self.query("*IDN?").split(",")
        while self.query("SYST:ERR?").split(",", 1)[0] not in ("0", "+0"):
            pass  # drain old errors
        if self.power_w is not None:
            self.set_power(self.power_w)

    # -- line I/O ----------------------------------------------------------------------------
    def _send(self, line: str) -> None:
        self._write_line(line)

    def query(self, line: str) -> str:
        """Send a query, return its one-line reply (:class:`DeviceTimeout` if none)."""
        with self._lock:
            # The lamp speaks only when asked, so anything already waiting is the late reply to
            # an earlier query that timed out: read as this query's reply it would be taken for
            # the wrong answer (a SYST:ERR? string parsed as a state or a number).
            self._ser.reset_input_buffer()
            self._send(line)
            reply = self._readline(time.monotonic() + self.timeout)
            if reply is not None:
                return reply
            raise DeviceTimeout(self.name, f"no reply to {line!r} within {self.timeout:g} s")

    def command(self, line: str) -> None:
        """Send a setting command, then check ``SYST:ERR?``."""
        with self._lock:
            self._send(line)
            err = self.query("SYST:ERR?")
        code, _, text = err.partition(",")
        if code.strip() not in ("0", "+0"):
            text = text.strip().strip('"')
            if code.strip() == "-300":
                raise DeviceFault(self.name, f"{line!r}: lamp failure ({code.strip()}, {text}); replace the bulb",
                                  code=int(code))
            raise DeviceError(self.name, f"{line!r} refused: {code.strip()} {text}")

    # -- device ------------------------------------------------------------------------------
    def state(self) -> str:
        """``OFF``, ``WARMUP``, ``READY`` or ``FAIL``."""
        return self.query("STAT:LAMP?")

    def set_power(self, watts: float) -> None:
        w = self.power_limits.check(watts, device=self.name, what="power")
        self.command(f"SOUR:POW {w:.1f}")
        self.power_w = w

    def _fail_if_failed(self, state: str) -> None:
        if state == "FAIL":
            err = self.query("SYST:ERR?")
            raise DeviceFault(self.name, f"lamp failure (state FAIL, {err}); replace the bulb", code="FAIL")

    def position(self) -> bool:
        """Whether the output is on (``OUTP?``)."""
        return self.query("OUTP?") == "1"

    def read(self) -> dict:
        state = self.state()
        return {"value": self.query("OUTP?") == "1", "state": state, "power_w": float(self.query("SOUR:POW?"))}

    def describe(self) -> dict:
        idn = self.idn + [None] * 4
        return {"model": " ".join(x for x in idn[:2] if x), "serial": idn[2], "firmware": idn[3],
                "units": "on/off", "limits": self.power_limits.as_dict(), "port": self.port_name}

    def set(self, value: bool, *, timeout: float | None = None) -> Status:
        """Switch on (finishes when ``READY``, after the warm-up) or off (finishes at once)."""
        if not value:
            try:
                self.command("OUTP OFF")
            except DeviceError as exc:
                return Status.failed(self.name, exc)
            return Status.finished(self.name, False)

        def work(status):
            self.command("OUTP ON")
            t0 = time.monotonic()
            while True:
                state = self.state()
                self._fail_if_failed(state)
                if state == "READY":
                    return True
                if state == "OFF":
                    raise DeviceFault(self.name, "output went off during warm-up", code="OFF")
                status.report_progress(min(0.99, (time.monotonic() - t0) / max(self.warmup_timeout_s, 1e-9)))
                self.idle(self.poll_s)

        return Status.run_in_thread(self.name, work, timeout=timeout or self.warmup_timeout_s, stop=self.stop)

    def check_lit(self) -> None:
        """Raise :class:`DeviceFault` unless the lamp is on and ``READY`` (before each shot)."""
        state = self.state()
        self._fail_if_failed(state)
        if state != "READY":
            raise DeviceFault(self.name, f"lamp not ready (state {state})", code=state)

    def trigger(self) -> Status:
        return Status.finished(self.name, self.read())

    def stop(self) -> None:
        """Switch the lamp off (safe state)."""
        try:
            self.command("OUTP OFF")
        except DeviceError as exc:
            log.warning("%s: switching off failed: %s", self.name, exc)


class LampSelector:
    """A selector axis choosing which lamp of a multi-lamp unit (e.g. a dome's flashes) fires.

    ``SOUR:SEL <n>`` / ``SOUR:SEL?`` on the :class:`Lamp`'s line; positions 0..count-1. A group of
    one: the selector is its own :class:`~btfrig.rig.device.GroupMover` (selecting is immediate).
    """

    def __init__(self, name: str, lamp: Lamp, count: int):
        self.name, self.lamp, self.count = name, lamp, int(count)
        self.limits = Limits(0.0, float(self.count - 1))

    def check_index(self, value) -> int:
        """``value`` as an index, or :class:`LimitError` (nothing is sent)."""
        return self.limits.check_index(value, device=self.name)

    goal = check_index

    @property
    def mover(self) -> LampSelector:
        return self

    def start_move(self, goals: Mapping[LampSelector, int]) -> Callable[[], bool]:
        for sel, index in goals.items():
            sel.lamp.command(f"SOUR:SEL {index}")
        return lambda: True

    def positions(self, axes: Sequence[LampSelector]) -> dict[str, int]:
        return {a.name: a.position() for a in axes}

    def connect(self) -> None:
        self.lamp.connect()

    def close(self) -> None:
        """The lamp is closed by its owner (the Station)."""

    def position(self) -> int:
        return int(self.lamp.query("SOUR:SEL?"))

    def read(self) -> dict:
        return {"value": self.position()}

    def describe(self) -> dict:
        d = self.lamp.describe()
        return {**d, "units": "index", "limits": self.limits.as_dict(), "count": self.count}

    def set(self, value) -> Status:
        try:
            index = self.check_index(value)
            self.lamp.command(f"SOUR:SEL {index}")
        except DeviceError as exc:
            return Status.failed(self.name, exc)
        return Status.finished(self.name, index)

    def trigger(self) -> Status:
        return Status.finished(self.name, self.read())

    def stop(self) -> None:
        pass
