"""Serve a simulated device on a pseudo-terminal, so drivers open it like a real serial port.

:class:`PtyEndpoint` opens a pty pair (``os.openpty``; the slave is put in raw mode with
``tty.setraw`` so no echo or line editing happens), and serves the master side in a daemon
thread: every chunk of bytes the driver writes to ``path`` (the slave) is handed to the
device model's ``on_bytes(data, endpoint)``; the model answers with :meth:`PtyEndpoint.send`
(now) or :meth:`PtyEndpoint.send_later` (after a wall-clock delay, for late replies).

The slave fd stays open in the endpoint for its whole life, so a driver may close and reopen
the port without the master seeing EIO.
"""

from __future__ import annotations

import heapq
import logging
import os
import select
import threading
import time
import tty
from typing import Protocol

log = logging.getLogger(__name__)

__all__ = ["ByteHandler", "PtyEndpoint"]


class ByteHandler(Protocol):
    def on_bytes(self, data: bytes, endpoint: PtyEndpoint) -> None: ...


class PtyEndpoint:
    """A pseudo-terminal whose master side is served by ``handler`` in a thread.

    Parameters
    ----------
    handler : object with ``on_bytes(data, endpoint)``
        The device model; called in the endpoint's thread with the bytes received.
    name : str
        Name for the thread and log messages.

    Attributes
    ----------
    path : str
        The slave's device path (e.g. ``/dev/pts/7``) to open with pyserial / dynamixel_sdk.
    """

    def __init__(self, handler: ByteHandler, *, name: str = "pty"):
        self.handler = handler
        self.name = name
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._later: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"sim-{name}", daemon=True)
        self._thread.start()
        log.debug("%s: serving on %s", name, self.path)

    # -- replies -----------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        """Write ``data`` to the driver now."""
        if not data or self._stop.is_set():
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                time.sleep(0.0005)
                continue
            except OSError:
                return  # closed
            view = view[n:]

    def send_later(self, data: bytes, delay_s: float) -> None:
        """Write ``data`` after ``delay_s`` wall-clock seconds (a late reply)."""
        with self._lock:
            self._seq += 1
            heapq.heappush(self._later, (time.monotonic() + delay_s, self._seq, bytes(data)))
        os.write(self._wake_w, b"x")

    # -- serving -----------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                due = self._later[0][0] if self._later else None
            timeout = 0.2 if due is None else max(0.0, due - time.monotonic())
            try:
                r, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
            except (OSError, ValueError):
                return
            if self._stop.is_set():
                return
            if self._wake_r in r:
                os.read(self._wake_r, 4096)
            self._flush_due()
            if self._master in r:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    return
                if data:
                    try:
                        self.handler.on_bytes(data, self)
                    except Exception:  # a model bug must show, but not kill the port
                        log.exception("%s: simulated device failed on %r", self.name, data[:64])

    def _flush_due(self) -> None:
        now = time.monotonic()
        while True:
            with self._lock:
                if not self._later or self._later[0][0] > now:
                    return
                _, _, data = heapq.heappop(self._later)
            self.send(data)

    def close(self) -> None:
        """Stop serving and close the pty pair."""
        if self._stop.is_set():
            return
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyEndpoint:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PtyEndpoint({self.name!r}, {self.path!r})"
