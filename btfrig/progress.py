"""Progress lines with a rate and an ETA: the one implementation for the whole package.

:func:`format_eta` writes a duration as ``HH:MM:SS``, and from one day on as ``Nd HH:MM:SS``
(a 14-hour measurement and a 3-day batch both read right; ``time.strftime`` on a duration
wraps at 24 h). :class:`ProgressLine` is the line of one stage (postprocess, batch, the demo's
stages): on a terminal it is rewritten in place; otherwise (CI logs, pipes) one line is printed
at most every ``every_s`` seconds and when the stage completes, so logs stay short.

A bottom module: it imports nothing of btfrig, and every layer may use it.
"""

from __future__ import annotations

import math
import sys
import time

__all__ = ["ProgressLine", "format_eta"]


def format_eta(seconds: float | None) -> str:
    """A duration in seconds as ``HH:MM:SS``, or ``Nd HH:MM:SS`` from 24 h on.

    Parameters
    ----------
    seconds : float or None
        The duration (s). ``None``, NaN, infinite or negative (not known) give ``"?"``.

    Returns
    -------
    str

    Examples
    --------
    >>> format_eta(0), format_eta(3723.4), format_eta(93784)
    ('00:00:00', '01:02:03', '1d 02:03:04')
    >>> format_eta(float("inf")), format_eta(None)
    ('?', '?')
    """
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    days, s = divmod(s, 86400)
    hms = f"{s // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"
    return f"{days}d {hms}" if days else hms


class ProgressLine:
    """The progress of one stage: ``update(done)`` or ``advance(n)``, then ``finish()``.

    ``line()`` is ``[stage] done/total unit (pct%), rate unit/s, elapsed HH:MM:SS, ETA HH:MM:SS``.
    The rate is units done per second of the stage's wall clock so far; the ETA is the units
    left at that rate (units are assumed to cost alike; a stage that knows better passes
    ``eta_s``).

    Parameters
    ----------
    stage : str
        Names the stage on every line.
    total : int
        Units the stage has to do (may be raised later through ``.total``).
    stream : text stream, optional
        Default ``sys.stderr``.
    every_s : float
        Least seconds between two printed lines when the stream is not a terminal.
    unit : str
        What is counted (``"shots"``, ``"frames"``).
    """

    def __init__(self, stage: str, total: int, *, stream=None, every_s: float = 5.0, unit: str = "items"):
        self.stage, self.total, self.unit = stage, max(0, int(total)), unit
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every_s = float(every_s)
        self.t0 = time.monotonic()
        self._last = -math.inf
        self._shown = -1  # units done at the last printed line
        self.done = 0

    def rate(self, now: float | None = None) -> float:
        """Units done per second since the stage began (0 before the first one)."""
        el = (time.monotonic() if now is None else now) - self.t0
        return self.done / el if el > 0 else 0.0

    def line(self, eta_s: float | None = None) -> str:
        now = time.monotonic()
        rate = self.rate(now)
        left = max(self.total - self.done, 0)
        if eta_s is None:
            eta_s = 0.0 if left == 0 else (left / rate if rate > 0 else None)
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"[{self.stage}] {self.done}/{self.total} {self.unit} ({pct:.1f}%), {rate:.2f} {self.unit}/s, "
                f"elapsed {format_eta(now - self.t0)}, ETA {format_eta(eta_s)}")

    def update(self, done: int, *, eta_s: float | None = None, force: bool = False) -> None:
        """Set the units done and print the line (on a terminal always, else at most every ``every_s``
        seconds, and once when the stage reaches its total)."""
        self.done = int(done)
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line(eta_s).ljust(79))
            self.stream.flush()
        elif force or now - self._last >= self.every_s or (0 < self.total <= self.done and self._shown < self.total):
            self.stream.write(self.line(eta_s) + "\n")
            self.stream.flush()
            self._last, self._shown = now, self.done

    def advance(self, n: int = 1, **kw) -> None:
        self.update(self.done + n, **kw)

    def finish(self, note: str = "") -> float:
        """Print the final line and return the stage's elapsed seconds."""
        self.done = max(self.done, self.total)
        el = time.monotonic() - self.t0
        text = f"[{self.stage}] done: {self.done} {self.unit} in {format_eta(el)}" + (f" ({note})" if note else "")
        self.stream.write(("\r" + text.ljust(79) if self.tty else text) + "\n")
        self.stream.flush()
        return el
