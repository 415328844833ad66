"""Station (the real drivers) against SimRig (the simulated devices on ptys), from configs/sim-rig.yaml."""

import copy
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from btfrig.config import Config
from btfrig.rig.device import Device, DeviceError, DeviceFault, DeviceTimeout, LimitError
from btfrig.rig.dynamixel import DynamixelAxis
from btfrig.rig.grbl import GrblAxis
from btfrig.rig.station import Station
from btfrig.sim.rig import SimRig

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "sim-rig.yaml"


def rig_config(*, camera=False, faults=None, **sim):
    data = yaml.safe_load(CONFIG.read_text())
    if not camera:  # the Mitsuba camera is not needed here (and costs seconds to load)
        data["rig"]["devices"] = {k: v for k, v in data["rig"]["devices"].items() if v["type"] != "camera"}
    data.setdefault("sim", {}).update(sim)
    data["sim"]["faults"] = faults or []
    return Config.from_dict(copy.deepcopy(data), str(CONFIG))


@pytest.fixture
def rig():
    opened = []

    def make(*, seed=1, time_scale=200.0, **kw):
        cfg = rig_config(**kw)
        sim = SimRig(cfg, seed=seed, time_scale=time_scale)
        st = Station.from_config(cfg, ports=sim.ports, camera=sim.camera, idle=sim.clock.idle)
        opened.append((sim, st))
        st.connect()
        return cfg, sim, st

    yield make
    for sim, st in opened:
        st.close()
        sim.close()


def test_build_from_config(rig):
    cfg, sim, st = rig()
    assert set(sim.ports) == {"rail_ctl", "servos", "lamp"}
    assert all(p.startswith("/dev/pts/") for p in sim.ports.values())
    assert isinstance(st["rail"], GrblAxis) and isinstance(st["tilt"], DynamixelAxis)
    assert st["tilt"].limits.low == -10.0 and st["tilt"].id == 2 and st["rail"].letter == "X"
    assert st.lamp is st["lamp"]
    for name in ("rail", "yaw", "tilt", "roll", "lamp"):
        assert isinstance(st[name], Device)  # the one interface code above the drivers sees


def test_missing_port_is_a_clear_error():
    with pytest.raises(DeviceError, match=r"rail_ctl: rig.devices.rail_ctl.port: no port .*ports=sim.ports"):
        Station.from_config(rig_config())


def test_check_rows(rig):
    cfg, sim, st = rig()
    rows = {r["device"]: r for r in st.check()}
    assert set(rows) == {"rail", "yaw", "tilt", "roll", "lamp"}
    assert rows["tilt"]["model"] == "Dynamixel XM430-W350" and rows["tilt"]["firmware"] == 48
    assert rows["rail"]["firmware"].startswith("1.1h")
    assert rows["tilt"]["limits"] == {"low": -10.0, "high": 180.0, "units": "deg"}
    assert all(r["error"] is None for r in rows.values())
    assert rows["yaw"]["position"] == pytest.approx(0.0, abs=0.3)


def test_move_all_axes_concurrently(rig):
    cfg, sim, st = rig(time_scale=10.0)  # slow enough that driver overhead is small in sim time
    target = {"rail": 40.0, "yaw": 20.0, "tilt": 45.0, "roll": -30.0}
    t0 = sim.clock.now()
    got = st.move(target).wait(20.0)
    took = sim.clock.now() - t0
    for k, v in target.items():
        assert got[k] == pytest.approx(v, abs=0.4)
    assert st.read_positions() == pytest.approx(got, abs=0.2)
    truth = sim.true_positions()
    assert all(abs(truth[k] - v) < 1.0 for k, v in target.items())
    # concurrent: the slowest axis (rail, 40 deg at 15 deg/s) decides, not the sum of all moves
    from btfrig.rig.motion import trapezoid_time

    rail = trapezoid_time(40.0, 15.0, 30.0)
    servos = sum(trapezoid_time(abs(v), 60.0, 120.0) for k, v in target.items() if k != "rail")
    assert rail <= took + 1e-3 < rail + servos
    g = sim.geometry()
    assert np.allclose(g.local_view_dir(), sim.model.forward(truth).local_view_dir())


