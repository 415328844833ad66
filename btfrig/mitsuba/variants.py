"""The Mitsuba variant for rendering BTFs: ``llvm_ad_rgb`` when it renders a Python BSDF here, else ``scalar_rgb``.

The llvm variants abort the process, uncatchably, when Dr.Jit finds an old libLLVM (NOTES.md:
LLVM 14-16 die with ``Cannot select fminimum``; libLLVM 19 works), so a child process renders a
tiny scene through a Python BSDF in wavefront mode first, and the verdict is cached for the life
of this process. ``BTFRIG_MI_BACKEND=scalar|llvm`` forces the backend, as for the simulator
(``btfrig.sim.variants``, which this layer may not import; the probe differs: it exercises the
Python-plugin path the renderer depends on).
"""

from __future__ import annotations

import functools
import os

from btfrig.childprobe import script_runs
from btfrig.errors import ConfigError

__all__ = ["llvm_works", "pick_variant", "set_variant"]

_PROBE = r"""
import mitsuba as mi, drjit as dr, numpy as np
mi.set_variant("llvm_ad_rgb")
dr.set_flag(dr.JitFlag.SymbolicLoops, False)
dr.set_flag(dr.JitFlag.SymbolicCalls, False)
class Probe(mi.BSDF):
    def __init__(self, props):
        mi.BSDF.__init__(self, props)
        self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        self.m_components = [self.m_flags]
    def eval(self, ctx, si, wo, active=True):
        x = np.asarray(si.uv, np.float64).reshape(2, -1)[0] * 0 + 0.2
        return mi.Color3f(x, x, x) * mi.Frame3f.cos_theta(wo)
    def pdf(self, ctx, si, wo, active=True):
        return mi.warp.square_to_cosine_hemisphere_pdf(wo)
    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)
    def sample(self, ctx, si, s1, s2, active=True):
        bs = mi.BSDFSample3f()
        bs.wo = mi.warp.square_to_cosine_hemisphere(s2)
        bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(bs.wo)
        bs.eta = 1.0
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
        bs.sampled_component = mi.UInt32(0)
        return bs, mi.Color3f(0.2)
mi.register_bsdf("btfrig_probe", lambda p: Probe(p))
s = mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 3},
    "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
               "sampler": {"type": "independent", "sample_count": 2}},
    "e": {"type": "constant"}, "r": {"type": "rectangle", "bsdf": {"type": "btfrig_probe"},
    "to_world": mi.ScalarTransform4f().translate([0, 0, 3])}})
assert np.isfinite(np.array(mi.render(s))).all()
print("ok")
"""


@functools.lru_cache(maxsize=1)
def llvm_works(*, timeout_s: float = 120.0) -> bool:
    """True when a tiny ``llvm_ad_rgb`` render through a Python BSDF succeeds in a child process."""
    return script_runs(_PROBE, what="llvm probe", fallback="rendering with scalar_rgb", timeout_s=timeout_s)


def pick_variant(backend: str | None = None) -> str:
    """``"llvm_ad_rgb"`` or ``"scalar_rgb"``: ``backend`` ("llvm", "scalar", None = ``BTFRIG_MI_BACKEND`` or probe)."""
    forced = (backend or os.environ.get("BTFRIG_MI_BACKEND", "")).strip().lower()
    if forced not in ("", "llvm", "scalar"):
        raise ConfigError(f"backend (BTFRIG_MI_BACKEND): must be 'llvm' or 'scalar', not {forced!r}")
    use_llvm = forced == "llvm" or (forced == "" and llvm_works())
    return "llvm_ad_rgb" if use_llvm else "scalar_rgb"


def set_variant(backend: str | None = None, *, wavefront: bool = True):
    """Select the rendering variant, register the plugin, return ``mitsuba``.

    In llvm, ``wavefront`` (default) also turns Dr.Jit's wavefront mode on for the rest of the process (what
    a direct ``mi.render`` of a scene with the plugin needs); :func:`~btfrig.mitsuba.render.render_preview`
    passes ``False`` and keeps the mode to its own render.
    """
    import mitsuba as mi  # noqa: PLC0415

    from btfrig.mitsuba.plugin import register, use_wavefront_mode  # noqa: PLC0415

    variant = pick_variant(backend)
    if mi.variant() != variant:
        mi.set_variant(variant)
    if variant.startswith("llvm") and wavefront:
        use_wavefront_mode()
    register()
    return mi
