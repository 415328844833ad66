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


def check_runnable(cfg, *, time_scale=None, faults=True) -> None:
    """Everything about ``cfg`` that the schemas cannot check alone.

    Parameters
    ----------
    cfg : btfrig.config.Config
    time_scale : float, optional
        The ``--time-scale`` option.
    faults : bool
        Check ``sim.faults`` (``resume`` drops them unless ``--keep-faults``).

    Raises
    ------
    ConfigError
        One line naming the config and the field.
    """
    devices = cfg.section("rig")["devices"]
    simulated = bool(devices) and all(d.get("simulate") for d in devices.values())
    check_time_scale(time_scale, simulated=simulated)
    sim = cfg.data.get("sim")
    if not simulated or not isinstance(sim, dict):
        return
    from btfrig.sim.faults import check_fault_rules
    from btfrig.sim.materials import load_material

    if faults:
        try:
            check_fault_rules(sim.get("faults") or [], devices)
        except ValueError as exc:
            raise ConfigError(f"{cfg.path}: {exc}") from None
    import yaml

    try:
        load_material(sim["material"])
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ConfigError(f"{cfg.path}: sim.material: {exc}") from None
