"""Simulated time."""

import time

import pytest

from btfrig.sim.clock import SimClock


def test_scaled_sleep_and_now():
    c = SimClock(200.0)
    t0, r0 = c.now(), time.monotonic()
    c.sleep(2.0)  # 10 ms of wall clock
    sim = c.now() - t0
    real = time.monotonic() - r0
    assert real > 0.009
    assert 2.0 <= sim <= real * 200.0 + 1e-6  # simulated time is wall time x scale
    assert c.to_real(2.0) == 0.01 and c.to_sim(0.01) == 2.0


def test_wait_until_and_bad_scale():
    c = SimClock(1000.0)
    c.wait_until(c.now() + 5.0)
    c.wait_until(0.0)  # in the past: returns at once
    with pytest.raises(ValueError, match="time_scale must be > 0"):
        SimClock(0.0)
