"""The lamp driver against the simulated SCPI-like lamp on a pseudo-terminal."""

import logging
import math
import time

import pytest

from btfrig.rig.device import DeviceError, DeviceFault, DeviceTimeout, LimitError, Limits
from btfrig.rig.lamp import Lamp, LampSelector
from btfrig.sim.clock import SimClock
from btfrig.sim.faults import FaultPlan
from btfrig.sim.lamp import SimLamp
from btfrig.sim.pty import PtyEndpoint


@pytest.fixture
def make_lamp():
    opened = []

    def make(faults=None, *, time_scale=100.0, warmup_s=5.0, limits=(0.0, 250.0)):
        clock = SimClock(time_scale)
        plan = FaultPlan(faults)
        sim = SimLamp(clock, name="lamp", faults=plan, warmup_s=warmup_s, max_power_w=250.0)
        ep = PtyEndpoint(sim, name="lamp")
        lamp = Lamp("lamp", ep.path, power_limits=Limits(*limits, "W"), timeout=0.5, warmup_timeout_s=5.0)
        lamp.idle = clock.idle  # the sim clock moves only while a driver waits through it
        opened.append((ep, lamp))
        return clock, plan, sim, lamp

    yield make
    for ep, lamp in opened:
        lamp.close()
        ep.close()


def test_identify_power_and_off(make_lamp):
    clock, plan, sim, lamp = make_lamp()
    lamp.connect()
    d = lamp.describe()
    assert (d["model"], d["serial"], d["firmware"]) == ("BTFRIG SIM-LAMP-250W", "SIM0001", "1.0")
    lamp.set_power(120.0)
    assert lamp.read() == {"value": False, "state": "OFF", "power_w": 120.0}
    assert lamp.set(False).wait(1.0) is False


def test_warm_up_timing_and_progress(make_lamp):
    clock, plan, sim, lamp = make_lamp(time_scale=100.0, warmup_s=50.0)  # 0.5 s of wall clock
    lamp.connect()
    progress = []
    t0 = clock.now()
    st = lamp.set(True)
    st.add_progress_callback(progress.append)
    time.sleep(0.05)
    assert lamp.state() == "WARMUP" and not st.done
    assert st.wait(5.0) is True
    assert 50.0 <= clock.now() - t0 < 50.0 + 0.3 * 100.0
    assert progress and all(0.0 <= p < 1.0 for p in progress)
    lamp.check_lit()
    lamp.stop()
    assert lamp.state() == "OFF"
    with pytest.raises(DeviceFault, match="lamp not ready"):
        lamp.check_lit()


def test_power_range_refused_by_driver_and_by_device(make_lamp):
    clock, plan, sim, lamp = make_lamp(limits=(0.0, 400.0))
    lamp.connect()
    n = plan.commands("lamp")
    strict = Lamp("lamp", lamp.port_name, power_limits=Limits(0.0, 200.0, "W"))
    with pytest.raises(LimitError, match=r"lamp: power 300 W outside limits \[0, 200\] W"):
        strict.set_power(300.0)  # refused before anything is sent (not even connected)
    assert plan.commands("lamp") == n
    with pytest.raises(DeviceError, match=r"'SOUR:POW 300.0' refused: -222 Data out of range"):
        lamp.set_power(300.0)  # the driver allows it, the lamp does not


def test_lamp_failure_during_warm_up(make_lamp):
    clock, plan, sim, lamp = make_lamp([{"device": "lamp", "kind": "lamp_failure", "at": 6}], warmup_s=50.0)
    lamp.connect()  # *IDN?, SYST:ERR?, SOUR:POW? ... stay below 6
    with pytest.raises(DeviceFault, match=r"lamp: .*lamp failure.*replace the bulb") as e:
        lamp.set(True).wait(5.0)
    assert e.value.code in ("FAIL", -300)
    assert lamp.state() == "FAIL" and not sim.is_lit()
    with pytest.raises(DeviceFault, match="lamp failure"):
        lamp.check_lit()


