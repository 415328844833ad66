"""The simulated servo bus at packet level (no SDK): replies, error bytes, motion truth.

``ManualClock`` is a stand-in for SimClock whose time the test sets, so positions mid-move can
be compared with the trapezoid exactly.
"""

import struct

import numpy as np
import pytest

from btfrig.rig import motion
from btfrig.sim.faults import FaultPlan
from btfrig.sim.servo import ACC_UNIT_DEG_S2, TICKS_PER_DEG, VEL_UNIT_DEG_S, SimServo, SimServoBus
from btfrig.sim.servo_packet import BROADCAST_ID, INST, PacketReader, build_packet


class ManualClock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t


class Recorder:
    """Collects what the bus sends back (the endpoint side of PtyEndpoint)."""

    def __init__(self):
        self.reader, self.packets, self.late = PacketReader(), [], []

    def send(self, data):
        self.packets += self.reader.feed(data)

    def send_later(self, data, delay):
        self.late.append((delay, data))


def bus(faults=None, **kw):
    clock = ManualClock()
    servos = {i: SimServo(i, clock, rng=np.random.default_rng(i), **kw) for i in (1, 2, 3)}
    return clock, servos, SimServoBus(servos, faults=FaultPlan(faults)), Recorder()


def write(b, ep, dxl_id, addr, data):
    b.on_bytes(build_packet(dxl_id, INST["write"], struct.pack("<H", addr) + data), ep)
    return ep.packets.pop()


def test_ping_read_and_error_bytes():
    clock, servos, b, ep = bus()
    b.on_bytes(build_packet(2, INST["ping"]), ep)
    (p,) = ep.packets
    assert (p.id, p.inst, p.params) == (2, INST["status"], b"\x00" + struct.pack("<HB", 1020, 48))
    assert write(b, ep, 2, 70, b"\x01").error == 7  # hardware error status is read-only: access error
    assert write(b, ep, 2, 116, struct.pack("<i", 5000)).error == 6  # beyond max position: data limit
    bad = bytearray(build_packet(2, INST["ping"]))
    bad[-2] ^= 1
    b.on_bytes(bytes(bad), ep)
    assert ep.packets.pop().error == 3  # CRC error
    b.on_bytes(build_packet(BROADCAST_ID, INST["ping"]), ep)
    assert [p.id for p in ep.packets[-3:]] == [1, 2, 3]


def test_present_position_follows_the_trapezoid():
    clock, servos, b, ep = bus(settle_deg=0.0, offset_deg=0.0, noise_deg=0.0)
    write(b, ep, 1, 112, struct.pack("<I", 40))  # profile velocity: 40 x 0.229 rpm
    write(b, ep, 1, 108, struct.pack("<I", 5))  # profile acceleration
    write(b, ep, 1, 64, b"\x01")
    assert write(b, ep, 1, 116, struct.pack("<i", 2048 + 1024)).error == 0  # +90 deg
    v, a = 40 * VEL_UNIT_DEG_S, 5 * ACC_UNIT_DEG_S2
    total = motion.trapezoid_time(90.0, v, a)
    for t in (0.1, 0.3 * total, 0.5 * total, 0.9 * total, total + 1.0):
        clock.t = t
        b.on_bytes(build_packet(1, INST["read"], struct.pack("<HH", 122, 14)), ep)
        data = ep.packets.pop().params[1:]
        moving, present = data[0], struct.unpack("<i", data[10:14])[0]
        expect = 2048 + motion.trapezoid_position(t, 0.0, 90.0, v, a) * TICKS_PER_DEG
        assert present == round(expect)
        assert moving == (t < total)


def test_sync_read_order_sync_write_and_faults():
    clock, servos, b, ep = bus([{"device": "servos", "kind": "overload", "id": 3, "at": 2},
                                {"device": "servos", "kind": "late_reply", "id": 1, "at": 2}],
                               settle_deg=0.0, offset_deg=0.0)
    params = struct.pack("<HH", 64, 1) + bytes([1, 1, 2, 1, 3, 1])
    b.on_bytes(build_packet(BROADCAST_ID, INST["sync_write"], params), ep)  # torque on, no replies
    assert ep.packets == [] and all(s.mem[64] == 1 for s in servos.values())
    b.on_bytes(build_packet(BROADCAST_ID, INST["sync_read"], struct.pack("<HH", 64, 1) + bytes([3, 2, 1])), ep)
    assert [(p.id, p.error) for p in ep.packets] == [(3, 0x80), (2, 0)]  # asked order; 3 overloaded
    assert servos[3].mem[70] == 0x20 and servos[3].mem[64] == 0  # the overload dropped torque
    (delay, late), = ep.late
    assert PacketReader().feed(late)[0].id == 1 and delay == pytest.approx(0.08)
    assert write(b, ep, 3, 64, b"\x01").error == 0x80 | 7  # no torque before a reboot
    b.on_bytes(build_packet(3, INST["reboot"]), ep)
    assert ep.packets.pop().error == 0 and servos[3].mem[70] == 0


def test_positioning_error_depends_on_goal_not_on_call_order():
    """A resumed run repeats the error of an uninterrupted one: the settle is f(seed, goal)."""
    def settled(goals):
        clock = ManualClock()
        s = SimServo(1, clock, rng=np.random.default_rng(7), settle_deg=0.05, offset_deg=0.0, noise_deg=0.0)
        s.mem[64] = 1  # torque on
        out = {}
        for g in goals:
            s.write(116, struct.pack("<i", g))
            clock.t += 100.0
            out[g] = s.true_ticks() - g
        return out

    a, b = settled([2100, 2500, 3000]), settled([1500, 3000, 2800, 2500])
    assert a[2500] == b[2500] and a[3000] == b[3000]  # same goal, other history: same error
    assert a[2100] != a[2500] and 0.0 < abs(a[2500]) < 0.3 * TICKS_PER_DEG


def test_grbl_error_depends_on_target_not_on_call_order():
    from btfrig.sim.stage import SimGrbl

    spec = {"X": {"min": -180, "max": 180, "max_rate": 900.0, "accel": 30.0, "error_deg": 0.02}}
    errs = []
    for targets in ([10.0, 20.0], [5.0, 30.0, 20.0]):
        g = SimGrbl(ManualClock(), spec, rng=np.random.default_rng(3), homing_required=False)
        errs.append({t: g.move_error("X", t) for t in targets})
    assert errs[0][20.0] == errs[1][20.0] and errs[0][10.0] != errs[0][20.0]
