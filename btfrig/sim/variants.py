"""Pick the Mitsuba variant: llvm when it really renders here, scalar otherwise.

The llvm variants abort the whole process (uncatchably) when Dr.Jit finds an old
libLLVM (LLVM 14-16 on Debian 12 die with ``Cannot select fminimum``), so
the probe renders a tiny scene in a *subprocess* first and caches the verdict for
the life of this process. ``BTFRIG_MI_BACKEND=scalar|llvm`` forces a backend.
"""

from __future__ import annotations

import functools
import os

from btfrig.childprobe import script_runs
from btfrig.errors import ConfigError

__all__ = ["llvm_works", "pick_variant", "set_variant"]

_PROBE = r"""
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
s = mi.load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": 2},
    "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
               "sampler": {"type": "independent", "sample_count": 2}},
    "e": {"type": "constant"}, "r": {"type": "rectangle",
    "to_world": mi.ScalarTransform4f().translate([0, 0, 3])}})
img = mi.render(s)
import numpy as np
assert np.isfinite(np.array(img)).all()
print("ok")
"""


@functools.lru_cache(maxsize=1)
def llvm_works(*, timeout_s: float = 120.0) -> bool:
    """True when a tiny ``llvm_ad_rgb`` render succeeds in a child process."""
    return script_runs(_PROBE, what="llvm probe", fallback="using scalar Mitsuba variants", timeout_s=timeout_s)


def pick_variant(*, spectral: bool) -> str:
    """The Mitsuba variant to use: ``llvm_ad_spectral``/``llvm_ad_rgb`` or ``scalar_*``."""
    colour = "spectral" if spectral else "rgb"
    forced = os.environ.get("BTFRIG_MI_BACKEND", "").strip().lower()
    if forced not in ("", "llvm", "scalar"):
        raise ConfigError(f"BTFRIG_MI_BACKEND must be 'llvm' or 'scalar', not {forced!r}")
    use_llvm = forced == "llvm" or (forced == "" and llvm_works())
    return f"llvm_ad_{colour}" if use_llvm else f"scalar_{colour}"


def set_variant(*, spectral: bool):
    """Select the variant in this process and return the ``mitsuba`` module."""
    import mitsuba as mi

    variant = pick_variant(spectral=spectral)
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
