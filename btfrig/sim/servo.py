"""A simulated Dynamixel X-series bus (Protocol 2.0) answering several ids on one pseudo-terminal.

Served by :class:`btfrig.sim.pty.PtyEndpoint`; the real driver (:mod:`btfrig.rig.dynamixel`,
dynamixel_sdk) talks to it exactly as to hardware. Implemented: ping, read, write, reboot,
sync read, sync write, status packets with the error byte (CRC error 3, data limit 6, access 7,
alert bit 0x80 while Hardware Error Status is non-zero), the XM430-W350 control table subset
in :data:`TABLE`.

Motion and the truth (per servo, seeded):

- A goal makes the servo follow a trapezoid (Profile Velocity / Profile Acceleration, velocity-based
  profile: 0.229 rpm and 214.577 rev/min^2 per unit) from where it is, timed by the sim clock.
- It settles with its encoder at ``goal + settle`` (``settle ~ N(0, settle_deg)``): the positioning
  error, a seeded function of the goal (not of the call order), so a resumed run repeats it. The encoder itself reads ``true + offset`` (``offset ~ N(0, offset_deg)``,
  fixed per servo), so the engine, which only sees the encoder, cannot know the true angle.
- Present Position reads back the encoder plus ``N(0, noise_deg)`` noise, rounded to ticks.

Faults (``btfrig.sim.faults``, device = the bus's device name, optional ``id``): overload,
overheat, input_voltage, electrical_shock, encoder (set the Hardware Error Status bit, drop
torque, freeze), late_reply (status sent after ``late_reply_s``, beyond the driver's timeout: the
SDK's own ~34 ms, or the configured ``timeout_s``), missing_reply, corrupt_reply (bad CRC).
"""

from __future__ import annotations

import logging
import math
import struct
import threading

import numpy as np

from btfrig.sim.faults import FaultPlan
from btfrig.sim.profile import trapezoid_position, trapezoid_time
from btfrig.sim.servo_packet import BROADCAST_ID, INST, PacketReader, build_packet

log = logging.getLogger(__name__)

__all__ = ["HW_ERROR_BITS", "LATE_REPLY_S", "TABLE", "SimServo", "SimServoBus", "TICKS_PER_DEG"]

TICKS_PER_DEG = 4096.0 / 360.0
LATE_REPLY_S = 0.08  # wall-clock; dynamixel_sdk's own timeout is ~34 ms
VEL_UNIT_DEG_S = 0.229 * 360.0 / 60.0  # Profile Velocity unit
ACC_UNIT_DEG_S2 = 214.577 * 360.0 / 3600.0  # Profile Acceleration unit

#: name: (address, size, default, writable) of the XM430-W350 control table subset simulated.
TABLE = {
    "model_number": (0, 2, 1020, False), "firmware_version": (6, 1, 48, False), "id": (7, 1, 1, False),
    "baud_rate": (8, 1, 3, False), "operating_mode": (11, 1, 3, True), "velocity_limit": (44, 4, 167, True),
    "max_position_limit": (48, 4, 4095, True), "min_position_limit": (52, 4, 0, True),
    "torque_enable": (64, 1, 0, True), "led": (65, 1, 0, True), "status_return_level": (68, 1, 2, True),
    "hardware_error_status": (70, 1, 0, False), "profile_acceleration": (108, 4, 0, True),
    "profile_velocity": (112, 4, 0, True), "goal_position": (116, 4, 2048, True), "moving": (122, 1, 0, False),
    "present_position": (132, 4, 2048, False), "present_temperature": (146, 1, 31, False),
}
#: Hardware Error Status (address 70) bits, by fault kind.
HW_ERROR_BITS = {"input_voltage": 0x01, "overheat": 0x04, "encoder": 0x08, "electrical_shock": 0x10,
                 "overload": 0x20}
_ERR_CRC, _ERR_INSTRUCTION, _ERR_LIMIT, _ERR_ACCESS, _ALERT = 3, 2, 6, 7, 0x80
_SIGNED = {"present_position", "goal_position"}


