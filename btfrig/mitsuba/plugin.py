"""Registering the ``btfrig`` BSDF with Mitsuba (the package's ``register`` and ``use_wavefront_mode``).

A module of its own so that the package's ``__init__`` and the modules that register the plugin
(:mod:`btfrig.mitsuba.variants`) import it without importing each other.
"""

from __future__ import annotations

__all__ = ["register", "use_wavefront_mode", "PLUGIN"]

#: The plugin name: ``{"type": "btfrig", ...}``.
PLUGIN = "btfrig"

_REGISTERED: set = set()
_CALLBACK: list = []


def _register_current(mi) -> None:
    from btfrig.mitsuba.bsdf import bsdf_class  # noqa: PLC0415

    variant = mi.variant()
    if variant is None or variant in _REGISTERED or not variant.endswith("_rgb"):
        return  # the plugin returns RGB: spectral and mono variants do not get it
    cls = bsdf_class(mi)
    mi.register_bsdf(PLUGIN, lambda props: cls(props))
    _REGISTERED.add(variant)


def register() -> None:
    """Register the ``btfrig`` BSDF in the active Mitsuba variant and in every variant selected later."""
    import mitsuba as mi  # noqa: PLC0415

    if not _CALLBACK:
        def on_variant(old, new):  # Mitsuba calls this after each set_variant
            if new is not None:
                _register_current(mi)

        mi.detail.add_variant_callback(on_variant)
        _CALLBACK.append(on_variant)
    _register_current(mi)


def use_wavefront_mode() -> None:
    """Dr.Jit evaluated mode (symbolic loops and calls off): see :func:`btfrig.mitsuba.bsdf.use_wavefront_mode`."""
    from btfrig.mitsuba.bsdf import use_wavefront_mode as _wavefront  # noqa: PLC0415

    _wavefront()
