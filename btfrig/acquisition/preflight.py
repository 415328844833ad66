"""Checks that run before a run directory exists: a refused ``measure`` leaves nothing behind.

The config schemas check each field on its own; what needs more than one field, another file
(the simulated sample's material) or a command-line option is checked here, so that a setting
that would silently disable a safety check or could never take effect is refused with one
line before anything is written (:class:`btfrig.errors.ConfigError`).
"""

from __future__ import annotations

import math

from btfrig.errors import ConfigError

__all__ = ["check_time_scale", "check_runnable"]


def check_time_scale(time_scale, *, simulated: bool) -> None:
    """Refuse a ``--time-scale`` that is not a positive number, or one given for a real rig.

    ``inf`` is allowed on the simulated rig (unpaced: as fast as the host allows).
    """
    if time_scale is None:
        return
    if math.isnan(time_scale) or time_scale <= 0:
        raise ConfigError(f"--time-scale: must be > 0 (simulated seconds per wall-clock second), got {time_scale!r}")
    if not simulated:
        raise ConfigError("--time-scale: only the simulated rig has a time scale (rig.devices are real); "
                          "leave it out")


def check_runnable(cfg, *, time_scale=None, faults=True, sim_check=None) -> None:
    """Everything about ``cfg`` that the schemas cannot check alone.

    Parameters
    ----------
    cfg : btfrig.config.Config
    time_scale : float, optional
        The ``--time-scale`` option.
    faults : bool
        Check ``sim.faults`` (``resume`` drops them unless ``--keep-faults``).
    sim_check : callable, optional
        ``sim_check(cfg, faults=...)``: the simulator's own checks (its materials and fault rules), run when
        every device is simulated. The composition root (:func:`btfrig.assemble.check_runnable`) passes
        :func:`btfrig.sim.preflight.check_sim_config`; acquisition itself knows nothing of the simulator.

    Raises
    ------
    ConfigError
        One line naming the config and the field.
    """
    devices = cfg.section("rig")["devices"]
    simulated = bool(devices) and all(d.get("simulate") for d in devices.values())
    check_time_scale(time_scale, simulated=simulated)
    if simulated and sim_check is not None:
        sim_check(cfg, faults=faults)
