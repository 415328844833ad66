"""The simulated rig: every ``simulate: true`` device of a config as a real endpoint on a pty.

``SimRig(config, seed=..., time_scale=..., faults=...)`` starts the simulated servo bus, GRBL
controller and lamp (each in its own thread behind a pseudo-terminal), and the camera
(:class:`btfrig.sim.camera.SimCamera`).
Drivers reach them through ``.ports``; only the simulator knows the truth
(``.true_positions()``, ``.geometry()``).

Drivers must wait through ``sim.clock.idle`` (``Station.from_config(cfg, ports=sim.ports,
idle=sim.clock.idle)``): simulated time is virtual and moves only while someone waits on it
(:mod:`btfrig.sim.clock`). The positioning error of a move depends only on the seed, the axis and
the goal, so a resumed run repeats an uninterrupted one exactly.

The ``sim`` config section fields read here: ``time_scale`` (default 1.0; ``inf`` = unpaced), ``seed``, ``faults``
(:mod:`btfrig.sim.faults`) and ``positioning_error``::

    positioning_error:
      settle_deg: 0.05   # servo: encoder settles at goal + N(0, settle), seeded by (seed, axis, goal)
      error_deg: 0.02    # stepper (rail): carriage ends at target + N(0, error), seeded by (seed, axis, target)
      offset_deg: 0.1    # fixed N(0, offset) per axis between what the device reports and the truth
      noise_deg: 0.02    # servo read-back noise
      axes: {tilt: {offset_deg: 0.3}}   # per-axis overrides
"""

from __future__ import annotations

import difflib
import logging
import zlib

import numpy as np

from btfrig.errors import ConfigError
from btfrig.rig.kinematics import RigModel
from btfrig.sim.camera import SimCamera
from btfrig.sim.clock import SimClock
from btfrig.sim.faults import FaultPlan
from btfrig.sim.lamp import SimLamp
from btfrig.sim.pty import PtyEndpoint
from btfrig.sim.servo import TICKS_PER_DEG, SimServo, SimServoBus
from btfrig.sim.stage import SimGrbl

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_POSITIONING_ERROR", "SimRig", "TARGETS"]

TARGETS = ("sample", "white", "chart", "geocal")
DEFAULT_POSITIONING_ERROR = {"settle_deg": 0.05, "error_deg": 0.02, "offset_deg": 0.1, "noise_deg": 0.02}
SOFT_LIMIT_MARGIN_DEG = 5.0  # the controller's travel is a little wider than the axis limits


def _section(config, name) -> dict:
    try:
        return config.section(name) if hasattr(config, "section") else (config.get(name) or {})
    except ValueError:  # ConfigError: no such section
        return {}


def _check_fault_devices(plan: FaultPlan, rig: dict) -> None:
    names = set(rig["devices"]) | {"camera"}  # camera faults use the device name "camera"
    for i, rule in enumerate(plan.rules):
        if rule.device not in names:
            hint = difflib.get_close_matches(rule.device, sorted(names), n=1)
            more = f" (did you mean {hint[0]!r}?)" if hint else ""
            raise ConfigError(f"sim.faults[{i}].device: {rule.device!r} is not a device of rig.devices{more}")


