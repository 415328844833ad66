"""One overall progress line per stage, with an ETA, for the demo and the batch.

On a terminal the line is rewritten in place; otherwise (CI logs, pipes) a line is printed
at most every ``every_s`` seconds and at the end, so logs stay short.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "fmt_duration"]


def fmt_duration(s: float | None) -> str:
    """``75.2`` -> ``"1m15s"``; ``None`` -> ``"?"``."""
    if s is None or s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class Progress:
    """Progress of one stage: ``update(done)`` or ``advance(n)``, then ``finish()``.

    The ETA is the elapsed time per unit so far times the units left (units are assumed to
    cost alike; ``eta_s`` can be given explicitly by a stage that knows better).
    """

    def __init__(self, stage: str, total: int, *, stream=None, every_s: float = 5.0, unit: str = "items"):
        self.stage, self.total, self.unit = stage, max(0, int(total)), unit
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every_s = every_s
        self.t0 = time.monotonic()
        self._last = -1e9
        self.done = 0

    def line(self, eta_s=None) -> str:
        el = time.monotonic() - self.t0
        if eta_s is None and self.done > 0 and self.total:
            eta_s = el / self.done * (self.total - self.done)
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"[{self.stage}] {self.done}/{self.total} {self.unit} ({pct:3.0f}%), "
                f"elapsed {fmt_duration(el)}, ETA {fmt_duration(eta_s if self.done < self.total else 0)}")

    def update(self, done: int, *, eta_s=None, force: bool = False) -> None:
        self.done = int(done)
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line(eta_s).ljust(79))
            self.stream.flush()
        elif force or now - self._last >= self.every_s:
            self.stream.write(self.line(eta_s) + "\n")
            self.stream.flush()
            self._last = now

    def advance(self, n: int = 1, **kw) -> None:
        self.update(self.done + n, **kw)

    def finish(self, note: str = "") -> float:
        """Print the final line and return the stage's elapsed seconds."""
        self.done = max(self.done, self.total)
        el = time.monotonic() - self.t0
        text = f"[{self.stage}] done: {self.done} {self.unit} in {fmt_duration(el)}" + (f" ({note})" if note else "")
        self.stream.write(("\r" + text.ljust(79) if self.tty else text) + "\n")
        self.stream.flush()
        return el
