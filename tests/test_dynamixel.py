"""The Dynamixel driver against the simulated Protocol 2.0 bus on a pseudo-terminal."""

import logging
import time

import numpy as np
import pytest

from btfrig.rig import motion
from btfrig.rig.device import DeviceError, DeviceFault, DeviceTimeout, LimitError, Limits
from btfrig.rig.dynamixel import (ACC_UNIT_DEG_S2, ADDR, READ_RETRIES, VEL_UNIT_DEG_S, DynamixelAxis, DynamixelBus,
                                  decode_hw_error)
from btfrig.sim.clock import SimClock
from btfrig.sim.faults import FaultPlan
from btfrig.sim.pty import PtyEndpoint
from btfrig.sim.servo import LATE_REPLY_S, SimServo, SimServoBus

IDS = (1, 2, 3)
# Longer than the SDK's own 34 ms: the simulator shares a loaded 2-core host with the driver here.
TIMEOUT_S = 0.15


@pytest.fixture
def make_bus():
    opened = []

    def make(faults=None, *, time_scale=50.0, seed=0, noise_deg=0.02, operating_mode=4, timeout_s=TIMEOUT_S,
             **servo_kw):
        clock = SimClock(time_scale)
        plan = FaultPlan(faults, seed=seed)
        servos = {i: SimServo(i, clock, rng=np.random.default_rng([seed, i]), noise_deg=noise_deg, **servo_kw)
                  for i in IDS}
        late = LATE_REPLY_S if timeout_s is None else 1.5 * timeout_s
        ep = PtyEndpoint(SimServoBus(servos, name="servos", faults=plan, late_reply_s=late), name="servos")
        bus = DynamixelBus(ep.path, name="servos", timeout_s=timeout_s)
        bus.idle = clock.idle  # the sim clock moves only while a driver waits through it
        axes = {i: DynamixelAxis(f"pos{i}", bus, i, limits=Limits(-170.0, 170.0, "deg"),
                                 operating_mode=operating_mode) for i in IDS}
        opened.append((ep, bus))
        return clock, plan, servos, bus, axes

    yield make
    for ep, bus in opened:
        bus.close()
        ep.close()


def test_hw_error_names():
    assert decode_hw_error(0x20) == ["overload"]
    assert decode_hw_error(0x04 | 0x01 | 0x08 | 0x10) == ["input voltage", "overheating", "motor encoder",
                                                          "electrical shock"]


def test_connect_ping_describe_and_registers(make_bus):
    clock, plan, servos, bus, axes = make_bus()
    ax = axes[2]
    ax.connect()
    d = ax.describe()
    assert (d["model"], d["model_number"], d["firmware"], d["units"]) == ("Dynamixel XM430-W350", 1020, 48, "deg")
    assert d["limits"] == {"low": -170.0, "high": 170.0, "units": "deg"}
    pv, pa = ax.profile_units
    assert bus.read_uint(2, ADDR["profile_velocity"], 4) == pv == round(60.0 / VEL_UNIT_DEG_S)
    assert bus.read_uint(2, ADDR["profile_acceleration"], 4) == pa == round(120.0 / ACC_UNIT_DEG_S2)
    assert bus.read_uint(2, ADDR["operating_mode"], 1) == 4
    bus.write_uint(2, 65, 1, 1)  # LED
    assert bus.read_uint(2, 65, 1) == 1
    assert ax.read() == {"value": pytest.approx(0.0, abs=0.3), "moving": False, "hardware_error": []}


def test_eeprom_locked_while_torque_on(make_bus):
    clock, plan, servos, bus, axes = make_bus()
    axes[1].connect()
    axes[1].torque(True)
    with pytest.raises(DeviceError, match=r"pos1 \(dynamixel id 1 on servos\): write of address 11 refused: "
                                          "access error"):
        axes[1]._call(bus.write_uint, 1, ADDR["operating_mode"], 1, 3)


def test_move_timing_matches_trapezoid(make_bus):
    scale = 20.0
    clock, plan, servos, bus, axes = make_bus(time_scale=scale, settle_deg=0.0, offset_deg=0.0)
    ax = axes[1]
    ax.connect()
    ax.torque(True)
    t0, r0 = clock.now(), time.monotonic()
    pos = ax.set(90.0).wait(10.0)
    observed_sim = clock.now() - t0
    pv, pa = ax.profile_units
    predicted = motion.trapezoid_time(90.0, pv * VEL_UNIT_DEG_S, pa * ACC_UNIT_DEG_S2)
    # the simulator's own move uses exactly the planner's model
    assert servos[1]._dur == pytest.approx(predicted, rel=1e-9)
    # what the driver sees: done after the move, within a few polls (each ~ a few ms wall clock)
    assert predicted <= observed_sim + 1e-3
    assert observed_sim - predicted < 0.15 * scale
    assert pos == pytest.approx(90.0, abs=0.2)
    assert time.monotonic() - r0 < predicted / scale + 2.0