def test_missing_reply_and_refused_command(make_lamp):
    clock, plan, sim, lamp = make_lamp([{"device": "lamp", "kind": "missing_reply", "at": 3},
                                        {"device": "lamp", "kind": "error", "at": 4}])
    lamp.connect()  # commands 1, 2
    with pytest.raises(DeviceTimeout, match=r"lamp: no reply to 'OUTP\?' within 0.5 s"):
        lamp.query("OUTP?")
    with pytest.raises(DeviceError, match=r"'OUTP ON' refused: -200 Execution error"):
        lamp.command("OUTP ON")
    assert lamp.query("OUTP?") == "0"


def test_unknown_command_and_traffic_log(make_lamp, caplog):
    clock, plan, sim, lamp = make_lamp()
    lamp.connect()
    with caplog.at_level(logging.DEBUG, logger="btfrig.rig.traffic"):
        with pytest.raises(DeviceError, match="-113 Undefined header"):
            lamp.command("LAMP:EXPLODE")
    msgs = [r.getMessage() for r in caplog.records if r.name == "btfrig.rig.traffic"]
    assert any(m.endswith("> 'LAMP:EXPLODE'") for m in msgs)
    assert any(m.endswith("""< '-113,"Undefined header"'""") for m in msgs)


def test_lamp_selector_of_a_multi_lamp_unit(make_lamp):
    clock, plan, sim, lamp = make_lamp()
    sim.count = 4
    sel = LampSelector("flash", lamp, 4)
    sel.connect()
    assert sel.read() == {"value": 0}
    assert sel.set(3).wait(1.0) == 3 and sim.selected == 3 and sel.position() == 3
    n = plan.commands("lamp")
    with pytest.raises(LimitError, match=r"flash: index 4 outside limits \[0, 3\]"):
        sel.set(4).wait(1.0)
    with pytest.raises(LimitError, match="flash: index 1.5 is not an integer"):
        sel.set(1.5).wait(1.0)
    assert plan.commands("lamp") == n  # nothing sent
    wide = LampSelector("flash", lamp, 8)  # a config that claims more lamps than the unit has
    with pytest.raises(DeviceError, match=r"'SOUR:SEL 6' refused: -222 Data out of range"):
        wide.set(6).wait(1.0)
    assert sel.describe()["limits"] == {"low": 0.0, "high": 3.0, "units": ""}


def test_warm_up_ends_when_on_at_a_time_where_the_sum_rounds_down(make_lamp):
    """Switched on at a simulated time ``t`` where ``(t + w) - t < w`` in floating point, the lamp must be
    READY once the clock reaches its announced warm-up end: it said WARMUP there and announced no further
    event, so virtual time froze and ``set(True)`` hung (the streamed demo, lamp on again after the darks)."""
    warmup_s = 60.0
    clock, plan, sim, lamp = make_lamp(time_scale=math.inf, warmup_s=warmup_s)
    lamp.connect()
    t_on = next(t / 100.0 for t in range(1, 100000) if (t / 100.0 + warmup_s) - t / 100.0 < warmup_s)
    clock.sleep(t_on - clock.now())
    assert clock.now() == t_on
    st = lamp.set(True)
    assert st.wait(3.0) is True
    assert lamp.state() == "READY" and clock.now() == t_on + warmup_s


def test_a_late_reply_is_not_read_as_the_next_querys_answer():
    # pyserial's loop:// port echoes what is written: a line already waiting stands for the late
    # reply of a query that timed out, the echo of the new query for the lamp's real answer.
    lamp = Lamp("lamp", "loop://", timeout=0.5)
    assert lamp._open()
    try:
        lamp._ser.write(b'0,"No error"\n')
        time.sleep(0.05)
        assert lamp.query("STAT:LAMP?") == "STAT:LAMP?"
    finally:
        lamp.close()
