"""The GRBL driver against the simulated controller on a pseudo-terminal."""

import logging
import time

import numpy as np
import pytest

from btfrig.rig import motion
from btfrig.rig.device import DeviceError, DeviceFault, DeviceTimeout, LimitError, Limits
from btfrig.rig.grbl import GrblAxis, GrblController, parse_status
from btfrig.sim.clock import SimClock
from btfrig.sim.faults import FaultPlan
from btfrig.sim.pty import PtyEndpoint
from btfrig.sim.stage import SimGrbl

SPEC = {"min": -180.0, "max": 180.0, "max_rate": 1800.0, "accel": 60.0, "home": 0.0}


@pytest.fixture
def make_rail():
    opened = []

    def make(faults=None, *, time_scale=50.0, seed=0, limits=(-175.0, 175.0), homing_required=True,
             sim_options=None, **err):
        clock = SimClock(time_scale)
        plan = FaultPlan(faults, seed=seed)
        sim = SimGrbl(clock, {"X": {**SPEC, **err}}, name="rail", faults=plan, rng=np.random.default_rng(seed),
                      homing_required=homing_required, **(sim_options or {}))
        ep = PtyEndpoint(sim, name="rail")
        ctl = GrblController(ep.path, name="rail", timeout=1.0)
        ctl.idle = clock.idle  # the sim clock moves only while a driver waits through it
        ax = GrblAxis("rail", ctl, "X", limits=Limits(*limits, "deg"), velocity_deg_s=20.0)
        opened.append((ep, ctl))
        return clock, plan, sim, ctl, ax

    yield make
    for ep, ctl in opened:
        ctl.close()
        ep.close()


def test_parse_status():
    assert parse_status("<Idle|MPos:12.500,0.000,-1.000|FS:0,0>") == {"state": "Idle", "mpos": [12.5, 0.0, -1.0],
                                                                      "feed": 0.0}
    assert parse_status("<Hold:0|MPos:1.000,0.000,0.000|FS:1200,0>")["state"] == "Hold"
    with pytest.raises(ValueError, match="not a GRBL status report"):
        parse_status("ok")


def test_connect_unlocks_and_reads_build_info_and_settings(make_rail):
    clock, plan, sim, ctl, ax = make_rail()
    assert sim.state == "Alarm"  # homing enabled: locked at power-on
    ax.connect()
    assert sim.state == "Idle" and ctl.alarm is None
    assert ctl.build_info == ["[VER:1.1h.20190825:btfrig-sim]", "[OPT:V,15,128]"]
    assert ctl.settings["$110"] == 1800.0 and ctl.settings["$120"] == 60.0
    d = ax.describe()
    assert d["firmware"] == "1.1h.20190825:btfrig-sim" and d["max_rate_deg_s"] == 30.0
    assert ax.read() == {"value": 0.0, "moving": False, "state": "Idle", "alarm": None}


def test_move_round_trip_and_timing(make_rail):
    scale = 20.0
    clock, plan, sim, ctl, ax = make_rail(time_scale=scale)
    ax.connect()
    t0 = clock.now()
    assert ax.set(-40.0).wait(10.0) == -40.0
    observed = clock.now() - t0
    predicted = motion.trapezoid_time(40.0, 20.0, 60.0)
    assert predicted <= observed + 1e-3
    assert observed - predicted < 0.15 * scale
    assert sim.true_positions()["X"] == -40.0  # no positioning error configured


def test_feed_hold_and_resume(make_rail):
    clock, plan, sim, ctl, ax = make_rail(time_scale=10.0)
    ax.connect()
    ctl.command(ax.move_line(60.0))
    clock.sleep(0.5)  # simulated time passes only while the host waits on the sim clock
    ctl.feed_hold()
    clock.sleep(0.2)
    held = ctl.status()
    assert held["state"] == "Hold" and 0.0 < held["mpos"][0] < 60.0
    clock.sleep(0.5)
    assert ctl.status()["mpos"][0] == held["mpos"][0]  # not moving while held
    ctl.resume()
    assert ax.wait_idle() == 60.0


