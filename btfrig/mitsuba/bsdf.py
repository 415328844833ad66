"""The Mitsuba 3 BSDF plugin ``btfrig``: a measured BTF on any surface with uv.

Scene description::

    {"type": "btfrig", "filename": "sample.btfz", "uv_scale": 4.0, "interp": "nearest4", "horizon_fade": True,
     "sampling": "abrdf"}

``filename`` is a ``.btfz`` or a Bonn UBO2014 ``.btf``; ``uv_scale`` the texture repeats per unit
of the surface's uv; ``interp`` and ``horizon_fade`` as in :class:`~btfrig.mitsuba.lookup.BTFLookup`;
``sampling`` ``"abrdf"`` (:mod:`btfrig.mitsuba.importance`) or ``"cosine"``.

Frames. Mitsuba hands the BSDF directions in the surface's shading frame (``si.sh_frame``,
``n`` = z). The sample-local frame of the BTF (:mod:`btfrig.frames`: +x along the texture's u,
+y along v, +z the normal) is rebuilt per lane from the uv tangent: x = ``dp_du`` projected onto
the tangent plane, y = n x x, flipped when it points against ``dp_dv`` (a mirrored
parameterization mirrors the material, as it mirrors the texture). Both frames share the
normal, so cosines and the sampling pdf are the same in either.

Units. A BTF value is a reflectance factor ``rho`` (a white Lambertian lit along the normal reads
1; it includes the light's cosine), so Mitsuba's cosine-weighted BSDF value is ``rho / pi`` with
``wi`` (towards the camera) as the view direction and ``wo`` (towards the light) as the light
direction. Directions are sampled with pdf ``F cos(theta_o) / pi``, F from the view slot's ABRDF
(``"abrdf"``) or 1 (``"cosine"``); the sample weight is ``rho / (F cos(theta_o))``.

Vectorization. In the llvm variants the plugin must run in Dr.Jit's evaluated (wavefront) mode:
:func:`use_wavefront_mode` turns symbolic loops and calls off, so each call receives a whole
wavefront of concrete lanes and evaluates it with one numpy call (no Python loop per ray). In
the scalar variants each call is one ray.
"""

from __future__ import annotations

import contextlib
import logging
import math
from pathlib import Path

import numpy as np

from btfrig.compress.btffile import open_btf
from btfrig.errors import ConfigError
from btfrig.mitsuba.importance import SlotSampler, square_to_hemisphere
from btfrig.mitsuba.lookup import BTFLookup

log = logging.getLogger(__name__)

__all__ = ["bsdf_class", "get_lookup", "local_frame", "use_wavefront_mode", "wavefront_mode"]

_LOOKUPS: dict = {}
_SAMPLERS: dict = {}
#: Direction sampling: ``"abrdf"`` (the view slot's texture-averaged ABRDF, mixed with 20 % cosine) or ``"cosine"``.
SAMPLINGS = ("abrdf", "cosine")
_CLASSES: dict = {}


def get_lookup(filename, *, interp: str = "nearest4", uv_scale: float = 1.0, horizon_fade: bool = True) -> BTFLookup:
    """The :class:`BTFLookup` of a file, shared by every scene that uses it (decoded slots stay in memory)."""
    path = Path(filename).expanduser().resolve()
    st = path.stat() if path.exists() else None
    key = (str(path), st and (st.st_mtime_ns, st.st_size), interp, float(uv_scale), bool(horizon_fade))
    if key not in _LOOKUPS:
        _LOOKUPS[key] = BTFLookup(open_btf(path), interp=interp, uv_scale=uv_scale, horizon_fade=horizon_fade)
    return _LOOKUPS[key]


