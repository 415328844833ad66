"""The codecs' input adapter: uniform read access to a normtexture stack or an in-memory array.

A :class:`Source` holds V view slots x L lights x H x W texels x RGB (reflectance factor, linear)
with the nominal unit view and light directions (sample-local frame, z up); ``view_slot(v)``
returns one slot as float32 (L, H, W, 3) and refuses NaN/Inf, naming the shot.
:class:`DecodedSource` reads through a decoder instead (transcoding, e.g. to DFMF for export).

Missing slots (:mod:`~btfrig.compress.missing`: no valid data in the stack, or marked so in an
array's ``missing`` mask) are never handed to a codec as zeros: ``view_slot`` returns them filled
from the measured lights of the same view slot, and :meth:`Source.missing_slots` says which and how.

Imports only :mod:`btfrig.compress.codecbase` and :mod:`btfrig.compress.missing` from
btfrig.compress: every codec may import it.
"""

from __future__ import annotations

import logging

import numpy as np

from btfrig.compress.missing import MissingSlots, plan_fill
from btfrig.errors import FileFormatError

log = logging.getLogger(__name__)

__all__ = ["Source", "DecodedSource", "ViewSubset", "spread_view_slots", "as_source", "stack_sampling"]


class Source:
    """Uniform read access to a stack or an in-memory array (V, L, H, W, 3).

    ``view_slot(v)`` returns float32 (L, H, W, 3) and refuses NaN/Inf, naming the shot; its
    missing slots come back filled (module docstring). ``missing`` (V, L) bool marks the missing
    slots of an in-memory array (default: none); a stack says itself (``missing_mask``).
    """

    def __init__(self, *, data=None, stack=None, view_dir=None, light_dir=None, name="array",
                 attrs=None, missing=None):
        self.stack = stack
        self.data = data
        self._missing_mask = None if missing is None else np.asarray(missing, bool)
        if stack is not None:
            self.shape5 = tuple(stack.normtex.shape)
            self.view_dir = np.asarray(stack.nominal_view_dir, np.float64)
            self.light_dir = np.asarray(stack.nominal_light_dir, np.float64)
            self.name = str(stack.path)
            self.attrs = stack.attrs
            self.sampling = stack_sampling(stack)
        else:
            data = np.asarray(data)
            if data.ndim != 5 or data.shape[-1] != 3:
                raise ValueError(f"{name}: expected an array (V, L, H, W, 3), got shape {data.shape}")
            self.shape5 = data.shape
            V, L = data.shape[:2]
            self.view_dir = _dirs(view_dir, V, f"{name}: view_dir")
            self.light_dir = _dirs(light_dir, L, f"{name}: light_dir")
            self.name = name
            self.attrs = dict(attrs or {})
            self.sampling = {}
        self.V, self.L, self.H, self.W, _ = self.shape5
        if min(self.shape5) < 1:
            raise (ValueError if stack is None else FileFormatError)(f"{self.name}: empty stack {self.shape5}")
        if self._missing_mask is not None and self._missing_mask.shape != (self.V, self.L):
            raise ValueError(f"{self.name}: missing mask has shape {self._missing_mask.shape}, "
                             f"expected {(self.V, self.L)}")

    def missing_slots(self) -> MissingSlots:
        """The missing slots and their fill (computed once).

        Raises
        ------
        UnusableOutputError
            A view slot with no measured light (nothing to fill it from).
        """
        ms = self.__dict__.get("_fill")
        if ms is None:
            if self._missing_mask is not None:
                mask = self._missing_mask
            elif self.stack is not None:
                mask = self.stack.missing_mask()
            else:
                mask = np.zeros((self.V, self.L), bool)
            ms = plan_fill(mask, self.light_dir, name=self.name)
            if ms.count:
                log.warning("%s: %d of %d slots have no valid data (missing); they are %s", self.name, ms.count,
                            mask.size, "filled: interpolated from the measured lights of their view slot")
            self.__dict__["_fill"] = ms
        return ms

    def enable_cache(self, max_bytes: int = 2**30) -> bool:
        """Keep the view slots (float32) in memory after their first read, if all of them fit in
        ``max_bytes``: a source read many times (the codec trade table: 2 passes per codec setting)
        then reads its zarr chunks once. Returns whether the cache is on."""
        self._cache: dict[int, np.ndarray] | None = (
            {} if self.V * self.L * self.H * self.W * 3 * 4 <= max_bytes else None)
        return self._cache is not None

    def view_slot(self, v: int) -> np.ndarray:
        cache = getattr(self, "_cache", None)
        if cache is not None and v in cache:
            return cache[v].copy()
        x = self._read_slot(v)
        if cache is not None:
            cache[v] = x.copy()
        return x

    def _read_slot(self, v: int) -> np.ndarray:
        """View slot ``v`` from the stack or array, missing shots filled, NaN/Inf refused."""
        x = (self.stack.view_slot(v) if self.stack is not None
             else np.array(self.data[v], dtype=np.float32))
        x = self._fill_missing(v, x)
        if not np.all(np.isfinite(x)):
            bad = np.flatnonzero(~np.isfinite(x).reshape(self.L, -1).all(axis=1))[0]
            # in a stack file this is damage the user can act on; in an array, the caller's bug
            error = ValueError if self.stack is None else FileFormatError
            raise error(f"{self.name}: shot (view {v}, light {bad}) has NaN/Inf texels")
        return x

    def _fill_missing(self, v, x):
        """Missing slots of view slot ``v`` take their fill: the weighted measured lights of the slot.

        Encoding them as black would spend components on holes and decode black; the fill is
        what the renderer's nearest4 interpolation over the measured lights would show there.
        """
        ms = self.missing_slots()
        if not ms.mask[v].any():
            return x
        rows = np.flatnonzero(ms.slots[:, 0] == v)
        filled = {}
        for r in rows:
            l = int(ms.slots[r, 1])
            filled[l] = sum(np.float32(w) * x[int(s)] for s, w in zip(ms.sources[r], ms.weights[r]) if w > 0)
        for l, img in filled.items():
            x[l] = img
        log.debug("%s: view slot %d: %d missing slots filled", self.name, v, len(rows))
        return x

    def dask(self):
        """The stack as a lazy float32 dask array (V, L, H, W, 3), one chunk per view slot."""
        import dask.array as da  # noqa: PLC0415

        if self.data is not None and not self.missing_slots().count:
            arr = da.from_array(np.asarray(self.data), chunks=(1, self.L, self.H, self.W, 3))
        else:  # a zarr stack (through view_slot: checks, missing shots) or a decoder: one slot per chunk
            import dask  # noqa: PLC0415

            slots = [da.from_delayed(dask.delayed(self.view_slot)(v), (self.L, self.H, self.W, 3), np.float32)
                     for v in range(self.V)]
            arr = da.stack(slots)
        return arr.astype(np.float32)

    def check_finite(self) -> None:
        for v in range(self.V):
            self.view_slot(v)