class SimServo:
    """One servo: control table, motion state and its (hidden) truth.

    Positions inside are float ticks of the encoder; ``true_ticks()`` is the physical angle in the
    same ticks.
    """

    def __init__(self, dxl_id: int, clock, *, rng: np.random.Generator, settle_deg=0.05, offset_deg=0.1,
                 noise_deg=0.02, start_deg: float = 0.0, zero_tick: int = 2048):
        self.id = dxl_id
        self.clock = clock
        self.rng = rng
        self.settle_ticks = settle_deg * TICKS_PER_DEG
        self.noise_ticks = noise_deg * TICKS_PER_DEG
        self.offset_ticks = float(rng.normal(0.0, offset_deg * TICKS_PER_DEG)) if offset_deg else 0.0
        # read-back noise has its own stream: how often the driver polls must not change the
        # positioning errors of later moves
        self.noise_rng = np.random.default_rng(rng.integers(2**63))
        # the positioning error of a move is a function of (this seed, goal): the same on a resumed
        # run as on an uninterrupted one, whatever moves came before
        self.error_seed = int(rng.integers(2**63))
        self.mem = bytearray(147)
        for name, (addr, size, default, _) in TABLE.items():
            self._put(addr, size, default, signed=name in _SIGNED)
        self.mem[7] = dxl_id
        start = zero_tick + start_deg * TICKS_PER_DEG
        self._from, self._to, self._t0, self._dur = start, start, 0.0, 0.0
        self._lock = threading.Lock()
        if hasattr(clock, "add_source"):
            clock.add_source(self.next_event)

    def next_event(self, now: float) -> float | None:
        """When the running move ends (simulated s), or None (for :meth:`SimClock.idle`)."""
        with self._lock:
            end = self._t0 + self._dur
            return end if self._dur > 0.0 and now < end else None

    # -- memory ------------------------------------------------------------------------------
    def _put(self, addr, size, value, *, signed=False):
        fmt = {1: "B", 2: "H", 4: "i" if signed else "I"}[size]
        self.mem[addr:addr + size] = struct.pack("<" + fmt, int(value))

    def _get(self, name):
        addr, size, _, _ = TABLE[name]
        fmt = {1: "B", 2: "H", 4: "i" if name in _SIGNED else "I"}[size]
        return struct.unpack("<" + fmt, self.mem[addr:addr + size])[0]

    # -- motion ------------------------------------------------------------------------------
    def _encoder(self, now) -> float:
        if self._dur <= 0.0 or now >= self._t0 + self._dur:
            return self._to
        v, a = self._profile()
        return self._from + trapezoid_position(now - self._t0, self._to - self._from, v, a)

    def _profile(self):
        pv, pa = self._get("profile_velocity"), self._get("profile_acceleration")
        v = (pv or self._get("velocity_limit") or 1) * VEL_UNIT_DEG_S * TICKS_PER_DEG
        a = pa * ACC_UNIT_DEG_S2 * TICKS_PER_DEG if pa else math.inf
        return v, a

    def _start_move(self, goal_ticks: int, now: float) -> None:
        pos = self._encoder(now)
        target = goal_ticks + (self.settle_error(goal_ticks) if self.settle_ticks else 0.0)
        v, a = self._profile()
        self._from, self._to, self._t0 = pos, target, now
        self._dur = trapezoid_time(target - pos, v, a)

    def settle_error(self, goal_ticks: int) -> float:
        """Where the encoder settles relative to ``goal_ticks`` (ticks, ``N(0, settle)``): seeded by
        (servo seed, goal) only, so it does not depend on call order."""
        rng = np.random.default_rng([self.error_seed, int(goal_ticks) % 2**32])
        return float(rng.normal(0.0, self.settle_ticks))

    def _freeze(self, now) -> None:
        pos = self._encoder(now)
        self._from = self._to = pos
        self._dur = 0.0

    def moving(self, now) -> bool:
        return self._dur > 0.0 and now < self._t0 + self._dur

    def true_ticks(self) -> float:
        with self._lock:
            return self._encoder(self.clock.now()) - self.offset_ticks

    def hardware_fault(self, kind: str) -> None:
        with self._lock:
            self._freeze(self.clock.now())
            self.mem[70] |= HW_ERROR_BITS[kind]
            self.mem[64] = 0  # the servo drops torque on a hardware error (Shutdown default)

    def reboot(self) -> None:
        with self._lock:
            self._freeze(self.clock.now())
            self.mem[70] = 0
            self.mem[64] = 0

    # -- instructions ------------------------------------------------------------------------
    def error_byte(self, result: int = 0) -> int:
        return result | (_ALERT if self.mem[70] else 0)

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        if addr < 0 or length < 0 or addr + length > len(self.mem):
            return self.error_byte(_ERR_ACCESS), b""
        with self._lock:
            now = self.clock.now()
            self.mem[122] = 1 if self.moving(now) else 0
            noise = float(self.noise_rng.normal(0.0, self.noise_ticks)) if self.noise_ticks else 0.0
            self._put(132, 4, round(self._encoder(now) + noise), signed=True)
            return self.error_byte(), bytes(self.mem[addr:addr + length])

    def write(self, addr: int, data: bytes) -> int:
        end = addr + len(data)
        hit = [(n, a, s, w) for n, (a, s, _, w) in TABLE.items() if a < end and addr < a + s]
        if not hit or any(not w for _, _, _, w in hit):
            return self.error_byte(_ERR_ACCESS)
        with self._lock:
            if self.mem[64] and addr < 64:  # EEPROM area is locked while torque is on
                return self.error_byte(_ERR_ACCESS)
            if addr <= 116 < end:
                goal = struct.unpack("<i", bytes(data[116 - addr:120 - addr]))[0]
                lo, hi = self._get("min_position_limit"), self._get("max_position_limit")
                if self.mem[11] == 4:  # extended position control: multi-turn range
                    lo, hi = -1_048_575, 1_048_575
                if not lo <= goal <= hi:
                    return self.error_byte(_ERR_LIMIT)
            if addr == 64 and data[0] and self.mem[70]:
                return self.error_byte(_ERR_ACCESS)  # torque cannot come back before a reboot
            now = self.clock.now()
            self.mem[addr:end] = data
            if addr <= 64 < end and not self.mem[64]:
                self._freeze(now)
            if addr <= 116 < end and self.mem[64]:
                self._start_move(self._get("goal_position"), now)
            return self.error_byte()