class SimRig:
    """Start the simulated devices of ``config``.

    Parameters
    ----------
    config : btfrig.config.Config or dict
    seed : int
        Seeds positioning errors, noise and the fault plan (reproducible runs).
    time_scale : float, optional
        Simulated seconds per wall-clock second (default ``sim.time_scale`` or 1.0).
    faults : list of dict or FaultPlan, optional
        Default ``sim.faults``.

    Attributes
    ----------
    ports : dict[str, str]
        Device name -> pty path, for ``Station.from_config(config, ports=...)``.
    clock : SimClock
    faults : FaultPlan
    camera : Camera
    target : str
        What sits in the holder (see :meth:`set_target`).
    """

    def __init__(self, config, *, seed: int, time_scale: float | None = None, faults=None):
        self.config = config
        rig, sim = _section(config, "rig"), _section(config, "sim")
        self.seed = int(seed)
        self.clock = SimClock(time_scale or sim.get("time_scale") or 1.0)
        self.faults = FaultPlan.coerce(sim.get("faults") if faults is None else faults, seed=self.seed)
        _check_fault_devices(self.faults, rig)
        perr = {**DEFAULT_POSITIONING_ERROR, **(sim.get("positioning_error") or {})}
        self.model = RigModel.from_config(config)
        self.target = "sample"
        self.ports: dict[str, str] = {}
        self._endpoints: list[PtyEndpoint] = []
        self._servo_axes: dict[str, tuple[SimServo, int]] = {}
        self._grbl_axes: dict[str, tuple[SimGrbl, str]] = {}
        self.lamp: SimLamp | None = None
        self._selectors: dict[str, tuple[str, int]] = {}  # selector axis -> (which device, unused)
        self.camera = None
        try:
            for name, dev in rig["devices"].items():
                if not dev.get("simulate"):
                    continue
                axes = {n: a for n, a in rig["axes"].items() if a["device"] == name}
                opts = dict(dev.get("options") or {})
                if dev["type"] == "dynamixel":
                    bus = self._servo_bus(name, axes, perr, opts)
                    # a late reply must come after the driver gave up (Station uses timeout_s)
                    bus.late_reply_s = 1.5 * float(dev.get("timeout_s") or 0.034) + 0.02
                    self._start(name, bus)
                elif dev["type"] == "grbl":
                    self._start(name, self._grbl(name, axes, perr))
                elif dev["type"] == "lamp":
                    sel = {n: a for n, a in axes.items() if a["kind"] == "selector"}
                    self.lamp = SimLamp(self.clock, name=name, faults=self.faults,
                                        warmup_s=float(opts.get("warmup_s", 60.0)),
                                        max_power_w=float(opts.get("max_power_w", 250.0)),
                                        count=max([a["count"] for a in sel.values()] or [1]))
                    self._selectors.update({n: ("lamp", 0) for n in sel})
                    self._start(name, self.lamp)
                elif dev["type"] == "camera":
                    self.camera = self._camera(name)
                    self._selectors.update({n: ("camera", 0) for n, a in axes.items() if a["kind"] == "selector"})
        except BaseException:
            self.close()
            raise

    # -- building ----------------------------------------------------------------------------
    def _rng(self, *key) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(repr(key).encode())])

    @staticmethod
    def _axis_err(perr: dict, axis: str) -> dict:
        return {**{k: v for k, v in perr.items() if k != "axes"}, **(perr.get("axes") or {}).get(axis, {})}

    def _servo_bus(self, name, axes, perr, opts):
        zero = int(opts.get("zero_tick", 2048))
        servos = {}
        for axis, a in axes.items():
            e = self._axis_err(perr, axis)
            s = SimServo(int(a["channel"]), self.clock, rng=self._rng("servo", axis), settle_deg=e["settle_deg"],
                         offset_deg=e["offset_deg"], noise_deg=e["noise_deg"], start_deg=a.get("home_deg", 0.0),
                         zero_tick=zero)
            servos[s.id] = s
            self._servo_axes[axis] = (s, zero)
        return SimServoBus(servos, name=name, faults=self.faults)

    def _grbl(self, name, axes, perr):
        spec = {}
        for axis, a in axes.items():
            e = self._axis_err(perr, axis)
            lo, hi = a["limits_deg"]
            spec[str(a["channel"]).upper()] = {
                "min": lo - SOFT_LIMIT_MARGIN_DEG, "max": hi + SOFT_LIMIT_MARGIN_DEG,
                "max_rate": a["max_speed_deg_s"] * 60.0, "accel": a["accel_deg_s2"], "home": a.get("home_deg", 0.0),
                "error_deg": e["error_deg"], "offset_deg": e["offset_deg"]}
            self._grbl_axes[axis] = (None, str(a["channel"]).upper())
        ctl = SimGrbl(self.clock, spec, name=name, faults=self.faults, rng=self._rng("grbl", name))
        for axis, (_, letter) in self._grbl_axes.items():
            if letter in spec and self._grbl_axes[axis][0] is None:
                self._grbl_axes[axis] = (ctl, letter)
        return ctl

    def _camera(self, name):
        return SimCamera(self.config, sim_rig=self, clock=self.clock, faults=self.faults)

    def _start(self, name, handler) -> None:
        ep = PtyEndpoint(handler, name=name)
        self._endpoints.append(ep)
        self.ports[name] = ep.path

    # -- truth -------------------------------------------------------------------------------
    def true_positions(self) -> dict[str, float]:
        """The physical position of every simulated axis: degrees (with the positioning error), or the
        index of a selector (which flash / camera of a dome is selected)."""
        out = {}
        for axis, (servo, zero) in self._servo_axes.items():
            out[axis] = (servo.true_ticks() - zero) / TICKS_PER_DEG
        for axis, (ctl, letter) in self._grbl_axes.items():
            out[axis] = ctl.true_positions()[letter]
        for axis, (which, _) in self._selectors.items():
            out[axis] = int(self.lamp.selected if which == "lamp" else getattr(self.camera, "selected_index", 0))
        return out

    def geometry(self):
        """``ShotGeometry`` of the true positions (``RigModel.forward``)."""
        return self.model.forward(self.true_positions())

    def set_target(self, role: str) -> None:
        """Put a target in the holder: ``sample``, ``white``, ``chart`` or ``geocal``."""
        if role not in TARGETS:
            raise ValueError(f"unknown target {role!r} (one of {list(TARGETS)})")
        self.target = role

    def lamp_lit(self) -> bool:
        """Whether the simulated lamp lights the sample (on and not failed); True without a lamp."""
        return True if self.lamp is None else self.lamp.is_lit()

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        for ep in self._endpoints:
            ep.close()
        self._endpoints.clear()
        if self.camera is not None and hasattr(self.camera, "close"):
            self.camera.close()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"SimRig(ports={self.ports}, time_scale={self.clock.time_scale:g})"