class DecodedSource(Source):
    """A :class:`Source` whose view slots are reconstructed by a decoder (for transcoding).

    ``dec`` is a decoder (``dec.texture(v, l)``, ``dec.shape``) or a function ``(v, l) -> (H, W, 3)``
    with ``shape`` given (e.g. ``BTF.slot_texture``, which clamps at zero).
    """

    def __init__(self, dec, *, view_dir, light_dir, name="decoded", attrs=None, shape=None, sampling=None):
        self.stack, self.data, self._missing_mask = None, None, None
        self.texture = dec if callable(dec) else dec.texture
        shape = tuple(shape if shape is not None else dec.shape)
        self.shape5 = (*shape, 3)
        self.V, self.L, self.H, self.W = shape
        self.view_dir = _dirs(view_dir, self.V, f"{name}: view_dir")
        self.light_dir = _dirs(light_dir, self.L, f"{name}: light_dir")
        self.name, self.attrs = name, dict(attrs or {})
        self.sampling = dict(sampling or {})

    def view_slot(self, v: int) -> np.ndarray:
        return np.stack([self.texture(v, l) for l in range(self.L)]).astype(np.float32)


class ViewSubset(Source):
    """Some view slots of a :class:`Source` (all its lights), as a source of their own.

    Slot ``i`` of the subset is slot ``views[i]`` of ``parent``, read (and its missing shots
    filled) by the parent; directions, measured sampling and missing mask are sliced to match.
    For measuring on part of a large stack (the codec trade table of an 81 x 81 run).
    """

    def __init__(self, parent: Source, views):
        views = np.asarray(views, np.int64).reshape(-1)
        if views.size == 0 or views.min() < 0 or views.max() >= parent.V or len(set(views.tolist())) != views.size:
            raise ValueError(f"{parent.name}: view slots {views.tolist()} are not distinct slots of 0..{parent.V - 1}")
        self.parent, self.views = parent, views
        self.stack, self.data = None, None
        self.shape5 = (views.size, *parent.shape5[1:])
        self.V, self.L, self.H, self.W, _ = self.shape5
        self.view_dir = np.asarray(parent.view_dir)[views]
        self.light_dir = parent.light_dir
        self.name = f"{parent.name} (view slots {', '.join(map(str, views.tolist()))})"
        self.attrs = parent.attrs
        self.sampling = {k: np.asarray(a)[views] for k, a in parent.sampling.items() if k.startswith("measured_")}
        if "pairs" in parent.sampling:  # the pairs of the kept slots, renumbered
            pairs = np.asarray(parent.sampling["pairs"], np.int64).reshape(-1, 2)
            new_index = {int(v): i for i, v in enumerate(views)}
            self.sampling["pairs"] = np.array([(new_index[int(v)], int(l)) for v, l in pairs if int(v) in new_index],
                                              np.int64).reshape(-1, 2)
        self._missing_mask = parent.missing_slots().mask[views]
        self.__dict__["_fill"] = None  # planned lazily from the sliced mask (the fill is the parent's)

    def missing_slots(self) -> MissingSlots:
        if self.__dict__.get("_fill") is None:
            self.__dict__["_fill"] = plan_fill(self._missing_mask, self.light_dir, name=self.name)
        return self.__dict__["_fill"]

    def _read_slot(self, v: int) -> np.ndarray:
        return self.parent.view_slot(int(self.views[v]))  # filled and checked there


