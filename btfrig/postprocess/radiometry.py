"""Radiometric calibration: dark subtraction and division by the white reference.

Convention (docs/architecture.md): a normtexture value is a reflectance factor relative
to a perfect white diffuser lit along the normal, so a Lambertian albedo ``a`` lit from
``theta_l`` reads ``a cos(theta_l)``.

The white target (reflectance :data:`btfrig.holder.WHITE_REFLECTANCE`, diffuse) is
registered and rectified like a sample shot. Its rectified radiance ``W`` (DN/s, per
texel and channel) divided by ``WHITE_REFLECTANCE * cos(theta_w)`` is the *normal
irradiance map* ``E(view, light)``: everything a texel's reading is multiplied by
besides the sample's reflectance (lamp power and spatial profile, vignetting,
per-channel camera gain). A sample shot's normtexture is then ``S / E``.

Which ``E`` for a sample shot at (view v, light l), in order of preference:

1. ``exact``: a white shot at the same (v, l) (plan ``white: all``).
2. ``separable``: the white plan ``cross`` (every view at one light l*, the frontal view
   vf at every light): ``E(v, l) = E(vf, l) E(v, l*) / E(vf, l*)`` -- a lamp factor that
   depends on the light and a camera factor (vignetting) that depends on the view. White
   shots are matched by the directions the rig achieved, so ``E(vf, l*)`` must exist as
   asked: the plan picks l* per view among the lights the minimum separation leaves in
   place at vf (:func:`btfrig.acquisition.plan.build_shots`); shots whose own light was
   moved by the minimum separation have no white at their light and fall to ``nearest``.
3. ``nearest``: the white shot nearest in (view, light) angle (logged; the shot's
   summary says so). Blending the nearest lights' maps instead was measured worse on
   the simulated rig's spot lamp (chart dE00 1.33 -> 1.40 mean), so it is not used.

White maps are kept at a low resolution (irradiance and vignetting are smooth), which
also averages the white shot's noise, and resized to the normtexture's resolution.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from btfrig.frames import angle_between
from btfrig.holder import WHITE_REFLECTANCE

log = logging.getLogger(__name__)

__all__ = ["WhiteReference", "WHITE_RULES", "normal_irradiance", "subtract_dark"]

_SAME_RAD = np.deg2rad(0.75)

#: The white rules, most to least exact (module docstring).
WHITE_RULES = ("exact", "separable", "nearest")


def subtract_dark(rgb, dark) -> np.ndarray:
    """Linear RGB minus a dark frame of the same exposure (both DN above black), float32."""
    rgb = np.asarray(rgb, np.float32)
    if dark is None:
        return rgb
    dark = np.asarray(dark, np.float32)
    if dark.shape != rgb.shape:
        raise ValueError(f"dark frame shape {dark.shape} != image shape {rgb.shape}")
    return rgb - dark


def normal_irradiance(white_radiance, light_dir) -> np.ndarray:
    """``E = W / (WHITE_REFLECTANCE cos(theta_w))`` for a rectified white shot (R, R, 3)."""
    ld = np.asarray(light_dir, np.float64)
    cos_w = ld[2] / np.linalg.norm(ld)
    if cos_w <= 0.05:
        raise ValueError(f"white reference lit from theta = {np.rad2deg(np.arccos(cos_w)):.1f} deg: too grazing")
    return (np.asarray(white_radiance, np.float64) / (WHITE_REFLECTANCE * cos_w)).astype(np.float32)


@dataclass
class _White:
    view_dir: np.ndarray
    light_dir: np.ndarray
    E: np.ndarray


@dataclass
class WhiteReference:
    """Normal irradiance maps of the white shots, looked up per sample shot (module docstring).

    ``rules``: the rules tried, in this order (a subset of :data:`WHITE_RULES`); ``("nearest",)``
    divides every shot by its nearest white (``benchmarks/white_strategies.py`` compares them).
    """

    entries: list = field(default_factory=list)
    rules: tuple = ("exact", "separable", "nearest")

    def __post_init__(self):
        bad = [r for r in self.rules if r not in WHITE_RULES]
        if bad or not self.rules:
            raise ValueError(f"white rules {list(self.rules)}: each must be one of {list(WHITE_RULES)}")

    def add(self, view_dir, light_dir, E) -> None:
        E = np.asarray(E, np.float32)
        if not np.all(np.isfinite(E)) or np.any(E <= 0):
            bad = np.count_nonzero(~np.isfinite(E) | (E <= 0))
            raise ValueError(f"white shot (view {np.round(view_dir, 3)}, light {np.round(light_dir, 3)}): "
                             f"{bad} texels without signal")
        self.entries.append(_White(np.asarray(view_dir, float), np.asarray(light_dir, float), E))

    def __len__(self) -> int:
        return len(self.entries)

    def _dirs(self):
        """The entries' directions (n, 3) and their pairwise angles, rebuilt when ``entries`` changes
        (an append, or a new list assigned): a lookup is then a few array operations, not thousands of
        :func:`angle_between` calls (47 ms of a 256^2 shot's 0.26 CPU-s at 162 white shots)."""
        key = (id(self.entries), len(self.entries))
        if getattr(self, "_cache_key", None) != key:
            V = np.array([e.view_dir for e in self.entries], np.float64).reshape(-1, 3)
            L = np.array([e.light_dir for e in self.entries], np.float64).reshape(-1, 3)
            self._cache = (V, L, angle_between(V[:, None], V[None]), angle_between(L[:, None], L[None]))
            self._cache_key = key
        return self._cache

    def _find(self, view_dir, light_dir):
        V, L, _, _ = self._dirs()
        hit = np.flatnonzero((angle_between(V, view_dir) < _SAME_RAD) & (angle_between(L, light_dir) < _SAME_RAD))
        return self.entries[int(hit[0])] if len(hit) else None

    def lookup(self, view_dir, light_dir, *, resolution: int):
        """``(E, how)``: the normal irradiance (R, R, 3) float32 for a shot, and which rule gave it."""
        import cv2

        if not self.entries:
            raise ValueError("no white reference shots in the run")
        E, how = None, None
        for rule in self.rules:
            E = {"exact": self._exact, "separable": self._separable, "nearest": self._nearest}[rule](
                view_dir, light_dir)
            if E is not None:
                how = rule
                break
        if E is None:
            raise ValueError(f"no white reference for view {np.round(view_dir, 3)} light {np.round(light_dir, 3)} "
                             f"by the rules {list(self.rules)}")
        if E.shape[0] != resolution or E.shape[1] != resolution:
            E = cv2.resize(E, (resolution, resolution), interpolation=cv2.INTER_LINEAR)
        return E.astype(np.float32), how

    def _exact(self, view_dir, light_dir):
        e = self._find(view_dir, light_dir)
        return None if e is None else e.E

    def _separable(self, view_dir, light_dir):
        # A at this light (any view), B at this view (any light), C at (A.view, B.light); the first C
        # found with A nearest this view and B nearest this light (stable sorts: ties in entry order)
        V, L, VV, LL = self._dirs()
        av, al = angle_between(V, view_dir), angle_between(L, light_dir)
        A = [i for i in np.argsort(av, kind="stable") if al[i] < _SAME_RAD]
        B = [j for j in np.argsort(al, kind="stable") if av[j] < _SAME_RAD]
        for a in A:
            at_a = VV[:, a] < _SAME_RAD
            for b in B:
                c = np.flatnonzero(at_a & (LL[:, b] < _SAME_RAD))
                if len(c):
                    return self.entries[a].E * (self.entries[b].E / self.entries[int(c[0])].E)
        return None

    def _nearest(self, view_dir, light_dir):
        V, L, _, _ = self._dirs()
        d = angle_between(V, view_dir) + angle_between(L, light_dir)
        log.info("white reference for view %s light %s: nearest white shot (%.1f deg away)",
                 np.round(view_dir, 3), np.round(light_dir, 3), np.rad2deg(d.min()))
        return self.entries[int(np.argmin(d))].E