def test_limits_refused_before_sending(make_rail):
    clock, plan, sim, ctl, ax = make_rail()
    ax.connect()
    n = plan.commands("rail")
    with pytest.raises(LimitError, match=r"rail: target 176 deg outside limits \[-175, 175\] deg"):
        ax.set(176.0).wait(1.0)
    assert plan.commands("rail") == n


def test_soft_limit_alarm_then_locked_then_unlock(make_rail):
    clock, plan, sim, ctl, ax = make_rail(limits=(-360.0, 360.0))  # a driver wider than the controller
    ax.connect()
    with pytest.raises(DeviceFault, match="rail: ALARM:2 soft limit") as e:
        ax.set(200.0).wait(5.0)
    assert e.value.code == "ALARM:2"
    with pytest.raises(DeviceError, match="error:9 G-code locked out during alarm"):
        ctl.command("G0 X10")
    ctl.unlock()
    assert ax.set(10.0).wait(5.0) == 10.0


def test_injected_hard_limit_alarm_during_move(make_rail):
    clock, plan, sim, ctl, ax = make_rail([{"device": "rail", "kind": "alarm", "at": 5}], time_scale=5.0)
    ax.connect()  # $I, $$, $X, G90 are commands 1-4
    with pytest.raises(DeviceFault, match=r"rail: ALARM:1 hard limit triggered \(position lost; re-home\)"):
        ax.set(90.0).wait(10.0)
    r = ax.read()
    assert r["state"] == "Alarm" and r["alarm"] == 1 and 0.0 < r["value"] < 90.0
    ctl.home()
    assert ax.read()["value"] == 0.0 and ax.read()["state"] == "Idle"


def test_injected_error_and_missing_reply(make_rail):
    clock, plan, sim, ctl, ax = make_rail([{"device": "rail", "kind": "error", "at": 5},
                                           {"device": "rail", "kind": "missing_reply", "at": 6}])
    ax.connect()
    with pytest.raises(DeviceError, match=r"rail: 'G53 G1 X5.000 F1200.0' refused: error:1 expected command letter"):
        ax.set(5.0).wait(5.0)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="rail: no reply to 'G53 G1 X5.000 F1200.0' within 1 s"):
        ax.set(5.0).wait(5.0)
    assert time.monotonic() - t0 < 2.0
    assert ax.set(5.0).wait(5.0) == 5.0


def test_grammar_errors(make_rail):
    clock, plan, sim, ctl, ax = make_rail(homing_required=False)
    ctl.connect()
    with pytest.raises(DeviceError, match="error:20 unsupported"):
        ctl.command("G28")
    with pytest.raises(DeviceError, match="error:22 feed rate not set"):
        ctl.command("G1 X1")
    with pytest.raises(DeviceError, match="error:3 invalid"):
        ctl.command("$Q")
    with pytest.raises(DeviceError, match="error:2 bad number format"):
        ctl.command("G0 X")


def test_parse_status_work_position_and_offset():
    st = parse_status("<Run|WPos:-2.500,0.000,0.000|Bf:15,128|FS:600,0|WCO:12.500,0.000,0.000>")
    assert st == {"state": "Run", "wpos": [-2.5, 0.0, 0.0], "wco": [12.5, 0.0, 0.0], "feed": 600.0}
    assert parse_status("<Idle|MPos:1.000,2.000,3.000|FS:0,0|Ov:100,100,100>")["mpos"] == [1.0, 2.0, 3.0]
    for bad in ("<Idle|FS:0,0>", "<Idle|MPos:1,0,0|WPos:1,0,0>", "<Idle|WPos:x,0,0>"):
        with pytest.raises(ValueError, match="not a GRBL status report"):
            parse_status(bad)


