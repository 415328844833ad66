"""Missing slots: shots with no valid data, marked and filled from measured neighbours (docs/missing-slots.md).

A slot (view slot ``v``, light slot ``l``) is *missing* when the stack has no valid texel for it:
a shot flagged by postprocessing (stored as zeros), one the run never took, or one whose validity
mask is all False (:meth:`btfrig.stackformat.NormtextureStack.missing_mask`). Its zeros are never
encoded and never decoded: the codecs see the fill, and a decoder returns the fill.

The fill (``method = "nearest4-light"``): the inverse-angle weights of the (up to) 4 nearest
*measured* light directions of the same view slot, the formula of ``BTF.texture(interp="nearest4")``
(seed 5.5) over the measured slots only. The same view slot keeps the same registration and
parallax; across the light hemisphere a BTF varies smoothly except in highlights. A view slot none
of whose lights is measured cannot be filled this way and is refused (:class:`UnusableOutputError`).

In a ``.btfz`` file the marks are the header field ``missing_slots`` (:meth:`MissingSlots.to_json`,
its own ``version``); a file without it was written before btfrig recorded them and reads as
having none. This module imports only :mod:`btfrig.compress.codecbase`: the source adapter, the
evaluation and the file reader all use it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from btfrig.compress.codecbase import slot_textures, texel_index
from btfrig.errors import FileFormatError, UnusableOutputError
from btfrig.frames import inverse_angle_weights

log = logging.getLogger(__name__)

__all__ = ["FIELD", "FIELD_VERSION", "METHOD", "METHOD_TEXT", "MissingSlots", "plan_fill", "nearest_light_weights",
           "FilledDecoder"]

FIELD = "missing_slots"
FIELD_VERSION = 1
METHOD = "nearest4-light"
METHOD_TEXT = ("interpolated from the 4 nearest measured light directions of the same view slot "
               "(inverse-angle weights, BTF.texture's nearest4 over measured slots only)")
K = 4


def nearest_light_weights(query, measured, k: int = K) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-angle weights of the ``k`` nearest of ``measured`` (M, 3) for each ``query`` (N, 3).

    Both are unit vectors, sample-local. The formula of ``evaluate``'s ``nearest4`` (angles by the
    chord formula, an exact match takes weight 1); returns ``(indices (N, k'), weights (N, k'))``,
    ``k' = min(k, M)``, nearest first, weights summing to 1.
    """
    q = np.asarray(query, np.float64).reshape(-1, 3)
    m = np.asarray(measured, np.float64).reshape(-1, 3)
    k = min(k, len(m))
    cosang = q @ m.T
    idx = np.argsort(-cosang, axis=1, kind="stable")[:, :k]
    nd = m[idx]
    return idx, inverse_angle_weights(q, nd)


@dataclass(frozen=True)
class MissingSlots:
    """The missing slots of a (V, L) BTF and how each is filled.

    Attributes
    ----------
    mask : ndarray (V, L) bool
        True where the slot had no valid data.
    sources : ndarray (n, 4) int64
        Per missing slot (in ``np.argwhere(mask)`` order: view-major), the light slots of the same
        view slot it is filled from (a row with fewer measured lights repeats its first with weight 0).
    weights : ndarray (n, 4) float64
        The weights of ``sources`` (>= 0, summing to 1).
    method : str
        ``"nearest4-light"`` (module docstring).
    """

    mask: np.ndarray
    sources: np.ndarray
    weights: np.ndarray
    method: str = METHOD

    @property
    def count(self) -> int:
        return int(self.mask.sum())

    @property
    def slots(self) -> np.ndarray:
        """(n, 2) int: ``(view slot, light slot)`` of each missing slot, view-major."""
        return np.argwhere(self.mask)

    def by_view(self) -> dict[int, list[int]]:
        """``{view slot: [missing light slots]}`` for the views that have any."""
        out: dict[int, list[int]] = {}
        for v, l in self.slots.tolist():
            out.setdefault(int(v), []).append(int(l))
        return out

    def to_json(self) -> dict:
        """The header field ``missing_slots`` (plain JSON)."""
        return {"version": FIELD_VERSION, "method": self.method, "description": METHOD_TEXT,
                "shape": list(self.mask.shape), "slots": self.slots.tolist(),
                "sources": self.sources.tolist(), "weights": np.round(self.weights, 9).tolist()}

    @classmethod
    def from_json(cls, d, shape, name: str) -> MissingSlots:
        """Parse and check a header field; a :class:`~btfrig.errors.FileFormatError` naming ``name`` if bad."""
        def bad(msg):
            return FileFormatError(f"{name}: {FIELD}: {msg}")

        if not isinstance(d, dict):
            raise bad("must be an object")
        if d.get("version") != FIELD_VERSION:
            raise bad(f"unsupported version {d.get('version')!r} (this reader knows {FIELD_VERSION})")
        if d.get("method") != METHOD:
            raise bad(f"unknown fill method {d.get('method')!r} (this reader knows {METHOD!r})")
        V, L = (int(s) for s in shape[:2])
        if d.get("shape") != [V, L]:
            raise bad(f"shape {d.get('shape')!r} does not match the BTF's {V} x {L} slots")
        try:
            slots = np.asarray(d.get("slots"), np.int64).reshape(-1, 2)
            src = np.asarray(d.get("sources"), np.int64).reshape(len(slots), K)
            w = np.asarray(d.get("weights"), np.float64).reshape(len(slots), K)
        except (TypeError, ValueError):
            raise bad(f"slots (n, 2), sources and weights (n, {K}) must be integer / number arrays") from None
        if len(slots) and (slots.min() < 0 or slots[:, 0].max() >= V or slots[:, 1].max() >= L):
            raise bad("a slot index is out of range")
        mask = np.zeros((V, L), bool)
        mask[slots[:, 0], slots[:, 1]] = True
        if mask.sum() != len(slots) or not np.array_equal(np.argwhere(mask), slots):
            raise bad("slots must be distinct and in view-major order")
        if len(src) and (src.min() < 0 or src.max() >= L):
            raise bad("a source light slot is out of range")
        if not np.all(np.isfinite(w)) or w.min(initial=0) < 0 or np.any(np.abs(w.sum(axis=1) - 1) > 1e-6):
            raise bad("weights must be finite, >= 0 and sum to 1 per slot")
        if len(src) and np.any(mask[slots[:, :1], src] & (w > 0)):
            raise bad("a missing slot is filled from another missing slot")
        try:
            _refuse_dead_views(mask, name)
        except UnusableOutputError as exc:  # a writer never stores that: the file is damaged
            raise bad(str(exc).split(": ", 1)[1]) from None
        return cls(mask, src, w)