def local_frame(n, s, t, dp_du, dp_dv):
    """Per-lane coordinates of the BTF's x axis in the shading frame and the handedness of its y axis.

    Parameters
    ----------
    n, s, t, dp_du, dp_dv : ndarray (N, 3) float64
        Shading normal and tangents, and the uv tangents of the surface (world space).

    Returns
    -------
    xs, xt, sign : ndarray (N,) each
        x = xs * s + xt * t (unit), y = sign * (n x x). A lane whose ``dp_du`` is zero, not finite
        or along the normal uses x = s.
    """
    with np.errstate(all="ignore"):
        xs, xt = np.sum(dp_du * s, axis=1), np.sum(dp_du * t, axis=1)
        r = np.hypot(xs, xt)
        bad = ~(np.isfinite(r) & (r > 1e-12 * (1 + np.linalg.norm(dp_du, axis=1))))
        xs = np.where(bad, 1.0, xs / np.where(bad, 1.0, r))
        xt = np.where(bad, 0.0, xt / np.where(bad, 1.0, r))
        # n x x in world space, compared with dp_dv
        x = xs[:, None] * s + xt[:, None] * t
        y = np.cross(n, x)
        d = np.sum(y * dp_dv, axis=1)
    sign = np.where(np.isfinite(d) & (d < 0), -1.0, 1.0)
    return xs, xt, sign


def _to_local(w, xs, xt, sign):
    """Shading-frame directions (N, 3) -> BTF sample-local directions (N, 3)."""
    return np.stack([w[:, 0] * xs + w[:, 1] * xt, sign * (w[:, 1] * xs - w[:, 0] * xt), w[:, 2]], axis=1)


def _from_local(w, xs, xt, sign):
    """Inverse of :func:`_to_local`: BTF sample-local directions (N, 3) -> shading frame (N, 3)."""
    a, b = w[:, 0], sign * w[:, 1]
    return np.stack([a * xs - b * xt, a * xt + b * xs, w[:, 2]], axis=1)


def _safe(d):
    """Unit rows of ``d`` (N, 3); rows that are not usable (z <= 0, zero, not finite) become +z."""
    with np.errstate(all="ignore"):
        n = np.linalg.norm(d, axis=1, keepdims=True)
        u = d / n
    ok = np.isfinite(u).all(axis=1) & (u[:, 2] > 1e-9)
    return np.where(ok[:, None], u, [0.0, 0.0, 1.0])


def get_sampler(lookup: BTFLookup) -> SlotSampler:
    """The ABRDF sampler of a lookup, built once (it decodes every slot)."""
    key = id(lookup)
    if key not in _SAMPLERS:
        _SAMPLERS[key] = SlotSampler(lookup)
    return _SAMPLERS[key]


def use_wavefront_mode() -> None:
    """Turn Dr.Jit's symbolic loops and calls off (llvm variants): a Python BSDF needs concrete lanes."""
    import drjit as dr  # noqa: PLC0415

    dr.set_flag(dr.JitFlag.SymbolicLoops, False)
    dr.set_flag(dr.JitFlag.SymbolicCalls, False)


@contextlib.contextmanager
def wavefront_mode():
    """:func:`use_wavefront_mode` for a block; the flags are restored after it (other Mitsuba users in
    the process, such as the rig simulator, keep Dr.Jit's default symbolic mode)."""
    import drjit as dr  # noqa: PLC0415

    old = dr.flag(dr.JitFlag.SymbolicLoops), dr.flag(dr.JitFlag.SymbolicCalls)
    use_wavefront_mode()
    try:
        yield
    finally:
        dr.set_flag(dr.JitFlag.SymbolicLoops, old[0])
        dr.set_flag(dr.JitFlag.SymbolicCalls, old[1])