@pytest.mark.parametrize("report_wpos", [True, False])
def test_positions_are_machine_positions_whatever_the_work_offset(make_rail, report_wpos):
    """$10=0 (WPos reports) and a work offset: the driver reads and moves in machine positions."""
    clock, plan, sim, ctl, ax = make_rail(time_scale=200.0, sim_options={"report_wpos": report_wpos,
                                                                         "wco": {"X": 12.5}})
    ax.connect()
    assert ax.set(30.0).wait(5.0) == 30.0
    assert sim.true_positions()["X"] == pytest.approx(30.0)  # the carriage is at machine 30 deg
    for _ in range(25):  # WCO comes in every 10th idle report only; the driver keeps the last one
        st = ctl.status()
        assert st["mpos"][0] == pytest.approx(30.0)
    if report_wpos:
        assert st["wpos"][0] == pytest.approx(17.5) and ctl.wco[0] == 12.5
    assert ax.set(-20.0).wait(5.0) == pytest.approx(-20.0) and ax.read()["value"] == pytest.approx(-20.0)


def test_work_position_without_any_offset_report_is_an_error(make_rail):
    clock, plan, sim, ctl, ax = make_rail(sim_options={"report_wpos": True})
    ax.connect()
    ctl.wco, sim._wco_countdown = None, 10**6  # a controller that never sends WCO
    with pytest.raises(DeviceError, match=r"rail: reports the work position \(WPos, \$10=0\) but no work coordinate"):
        ax.position()


def test_soft_reset_during_motion_is_alarm_3(make_rail):
    clock, plan, sim, ctl, ax = make_rail(time_scale=2.0)
    ax.connect()
    ctl.command(ax.move_line(90.0))
    time.sleep(0.05)
    ctl.soft_reset()
    assert ctl.alarm == 3
    with pytest.raises(DeviceFault, match="ALARM:3 reset while in motion"):
        ax.wait_idle()


def test_positioning_error_seeded(make_rail):
    def final(seed):
        clock, plan, sim, ctl, ax = make_rail(time_scale=200.0, seed=seed, error_deg=0.05, offset_deg=0.1)
        ax.connect()
        for target in (30.0, -20.0, 45.0):
            assert ax.set(target).wait(5.0) == target  # MPos reports the commanded steps
        return sim.true_positions()["X"]

    a, b, c = final(3), final(3), final(4)
    assert a == b != c
    assert 0.0 < abs(a - 45.0) < 1.0


def test_traffic_is_logged(make_rail, caplog):
    clock, plan, sim, ctl, ax = make_rail()
    with caplog.at_level(logging.DEBUG, logger="btfrig.rig.traffic"):
        ax.connect()
    msgs = [r.getMessage() for r in caplog.records if r.name == "btfrig.rig.traffic"]
    assert any(m.endswith("> b'$I\\n'") for m in msgs)
    assert any(m.endswith("< '[VER:1.1h.20190825:btfrig-sim]'") for m in msgs)


def test_relative_moves_home_on_connect_and_stall(make_rail):
    clock, plan, sim, ctl, ax = make_rail([{"device": "rail", "kind": "stall", "at": 6}], time_scale=200.0)
    ctl.home_on_connect = True
    ax.connect()  # soft reset, $I, $$, $H (homes instead of $X), G90
    assert ctl.alarm is None and sim.state == "Idle"
    ctl.command("G91")
    ctl.command("G1 X10 F600")  # command 6: the carriage stalls half way, the steps complete
    assert ax.wait_idle() == 10.0
    assert sim.true_positions()["X"] == pytest.approx(5.0)
    ctl.command("G1 X-4 F600")
    assert ax.wait_idle() == 6.0
    assert sim.true_positions()["X"] == pytest.approx(1.0)  # lost steps stay lost
    ctl.command("G90")
    ctl.home()
    assert sim.true_positions()["X"] == 0.0  # until homing


def test_settings_that_break_the_plan_are_warned(make_rail, caplog):
    clock, plan, sim, ctl, ax = make_rail()
    ax.velocity_deg_s, ax.accel_deg_s2 = 45.0, 100.0  # the controller has $110=1800 (30 deg/s), $120=60
    with caplog.at_level(logging.WARNING, logger="btfrig.rig.grbl"):
        ax.connect()
    assert "max rate $110=1800 deg/min caps the configured 45 deg/s" in caplog.text
    assert "acceleration $120=60 deg/s^2 differs from the configured 100" in caplog.text