def test_sync_write_and_sync_read_three_axes(make_bus):
    clock, plan, servos, bus, axes = make_bus(time_scale=100.0)
    for ax in axes.values():
        ax.connect()
        ax.torque(True)
    goals = {1: 30.0, 2: -45.0, 3: 120.0}
    n_before = [plan.commands("servos", id=i) for i in IDS]
    bus.sync_write(ADDR["goal_position"], 4, {i: axes[i].goal_ticks(g) for i, g in goals.items()})
    deadline = time.monotonic() + 5.0
    while [plan.commands("servos", id=i) for i in IDS] != [n + 1 for n in n_before]:  # one packet, all ids
        assert time.monotonic() < deadline
        time.sleep(0.001)
    assert any(s.moving(clock.now()) for s in servos.values())
    while any(v[0] for v in bus.sync_read(ADDR["moving"], 1, IDS).values()):
        assert time.monotonic() < deadline
        clock.idle(0.005)  # simulated time passes only while the host waits on the sim clock
    data = bus.sync_read(ADDR["present_position"], 4, IDS)
    for i, g in goals.items():
        deg = (int.from_bytes(data[i], "little", signed=True) - 2048) * 360 / 4096
        assert deg == pytest.approx(g, abs=0.4)


def test_out_of_limits_refused_before_sending(make_bus):
    clock, plan, servos, bus, axes = make_bus()
    axes[1].connect()
    n = plan.commands("servos", id=1)
    st = axes[1].set(171.0)
    with pytest.raises(LimitError, match="pos1: goal 171 deg outside limits"):
        st.wait(1.0)
    assert plan.commands("servos", id=1) == n


def test_device_data_limit_error_in_position_mode(make_bus):
    clock, plan, servos, bus, axes = make_bus(operating_mode=3)
    # position control covers ticks 0..4095 (+-180 deg around 2048); a driver with wider limits
    # than the servo's gets the servo's own refusal
    ax = DynamixelAxis("pos3", bus, 3, limits=Limits(-200.0, 200.0, "deg"), operating_mode=3)
    ax.connect()
    ax.torque(True)
    assert ax.set(170.0).wait(5.0) == pytest.approx(170.0, abs=0.3)
    with pytest.raises(DeviceError, match=r"pos3 .*write of address 116 refused: data limit error"):
        ax.set(190.0).wait(5.0)


@pytest.mark.parametrize("kind, name", [("overload", "overload"), ("overheat", "overheating"),
                                        ("electrical_shock", "electrical shock")])
def test_hardware_error_surfaces_as_fault_then_reboot(make_bus, kind, name):
    clock, plan, servos, bus, axes = make_bus([{"device": "servos", "kind": kind, "id": 2, "at": 12}])
    ax = axes[2]
    ax.connect()  # 11 commands to id 2 (ping, firmware, torque, mode, mode, 2 x profile, ...) stay below 12
    ax.torque(True)
    with pytest.raises(DeviceFault, match=rf"pos2 \(dynamixel id 2 on servos\): hardware error: {name} "
                                          r"\(torque is off; reboot the servo\)") as e:
        for _ in range(20):
            ax.set(10.0).wait(5.0)
    assert e.value.code == [name]
    assert ax.read()["hardware_error"] == [name]
    with pytest.raises(DeviceFault, match=name):
        bus.sync_read(ADDR["present_position"], 4, IDS)
    ax.reset()
    ax.torque(True)
    assert ax.read()["hardware_error"] == []
    assert ax.set(5.0).wait(5.0) == pytest.approx(5.0, abs=0.3)


@pytest.mark.parametrize("timeout_s", [None, TIMEOUT_S])  # None: the SDK's own ~34 ms
def test_late_reply_to_write_times_out_and_bus_recovers(make_bus, timeout_s):
    clock, plan, servos, bus, axes = make_bus([{"device": "servos", "kind": "late_reply", "id": 1, "at": 4}],
                                              timeout_s=timeout_s)
    bus.connect()
    for _ in range(3):
        bus.read_uint(1, 65, 1)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="servos: id 1: no status packet for write of address 65 "
                                            r"\(late or missing reply\)"):
        bus.write_uint(1, 65, 1, 1)
    assert time.monotonic() - t0 < 1.5
    assert bus.read_uint(1, 65, 1) == 1  # the late packet was dropped, not mistaken for this reply
    assert bus.read_uint(1, ADDR["model_number"], 2) == 1020


