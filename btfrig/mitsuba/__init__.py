"""Rendering measured BTFs with Mitsuba 3: the ``btfrig`` BSDF plugin, preview scenes, ``btfrig render``.

``import btfrig.mitsuba`` registers the plugin ``btfrig`` (:mod:`btfrig.mitsuba.bsdf`) in the
active Mitsuba variant, and again in every RGB variant selected afterwards, when ``mitsuba`` is
already imported; otherwise call :func:`register` once a variant is set (importing Mitsuba
here would cost every ``btfrig`` command a third of a second)::

    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import btfrig.mitsuba
    btfrig.mitsuba.use_wavefront_mode()      # llvm variants: a Python BSDF needs concrete lanes
    scene = mi.load_dict({..., "shape": {"type": "sphere",
                                         "bsdf": {"type": "btfrig", "filename": "sample.btfz"}}})

:func:`render_preview` (:mod:`btfrig.mitsuba.render`) renders a material preview to a file.
"""

from __future__ import annotations

import sys

__all__ = ["register", "use_wavefront_mode", "render_preview", "PLUGIN"]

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


def render_preview(*args, **kwargs) -> dict:
    """:func:`btfrig.mitsuba.render.render_preview`."""
    from btfrig.mitsuba.render import render_preview as _render  # noqa: PLC0415

    return _render(*args, **kwargs)


if "mitsuba" in sys.modules:
    register()