def spread_view_slots(view_dir, n: int) -> np.ndarray:
    """``n`` view slot indices spread over elevation: the slots sorted by polar angle (then
    azimuth), taken at evenly spaced ranks from the most frontal to the most grazing.

    Parameters
    ----------
    view_dir : (V, 3) array
        Unit view directions, sample-local frame (z = normal).
    n : int
        How many (all of them when ``n >= V``).

    Returns
    -------
    (min(n, V),) int64, ascending.
    """
    d = np.asarray(view_dir, np.float64).reshape(-1, 3)
    V = len(d)
    if n >= V:
        return np.arange(V)
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    order = np.lexsort((np.arctan2(d[:, 1], d[:, 0]), np.round(theta, 6)))
    ranks = np.unique(np.round(np.linspace(0, V - 1, max(int(n), 1))).astype(np.int64))
    return np.sort(order[ranks])


def stack_sampling(stack) -> dict:
    """What a stack adds to its nominal directions, as :attr:`Encoded.sampling
    <btfrig.compress.codecbase.Encoded>` holds it: the directions each shot was actually taken
    at (``view_dir``/``light_dir`` (V, L, 3); for shots not ok, the nominal ones) and, for a
    pair-list run, the measured pairs (the stack's ``pairs`` attribute, written by postprocessing)."""
    out: dict[str, np.ndarray] = {"measured_view_dir": np.asarray(stack.view_dir[...], np.float64),
           "measured_light_dir": np.asarray(stack.light_dir[...], np.float64)}
    pairs = (stack.attrs.get("pairs") or {}).get("list") if isinstance(stack.attrs.get("pairs"), dict) else None
    if pairs is not None:
        p = np.asarray(pairs, np.int64).reshape(-1, 2)
        V, L = stack.shape[:2]
        if len(p) == 0 or p.min() < 0 or p[:, 0].max() >= V or p[:, 1].max() >= L:
            raise FileFormatError(f"{stack.path}: attribute 'pairs' indexes slots outside {V} x {L}")
        out["pairs"] = p
    return out


def _dirs(d, n, what):
    if d is None:
        raise ValueError(f"{what}: directions are required for an in-memory array")
    d = np.asarray(d, np.float64).reshape(-1, 3)
    if len(d) != n:
        raise ValueError(f"{what}: {len(d)} directions for {n} slots")
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def as_source(x, *, view_dir=None, light_dir=None, name="array") -> Source:
    """Wrap a :class:`~btfrig.stackformat.NormtextureStack`, a :class:`Source` or an ndarray."""
    if isinstance(x, Source):
        return x
    if hasattr(x, "normtex") and hasattr(x, "view_slot"):
        return Source(stack=x)
    return Source(data=x, view_dir=view_dir, light_dir=light_dir, name=name)
