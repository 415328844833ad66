"""Dynamixel X-series servos (Protocol 2.0) through ``dynamixel_sdk``: the positioner axes.

:class:`DynamixelBus` owns one serial port and every transaction on it (one lock); reads are
retried (bounded, they are safe to repeat), writes never are. :class:`DynamixelAxis` is one
servo as a :class:`~btfrig.rig.device.Device` in degrees: 4096 ticks per turn, axis 0 deg at
``zero_tick`` (2048 = the servo's centre). The bus is the axes' :class:`~btfrig.rig.device.GroupMover`:
several axes move in one transaction (:meth:`DynamixelBus.start_move`: one Sync Write,
``GroupSyncWrite``) and are polled with one Sync Read (:meth:`DynamixelBus.sync_read`); errors of
such group transactions name the axis.

Control table addresses used (XM430-W350 / X-series, Protocol 2.0): model number 0 (2 B),
firmware 6, operating mode 11, torque enable 64, hardware error status 70, profile acceleration
108 (4 B), profile velocity 112 (4 B), goal position 116 (4 B), moving 122, present position
132 (4 B).

The SDK refuses pyserial URLs and unlisted baud rates, busy-polls while waiting and gives up on
a status packet after about 34 ms (measured on a pseudo-terminal).
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from typing import Any, Callable, Mapping, Sequence

from btfrig.rig.device import (DeviceError, DeviceFault, DeviceTimeout, Limits, Status, traffic_log,
                              wait_until_done)

log = logging.getLogger(__name__)

__all__ = ["ADDR", "HW_ERRORS", "DynamixelAxis", "DynamixelBus", "decode_hw_error", "deg_to_ticks",
           "ticks_to_deg"]

TICKS_PER_DEG = 4096.0 / 360.0
VEL_UNIT_DEG_S = 0.229 * 6.0  # Profile Velocity unit, 0.229 rpm
ACC_UNIT_DEG_S2 = 214.577 / 10.0  # Profile Acceleration unit, 214.577 rev/min^2
ADDR = {"model_number": 0, "firmware_version": 6, "operating_mode": 11, "torque_enable": 64,
        "hardware_error_status": 70, "profile_acceleration": 108, "profile_velocity": 112,
        "goal_position": 116, "moving": 122, "present_position": 132}
#: Hardware Error Status bit -> name.
HW_ERRORS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}
_RESULT_ERRORS = {1: "result fail", 2: "instruction error", 3: "CRC error", 4: "data range error",
                  5: "data length error", 6: "data limit error", 7: "access error"}
READ_RETRIES = 2
#: Model numbers of common X-series servos.
MODEL_NAMES = {1020: "XM430-W350", 1030: "XM430-W210", 1060: "XL430-W250"}


def decode_hw_error(bits: int) -> list[str]:
    """Names of the set Hardware Error Status bits, e.g. ``0x24 -> ['overheating', 'overload']``."""
    return [name for bit, name in HW_ERRORS.items() if bits & (1 << bit)]


def deg_to_ticks(deg: float, zero_tick: int = 2048) -> int:
    return int(round(zero_tick + float(deg) * TICKS_PER_DEG))


def ticks_to_deg(ticks: int, zero_tick: int = 2048) -> float:
    return (int(ticks) - zero_tick) / TICKS_PER_DEG


def _sdk() -> Any:
    import dynamixel_sdk

    return dynamixel_sdk


def _logging_port_class():
    sdk = _sdk()

    class LoggingPortHandler(sdk.PortHandler):  # type: ignore[name-defined]  # a base found at run time (no stubs)
        """PortHandler that logs the raw bytes to ``btfrig.rig.traffic`` at DEBUG."""

        def writePort(self, packet):
            if traffic_log.isEnabledFor(logging.DEBUG):
                traffic_log.debug("%s > %s", self.port_name, bytes(packet).hex(" "))
            return super().writePort(packet)

        timeout_ms = None  # None: the SDK's own status timeout (2 x LATENCY_TIMER + 2 ms = 34 ms)

        def setPacketTimeout(self, packet_length):
            if self.timeout_ms is None:
                return super().setPacketTimeout(packet_length)
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = self.tx_time_per_byte * packet_length + self.timeout_ms

        def readPort(self, length):
            data = super().readPort(length)
            if data and traffic_log.isEnabledFor(logging.DEBUG):
                traffic_log.debug("%s < %s", self.port_name, bytes(data).hex(" "))
            return data

    return LoggingPortHandler


class DynamixelBus:
    """One Protocol 2.0 bus (a serial port with several servos).

    Parameters
    ----------
    port : str
        Serial device path (a real adapter or a simulator's pty).
    baudrate : int
        One of the SDK's baud rates (default 1 000 000).
    name : str
        Device name used in error messages.
    timeout_s : float or None
        How long to wait for a status packet (plus its transmission time). None: the SDK's own
        timeout, about 34 ms. A longer one suits a loaded host (the simulated rig shares its CPU).
    """

    #: How poll loops wait for the device (``Station.from_config(..., idle=...)`` replaces it).
    idle: Callable[[float], None] = staticmethod(time.sleep)

    def __init__(self, port: str, *, baudrate: int = 1_000_000, name: str = "servos",
                 timeout_s: float | None = None, idle: Callable[[float], None] | None = None):
        self.port_name, self.baudrate, self.name = port, int(baudrate), name
        if idle is not None:
            self.idle = idle
        self.timeout_s = None if timeout_s is None else float(timeout_s)
        self._lock = threading.RLock()
        self._port: Any = None  # the SDK's PortHandler when connected
        self._ph: Any = None  # its PacketHandler

    def connect(self) -> None:
        if self._port is not None:
            return
        sdk = _sdk()
        port = _logging_port_class()(self.port_name)
        port.timeout_ms = None if self.timeout_s is None else 1000.0 * self.timeout_s
        try:
            ok = port.openPort()
        except Exception as exc:  # serial.SerialException, OSError
            raise DeviceError(self.name, f"cannot open {self.port_name}: {exc}") from exc
        if not ok or not port.setBaudRate(self.baudrate):
            port.closePort() if port.is_open else None
            raise DeviceError(self.name, f"cannot open {self.port_name} at {self.baudrate} baud "
                                         "(dynamixel_sdk accepts only its listed rates)")
        self._port, self._ph = port, sdk.PacketHandler(2.0)

    def close(self) -> None:
        with self._lock:
            if self._port is not None:
                self._port.closePort()
                self._port = None

    def _need(self):
        if self._port is None:
            raise DeviceError(self.name, "not connected")

    def _check(self, dxl_id: int, result: int, error: int, what: str, *, hw_check: bool = True) -> None:
        sdk = _sdk()
        who = f"id {dxl_id}"
        if result == sdk.COMM_RX_TIMEOUT:
            raise DeviceTimeout(self.name, f"{who}: no status packet for {what} (late or missing reply)")
        if result != sdk.COMM_SUCCESS:
            raise DeviceError(self.name, f"{who}: {what} failed: {self._ph.getTxRxResult(result)}")
        if error & 0x7F:
            raise DeviceError(self.name, f"{who}: {what} refused: {_RESULT_ERRORS.get(error & 0x7F, error)}")
        if error & 0x80 and hw_check:
            bits = self.read_uint(dxl_id, ADDR["hardware_error_status"], 1, hw_check=False)
            names = decode_hw_error(bits)
            raise DeviceFault(self.name, f"{who}: hardware error: {', '.join(names) or hex(bits)} "
                                         "(torque is off; reboot the servo)", code=names)

    def _settle_after_timeout(self) -> None:
        # a late status packet may still arrive: give it one more timeout window, then drop it,
        # so it is not taken for the reply to the next instruction
        time.sleep(max(0.1, self.timeout_s or 0.0))
        self._port.clearPort()

    def ping(self, dxl_id: int) -> tuple[int, int]:
        """(model number, firmware version) of servo ``dxl_id``."""
        with self._lock:
            self._need()
            for attempt in range(READ_RETRIES + 1):
                model, result, error = self._ph.ping(self._port, dxl_id)
                try:
                    self._check(dxl_id, result, error, "ping")
                    break
                except DeviceTimeout:
                    if attempt == READ_RETRIES:
                        raise
                    self._settle_after_timeout()
            fw = self.read_uint(dxl_id, ADDR["firmware_version"], 1)
            return model, fw

    def read_uint(self, dxl_id: int, addr: int, size: int, *, hw_check: bool = True, signed=False) -> int:
        """Read a 1/2/4-byte register (retried up to :data:`READ_RETRIES` times on timeouts)."""
        fn = {1: "read1ByteTxRx", 2: "read2ByteTxRx", 4: "read4ByteTxRx"}[size]
        with self._lock:
            self._need()
            for attempt in range(READ_RETRIES + 1):
                value, result, error = getattr(self._ph, fn)(self._port, dxl_id, addr)
                try:
                    self._check(dxl_id, result, error, f"read of address {addr}", hw_check=hw_check)
                    break
                except DeviceTimeout:
                    if attempt == READ_RETRIES:
                        raise
                    log.warning("%s: id %d: read timed out, retrying", self.name, dxl_id)
                    self._settle_after_timeout()
            if signed and size == 4 and value >= 1 << 31:
                value -= 1 << 32
            return int(value)

    def write_uint(self, dxl_id: int, addr: int, size: int, value: int) -> None:
        """Write a register and check the status packet (never retried)."""
        fn = {1: "write1ByteTxRx", 2: "write2ByteTxRx", 4: "write4ByteTxRx"}[size]
        with self._lock:
            self._need()
            result, error = getattr(self._ph, fn)(self._port, dxl_id, addr, int(value) & ((1 << 8 * size) - 1))
            try:
                self._check(dxl_id, result, error, f"write of address {addr}")
            except DeviceTimeout:
                self._settle_after_timeout()
                raise

    def reboot(self, dxl_id: int) -> None:
        """Reboot a servo (clears Hardware Error Status; torque comes back off)."""
        with self._lock:
            self._need()
            result, error = self._ph.reboot(self._port, dxl_id)
            self._check(dxl_id, result, error & 0x7F, "reboot")

    def sync_write(self, addr: int, size: int, values: dict[int, int]) -> None:
        """Write the same register of several servos in one packet (no status replies)."""
        sdk = _sdk()
        with self._lock:
            self._need()
            group = sdk.GroupSyncWrite(self._port, self._ph, addr, size)
            for dxl_id, v in values.items():
                group.addParam(dxl_id, list(struct.pack("<I", int(v) & 0xFFFFFFFF)[:size]))
            result = group.txPacket()
            if result != sdk.COMM_SUCCESS:
                raise DeviceError(self.name, f"sync write failed: {self._ph.getTxRxResult(result)}")

    def sync_read(self, addr: int, size: int, ids) -> dict[int, bytes]:
        """Read ``size`` bytes at ``addr`` from several servos in one Sync Read.

        Uses the SDK's ``syncReadTx`` / ``readRx`` directly rather than ``GroupSyncRead``, because
        ``GroupSyncRead`` drops each status packet's error byte (and with it the alert bit).
        Retried as a whole on a timeout.
        """
        ids = list(ids)
        with self._lock:
            self._need()
            for attempt in range(READ_RETRIES + 1):
                try:
                    return self._sync_read_once(addr, size, ids)
                except DeviceTimeout:
                    if attempt == READ_RETRIES:
                        raise
                    log.warning("%s: sync read timed out, retrying", self.name)
                    self._settle_after_timeout()
        raise AssertionError("unreachable")

    def _sync_read_once(self, addr, size, ids):
        sdk = _sdk()
        result = self._ph.syncReadTx(self._port, addr, size, ids, len(ids), False)
        if result != sdk.COMM_SUCCESS:
            raise DeviceError(self.name, f"sync read failed: {self._ph.getTxRxResult(result)}")
        out, alerts = {}, []
        for dxl_id in ids:
            data, result, error = self._ph.readRx(self._port, dxl_id, size)
            if error & 0x80 and result == sdk.COMM_SUCCESS:
                alerts.append(dxl_id)
                error &= 0x7F
            self._check(dxl_id, result, error, f"sync read of address {addr}")
            out[dxl_id] = bytes(data)
        for dxl_id in alerts:  # after the whole reply, so the bus is quiet
            self._check(dxl_id, sdk.COMM_SUCCESS, 0x80, "sync read")
        return out


    # -- group moves (the axes' GroupMover) ----------------------------------------------------
    def _named(self, axes: Sequence[DynamixelAxis], fn, *args):
        """``fn(*args)``; a bus error about ``id N`` of one of ``axes`` is re-raised with the axis name."""
        try:
            return fn(*args)
        except DeviceError as exc:
            for ax in axes:
                if exc.device == self.name and exc.message.startswith(f"id {ax.id}:"):
                    raise ax.relabel(exc) from exc
            raise

    def start_move(self, goals: Mapping[DynamixelAxis, int]) -> Callable[[], bool]:
        """Send every goal (ticks, :meth:`DynamixelAxis.goal`) in one Sync Write; return the check
        that is True once none of them is moving (one Sync Read of ``moving`` per call)."""
        axes = list(goals)
        self._named(axes, self.sync_write, ADDR["goal_position"], 4, {a.id: goals[a] for a in axes})

        def at_rest() -> bool:
            data = self._named(axes, self.sync_read, ADDR["moving"], 1, [a.id for a in axes])
            return not any(data[a.id][0] for a in axes)

        return at_rest

    def positions(self, axes: Sequence[DynamixelAxis]) -> dict[str, float]:
        """Present position of each axis, degrees, in one Sync Read."""
        data = self._named(axes, self.sync_read, ADDR["present_position"], 4, [a.id for a in axes])
        return {a.name: ticks_to_deg(int.from_bytes(data[a.id], "little", signed=True), a.zero_tick) for a in axes}

    def set_torque(self, axes: Sequence[DynamixelAxis], on: bool) -> None:
        """Torque on/off for ``axes`` in one Sync Write, confirmed by reading it back (a Sync Write
        has no status packet)."""
        self._named(axes, self.sync_write, ADDR["torque_enable"], 1, {a.id: 1 if on else 0 for a in axes})
        data = self._named(axes, self.sync_read, ADDR["torque_enable"], 1, [a.id for a in axes])
        bad = [a.name for a in axes if bool(data[a.id][0]) != bool(on)]
        if bad:
            raise DeviceError(self.name, f"torque {'on' if on else 'off'} did not take on {bad}")


class DynamixelAxis:
    """One servo as a positioner axis, in degrees (a :class:`~btfrig.rig.device.Device`).

    Parameters
    ----------
    name : str
        Axis name (e.g. ``"pos1"``).
    bus : DynamixelBus
    dxl_id : int
    limits : Limits
        Allowed axis angles, degrees; goals outside are refused before anything is sent.
    zero_tick : int
        Encoder tick of axis 0 deg.
    operating_mode : int
        Written on connect: 4 = extended position control (multi-turn, so a +-180 deg axis around
        tick 2048 fits), 3 = position control (0..4095 ticks).
    velocity_deg_s, accel_deg_s2 : float
        Trapezoid profile written to Profile Velocity / Acceleration on connect.
    """

    def __init__(self, name: str, bus: DynamixelBus, dxl_id: int, *, limits: Limits, zero_tick: int = 2048,
                 velocity_deg_s: float = 60.0, accel_deg_s2: float = 120.0, operating_mode: int = 4,
                 poll_s: float = 0.01):
        self.name, self.bus, self.id = name, bus, int(dxl_id)
        self.limits, self.zero_tick = limits, int(zero_tick)
        self.velocity_deg_s, self.accel_deg_s2, self.poll_s = float(velocity_deg_s), float(accel_deg_s2), poll_s
        self.operating_mode = int(operating_mode)
        self.model: int | None = None
        self.firmware: int | None = None

    @property
    def mover(self) -> DynamixelBus:
        """The bus: it moves this axis together with the others on it (one Sync Write)."""
        return self.bus

    def relabel(self, exc: DeviceError) -> DeviceError:
        """The bus error ``exc`` re-labelled with the axis name (same class, code and message)."""
        out = type(exc).__new__(type(exc))
        DeviceError.__init__(out, f"{self.name} (dynamixel id {self.id} on {exc.device})",
                             exc.message.removeprefix(f"id {self.id}: "))
        if isinstance(exc, DeviceFault) and isinstance(out, DeviceFault):
            out.code = exc.code
        return out

    def _call(self, fn, *args, **kw):
        try:
            return fn(*args, **kw)
        except DeviceError as exc:
            raise self.relabel(exc) from exc

    @property
    def profile_units(self) -> tuple[int, int]:
        """(Profile Velocity, Profile Acceleration) register values for the configured profile."""
        return (max(1, round(self.velocity_deg_s / VEL_UNIT_DEG_S)),
                max(1, round(self.accel_deg_s2 / ACC_UNIT_DEG_S2)))

    def connect(self) -> None:
        self.bus.connect()
        self.model, self.firmware = self._call(self.bus.ping, self.id)
        if self._call(self.bus.read_uint, self.id, ADDR["torque_enable"], 1):
            self._call(self.bus.write_uint, self.id, ADDR["torque_enable"], 1, 0)
        if self._call(self.bus.read_uint, self.id, ADDR["operating_mode"], 1) != self.operating_mode:
            self._call(self.bus.write_uint, self.id, ADDR["operating_mode"], 1, self.operating_mode)
        pv, pa = self.profile_units
        self._call(self.bus.write_uint, self.id, ADDR["profile_acceleration"], 4, pa)
        self._call(self.bus.write_uint, self.id, ADDR["profile_velocity"], 4, pv)

    def close(self) -> None:
        """The bus is closed by its owner (the Station)."""

    def torque(self, on: bool) -> None:
        self._call(self.bus.write_uint, self.id, ADDR["torque_enable"], 1, 1 if on else 0)

    def position(self) -> float:
        """Present position, degrees."""
        t = self._call(self.bus.read_uint, self.id, ADDR["present_position"], 4, signed=True)
        return ticks_to_deg(t, self.zero_tick)

    def read(self) -> dict:
        """Present position (deg), moving, and the decoded Hardware Error Status (reported, not raised)."""
        rd = self.bus.read_uint
        hw = self._call(rd, self.id, ADDR["hardware_error_status"], 1, hw_check=False)
        t = self._call(rd, self.id, ADDR["present_position"], 4, signed=True, hw_check=False)
        moving = self._call(rd, self.id, ADDR["moving"], 1, hw_check=False)
        return {"value": ticks_to_deg(t, self.zero_tick), "moving": bool(moving), "hardware_error": decode_hw_error(hw)}

    def describe(self) -> dict:
        model = None if self.model is None else f"Dynamixel {MODEL_NAMES.get(self.model, f'model {self.model}')}"
        return {"model": model,
                "model_number": self.model, "firmware": self.firmware, "units": "deg",
                "limits": self.limits.as_dict(), "id": self.id, "port": self.bus.port_name}

    def goal_ticks(self, deg: float) -> int:
        """Goal register value for ``deg``; :class:`LimitError` (nothing sent) when outside the limits."""
        return deg_to_ticks(self.limits.check(deg, device=self.name, what="goal"), self.zero_tick)

    goal = goal_ticks  # what the bus sends for a group move

    def _at_rest(self) -> bool:
        """One read of ``moving`` (a single axis's completion check)."""
        return not self._call(self.bus.read_uint, self.id, ADDR["moving"], 1)

    def set(self, value: float, *, timeout: float | None = None) -> Status:
        """Move to ``value`` degrees; the Status finishes when the servo reports not moving."""
        try:
            ticks = self.goal_ticks(value)
        except DeviceError as exc:
            return Status.failed(self.name, exc)

        def work(status):
            # a write with a status packet (not the group's Sync Write): a refused goal fails here
            self._call(self.bus.write_uint, self.id, ADDR["goal_position"], 4, ticks)
            wait_until_done([self._at_rest], self.bus.idle, longest=self.poll_s)
            return self.position()

        return Status.run_in_thread(self.name, work, timeout=timeout or 60.0, stop=self.stop)

    def trigger(self) -> Status:
        return Status.finished(self.name, self.read())

    def stop(self) -> None:
        """Hold where it is now (goal = present position)."""
        try:
            t = self._call(self.bus.read_uint, self.id, ADDR["present_position"], 4, signed=True)
            self._call(self.bus.write_uint, self.id, ADDR["goal_position"], 4, t)
        except DeviceError as exc:
            log.warning("%s: stop failed: %s", self.name, exc)

    def reset(self) -> None:
        """Reboot the servo to clear a hardware error (torque stays off until :meth:`torque`)."""
        self._call(self.bus.reboot, self.id)
