"""Tests for btfrig.pipeline.progress: the per-stage progress line and its ETA."""

import io

from btfrig.pipeline.progress import Progress, fmt_duration


def test_fmt_duration():
    assert fmt_duration(5.2) == "5s" and fmt_duration(75) == "1m15s" and fmt_duration(7322) == "2h02m"
    assert fmt_duration(None) == "?" and fmt_duration(float("nan")) == "?"


def test_line_eta_and_finish(monkeypatch):
    t = [100.0]
    monkeypatch.setattr("btfrig.pipeline.progress.time.monotonic", lambda: t[0])
    out = io.StringIO()  # not a tty: one line per update at most every_s apart
    p = Progress("measure", 10, stream=out, every_s=5.0, unit="frames")
    t[0] = 104.0
    p.update(2)  # 4 s for 2 frames -> 16 s left
    assert out.getvalue().splitlines()[-1] == "[measure] 2/10 frames ( 20%), elapsed 4s, ETA 16s"
    t[0] = 105.0
    p.update(3)  # within every_s of the last line: not printed
    assert len(out.getvalue().splitlines()) == 1
    t[0] = 120.0
    assert p.finish() == 20.0
    assert out.getvalue().splitlines()[-1] == "[measure] done: 10 frames in 20s"
