"""btfrig.clock: the protocol the engine and drivers wait through; the wall clock and the simulator's clock."""

import math
import threading

from btfrig.clock import Clock, WallClock
from btfrig.sim.clock import SimClock


def test_both_clocks_implement_the_protocol():
    assert isinstance(WallClock(), Clock) and isinstance(SimClock(10.0), Clock)
    assert not WallClock().virtual and SimClock(10.0).virtual
    assert WallClock().time_scale == 1.0 and SimClock(10.0).time_scale == 10.0


def test_wall_clock_moves_by_itself():
    c = WallClock()
    t0 = c.now()
    c.sleep(0.01)
    c.idle(0.0)
    assert c.now() - t0 >= 0.01
    assert c.start_worker(lambda: "status") == "status"


def test_sim_start_worker_returns_once_the_worker_waits_at_the_trigger_time():
    c = SimClock(math.inf)
    c.drive()  # this thread moves time; the worker's sleep waits passively
    ended = []

    def start():
        def work():
            c.sleep(1.0)  # a transfer of 1 s from the trigger
            ended.append(c.now())

        th = threading.Thread(target=work)
        th.start()
        return th

    before = c.waits_started
    th = c.start_worker(start)
    assert c.waits_started == before + 1  # the worker's wait began before start_worker returned
    c.sleep(0.25)  # the engine holds still for the exposure: the transfer is not delayed by it
    while th.is_alive():
        c.idle(0.002)
    assert ended == [1.0]
