"""The station: every device of a config, built from its ``rig`` section, behind one object.

``Station.from_config(config, ports=..., camera=...)`` builds the real drivers (Dynamixel bus,
GRBL controller, lamp) for the devices in ``rig.devices`` and one axis Device per entry of
``rig.axes``. With the simulated rig the drivers are the same; only the ports differ
(``ports=sim_rig.ports``) and the camera is the simulator's.

Example (``cfg = btfrig.config.load_config("configs/sim-rig.yaml")``)::

    with SimRig(cfg, seed=1, time_scale=1000) as sim, \
            Station.from_config(cfg, ports=sim.ports, camera=sim.camera,
                                idle=sim.clock.idle) as st:
        st.move({"rail": 30.0, "yaw": 10.0, "tilt": 45.0, "roll": 0.0}).wait()  # torque goes on
        st.read_positions()      # {"yaw": 10.02, ...}: what the encoders say
        sim.true_positions()     # the truth, with the positioning error
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable

from btfrig.rig.camera import CameraSelector
from btfrig.rig.device import (DeviceError, GroupAxis, GroupMover, Homing, Limits, Status, TorqueSwitch,
                               wait_until_done)
from btfrig.rig.dynamixel import DynamixelAxis, DynamixelBus
from btfrig.rig.grbl import GrblAxis, GrblController
from btfrig.rig.lamp import Lamp, LampSelector
from btfrig.rig.motion import trapezoid_time

log = logging.getLogger(__name__)

__all__ = ["Station"]


def _rig_section(config) -> dict:
    return config.section("rig") if hasattr(config, "section") else config["rig"]


# -- building: one function per rig.devices type, one per (device type, axis kind) -------------------
def _dynamixel(name, port, dev, opts, timeout, idle):
    return DynamixelBus(port, baudrate=dev.get("baudrate") or 1_000_000, name=name, timeout_s=timeout, idle=idle)


def _grbl(name, port, dev, opts, timeout, idle):
    return GrblController(port, baudrate=dev.get("baudrate") or 115200, name=name, timeout=max(timeout, 1.0),
                          home_on_connect=bool(opts.get("home_on_connect", False)), idle=idle)


def _lamp(name, port, dev, opts, timeout, idle):
    kw = {k: opts[k] for k in ("power_w", "warmup_timeout_s") if k in opts}
    if "max_power_w" in opts:
        kw["power_limits"] = Limits(0.0, float(opts["max_power_w"]), "W")
    return Lamp(name, port, baudrate=dev.get("baudrate") or 9600, timeout=max(timeout, 0.2), idle=idle, **kw)


_DEVICE_BUILDERS: dict[str, Callable[..., Any]] = {"dynamixel": _dynamixel, "grbl": _grbl, "lamp": _lamp}


def _limits(ax) -> Limits:
    return Limits(float(ax["limits_deg"][0]), float(ax["limits_deg"][1]), "deg")


def _servo_axis(name, drv, ax, opts):
    return DynamixelAxis(name, drv, int(ax["channel"]), limits=_limits(ax), zero_tick=int(opts.get("zero_tick", 2048)),
                         velocity_deg_s=ax["max_speed_deg_s"], accel_deg_s2=float(ax["accel_deg_s2"]))


def _stepper_axis(name, drv, ax, opts):
    return GrblAxis(name, drv, str(ax["channel"]), limits=_limits(ax), velocity_deg_s=ax["max_speed_deg_s"],
                    accel_deg_s2=float(ax["accel_deg_s2"]))


_AXIS_BUILDERS: dict[tuple[str, str], Callable[..., GroupAxis]] = {
    ("dynamixel", "rotary"): _servo_axis,
    ("grbl", "rotary"): _stepper_axis,
    ("lamp", "selector"): lambda name, drv, ax, opts: LampSelector(name, drv, ax["count"]),
    ("camera", "selector"): lambda name, drv, ax, opts: CameraSelector(name, drv, ax["count"]),
}


class Station:
    """All devices of one rig.

    The station programs against the small protocols of :mod:`btfrig.rig.device`: every axis is a
    :class:`~btfrig.rig.device.GroupAxis`, moved together with the other axes of its mover (one
    Sync Write per servo bus, one line per stepper axis); movers that hold by motor power are a
    :class:`~btfrig.rig.device.TorqueSwitch`, open-loop controllers a :class:`~btfrig.rig.device.Homing`.

    Attributes
    ----------
    devices : dict[str, object]
        Device name (``rig.devices``) -> driver (:class:`DynamixelBus`, :class:`GrblController`,
        :class:`Lamp`, a camera).
    axes : dict[str, GroupAxis]
        Axis name (``rig.axes``) -> :class:`DynamixelAxis`, :class:`GrblAxis` (degrees) or a selector.
    lamp, camera : Device or None
    """

    #: How the move-completion loop waits for busy devices: ``idle(seconds)``; the simulated rig's
    #: clock jumps to the devices' next event instead (``Station.from_config(..., idle=sim.clock.idle)``).
    idle: Callable[[float], None] = staticmethod(time.sleep)

    def __init__(self, devices: dict, axes: dict, *, lamp=None, camera=None):
        self.devices, self.axes, self.lamp, self.camera = devices, axes, lamp, camera
        self._connected = False
        self._torque_on = False
        self._last: dict[str, Any] = {}  # axis -> last read position (for predicted_move_s)

    @classmethod
    def from_config(cls, config, *, ports: dict | None = None, camera=None, idle=None) -> Station:
        """Build (not connect) the drivers of ``config``'s ``rig`` section.

        Parameters
        ----------
        config : btfrig.config.Config or dict
        ports : dict device name -> port, optional
            Overrides ``rig.devices.NAME.port`` (the simulated rig's pseudo-terminals).
        camera : Camera, optional
            The camera object (the simulator's, or a real backend); otherwise a device of type
            ``camera`` that is not simulated is opened with python-gphoto2.
        idle : callable(seconds), optional
            How every poll loop waits for a busy device (default ``time.sleep``); the simulated rig
            passes ``sim.clock.idle`` so that waiting moves simulated time, and nothing else does.
        """
        rig, ports = _rig_section(config), dict(ports or {})
        devices: dict[str, Any] = {}
        lamp = None
        for name, dev in rig["devices"].items():
            kind, opts = dev["type"], dict(dev.get("options") or {})
            if kind == "camera":
                if camera is None and not dev.get("simulate"):
                    from btfrig.rig.gphoto import GPhotoCamera

                    camera = GPhotoCamera(name=name, **opts)
                if camera is not None:
                    devices[name] = camera
                continue
            port = ports.get(name) or dev.get("port")
            if not port:
                raise DeviceError(name, f"rig.devices.{name}.port: no port (a simulated device needs "
                                        "the SimRig's ports: Station.from_config(cfg, ports=sim.ports))")
            build = _DEVICE_BUILDERS.get(kind)
            if build is None:
                raise DeviceError(name, f"rig.devices.{name}.type: unknown device type {kind!r}")
            devices[name] = build(name, port, dev, opts, float(dev.get("timeout_s") or 0.5), idle)
            if kind == "lamp":
                lamp = devices[name]
        axes = {}
        for name, ax in rig["axes"].items():
            drv, kind = devices.get(ax["device"]), ax["kind"]
            if kind not in ("selector", "rotary"):
                raise DeviceError(name, f"rig.axes.{name}.kind: {kind} axes have no driver yet")
            dev = rig["devices"][ax["device"]]
            build_axis = _AXIS_BUILDERS.get((dev["type"], kind)) if drv is not None else None
            if build_axis is None:
                what = "a selector" if kind == "selector" else "an axis"
                raise DeviceError(name, f"rig.axes.{name}.device: {ax['device']!r} cannot drive {what}")
            axes[name] = build_axis(name, drv, ax, dict(dev.get("options") or {}))
        st = cls(devices, axes, lamp=lamp, camera=camera)
        if idle is not None:
            st.idle = idle
        return st

    # -- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> Station:
        for dev in self.devices.values():
            dev.connect()
        for ax in self.axes.values():
            ax.connect()
        self._connected = True
        return self

    def close(self) -> None:
        for dev in self.devices.values():
            try:
                dev.close()
            except Exception as exc:  # closing must go on for the others
                log.warning("closing %s failed: %s", getattr(dev, "name", dev), exc)
        self._connected = False

    def __enter__(self) -> Station:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    def __getitem__(self, name: str):
        return self.axes[name] if name in self.axes else self.devices[name]

    # -- motion ------------------------------------------------------------------------------
    def _groups(self, names) -> dict[GroupMover, list[GroupAxis]]:
        """The named axes by mover, in the order they are named."""
        groups: dict[GroupMover, list[GroupAxis]] = {}
        for n in names:
            groups.setdefault(self.axes[n].mover, []).append(self.axes[n])
        return groups

    def predicted_move_s(self, pose_positions: dict) -> float:
        """Trapezoid time of the slowest axis from the last read positions (0 when unknown)."""
        t = 0.0
        for n, v in pose_positions.items():
            ax, start = self.axes[n], self._last.get(n)
            speed, accel = getattr(ax, "velocity_deg_s", None), getattr(ax, "accel_deg_s2", None)
            if start is not None and speed is not None and accel is not None:
                t = max(t, trapezoid_time(v - start, speed, accel))
        return t

    def move(self, pose_positions: dict, *, timeout: float | None = None) -> Status:
        """Move all named axes concurrently (one group move per mover: one Sync Write per Dynamixel bus).

        Every target is checked against its axis limits first; one bad value refuses the whole
        move before anything is sent. Servo torque is switched on first if it is not on. The Status
        result is the read-back ``{axis: deg}``; servo errors name the axis. Past ``timeout``
        (default twice the predicted time plus 30 s) the Status stops the moved axes and fails.
        """
        try:
            unknown = set(pose_positions) - set(self.axes)
            if unknown:
                raise DeviceError("station", f"unknown axes {sorted(unknown)} (rig has {sorted(self.axes)})")
            goals = {n: self.axes[n].goal(v) for n, v in pose_positions.items()}
        except DeviceError as exc:
            return Status.failed("station", exc)
        names = list(pose_positions)
        timeout = timeout or 2.0 * self.predicted_move_s(pose_positions) + 30.0

        def work(status):
            groups = self._groups(names)
            if not self._torque_on and any(isinstance(m, TorqueSwitch) for m in groups):
                self.torque(True)
            checks = [mover.start_move({ax: goals[ax.name] for ax in axes}) for mover, axes in groups.items()]
            wait_until_done(checks, self.idle)
            return self.read_positions(names)

        def stop():
            for n in names:
                self.axes[n].stop()

        return Status.run_in_thread("station", work, timeout=timeout, stop=stop)

    def read_positions(self, names=None) -> dict:
        """Present position of each axis, degrees (one read per mover: one Sync Read per Dynamixel bus)."""
        names = list(self.axes) if names is None else list(names)
        out: dict[str, Any] = {}
        for mover, axes in self._groups(names).items():
            out.update(mover.positions(axes))
        self._last.update(out)
        return {n: out[n] for n in names}

    def torque(self, on: bool) -> None:
        """Torque on/off for every axis whose mover holds by motor power (one Sync Write per bus)."""
        for mover, axes in self._groups(list(self.axes)).items():
            if isinstance(mover, TorqueSwitch):
                mover.set_torque(axes, on)
        self._torque_on = bool(on)

    def home_open_loop(self) -> list[str]:
        """Home (``$H``) every open-loop controller (GRBL steppers) and return their device names.

        A stepper that lost steps reports the commanded position while its carriage is elsewhere;
        homing re-references it on its home switch. Servos with absolute encoders need no homing.
        After this the axes stand at their home positions: the next move goes to the goal again.
        """
        homed = []
        for name, dev in self.devices.items():
            if isinstance(dev, Homing):
                dev.home()
                homed.append(name)
        return homed

    def stop_all(self) -> None:
        """Stop every axis where it is (motion only; the lamp is left as it is)."""
        for ax in self.axes.values():
            ax.stop()

    def lamp_on(self, *, timeout: float | None = None) -> Status:
        """Switch the lamp on; the Status finishes when it is warmed up (``READY``)."""
        if self.lamp is None:
            return Status.failed("station", DeviceError("station", "the rig has no lamp device"))
        return self.lamp.set(True, timeout=timeout)

    def lamp_off(self) -> None:
        if self.lamp is not None:
            self.lamp.set(False).wait()

    # -- check -------------------------------------------------------------------------------
    def check(self) -> list[dict]:
        """One row per axis, lamp and camera: model, firmware, position, limits, error state.

        Rows have keys ``device``, ``kind``, ``model``, ``firmware``, ``position``, ``limits``,
        ``error`` (None when healthy, else a one-line message).
        """
        rows = []
        for name, ax in self.axes.items():
            row = {"device": name, "kind": type(ax).__name__, "model": None, "firmware": None,
                   "position": None, "limits": ax.limits.as_dict(), "error": None}
            try:
                d = ax.describe()
                row.update(model=d.get("model"), firmware=d.get("firmware"))
                r = ax.read()
                row["position"] = r["value"]
                hw = r.get("hardware_error") or ([] if r.get("state") != "Alarm" else [f"ALARM:{r.get('alarm')}"])
                row["error"] = ", ".join(hw) or None
            except DeviceError as exc:
                row["error"] = str(exc)
            rows.append(row)
        for name, dev in self.devices.items():
            if dev is self.lamp or dev is self.camera:
                row = {"device": name, "kind": type(dev).__name__, "model": None, "firmware": None,
                       "position": None, "limits": None, "error": None}
                try:
                    d = dev.describe()
                    row.update(model=d.get("model"), firmware=d.get("firmware") or d.get("serial"))
                    if dev is self.lamp:
                        r = dev.read()
                        row["position"] = f"{'on' if r['value'] else 'off'} ({r['state']}, {r['power_w']:g} W)"
                        row["limits"] = d.get("limits")
                        row["error"] = "lamp failure" if r["state"] == "FAIL" else None
                    else:
                        row["position"] = "x".join(str(v) for v in d.get("resolution", [])) or None
                except DeviceError as exc:
                    row["error"] = str(exc)
                rows.append(row)
        return rows