class SimServoBus:
    """Several :class:`SimServo` on one bus, answering Protocol 2.0 packets.

    Parameters
    ----------
    servos : dict of id -> SimServo
    name : str
        The bus's device name (for the fault plan and logs).
    faults : FaultPlan, optional
    late_reply_s : float
        Wall-clock delay of a ``late_reply`` status packet; must exceed the driver's timeout.
    """

    def __init__(self, servos: dict[int, SimServo], *, name: str = "servos", faults: FaultPlan | None = None,
                 late_reply_s: float = LATE_REPLY_S):
        self.late_reply_s = float(late_reply_s)
        self.servos = dict(servos)
        self.name = name
        self.faults = faults or FaultPlan()
        self._reader = PacketReader()

    def on_bytes(self, data: bytes, endpoint) -> None:
        for pkt in self._reader.feed(data):
            self._handle(pkt, endpoint)

    def _reply(self, endpoint, servo: SimServo, error: int, params: bytes = b"", *, kinds=()) -> None:
        if "missing_reply" in kinds or self.servos[servo.id].mem[68] == 0:
            return
        pkt = build_packet(servo.id, 0, params, error=error)
        if "corrupt_reply" in kinds:
            pkt = pkt[:-1] + bytes([pkt[-1] ^ 0xFF])
        if "late_reply" in kinds:
            endpoint.send_later(pkt, self.late_reply_s)
        else:
            endpoint.send(pkt)

    def _tick(self, servo: SimServo) -> set[str]:
        kinds = self.faults.tick(self.name, id=servo.id)
        for k in kinds & set(HW_ERROR_BITS):
            servo.hardware_fault(k)
        return kinds

    def _handle(self, pkt, endpoint) -> None:
        inst, p = pkt.inst, pkt.params
        if inst == INST["sync_read"] and pkt.id == BROADCAST_ID and len(p) >= 4:
            addr, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            for dxl_id in p[4:]:  # each servo answers in turn, in the order asked
                if dxl_id in self.servos:
                    s = self.servos[dxl_id]
                    kinds = self._tick(s)
                    err, data = s.read(addr, length)
                    self._reply(endpoint, s, err, data, kinds=kinds)
            return
        if inst == INST["sync_write"] and pkt.id == BROADCAST_ID and len(p) >= 4:
            addr, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            for k in range(4, len(p) - length + 1, length + 1):
                s = self.servos.get(p[k])
                if s is not None and not (self._tick(s) & {"missing_reply"}):
                    s.write(addr, p[k + 1:k + 1 + length])  # sync write has no status packet
            return
        targets = list(self.servos.values()) if pkt.id == BROADCAST_ID else (
            [self.servos[pkt.id]] if pkt.id in self.servos else [])
        for s in targets:
            kinds = self._tick(s)
            if not pkt.crc_ok:
                self._reply(endpoint, s, s.error_byte(_ERR_CRC), kinds=kinds)
            elif inst == INST["ping"]:
                model, fw = s._get("model_number"), s._get("firmware_version")
                self._reply(endpoint, s, s.error_byte(), struct.pack("<HB", model, fw), kinds=kinds)
            elif inst == INST["read"] and len(p) == 4:
                err, data = s.read(p[0] | p[1] << 8, p[2] | p[3] << 8)
                self._reply(endpoint, s, err, data, kinds=kinds)
            elif inst == INST["write"] and len(p) >= 3:
                err = s.write(p[0] | p[1] << 8, p[2:])
                if pkt.id != BROADCAST_ID:
                    self._reply(endpoint, s, err, kinds=kinds)
            elif inst == INST["reboot"]:
                s.reboot()
                self._reply(endpoint, s, s.error_byte(), kinds=kinds)
            elif pkt.id != BROADCAST_ID:
                self._reply(endpoint, s, s.error_byte(_ERR_INSTRUCTION), kinds=kinds)