def test_late_read_is_retried(make_bus, caplog):
    clock, plan, servos, bus, axes = make_bus([{"device": "servos", "kind": "late_reply", "id": 3, "at": 1}])
    bus.connect()
    with caplog.at_level(logging.WARNING, logger="btfrig.rig.dynamixel"):
        assert bus.read_uint(3, ADDR["model_number"], 2) == 1020
    assert "read timed out, retrying" in caplog.text
    assert plan.commands("servos", id=3) == 2


def test_missing_replies_exhaust_bounded_retries(make_bus):
    clock, plan, servos, bus, axes = make_bus([{"device": "servos", "kind": "missing_reply", "id": 1, "p": 1.0}])
    bus.connect()
    with pytest.raises(DeviceTimeout, match="id 1: no status packet for read of address 132"):
        bus.read_uint(1, ADDR["present_position"], 4)
    deadline = time.monotonic() + 2.0
    while plan.commands("servos", id=1) < READ_RETRIES + 1 and time.monotonic() < deadline:
        time.sleep(0.005)  # the simulator may not have read the last attempt yet
    assert plan.commands("servos", id=1) == READ_RETRIES + 1
    with pytest.raises(DeviceTimeout, match="sync read"):
        bus.sync_read(ADDR["present_position"], 4, IDS)
    assert bus.read_uint(2, ADDR["model_number"], 2) == 1020  # the others still answer


def test_corrupt_reply_is_an_error(make_bus):
    clock, plan, servos, bus, axes = make_bus([{"device": "servos", "kind": "corrupt_reply", "id": 2, "at": 1}])
    bus.connect()
    with pytest.raises(DeviceError, match="id 2: write of address 65 failed: .*Incorrect status packet"):
        bus.write_uint(2, 65, 1, 1)


def test_traffic_is_logged(make_bus, caplog):
    clock, plan, servos, bus, axes = make_bus()
    bus.connect()
    with caplog.at_level(logging.DEBUG, logger="btfrig.rig.traffic"):
        bus.ping(1)
    sent = [r.getMessage() for r in caplog.records if r.name == "btfrig.rig.traffic"]
    assert any(m.endswith("> ff ff fd 00 01 03 00 01 19 4e") for m in sent)  # the ROBOTIS ping packet
    assert any(" < " in m for m in sent)


def _final_truth(make_bus, seed):
    clock, plan, servos, bus, axes = make_bus(time_scale=200.0, seed=seed)
    readback = {}
    for i, ax in axes.items():
        ax.connect()
        ax.torque(True)
        readback[i] = ax.set(10.0 * i).wait(5.0)
    return {i: s.true_ticks() * 360 / 4096 - 180.0 for i, s in servos.items()}, readback


def test_positioning_error_is_seeded_and_hidden_from_the_driver(make_bus):
    truth_a, seen_a = _final_truth(make_bus, 5)
    truth_b, _ = _final_truth(make_bus, 5)
    truth_c, _ = _final_truth(make_bus, 6)
    assert truth_a == truth_b
    assert truth_a != truth_c
    errors = np.array([truth_a[i] - 10.0 * i for i in IDS])
    assert np.all(np.abs(errors) < 1.0) and np.all(errors != 0.0)
    # the encoder reads truth + a fixed offset: the driver's read-back is not the truth
    assert all(abs(seen_a[i] - truth_a[i]) > 1e-6 for i in IDS)


def test_a_move_past_its_timeout_stops_the_servo_and_fails(make_bus):
    clock, plan, servos, bus, axes = make_bus(time_scale=10.0, settle_deg=0.0, offset_deg=0.0)
    ax = axes[1]
    ax.connect()
    ax.torque(True)
    st = ax.set(160.0, timeout=0.1)  # about 3 s of simulated time, 0.3 s of wall clock
    with pytest.raises(DeviceTimeout, match=r"pos1: operation not finished within 0.1 s"):
        st.wait(5.0)
    assert st.exception.kind == "timeout"
    clock.sleep(5.0)  # long enough for the whole move, had it not been stopped
    assert ax.position() < 100.0 and not ax.read()["moving"]  # held where the stop caught it