def test_move_refuses_any_out_of_limits_axis_before_sending(rig):
    cfg, sim, st = rig()
    before = {d: sim.faults.commands(d) for d in ("rail_ctl",)}
    n_servo = sim.faults.commands("servos", id=2)
    with pytest.raises(LimitError, match="tilt: goal -20 deg outside limits"):
        st.move({"rail": 10.0, "tilt": -20.0}).wait(5.0)
    assert sim.faults.commands("rail_ctl") == before["rail_ctl"]
    assert sim.faults.commands("servos", id=2) == n_servo
    with pytest.raises(DeviceError, match="unknown axes"):
        st.move({"elbow": 1.0}).wait(1.0)


def test_servo_fault_during_move_names_the_axis(rig):
    cfg, sim, st = rig(faults=[{"device": "servos", "kind": "overheat", "id": 3, "at": 14}])
    with pytest.raises(DeviceFault, match=r"roll \(dynamixel id 3 on servos\): hardware error: overheating"):
        for k in range(10):
            st.move({"roll": 5.0 * (k + 1), "yaw": 1.0}).wait(10.0)
    rows = {r["device"]: r for r in st.check()}
    assert rows["roll"]["error"] == "overheating" and rows["yaw"]["error"] is None


def test_late_servo_reply_in_move_is_retried(rig, caplog):
    # servo 1's 11th command is the first poll of the move (connect: 7, torque: write + read back,
    # goal: 1): a sync read, retried
    cfg, sim, st = rig(faults=[{"device": "servos", "kind": "late_reply", "id": 1, "at": 11}])
    got = st.move({"yaw": 10.0, "tilt": 10.0, "roll": 10.0}).wait(10.0)
    assert got == pytest.approx({"yaw": 10.0, "tilt": 10.0, "roll": 10.0}, abs=0.3)
    assert sim.faults.history[0]["kind"] == "late_reply"
    assert "sync read timed out, retrying" in caplog.text


def test_rail_alarm_in_move_and_check(rig):
    cfg, sim, st = rig(faults=[{"device": "rail_ctl", "kind": "alarm", "at": 5}], time_scale=20.0)
    with pytest.raises(DeviceFault, match="rail_ctl: ALARM:1 hard limit"):
        st.move({"rail": 60.0, "yaw": 3.0}).wait(20.0)
    rows = {r["device"]: r for r in st.check()}
    assert rows["rail"]["error"] == "ALARM:1"


def test_lamp_torque_stop(rig):
    cfg, sim, st = rig(time_scale=1000.0)
    assert not sim.lamp_lit()
    st.lamp_on().wait(5.0)  # 60 s warm-up at 1000x
    assert sim.lamp_lit()
    st.lamp_off()
    assert not sim.lamp_lit()
    st.torque(True)
    st.torque(False)
    st.stop_all()
    assert st.move({"yaw": 5.0}).wait(5.0)["yaw"] == pytest.approx(5.0, abs=0.3)  # torque comes back on


def test_seeded_truth_reproducible(rig):
    def run(seed):
        cfg, sim, st = rig(seed=seed, time_scale=500.0)
        for pose in ({"rail": 10.0, "yaw": 30.0, "tilt": 20.0, "roll": 5.0},
                     {"rail": -15.0, "yaw": -30.0, "tilt": 60.0, "roll": 90.0}):
            st.move(pose).wait(10.0)
        return sim.true_positions()

    a, b, c = run(11), run(11), run(12)
    assert a == b
    assert a != c


