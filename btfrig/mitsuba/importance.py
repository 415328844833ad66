"""Importance sampling of light directions from a view slot's ABRDF (texel-averaged), with its exact pdf.

The sampled density is the cosine-weighted hemisphere density times a piecewise-constant factor over a
G x G grid of the unit square that Shirley and Chiu's concentric map (then Malley's projection) takes to
the hemisphere:

    pdf(w) = F_v[cell(w)] * cos(theta) / pi,     F_v = mix + (1 - mix) * G^2 * P_v,

where ``P_v`` (summing to 1 over the cells) follows ``rho_v(w) / cos(theta)`` averaged over each cell,
``rho_v`` being the view slot's reflectance factor averaged over the texture and interpolated over the
light directions as the lookup does (horizon fade included). Because the cosine density is the base,
the sample weight is ``rho / (cos(theta) * F)``: a Lambertian slot gives F = 1 everywhere (plain
cosine sampling); a glossy one concentrates samples where its lobe is. ``mix`` of cosine sampling keeps
every direction reachable (F >= mix), so texels that differ from the average stay unbiased.

Directions are in the BTF's sample-local frame (z = normal); the slot is the view direction's nearest
measured one.
"""

from __future__ import annotations

import math

import numpy as np

from btfrig.mitsuba.lookup import BTFLookup

__all__ = ["SlotSampler", "square_to_hemisphere", "hemisphere_to_square"]

_LUM = np.array([0.2126, 0.7152, 0.0722])


def square_to_hemisphere(u: np.ndarray) -> np.ndarray:
    """Concentric map of ``u`` (N, 2) in [0, 1]^2 to the disk, lifted to the unit hemisphere (N, 3)."""
    a, b = 2 * u[:, 0] - 1, 2 * u[:, 1] - 1
    first = np.abs(a) > np.abs(b)
    with np.errstate(all="ignore"):
        r = np.where(first, a, b)
        phi = np.where(first, (math.pi / 4) * (b / a), math.pi / 2 - (math.pi / 4) * (a / b))
    zero = (a == 0) & (b == 0)
    r, phi = np.where(zero, 0.0, r), np.where(zero, 0.0, phi)
    x, y = r * np.cos(phi), r * np.sin(phi)
    return np.stack([x, y, np.sqrt(np.clip(1 - x * x - y * y, 0, None))], axis=1)


def hemisphere_to_square(w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`square_to_hemisphere` for unit vectors ``w`` (N, 3) with z >= 0: (N, 2) in [0, 1]^2."""
    x, y = w[:, 0], w[:, 1]
    r = np.hypot(x, y)
    phi = np.arctan2(y, x)
    phi = np.where(phi < -math.pi / 4, phi + 2 * math.pi, phi)
    q = math.pi / 4
    a = np.select([phi < q, phi < 3 * q, phi < 5 * q], [r, -(phi - math.pi / 2) * r / q, -r],
                  default=(phi - 3 * math.pi / 2) * r / q)
    b = np.select([phi < q, phi < 3 * q, phi < 5 * q], [phi * r / q, r, -(phi - math.pi) * r / q], default=-r)
    return np.clip(np.stack([(a + 1) / 2, (b + 1) / 2], axis=1), 0.0, 1.0)


class SlotSampler:
    """Sample light directions for a view direction from the nearest view slot's ABRDF (module docstring).

    Parameters
    ----------
    lookup : BTFLookup
        The BTF (its slot averages are computed once: every slot is decoded).
    grid : int
        Cells per side of the unit square (G).
    mix : float
        Share of plain cosine sampling, in (0, 1].
    """

    def __init__(self, lookup: BTFLookup, *, grid: int = 16, mix: float = 0.2, sub: int = 4):
        if not (0 < mix <= 1) or grid < 1:
            raise ValueError(f"SlotSampler: need 0 < mix <= 1 and grid >= 1 (got {mix}, {grid})")
        self.lookup, self.G, self.mix = lookup, int(grid), float(mix)
        G = self.G
        A = lookup.slot_means() @ _LUM  # (V, L) texel-averaged luminance
        # sub x sub points per cell, cell-major: the average of rho / cos over each cell
        s = (np.arange(G * sub) + 0.5) / (G * sub)
        uy, ux = np.meshgrid(s, s, indexing="ij")
        u = np.stack([ux.ravel(), uy.ravel()], axis=1)
        w = square_to_hemisphere(u)
        il, wl = lookup._weights(w, "light")
        rho = np.einsum("nk,vnk->vn", wl, A[:, il])  # (V, points)
        if lookup.horizon_fade:
            rho = rho * np.clip(w[:, 2] / lookup._cos_max, 0, 1)
        ratio = np.clip(rho, 0, None) / np.maximum(w[:, 2], 1e-6)
        cy, cx = (np.floor(u[:, 1] * G).astype(int), np.floor(u[:, 0] * G).astype(int))
        cell = cy * G + cx
        per = np.stack([np.bincount(cell, weights=r, minlength=G * G) for r in ratio])  # (V, G*G) sums
        tot = per.sum(axis=1, keepdims=True)
        P = np.where(tot > 0, per / np.where(tot > 0, tot, 1), 1.0 / (G * G))
        self.F = self.mix + (1 - self.mix) * G * G * P  # (V, G*G), mean 1 over the cells
        cdf = np.cumsum(self.F / (G * G), axis=1)
        cdf[:, -1] = 1.0
        self._cdf = cdf
        self._flat = (cdf + np.arange(len(A))[:, None]).ravel()  # row v lies in (v, v + 1]

    def _slot(self, view: np.ndarray) -> np.ndarray:
        idx, _ = self.lookup._weights(view, "view", interp="nearest")
        return idx[:, 0]

    def factor(self, view: np.ndarray, light: np.ndarray) -> np.ndarray:
        """F (N,) such that pdf(light | view) = F cos(theta_l) / pi (unit directions, z > 0)."""
        u = hemisphere_to_square(light)
        c = np.minimum((u[:, 1] * self.G).astype(int), self.G - 1) * self.G + np.minimum((u[:, 0] * self.G)
                                                                                         .astype(int), self.G - 1)
        return self.F[self._slot(view), c]

    def sample(self, view: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Light directions (N, 3) for unit views (N, 3) from uniform samples ``s`` (N, 2), and their F (N,)."""
        G = self.G
        v = self._slot(view)
        x = np.clip(s[:, 0], 0, np.nextafter(1.0, 0))
        c = np.searchsorted(self._flat, v + x, side="right") - v * G * G
        c = np.clip(c, 0, G * G - 1)
        lo = np.where(c > 0, self._cdf[v, np.maximum(c - 1, 0)], 0.0)
        p = self.F[v, c] / (G * G)
        frac = np.clip((x - lo) / np.maximum(p, 1e-300), 0, np.nextafter(1.0, 0))
        u = np.stack([((c % G) + frac) / G, ((c // G) + np.clip(s[:, 1], 0, np.nextafter(1.0, 0))) / G], axis=1)
        return square_to_hemisphere(u), self.F[v, c]
