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

from btfrig.mitsuba.plugin import PLUGIN, register, use_wavefront_mode

__all__ = ["register", "use_wavefront_mode", "render_preview", "PLUGIN"]


def render_preview(*args, **kwargs) -> dict:
    """:func:`btfrig.mitsuba.render.render_preview`."""
    from btfrig.mitsuba.render import render_preview as _render  # noqa: PLC0415

    return _render(*args, **kwargs)


if "mitsuba" in sys.modules:
    register()
