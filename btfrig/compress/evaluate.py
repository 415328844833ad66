"""The BTF object: reconstructed textures and texel lookups at any view/light direction.

Directions between the measured ones are interpolated (``interp=``):

- ``"nearest"``: the nearest measured direction (by angle);
- ``"nearest4"``: the 4 nearest measured directions, inverse-angle weights (seed 5.5);
- ``"barycentric"``: the three corners of the Delaunay triangle of the measured
  directions projected to the unit disk (x, y of the unit vector) that contains the
  query; queries outside the hull (beyond the last ring) are moved radially onto it.

View and light are interpolated independently and combined by the product of weights.

Measured directions. A file that records the direction each shot was actually taken at
(``Encoded.sampling["measured_view_dir"]``/``["measured_light_dir"]``, (V, L, 3); the camera
pose from the markers, and the light where the rig's minimum separation moved it off its
nominal direction) is interpolated over those: the view weights over each view slot's mean
measured view direction, then, for each view slot used, the light weights over the measured
light directions of that slot's own shots. Files without them use the nominal slot directions.

Pair lists. A file of a pair list (``Encoded.sampling["pairs"]``: only those (view, light) slots
were measured; docs/samplings.md) is interpolated over the measured pairs alone, as points of the
4-D view x light space: ``"nearest"`` the pair with the smallest summed angle (query view to the
pair's view plus query light to the pair's light), ``"nearest4"`` the 4 smallest with
inverse-summed-angle weights; ``"barycentric"`` needs a product and is refused.
Directions are sample-local vectors pointing away from the surface (:mod:`btfrig.frames`;
any positive length); ``uv`` is in [0, 1]^2 with ``u`` along +x (column) and ``v`` along +y
(row 0 is the top edge, v = 1).

Missing slots (no valid data when the file was encoded; ``BTF.missing``) decode as their fill:
the weighted sum of the measured lights of the same view slot (:mod:`~btfrig.compress.missing`),
in ``slot_texture``, ``texture`` and ``eval`` alike, never as black.

Queries are checked: a direction on or below the horizon (z <= 0), not finite, of zero
length or whose length overflows is refused with a :class:`QueryError` (a ``ValueError``
and a :class:`~btfrig.errors.BtfrigError`) naming the argument, e.g. ``light_dir[3]: below
the horizon (z = -0.2)``. Decoded values are clamped at zero by default (``clamp=False``
keeps the raw decode, which a PCA with few components can make slightly negative).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import ConvexHull, Delaunay, cKDTree

from btfrig.compress.codecbase import Encoded, blas_threads, slot_textures
from btfrig.compress.codecs import decoder
from btfrig.compress.missing import FIELD as MISSING_FIELD
from btfrig.compress.missing import FilledDecoder, MissingSlots
from btfrig.errors import BtfrigError, FileFormatError
from btfrig.frames import dir_from_angles, inverse_angle_weights

log = logging.getLogger(__name__)

__all__ = ["BTF", "QueryError", "direction_weights", "check_directions", "INTERPOLATIONS"]

INTERPOLATIONS = ("nearest", "nearest4", "barycentric")
_CHUNK = 1 << 15


class QueryError(BtfrigError, ValueError):
    """A query (direction, texture coordinate, interpolation) that cannot be evaluated; names the argument."""


def check_directions(d: ArrayLike, what: str) -> np.ndarray:
    """Query directions ``d`` (3,) or (N, 3) as unit vectors (N, 3) above the horizon.

    Raises
    ------
    QueryError
        Naming the argument and the row (``what[i]`` for an (N, 3) array): not a 3-vector,
        not finite, zero length, a length that overflows float64, or z <= 0 (on or below
        the horizon: the BTF is measured over the upper hemisphere only).
    """
    try:
        a = np.asarray(d, np.float64)
    except (TypeError, ValueError):
        raise QueryError(f"{what}: not an array of numbers ({str(d)[:60]})") from None
    if a.ndim not in (1, 2) or a.shape[-1] != 3:
        raise QueryError(f"{what}: expected a 3-vector or an (N, 3) array, got shape {a.shape}")
    flat = a.reshape(-1, 3)

    def at(i):
        return f"{what}[{i}]" if a.ndim == 2 else what

    bad = np.flatnonzero(~np.isfinite(flat).all(axis=1))
    if len(bad):
        raise QueryError(f"{at(bad[0])}: not finite ({flat[bad[0]].tolist()})")
    m = np.max(np.abs(flat), axis=1)
    bad = np.flatnonzero(m == 0)
    if len(bad):
        raise QueryError(f"{at(bad[0])}: zero-length direction")
    with np.errstate(over="ignore", under="ignore"):
        n = np.linalg.norm(flat, axis=1)
    bad = np.flatnonzero(~np.isfinite(n))
    if len(bad):
        raise QueryError(f"{at(bad[0])}: length overflows ({flat[bad[0]].tolist()}); pass a unit vector")
    u = flat / m[:, None]  # scaled first: tiny vectors whose squares underflow keep their direction
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    bad = np.flatnonzero(u[:, 2] <= 0)
    if len(bad):
        z = float(u[bad[0], 2])
        where = "on" if z == 0 else "below"
        raise QueryError(f"{at(bad[0])}: {where} the horizon (z = {z:.3g}); directions need z > 0")
    return u


def _unit(d, what):
    d = np.asarray(d, np.float64)
    if d.shape[-1] != 3:
        raise QueryError(f"{what}: expected 3-vectors, got shape {d.shape}")
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if not np.all(np.isfinite(d)) or np.any(n == 0):
        raise QueryError(f"{what}: directions must be finite and non-zero")
    return d / n


class _Interpolator:
    """Interpolation weights over one set of measured directions (M, 3)."""

    def __init__(self, measured, *, kdtree: bool = False):
        self.dirs = _unit(measured, "measured directions")
        self.M = len(self.dirs)
        self._tri = None
        # the k nearest by angle are the k nearest unit vectors by chord: a k-d tree finds them about
        # 10x faster than the partial sort below (used for the per-view-slot light sets, queried V times)
        self._tree = cKDTree(self.dirs) if kdtree and self.M > 4 else None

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
            raise QueryError(f"interp must be one of {INTERPOLATIONS}, not {method!r}")
        if self._tree is not None and method in ("nearest", "nearest4"):
            k = 1 if method == "nearest" else 4
            _, idx = self._tree.query(q, k=k)
            if k == 1:
                return idx[:, None], np.ones((len(q), 1))
            nd = self.dirs[idx]
            return idx, inverse_angle_weights(q, nd)
        cosang = q @ self.dirs.T  # only compared (argmax/argsort); no clip needed
        if method == "nearest" or self.M == 1:
            return np.argmax(cosang, axis=1)[:, None], np.ones((len(q), 1))
        if method == "nearest4" or self.M < 3:
            k = min(4, self.M)
            idx = np.argpartition(-cosang, k - 1, axis=1)[:, :k] if self.M > k else np.tile(np.arange(k), (len(q), 1))
            order = np.argsort(-np.take_along_axis(cosang, idx, axis=1), axis=1)
            idx = np.take_along_axis(idx, order, axis=1)
            nd = self.dirs[idx]  # (N, k, 3); the chord formula is accurate near 0 (arccos is not)
            return idx, inverse_angle_weights(q, nd)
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


class _PairInterpolator:
    """Interpolation weights over measured (view, light) pairs (P, 3) + (P, 3): nearest and nearest4
    by the summed angle (module docstring)."""

    def __init__(self, view_dirs, light_dirs):
        self.v = _unit(view_dirs, "measured view directions")
        self.l = _unit(light_dirs, "measured light directions")

    def weights(self, qv, ql, method):
        if method not in ("nearest", "nearest4"):
            raise QueryError(f"interp must be one of ('nearest', 'nearest4') for a pair list, not {method!r}")
        qv, ql = _unit(qv, "query directions").reshape(-1, 3), _unit(ql, "query directions").reshape(-1, 3)

        def ang(q, d):  # (N, k, 3) each; the chord formula is accurate near 0 (arccos is not)
            return 2 * np.arctan2(np.linalg.norm(d - q[:, None], axis=2), np.linalg.norm(d + q[:, None], axis=2))

        k = 1 if method == "nearest" else min(4, len(self.v))
        # rank by arccos (N x P, no (N, P, 3) temporaries), with a margin of candidates that the
        # exact angles then order: arccos loses only ~1e-8 rad near 0, far below any slot spacing
        c = min(len(self.v), k + 4)
        rough = (np.arccos(np.clip(qv @ self.v.T, -1, 1)) + np.arccos(np.clip(ql @ self.l.T, -1, 1)))
        cand = np.argpartition(rough, c - 1, axis=1)[:, :c] if c < len(self.v) else np.tile(np.arange(c), (len(qv), 1))
        exact_d = ang(qv, self.v[cand]) + ang(ql, self.l[cand])
        order = np.argsort(exact_d, axis=1, kind="stable")[:, :k]
        idx = np.take_along_axis(cand, order, axis=1)
        dk = np.take_along_axis(exact_d, order, axis=1)
        w = 1.0 / np.maximum(dk, 1e-9)
        exact = dk[:, 0] < 1e-7
        w[exact] = 0
        w[exact, 0] = 1
        return idx, w / w.sum(axis=1, keepdims=True)


def direction_weights(query, measured, *, interp="nearest4"):
    """Interpolation ``(indices (N, k), weights (N, k))`` of ``query`` (N, 3) over ``measured`` (M, 3)."""
    return _Interpolator(measured).weights(query, interp)


class BTF:
    """A decoded BTF: ``texture``, ``eval``, ``texture_deg`` and the measured-slot accessors.

    Returned by ``btfrig.open(path)``. Values are linear reflectance factors (see ``meta``),
    clamped at zero unless ``clamp=False``.

    Attributes
    ----------
    view_dir, light_dir : ndarray (V, 3), (L, 3) float64, sample-local unit vectors: the slot labels
        (the nominal directions)
    measured_view_dir, measured_light_dir : ndarray (V, L, 3) float64: the direction of each shot as
        measured (the labels broadcast where the file records none: ``has_measured_directions``)
    slot_view_dir : ndarray (V, 3) float64: each view slot's mean measured view direction, what the
        view weights of a product are computed over (module docstring)
    pairs : ndarray (P, 2) int64 or None: the measured (view, light) slots of a pair list
    shape : (V, L, H, W)
    method : str; meta : dict (units, colour space, pixels_per_mm, provenance)
    missing : MissingSlots or None
        The slots the file marks missing and how they decode (interpolated); ``None``: the file
        does not say (written before btfrig recorded them, or a Bonn ``.btf``).

    Examples
    --------
    >>> import btfrig                                     # doctest: +SKIP
    >>> btf = btfrig.open("sample.btfz")                  # doctest: +SKIP
    >>> img = btf.texture([0, 0, 1], [0.5, 0, 0.866])     # (H, W, 3) float32
    >>> img = btf.texture_deg(0, 0, 30, 0)                # the same, by angles in degrees
    >>> rgb = btf.eval([[0.5, 0.5]], [0, 0, 1], [0, 0, 1])  # (1, 3) at the centre texel
    """

    def __init__(self, encoded: Encoded, *, meta: dict | None = None, path: str | Path | None = None):
        self.encoded = encoded
        self.method = encoded.method
        self.shape = tuple(encoded.shape)
        self.meta = dict(meta or {})
        self.path = path
        try:
            self.view_dir = _unit(encoded.params["view_dir"], "view_dir")
            self.light_dir = _unit(encoded.params["light_dir"], "light_dir")
            V, L = self.shape[:2]
            smp = getattr(encoded, "sampling", None) or {}
            mv, ml = smp.get("measured_view_dir"), smp.get("measured_light_dir")
            self.has_measured_directions = mv is not None and ml is not None
            self.measured_view_dir = (_unit(mv, "measured_view_dir").reshape(V, L, 3) if self.has_measured_directions
                                      else np.broadcast_to(self.view_dir[:, None], (V, L, 3)))
            self.measured_light_dir = (_unit(ml, "measured_light_dir").reshape(V, L, 3)
                                       if self.has_measured_directions
                                       else np.broadcast_to(self.light_dir[None, :], (V, L, 3)))
            self.pairs = None if smp.get("pairs") is None else np.asarray(smp["pairs"], np.int64).reshape(-1, 2)
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{path or 'BTF'}: measured directions unusable ({exc})") from None
        m = self.measured_view_dir.mean(axis=1)
        self.slot_view_dir = m / np.linalg.norm(m, axis=1, keepdims=True)
        self._dec = decoder(encoded)
        self.missing: MissingSlots | None = None
        if encoded.params.get(MISSING_FIELD) is not None:
            self.missing = MissingSlots.from_json(encoded.params[MISSING_FIELD], self.shape, str(path or "BTF"))
            if self.missing.count:
                self._dec = FilledDecoder(self._dec, self.missing)
        self._pi = None
        if self.pairs is not None:
            p = self.pairs
            self._pi = _PairInterpolator(self.measured_view_dir[p[:, 0], p[:, 1]],
                                         self.measured_light_dir[p[:, 0], p[:, 1]])
            self._vi = self._li = None
        elif self.has_measured_directions:
            self._vi = _Interpolator(self.slot_view_dir)
            self._li = None
            self._li_view: dict[int, _Interpolator] = {}
        else:
            self._vi = _Interpolator(self.view_dir)
            self._li = _Interpolator(self.light_dir)

    def _light_interpolator(self, v: int) -> "_Interpolator":
        """Light weights over view slot ``v``'s measured light directions (built on first use)."""
        if v not in self._li_view:
            self._li_view[v] = _Interpolator(self.measured_light_dir[v], kdtree=True)
        return self._li_view[v]

    def slot_weights(self, view_dir, light_dir, interp: str = "nearest4"):
        """Which measured slots make up the value at unit directions ``view_dir``, ``light_dir``
        (N, 3 each), and with which weights: ``(view_index, light_index, weight)``, each (N, K),
        weights summing to 1 per row (module docstring: nominal, measured and pair-list files)."""
        vd = np.asarray(view_dir, np.float64).reshape(-1, 3)
        ld = np.asarray(light_dir, np.float64).reshape(-1, 3)
        n = len(vd)
        if self._pi is not None and self.pairs is not None:
            if interp == "barycentric":
                raise QueryError("interp: 'barycentric' needs a full view x light product; this BTF holds a "
                                 f"pair list ({len(self.pairs)} pairs): use 'nearest' or 'nearest4'")
            idx, w = self._pi.weights(vd, ld, interp)
            return self.pairs[idx, 0], self.pairs[idx, 1], w
        assert self._vi is not None  # a product: view weights, then light weights
        iv, wv = self._vi.weights(vd, interp)
        if self._li is not None:
            il, wl = self._li.weights(ld, interp)
            kv, kl = iv.shape[1], il.shape[1]
            return (np.repeat(iv, kl, axis=1), np.tile(il, (1, kv)),
                    (wv[:, :, None] * wl[:, None, :]).reshape(n, kv * kl))
        cols_v, cols_l, cols_w = [], [], []
        for a in range(iv.shape[1]):
            il = wl = None
            col = iv[:, a]
            order = np.argsort(col, kind="stable")  # the queries of each view slot, contiguous
            for grp in np.split(order, np.flatnonzero(np.diff(col[order])) + 1):
                iu, wu = self._light_interpolator(int(col[grp[0]])).weights(ld[grp], interp)
                if il is None:
                    il, wl = np.zeros((n, iu.shape[1]), np.int64), np.zeros((n, iu.shape[1]))
                il[grp], wl[grp] = iu, wu
            assert il is not None and wl is not None
            for b in range(il.shape[1]):
                cols_v.append(iv[:, a])
                cols_l.append(il[:, b])
                cols_w.append(wv[:, a] * wl[:, b])
        return np.stack(cols_v, 1), np.stack(cols_l, 1), np.stack(cols_w, 1)

    @property
    def resolution(self) -> tuple[int, int]:
        """(H, W) texels."""
        return self.shape[2], self.shape[3]

    def _decoded(self, x: np.ndarray, what: str, clamp: bool) -> np.ndarray:
        if not np.all(np.isfinite(x)):
            raise FileFormatError(f"{self.path or 'BTF'}: {what} decodes to non-finite values (damaged file)")
        return np.maximum(x, 0, out=x) if clamp else x

    def slot_texture(self, v: int, l: int, *, clamp: bool = True) -> np.ndarray:
        """The reconstructed normtexture of shot (view slot ``v``, light ``l``): (H, W, 3) float32.

        ``clamp`` (default) sets negative values of the decode to 0. A missing slot (:attr:`missing`)
        returns its interpolation from the measured lights of view slot ``v``.
        """
        V, L = self.shape[:2]
        if not (0 <= v < V and 0 <= l < L):
            raise IndexError(f"shot (view {v}, light {l}) outside {V} x {L}")
        with blas_threads():
            x = np.array(self._dec.texture(int(v), int(l)), np.float32)
        return self._decoded(x, f"shot (view {v}, light {l})", clamp)

    def slot_textures(self, v: int, *, clamp: bool = True) -> np.ndarray:
        """Every light of view slot ``v`` reconstructed: (L, H, W, 3) float32, as
        :meth:`slot_texture` returns them one by one (``clamp``, missing slots filled), decoded
        with one product per slot where the codec allows it (per-view PCA)."""
        V = self.shape[0]
        if not 0 <= v < V:
            raise IndexError(f"view slot {v} outside 0..{V - 1}")
        with blas_threads():
            x = np.array(slot_textures(self._dec, int(v)), np.float32)
        return self._decoded(x, f"view slot {v}", clamp)

    def is_missing(self, v: int, l: int) -> bool:
        """Whether the file marks slot (view ``v``, light ``l``) missing (its decode is interpolated)."""
        return bool(self.missing is not None and self.missing.mask[v, l])

    def _interp(self, interp: str) -> None:
        if interp not in INTERPOLATIONS:
            raise QueryError(f"interp: must be one of {INTERPOLATIONS}, not {interp!r}")

    def texture(self, view_dir: ArrayLike, light_dir: ArrayLike, *, interp: str = "nearest4",
                clamp: bool = True) -> np.ndarray:
        """The texture seen from ``view_dir`` lit from ``light_dir``.

        Parameters
        ----------
        view_dir, light_dir : array_like (3,)
            Sample-local directions pointing away from the surface, z > 0 (any positive length).
        interp : {"nearest", "nearest4", "barycentric"}
            How measured directions are blended (module docstring).
        clamp : bool
            Set negative values of the decode to 0 (default); ``False`` keeps the raw decode.

        Returns
        -------
        ndarray (H, W, 3) float32, linear reflectance factor; row 0 is the top edge.

        Raises
        ------
        QueryError
            A direction on or below the horizon, not finite, zero or overflowing (the message
            names the argument), or an unknown ``interp``.
        """
        self._interp(interp)
        vd, ld = check_directions(view_dir, "view_dir"), check_directions(light_dir, "light_dir")
        for what, d in (("view_dir", vd), ("light_dir", ld)):
            if len(d) != 1:
                raise QueryError(f"{what}: texture() takes one direction, got {len(d)} (use eval for many)")
        iv, il, wk = self.slot_weights(vd, ld, interp)
        H, W = self.resolution
        out = np.zeros((H, W, 3), np.float32)
        with blas_threads():
            for k in range(iv.shape[1]):
                if wk[0, k] > 0:
                    out += np.float32(wk[0, k]) * self._dec.texture(int(iv[0, k]), int(il[0, k]))
        return self._decoded(out, f"texture(view_dir={vd[0].round(4).tolist()}, light_dir="
                                  f"{ld[0].round(4).tolist()})", clamp)

    def texture_deg(self, view_theta: float, view_phi: float, light_theta: float, light_phi: float, *,
                    interp: str = "nearest4", clamp: bool = True) -> np.ndarray:
        """:meth:`texture` by angles in degrees: polar angle ``theta`` from the normal (0 <= theta < 90),
        azimuth ``phi`` from +x towards +y (the :mod:`btfrig.frames` convention).

        Examples
        --------
        >>> btf.texture_deg(0, 0, 45, 90)  # doctest: +SKIP  frontal view, light 45 deg towards +y
        """
        dirs = []
        for name, theta, phi in (("view", view_theta, view_phi), ("light", light_theta, light_phi)):
            t, p = float(theta), float(phi)
            if not (np.isfinite(t) and np.isfinite(p)):
                raise QueryError(f"{name}_theta/{name}_phi: angles must be finite (got {theta}, {phi})")
            if not 0 <= t < 90:
                raise QueryError(f"{name}_theta: {t} deg is {'on' if t == 90 else 'outside'} the hemisphere; "
                                 "need 0 <= theta < 90")
            dirs.append(dir_from_angles(np.radians(t), np.radians(p)))
        return self.texture(dirs[0], dirs[1], interp=interp, clamp=clamp)

    def eval(self, uv: ArrayLike, view_dir: ArrayLike, light_dir: ArrayLike, *, interp: str = "nearest4",
             clamp: bool = True) -> np.ndarray:
        """Values at texture coordinates ``uv`` (N, 2) seen from / lit from one direction (3,) or one per
        point (N, 3).

        ``uv`` is clamped to [0, 1] and looked up at the nearest texel. ``clamp`` (default) sets
        negative values of the decode to 0.

        Returns
        -------
        ndarray (N, 3) float32

        Raises
        ------
        QueryError
            ``uv`` not finite or of the wrong shape, a direction on or below the horizon, not
            finite, zero or overflowing (the message names the argument and row), an unknown
            ``interp``.
        """
        self._interp(interp)
        try:
            uv = np.asarray(uv, np.float64)
        except (TypeError, ValueError):
            raise QueryError(f"uv: not an array of numbers ({str(uv)[:60]})") from None
        if uv.shape[-1:] != (2,) or uv.ndim > 2:
            raise QueryError(f"uv: expected (2,) or (N, 2), got shape {uv.shape}")
        uv = uv.reshape(-1, 2)
        bad = np.flatnonzero(~np.isfinite(uv).all(axis=1))
        if len(bad):
            raise QueryError(f"uv[{bad[0]}]: not finite ({uv[bad[0]].tolist()})")
        n = len(uv)
        dirs = []
        for what, d in (("view_dir", view_dir), ("light_dir", light_dir)):
            u = check_directions(d, what)
            if len(u) not in (1, n):
                raise QueryError(f"{what}: {len(u)} directions for {n} texture coordinates (need 1 or {n})")
            dirs.append(np.broadcast_to(u, (n, 3)))
        vd, ld = dirs
        H, W = self.resolution
        col = np.clip(np.floor(uv[:, 0] * W), 0, W - 1).astype(np.int64)
        row = np.clip(np.floor((1 - uv[:, 1]) * H), 0, H - 1).astype(np.int64)
        t = row * W + col
        out = np.empty((n, 3), np.float32)
        with blas_threads():
            for s in range(0, n, _CHUNK):
                sl = slice(s, s + _CHUNK)
                iv, il, wk = self.slot_weights(vd[sl], ld[sl], interp)
                acc = np.zeros((len(t[sl]), 3), np.float32)
                for k in range(iv.shape[1]):
                    w = wk[:, k].astype(np.float32)
                    acc += w[:, None] * self._dec.texels(iv[:, k], il[:, k], t[sl])
                out[sl] = acc
        return self._decoded(out, f"eval at {n} points", clamp)

    def __repr__(self) -> str:
        V, L, H, W = self.shape
        return f"BTF({self.method}, {V} views x {L} lights, {H}x{W} texels, path={self.path})"
