"""Line-oriented serial plumbing shared by the GRBL controller and the lamp drivers."""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from btfrig.rig.device import DeviceError, traffic_log

__all__ = ["SerialLine"]


class SerialLine:
    """Open/close a pyserial port and move whole lines over it, logging raw traffic at DEBUG.

    Subclasses set ``name``, ``port_name``, ``baudrate``, ``_ser = None`` and ``_lock`` (an
    RLock) in their ``__init__``, and call :meth:`_open` from ``connect``.
    """

    name: str
    port_name: str
    baudrate: int
    _ser: Any  # serial.Serial when open, else None
    _lock: threading.RLock
    #: How waits for a reply that comes only when the device is done pass (``Station.from_config(..., idle=...)``).
    idle: Callable[[float], None] = staticmethod(time.sleep)

    def _open(self) -> bool:
        """Open the port; False when it was already open. Raises :class:`DeviceError`."""
        if self._ser is not None:
            return False
        import serial

        try:
            self._ser = serial.serial_for_url(self.port_name, baudrate=self.baudrate, timeout=0.05)
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(self.name, f"cannot open {self.port_name}: {exc}") from exc
        return True

    def close(self) -> None:
        with self._lock:
            if self._ser is not None:
                self._ser.close()
                self._ser = None

    def _write(self, data: bytes, *, shown=None) -> None:
        """Send raw bytes; the traffic log shows ``shown`` (default: the bytes)."""
        if self._ser is None:
            raise DeviceError(self.name, "not connected")
        traffic_log.debug("%s > %r", self.port_name, data if shown is None else shown)
        self._ser.write(data)

    def _write_line(self, line: str) -> None:
        """Send one ASCII text line terminated by a newline."""
        self._write(line.encode("ascii") + b"\n", shown=line)

    def _readline(self, deadline: float, *, idle: bool = False) -> str | None:
        """One reply line (stripped) before ``time.monotonic()`` reaches ``deadline``, else None.

        ``idle=True`` waits through ``self.idle`` between reads (a reply that comes only when
        the device is done, so simulated time must pass)."""
        buf = b""
        while time.monotonic() < deadline:
            buf += self._ser.readline()
            if buf.endswith(b"\n"):
                line = buf.decode("ascii", "replace").strip()
                traffic_log.debug("%s < %r", self.port_name, line)
                return line
            if idle:
                self.idle(0.002)
        return None
