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

from btfrig.rig.camera import CameraSelector
from btfrig.rig.device import DeviceError, Limits, Status, poll_intervals
from btfrig.rig.dynamixel import ADDR, DynamixelAxis, DynamixelBus, ticks_to_deg
from btfrig.rig.grbl import GrblAxis, GrblController
from btfrig.rig.lamp import Lamp, LampSelector
from btfrig.rig.motion import trapezoid_time

log = logging.getLogger(__name__)

__all__ = ["Station"]


def _rig_section(config) -> dict:
    return config.section("rig") if hasattr(config, "section") else config["rig"]


class Station:
    """All devices of one rig.

    Attributes
    ----------
    devices : dict[str, object]
        Device name (``rig.devices``) -> driver (:class:`DynamixelBus`, :class:`GrblController`,
        :class:`Lamp`, a camera).
    axes : dict[str, Device]
        Axis name (``rig.axes``) -> :class:`DynamixelAxis` or :class:`GrblAxis` (degrees).
    lamp, camera : Device or None
    """

    #: How a poll loop waits for busy devices: ``idle(seconds)``; the simulated rig's clock jumps to
    #: the devices' next event instead (``Station.from_config(..., idle=sim.clock.idle)``).
    idle = staticmethod(time.sleep)

    def __init__(self, devices: dict, axes: dict, *, lamp=None, camera=None):
        self.devices, self.axes, self.lamp, self.camera = devices, axes, lamp, camera
        self._connected = False
        self._torque_on = False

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
        devices, lamp = {}, None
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
            baud = dev.get("baudrate")
            timeout = float(dev.get("timeout_s") or 0.5)
            if kind == "dynamixel":
                devices[name] = DynamixelBus(port, baudrate=baud or 1_000_000, name=name, timeout_s=timeout)
            elif kind == "grbl":
                devices[name] = GrblController(port, baudrate=baud or 115200, name=name, timeout=max(timeout, 1.0),
                                               home_on_connect=bool(opts.get("home_on_connect", False)))
            elif kind == "lamp":
                kw = {k: opts[k] for k in ("power_w", "warmup_timeout_s") if k in opts}
                if "max_power_w" in opts:
                    kw["power_limits"] = Limits(0.0, float(opts["max_power_w"]), "W")
                lamp = devices[name] = Lamp(name, port, baudrate=baud or 9600, timeout=max(timeout, 0.2), **kw)
            else:
                raise DeviceError(name, f"rig.devices.{name}.type: unknown device type {kind!r}")
        axes = {}
        for name, ax in rig["axes"].items():
            drv = devices.get(ax["device"])
            if ax["kind"] == "selector":
                if isinstance(drv, Lamp):
                    axes[name] = LampSelector(name, drv, ax["count"])
                elif drv is not None and drv is camera:
                    axes[name] = CameraSelector(name, camera, ax["count"])
                else:
                    raise DeviceError(name, f"rig.axes.{name}.device: {ax['device']!r} cannot drive a selector")
                continue
            if ax["kind"] != "rotary":
                raise DeviceError(name, f"rig.axes.{name}.kind: {ax['kind']} axes have no driver yet")
            limits = Limits(float(ax["limits_deg"][0]), float(ax["limits_deg"][1]), "deg")
            opts = dict(rig["devices"][ax["device"]].get("options") or {})
            if isinstance(drv, DynamixelBus):
                axes[name] = DynamixelAxis(name, drv, int(ax["channel"]), limits=limits,
                                           zero_tick=int(opts.get("zero_tick", 2048)),
                                           velocity_deg_s=ax["max_speed_deg_s"], accel_deg_s2=ax["accel_deg_s2"])
            elif isinstance(drv, GrblController):
                axes[name] = GrblAxis(name, drv, str(ax["channel"]), limits=limits,
                                      velocity_deg_s=ax["max_speed_deg_s"])
            else:
                raise DeviceError(name, f"rig.axes.{name}.device: {ax['device']!r} cannot drive an axis")
            axes[name].accel_deg_s2 = float(ax["accel_deg_s2"])
        st = cls(devices, axes, lamp=lamp, camera=camera)
        if idle is not None:
            st.idle = idle
            for drv in devices.values():
                if isinstance(drv, (DynamixelBus, GrblController, Lamp)):
                    drv.idle = idle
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
    def _by_bus(self, names):
        buses: dict = {}
        for n in names:
            ax = self.axes[n]
            if isinstance(ax, DynamixelAxis):
                buses.setdefault(ax.bus, []).append(ax)
        return buses

    def predicted_move_s(self, pose_positions: dict) -> float:
        """Trapezoid time of the slowest axis from the last read positions (0 when unknown)."""
        t = 0.0
        for n, v in pose_positions.items():
            ax, start = self.axes[n], getattr(self.axes[n], "_last", None)
            if start is not None and hasattr(ax, "velocity_deg_s"):
                t = max(t, trapezoid_time(v - start, ax.velocity_deg_s, ax.accel_deg_s2))
        return t

    def move(self, pose_positions: dict, *, timeout: float | None = None) -> Status:
        """Move all named axes concurrently (one Sync Write per Dynamixel bus).

        Every target is checked against its axis limits first; one bad value refuses the whole
        move before anything is sent. Servo torque is switched on first if it is not on. The Status
        result is the read-back ``{axis: deg}``; servo errors name the axis.
        """
        try:
            unknown = set(pose_positions) - set(self.axes)
            if unknown:
                raise DeviceError("station", f"unknown axes {sorted(unknown)} (rig has {sorted(self.axes)})")
            goals = {}
            for n, v in pose_positions.items():
                ax = self.axes[n]
                if isinstance(ax, DynamixelAxis):
                    goals[n] = ax.goal_ticks(v)
                elif isinstance(ax, GrblAxis):
                    goals[n] = ax.move_line(v)
                else:
                    goals[n] = ax.check_index(v)  # selectors
        except DeviceError as exc:
            return Status.failed("station", exc)
        names = list(pose_positions)
        timeout = timeout or 2.0 * self.predicted_move_s(pose_positions) + 30.0

        def work(status):
            try:
                return moving()
            except DeviceError as exc:
                raise self._relabel(exc) from exc

        def moving():
            if self._by_bus(names) and not self._torque_on:
                self.torque(True)
            for bus, axes in self._by_bus(names).items():
                bus.sync_write(ADDR["goal_position"], 4, {a.id: goals[a.name] for a in axes})
            grbl = [self.axes[n] for n in names if isinstance(self.axes[n], GrblAxis)]
            for ax in grbl:
                ax.ctl.command(goals[ax.name])
            selectors = [self.axes[n].set(goals[n]) for n in names
                         if not isinstance(self.axes[n], (DynamixelAxis, GrblAxis))]
            pending_bus = self._by_bus(names)
            pending_grbl = list(grbl)
            sleeps = poll_intervals()
            while pending_bus or pending_grbl:
                for bus, axes in list(pending_bus.items()):
                    data = bus.sync_read(ADDR["moving"], 1, [a.id for a in axes])
                    if not any(data[a.id][0] for a in axes):
                        del pending_bus[bus]
                for ax in list(pending_grbl):
                    st = ax.ctl.status()
                    if st["state"] == "Alarm":
                        raise ax.ctl._alarm_fault(ax.ctl.alarm or 0)
                    if st["state"] == "Idle":
                        pending_grbl.remove(ax)
                if pending_bus or pending_grbl:
                    self.idle(next(sleeps))
            for st in selectors:
                st.wait()
            return self.read_positions(names)

        return Status.run_in_thread("station", work, timeout=timeout)

    def _relabel(self, exc: DeviceError) -> DeviceError:
        """A bus error about ``id N`` re-labelled with the axis name."""
        for ax in self.axes.values():
            if isinstance(ax, DynamixelAxis) and exc.device == ax.bus.name and exc.message.startswith(f"id {ax.id}:"):
                return ax._err(exc)
        return exc

    def read_positions(self, names=None) -> dict:
        """Present position of each axis, degrees (one Sync Read per Dynamixel bus)."""
        names = list(self.axes) if names is None else list(names)
        out = {}
        for bus, axes in self._by_bus(names).items():
            data = bus.sync_read(ADDR["present_position"], 4, [a.id for a in axes])
            for a in axes:
                out[a.name] = ticks_to_deg(int.from_bytes(data[a.id], "little", signed=True), a.zero_tick)
        for n in names:
            if n not in out:
                out[n] = self.axes[n].position()
        for n, v in out.items():
            self.axes[n]._last = v
        return {n: out[n] for n in names}

    def torque(self, on: bool) -> None:
        """Torque on/off for every Dynamixel axis (one Sync Write per bus)."""
        for bus, axes in self._by_bus(list(self.axes)).items():
            bus.sync_write(ADDR["torque_enable"], 1, {a.id: 1 if on else 0 for a in axes})
            # sync write has no status packet: confirm by reading back
            data = bus.sync_read(ADDR["torque_enable"], 1, [a.id for a in axes])
            bad = [a.name for a in axes if bool(data[a.id][0]) != bool(on)]
            if bad:
                raise DeviceError(bus.name, f"torque {'on' if on else 'off'} did not take on {bad}")
        self._torque_on = bool(on)

    def home_open_loop(self) -> list[str]:
        """Home (``$H``) every open-loop controller (GRBL steppers) and return their device names.

        A stepper that lost steps reports the commanded position while its carriage is elsewhere;
        homing re-references it on its home switch. Servos with absolute encoders need no homing.
        After this the axes stand at their home positions: the next move goes to the goal again.
        """
        homed = []
        for name, dev in self.devices.items():
            if isinstance(dev, GrblController):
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