def bsdf_class(mi):
    """The plugin class for the active variant of ``mi`` (one class per variant: ``mi.BSDF`` differs)."""
    variant = mi.variant()
    if variant in _CLASSES:
        return _CLASSES[variant]
    import drjit as dr  # noqa: PLC0415

    scalar = variant.startswith("scalar")

    def rows(v, k):
        a = np.asarray(v, np.float64)
        return a.reshape(k, -1).T

    def color(x):
        if scalar:
            return mi.Color3f(float(x[0, 0]), float(x[0, 1]), float(x[0, 2]))
        return mi.Color3f(x[:, 0], x[:, 1], x[:, 2])

    def floats(x):
        return mi.Float(float(x[0])) if scalar else mi.Float(x)

    class BTFBSDF(mi.BSDF):
        """A measured BTF (module docstring of :mod:`btfrig.mitsuba.bsdf`)."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            if "filename" not in props:
                raise ConfigError("btfrig BSDF: 'filename' (a .btfz or .btf file) is required")
            self.filename = str(props["filename"])
            uv_scale = props.get("uv_scale", 1.0)
            interp = props.get("interp", "nearest4")
            fade = props.get("horizon_fade", True)
            self.sampling = props.get("sampling", "abrdf")
            if self.sampling not in SAMPLINGS:
                raise ConfigError(f"btfrig BSDF: sampling must be one of {SAMPLINGS}, not {self.sampling!r}")
            self.lookup = get_lookup(self.filename, interp=interp, uv_scale=uv_scale, horizon_fade=fade)
            self.sampler = get_sampler(self.lookup) if self.sampling == "abrdf" else None
            flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            self.m_components = [flags]
            self.m_flags = flags

        def _frame(self, si, *more):
            """``(frame, view)``: the per-lane BTF frame (xs, xt, sign) and ``si.wi`` in it (N, 3)."""
            if not scalar:
                if dr.flag(dr.JitFlag.SymbolicCalls) or dr.flag(dr.JitFlag.SymbolicLoops):
                    raise ConfigError("btfrig BSDF: llvm renders need Dr.Jit's wavefront mode; call "
                                      "btfrig.mitsuba.use_wavefront_mode() before mi.render")
                dr.eval(si.uv, si.sh_frame, si.dp_du, si.dp_dv, si.wi, *more)  # one kernel for all inputs
            fr = local_frame(rows(si.sh_frame.n, 3), rows(si.sh_frame.s, 3), rows(si.sh_frame.t, 3),
                             rows(si.dp_du, 3), rows(si.dp_dv, 3))
            return fr, _to_local(rows(si.wi, 3), *fr)

        def _eval_pdf(self, si, wo):
            """Reflectance factor (N, 3) towards ``wo`` (shading frame) and the sampling pdf (N,)."""
            fr, view = self._frame(si, wo)
            light = _to_local(rows(wo, 3), *fr)
            rho = self.lookup(rows(si.uv, 2), view, light)
            cos_o = np.clip(light[:, 2], 0, None)
            factor = 1.0 if self.sampler is None else self.sampler.factor(_safe(view), _safe(light))
            return rho, factor * cos_o / math.pi

        def eval(self, ctx, si, wo, active=True):
            fr, view = self._frame(si, wo)
            rho = self.lookup(rows(si.uv, 2), view, _to_local(rows(wo, 3), *fr))
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (mi.Frame3f.cos_theta(wo) > 0)
            return dr.select(ok, color(rho / np.float32(math.pi)), mi.Color3f(0.0))

        def pdf(self, ctx, si, wo, active=True):
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (mi.Frame3f.cos_theta(wo) > 0)
            if self.sampler is None:
                return dr.select(ok, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)
            return dr.select(ok, floats(self._eval_pdf(si, wo)[1]), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (mi.Frame3f.cos_theta(wo) > 0)
            rho, pdf = self._eval_pdf(si, wo)
            return (dr.select(ok, color(rho / np.float32(math.pi)), mi.Color3f(0.0)),
                    dr.select(ok, floats(pdf), 0.0))

        def sample(self, ctx, si, sample1, sample2, active=True):
            bs = mi.BSDFSample3f()
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            fr, view = self._frame(si, sample2)
            if self.sampler is None:
                u = rows(sample2, 2)
                light = square_to_hemisphere(u)  # the cosine-weighted hemisphere (Malley), sample-local
                factor = np.ones(len(light))
            else:
                light, factor = self.sampler.sample(_safe(view), rows(sample2, 2))
            wo = _from_local(light, *fr)
            rho = self.lookup(rows(si.uv, 2), view, light)
            cos_o = light[:, 2]
            pdf = factor * cos_o / math.pi
            weight = rho / np.maximum(cos_o * factor, 1e-8)[:, None].astype(np.float32)  # (rho / pi) / pdf
            bs.wo = mi.Vector3f(*(float(c) for c in wo[0])) if scalar else mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])
            bs.pdf = floats(pdf)
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0) & (bs.pdf > 0)
            bs.pdf = dr.select(ok, bs.pdf, 0.0)
            return bs, dr.select(ok, color(weight), mi.Color3f(0.0))

        def to_string(self):
            return (f"BTFBSDF[filename={self.filename!r}, {self.lookup.interp}, uv_scale={self.lookup.uv_scale}, "
                    f"sampling={self.sampling}]")

    _CLASSES[variant] = BTFBSDF
    return BTFBSDF
