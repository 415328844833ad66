"""Tests for btfrig.progress: format_eta past a day, and the per-stage progress line with rate and ETA."""

import io

import pytest

from btfrig.progress import ProgressLine, format_eta


@pytest.mark.parametrize("seconds, text", [
    (0, "00:00:00"), (0.4, "00:00:00"), (59.6, "00:01:00"), (3723, "01:02:03"), (86399, "23:59:59"),
    (86400, "1d 00:00:00"), (93784, "1d 02:03:04"), (14 * 86400 + 5, "14d 00:00:05"),
])
def test_format_eta(seconds, text):
    assert format_eta(seconds) == text


def test_format_eta_past_24_h_does_not_wrap():
    # time.strftime("%H:%M:%S", time.gmtime(s)), what the ETAs used, prints 26 h as 02:00:00
    assert format_eta(26 * 3600) == "1d 02:00:00"


@pytest.mark.parametrize("unknown", [None, float("inf"), float("nan"), -1.0])
def test_format_eta_unknown(unknown):
    assert format_eta(unknown) == "?"


def _clock(monkeypatch, start=100.0):
    t = [start]
    monkeypatch.setattr("btfrig.progress.time.monotonic", lambda: t[0])
    return t


def test_line_rate_eta_and_finish(monkeypatch):
    t = _clock(monkeypatch)
    out = io.StringIO()  # not a tty: one line per update at most every_s apart
    p = ProgressLine("measure", 10, stream=out, every_s=5.0, unit="frames")
    t[0] = 104.0
    p.update(2)  # 4 s for 2 frames -> 0.5 frames/s, 16 s left
    assert out.getvalue().splitlines()[-1] == \
        "[measure] 2/10 frames (20.0%), 0.50 frames/s, elapsed 00:00:04, ETA 00:00:16"
    t[0] = 105.0
    p.update(3)  # within every_s of the last line: not printed
    assert len(out.getvalue().splitlines()) == 1
    t[0] = 120.0
    assert p.finish() == 20.0
    assert out.getvalue().splitlines()[-1] == "[measure] done: 10 frames in 00:00:20"


def test_eta_past_a_day_and_before_the_first_unit(monkeypatch):
    t = _clock(monkeypatch)
    out = io.StringIO()
    p = ProgressLine("measure", 6561, stream=out, every_s=0.0, unit="frames")
    p.update(0)  # nothing done yet: no rate, no ETA
    assert out.getvalue().splitlines()[-1].endswith("0.00 frames/s, elapsed 00:00:00, ETA ?")
    t[0] += 3600.0
    p.update(100)  # 100 frames an hour -> 64.61 h left
    assert out.getvalue().splitlines()[-1].endswith("elapsed 01:00:00, ETA 2d 16:36:36")


def test_reaching_the_total_prints_once_and_an_explicit_eta_wins(monkeypatch):
    t = _clock(monkeypatch)
    out = io.StringIO()
    p = ProgressLine("postprocess", 3, stream=out, every_s=60.0, unit="shots")
    p.advance()  # the first line is printed at once
    t[0] += 1.0
    p.advance(2)  # within every_s, but the stage is complete: printed
    t[0] += 1.0
    p.update(3)  # complete again: not repeated
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[-1].startswith("[postprocess] 3/3 shots (100.0%)")
    assert lines[-1].endswith("ETA 00:00:00")
    q = ProgressLine("compress", 4, stream=out, every_s=0.0)
    q.update(0, eta_s=90061.0)
    assert out.getvalue().splitlines()[-1].endswith("ETA 1d 01:01:01")


def test_a_terminal_gets_the_line_rewritten_in_place(monkeypatch):
    _clock(monkeypatch)

    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    p = ProgressLine("trade", 2, stream=out, unit="tables")
    p.advance()
    p.advance()
    p.finish()
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1
