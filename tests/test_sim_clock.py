"""Simulated time: virtual, paced at the scale, moved only by waits (sleep, idle to the next event)."""

import math
import threading
import time

import pytest

from btfrig.sim.clock import SimClock


def test_scaled_sleep_and_now():
    c = SimClock(200.0)
    t0, r0 = c.now(), time.monotonic()
    c.sleep(2.0)  # 10 ms of wall clock
    real = time.monotonic() - r0
    assert real > 0.009
    assert c.now() - t0 == pytest.approx(2.0, abs=1e-9)  # exactly the sleep, however long the host took
    assert c.to_real(2.0) == 0.01 and c.to_sim(0.01) == 2.0


def test_host_work_costs_no_simulated_time():
    c = SimClock(1e6)
    t0 = c.now()
    time.sleep(0.02)  # 20 ms of host-side work would be 20000 s at the old wall-clock x scale
    assert c.now() == t0


def test_wait_until_and_bad_scale():
    c = SimClock(1000.0)
    c.wait_until(c.now() + 5.0)
    assert c.now() == pytest.approx(5.0)
    c.wait_until(0.0)  # in the past: returns at once
    with pytest.raises(ValueError, match="time_scale must be > 0"):
        SimClock(0.0)


def test_idle_jumps_to_the_next_device_event_and_timers_fire():
    c = SimClock(math.inf)
    ends = [3.5, 7.25]
    c.add_source(lambda now: next((e for e in ends if e > now), None))
    fired = []
    c.call_at(5.0, lambda: fired.append(c.now()))
    c.idle()
    assert c.now() == 3.5 and not fired
    c.idle()
    assert c.now() == 5.0 and fired == [5.0]  # the timer is an event too
    c.idle()
    assert c.now() == 7.25
    t0 = time.monotonic()
    c.idle(0.01)  # nothing pending: waits briefly on the wall clock, time stays
    assert c.now() == 7.25 and time.monotonic() - t0 < 1.0


def test_driven_clock_other_threads_wait_passively():
    """While an engine drives, a camera's transfer sleep in a worker waits for the engine's idle."""
    c = SimClock(math.inf)
    c.drive()
    done = threading.Event()

    def transfer():
        c.sleep(1.5)
        done.set()

    threading.Thread(target=transfer, daemon=True).start()
    time.sleep(0.05)
    assert not done.is_set() and c.now() == 0.0  # nobody moved time
    c.sleep(0.01)  # the driver's exposure sleep: exact, does not skip to the transfer's end
    assert c.now() == pytest.approx(0.01)
    while not done.is_set():
        c.idle()
    assert c.now() == pytest.approx(1.5)
    c.undrive()