def _refuse_dead_views(mask, name: str) -> None:
    dead = np.flatnonzero(mask.all(axis=1))
    if len(dead):
        raise UnusableOutputError(
            f"{name}: view slot{'s' if len(dead) > 1 else ''} {', '.join(map(str, dead[:10].tolist()))}"
            f"{' ...' if len(dead) > 10 else ''} ha{'ve' if len(dead) > 1 else 's'} no measured light "
            f"({len(dead)} of {mask.shape[0]} views): nothing to interpolate a missing slot from; "
            f"remeasure {'those views' if len(dead) > 1 else 'that view'} (btfrig resume) or leave "
            f"{'them' if len(dead) > 1 else 'it'} out of the sampling")


def plan_fill(mask, light_dir, *, name: str = "BTF") -> MissingSlots:
    """How to fill the missing slots ``mask`` (V, L) bool from the measured lights of their view slot.

    ``light_dir`` (L, 3): the nominal light directions (sample-local unit vectors).

    Raises
    ------
    UnusableOutputError
        A view slot with no measured light (one line naming the view slots).
    """
    mask = np.asarray(mask, bool)
    _refuse_dead_views(mask, name)
    ld = np.asarray(light_dir, np.float64).reshape(-1, 3)
    ld = ld / np.linalg.norm(ld, axis=1, keepdims=True)
    rows_s, rows_w = [], []
    for v in range(mask.shape[0]):
        miss = np.flatnonzero(mask[v])
        if not len(miss):
            continue
        meas = np.flatnonzero(~mask[v])
        idx, w = nearest_light_weights(ld[miss], ld[meas])
        s = np.tile(meas[idx[:, :1]], (1, K))
        ww = np.zeros((len(miss), K))
        s[:, :idx.shape[1]] = meas[idx]
        ww[:, :idx.shape[1]] = w
        rows_s.append(s)
        rows_w.append(ww)
    src = np.concatenate(rows_s) if rows_s else np.zeros((0, K), np.int64)
    w = np.concatenate(rows_w) if rows_w else np.zeros((0, K))
    return MissingSlots(mask.copy(), src.astype(np.int64), w)


class FilledDecoder:
    """A decoder whose missing slots decode as their fill from the decoder's own measured slots.

    ``texture(v, l)`` and ``texels(v, l, t)`` as every decoder (:mod:`~btfrig.compress.codecbase`);
    a missing ``(v, l)`` returns ``sum_k weights[k] * decode(v, sources[k])``.
    """

    def __init__(self, dec, missing: MissingSlots):
        self.dec, self.missing = dec, missing
        self.shape = tuple(dec.shape)
        self._row = np.full(missing.mask.shape, -1, np.int64)
        self._row[missing.mask] = np.arange(missing.count)

    def texture(self, v: int, l: int) -> np.ndarray:
        r = self._row[v, l]
        if r < 0:
            return self.dec.texture(v, l)
        H, W = self.shape[2:4]
        out = np.zeros((H, W, 3), np.float32)
        for s, w in zip(self.missing.sources[r], self.missing.weights[r]):
            if w > 0:
                out += np.float32(w) * np.asarray(self.dec.texture(v, int(s)), np.float32)
        return out

    def view_slot(self, v: int) -> np.ndarray:
        """Every light of view slot ``v`` (L, H, W, 3): the decoder's slot, its missing lights filled."""
        x = slot_textures(self.dec, v)
        rows = np.flatnonzero(self.missing.mask[v])
        fills = {int(l): sum(np.float32(w) * x[int(s)] for s, w in zip(self.missing.sources[self._row[v, l]],
                                                                     self.missing.weights[self._row[v, l]]) if w > 0)
                 for l in rows}
        for l, img in fills.items():
            x[l] = img
        return x

    def texels(self, v, l, t) -> np.ndarray:
        v = np.asarray(v, np.int64)
        l = np.asarray(l, np.int64)
        t = texel_index(t, self.shape[2], self.shape[3])
        out = np.array(self.dec.texels(v, l, t), np.float32)
        r = self._row[v, l]
        m = r >= 0
        if m.any():
            rm, vm, tm = r[m], v[m], t[m]
            acc = np.zeros((len(rm), 3), np.float32)
            for k in range(K):
                w = self.missing.weights[rm, k].astype(np.float32)
                if np.any(w > 0):
                    acc += w[:, None] * self.dec.texels(vm, self.missing.sources[rm, k], tm)
            out[m] = acc
        return out
