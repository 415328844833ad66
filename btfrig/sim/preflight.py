"""The simulator's checks of a config, run before a run directory exists (see acquisition.preflight)."""

from __future__ import annotations

from btfrig.errors import ConfigError

__all__ = ["check_sim_config"]


def check_sim_config(cfg, *, faults: bool = True) -> None:
    """Refuse a ``sim`` section whose fault rules or material cannot take effect.

    Parameters
    ----------
    cfg : btfrig.config.Config
        A config whose devices are all simulated.
    faults : bool
        Check ``sim.faults`` too (``resume`` drops them unless ``--keep-faults``).

    Raises
    ------
    ConfigError
        One line naming the config and the field: a fault rule for a device that does not exist or a kind that
        device cannot have; a material that does not load (a zero period or size, an unknown name).
    """
    import yaml

    from btfrig.sim.faults import check_fault_rules
    from btfrig.sim.materials import load_material

    sim = cfg.data.get("sim")
    if not isinstance(sim, dict):
        return
    if faults:
        try:
            check_fault_rules(sim.get("faults") or [], cfg.section("rig")["devices"])
        except ValueError as exc:
            raise ConfigError(f"{cfg.path}: {exc}") from None
    try:
        load_material(sim["material"])
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ConfigError(f"{cfg.path}: sim.material: {exc}") from None
