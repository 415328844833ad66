"""The BTF object: reconstructed textures and texel lookups at any view/light direction.

Directions between the measured ones are interpolated (``interp=``):

- ``"nearest"``: the nearest measured direction (by angle);
- ``"nearest4"``: the 4 nearest measured directions, inverse-angle weights (seed 5.5);
- ``"barycentric"``: the three corners of the Delaunay triangle of the measured
  directions projected to the unit disk (x, y of the unit vector) that contains the
  query; queries outside the hull (beyond the last ring) are moved radially onto it.

View and light are interpolated independently and combined by the product of weights.
Directions are sample-local unit vectors (:mod:`btfrig.frames`); ``uv`` is in [0, 1]^2
with ``u`` along +x (column) and ``v`` along +y (row 0 is the top edge, v = 1).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import ConvexHull, Delaunay

from btfrig.compress.codecs import blas_threads, decoder

log = logging.getLogger(__name__)

__all__ = ["BTF", "direction_weights", "INTERPOLATIONS"]

INTERPOLATIONS = ("nearest", "nearest4", "barycentric")
_CHUNK = 1 << 15


def _unit(d, what):
    d = np.asarray(d, np.float64)
    if d.shape[-1] != 3:
        raise ValueError(f"{what}: expected 3-vectors, got shape {d.shape}")
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if not np.all(np.isfinite(d)) or np.any(n == 0):
        raise ValueError(f"{what}: directions must be finite and non-zero")
    return d / n


class _Interpolator:
    """Interpolation weights over one set of measured directions (M, 3)."""

    def __init__(self, measured):
        self.dirs = _unit(measured, "measured directions")
        self.M = len(self.dirs)
        self._tri = None

    def _triangulation(self):
        if self._tri is None:
            xy = self.dirs[:, :2]
            self._tri = Delaunay(xy)
            eq = ConvexHull(xy).equations  # a x + b y + c <= 0 inside; distance of the edge = -c
            self._r_in = float(np.min(-eq[:, 2]))
        return self._tri

    def weights(self, q, method):
        """Indices (N, k) into the measured directions and weights (N, k) summing to 1."""
        q = _unit(q, "query directions").reshape(-1, 3)
        if method not in INTERPOLATIONS:
            raise ValueError(f"interp must be one of {INTERPOLATIONS}, not {method!r}")
        cosang = q @ self.dirs.T  # only compared (argmax/argsort); no clip needed
        if method == "nearest" or self.M == 1:
            return np.argmax(cosang, axis=1)[:, None], np.ones((len(q), 1))
        if method == "nearest4" or self.M < 3:
            k = min(4, self.M)
            idx = np.argpartition(-cosang, k - 1, axis=1)[:, :k] if self.M > k else np.tile(np.arange(k), (len(q), 1))
            order = np.argsort(-np.take_along_axis(cosang, idx, axis=1), axis=1)
            idx = np.take_along_axis(idx, order, axis=1)
            nd = self.dirs[idx]  # (N, k, 3); the chord formula is accurate near 0 (arccos is not)
            ang = 2 * np.arctan2(np.linalg.norm(nd - q[:, None], axis=2), np.linalg.norm(nd + q[:, None], axis=2))
            w = 1.0 / np.maximum(ang, 1e-9)
            exact = ang[:, 0] < 1e-7
            w[exact] = 0
            w[exact, 0] = 1
            return idx, w / w.sum(axis=1, keepdims=True)
        tri = self._triangulation()
        xy = q[:, :2].copy()
        r = np.linalg.norm(xy, axis=1)
        s = tri.find_simplex(xy)
        move = s < 0  # outside the last ring: radially onto the inscribed circle of the hull
        xy[move] *= (self._r_in * 0.999 / np.maximum(r[move], 1e-12))[:, None]
        s = tri.find_simplex(xy)
        s = np.where(s < 0, 0, s)
        T = tri.transform[s]
        b = np.einsum("nij,nj->ni", T[:, :2], xy - T[:, 2])
        w = np.clip(np.concatenate([b, 1 - b.sum(axis=1, keepdims=True)], axis=1), 0, None)
        return tri.simplices[s], w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)


def direction_weights(query, measured, *, interp="nearest4"):
    """Interpolation ``(indices (N, k), weights (N, k))`` of ``query`` (N, 3) over ``measured`` (M, 3)."""
    return _Interpolator(measured).weights(query, interp)


class BTF:
    """A decoded BTF: ``texture``, ``eval`` and the measured-slot accessors.

    Attributes
    ----------
    view_dir, light_dir : ndarray (V, 3), (L, 3) float64, sample-local unit vectors (measured)
    shape : (V, L, H, W)
    method : str; meta : dict (units, colour space, pixels_per_mm, provenance)
    """

    def __init__(self, encoded, *, meta=None, path=None):
        self.encoded = encoded
        self.method = encoded.method
        self.shape = tuple(encoded.shape)
        self.meta = dict(meta or {})
        self.path = path
        self.view_dir = _unit(encoded.params["view_dir"], "view_dir")
        self.light_dir = _unit(encoded.params["light_dir"], "light_dir")
        self._dec = decoder(encoded)
        self._vi = _Interpolator(self.view_dir)
        self._li = _Interpolator(self.light_dir)

    @property
    def resolution(self):
        return self.shape[2], self.shape[3]

    def slot_texture(self, v: int, l: int) -> np.ndarray:
        """The reconstructed normtexture of measured shot (view slot ``v``, light ``l``): (H, W, 3) float32."""
        V, L = self.shape[:2]
        if not (0 <= v < V and 0 <= l < L):
            raise IndexError(f"shot (view {v}, light {l}) outside {V} x {L}")
        with blas_threads():
            return self._dec.texture(int(v), int(l))

    def texture(self, view_dir, light_dir, *, interp="nearest4") -> np.ndarray:
        """The texture (H, W, 3) float32 seen from ``view_dir`` lit from ``light_dir`` (sample-local)."""
        iv, wv = self._vi.weights(np.reshape(view_dir, (1, 3)), interp)
        il, wl = self._li.weights(np.reshape(light_dir, (1, 3)), interp)
        H, W = self.resolution
        out = np.zeros((H, W, 3), np.float32)
        with blas_threads():
            for a in range(iv.shape[1]):
                for b in range(il.shape[1]):
                    w = wv[0, a] * wl[0, b]
                    if w > 0:
                        out += np.float32(w) * self._dec.texture(int(iv[0, a]), int(il[0, b]))
        return out

    def eval(self, uv, view_dir, light_dir, *, interp="nearest4") -> np.ndarray:
        """Values (N, 3) float32 at texture coordinates ``uv`` (N, 2) for directions (N, 3) each.

        ``uv`` is clamped to [0, 1] and looked up at the nearest texel.
        """
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        vd = np.broadcast_to(np.asarray(view_dir, np.float64).reshape(-1, 3), (len(uv), 3))
        ld = np.broadcast_to(np.asarray(light_dir, np.float64).reshape(-1, 3), (len(uv), 3))
        if not np.all(np.isfinite(uv)):
            raise ValueError("eval: uv must be finite")
        H, W = self.resolution
        col = np.clip(np.floor(uv[:, 0] * W), 0, W - 1).astype(np.int64)
        row = np.clip(np.floor((1 - uv[:, 1]) * H), 0, H - 1).astype(np.int64)
        t = row * W + col
        out = np.empty((len(uv), 3), np.float32)
        with blas_threads():
            for s in range(0, len(uv), _CHUNK):
                sl = slice(s, s + _CHUNK)
                iv, wv = self._vi.weights(vd[sl], interp)
                il, wl = self._li.weights(ld[sl], interp)
                acc = np.zeros((len(t[sl]), 3), np.float32)
                for a in range(iv.shape[1]):
                    for b in range(il.shape[1]):
                        w = (wv[:, a] * wl[:, b]).astype(np.float32)
                        acc += w[:, None] * self._dec.texels(iv[:, a], il[:, b], t[sl])
                out[sl] = acc
        return out

    def __repr__(self):
        V, L, H, W = self.shape
        return f"BTF({self.method}, {V} views x {L} lights, {H}x{W} texels, path={self.path})"