def test_dome_selectors_pick_camera_and_flash():
    data = yaml.safe_load((CONFIG.parent / "dome-rig.yaml").read_text())
    data.setdefault("sim", {})["renderer"] = "planar"  # the cheap camera: no Mitsuba scene to load
    cfg = Config.from_dict(data, "dome-rig.yaml")
    with SimRig(cfg, seed=0, time_scale=1000.0) as sim, \
            Station.from_config(cfg, ports=sim.ports, camera=sim.camera, idle=sim.clock.idle) as st:
        assert st.move({"camera": 17, "lamp": 40}).wait(5.0) == {"camera": 17, "lamp": 40}
        assert sim.true_positions() == {"camera": 17, "lamp": 40}
        g = sim.geometry()
        assert (g.camera_index, g.lamp_index) == (17, 40)
        with pytest.raises(LimitError, match=r"camera: index 151 outside limits \[0, 150\]"):
            st.move({"camera": 151, "lamp": 0}).wait(1.0)
        assert sim.true_positions() == {"camera": 17, "lamp": 40}  # refused as a whole
        rows = {r["device"]: r for r in st.check()}
        assert rows["camera"]["position"] == 17 and rows["lamp"]["position"] == 40


class _FakeMover:
    """A GroupMover (and TorqueSwitch) that is none of the real drivers: the Station needs only the protocols."""

    name = "fake"

    def __init__(self, polls=2):
        self.log, self.at, self.polls = [], {}, polls

    def set_torque(self, axes, on):
        self.log.append(("torque", on, [a.name for a in axes]))

    def start_move(self, goals):
        self.log.append(("start", {a.name: g for a, g in goals.items()}))
        left = [self.polls]

        def check():
            left[0] -= 1
            if left[0] > 0 and not any(a.stopped for a in goals):  # a stopped axis is at rest
                return False
            self.at.update({a.name: g for a, g in goals.items()})
            return True

        return check

    def positions(self, axes):
        return {a.name: self.at.get(a.name, 0.0) for a in axes}


class _FakeAxis:
    def __init__(self, name, mover):
        from btfrig.rig.device import Limits

        self.name, self.mover, self.limits, self.stopped = name, mover, Limits(-10.0, 10.0, "deg"), 0

    def goal(self, value):
        return self.limits.check(value, device=self.name, what="goal")

    def stop(self):
        self.stopped += 1


def test_station_drives_any_group_mover_through_the_protocols():
    from btfrig.rig.device import GroupMover, TorqueSwitch

    mover = _FakeMover()
    assert isinstance(mover, GroupMover) and isinstance(mover, TorqueSwitch)
    st = Station({}, {"a": _FakeAxis("a", mover), "b": _FakeAxis("b", mover)})
    sleeps = []
    st.idle = sleeps.append
    assert st.move({"a": 1.0, "b": -2.0}).wait(5.0) == {"a": 1.0, "b": -2.0}
    assert mover.log == [("torque", True, ["a", "b"]), ("start", {"a": 1.0, "b": -2.0})]  # one group, torque first
    assert len(sleeps) == 1  # the one loop polled twice, waiting once between
    with pytest.raises(LimitError, match="b: goal 11 deg"):
        st.move({"a": 0.0, "b": 11.0}).wait(1.0)
    assert len(mover.log) == 2  # refused as a whole: nothing started


def test_station_move_timeout_stops_the_moved_axes_and_fails():
    mover = _FakeMover(polls=10**9)  # never at rest
    a, b = _FakeAxis("a", mover), _FakeAxis("b", mover)
    st = Station({}, {"a": a, "b": b})
    st.idle = lambda s: time.sleep(0.001)

    with pytest.raises(DeviceTimeout, match="station: operation not finished within 0.2 s"):
        st.move({"a": 1.0}, timeout=0.2).wait(5.0)
    assert (a.stopped, b.stopped) == (1, 0)  # only what moved
    time.sleep(0.05)
    assert mover.at == {"a": 1.0}  # the worker saw the stopped axis at rest and ended; its late result is ignored
