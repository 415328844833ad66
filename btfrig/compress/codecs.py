"""Codec registry, the input adapter and the storage helpers shared by all BTF codecs.

Every codec turns a normtexture stack (V view slots x L lights x H x W texels x RGB,
reflectance factor, linear) into an :class:`Encoded` (named numpy arrays plus JSON
parameters) and back through a decoder with two methods:

- ``texture(v, l) -> (H, W, 3) float32``: one reconstructed normtexture;
- ``texels(v, l, t) -> (N, 3) float32``: vectorized lookups of shot ``(v[i], l[i])``
  at flat texel index ``t[i] = row * W + col``.

Codecs register themselves in :data:`METHODS`; use :func:`encode` and :func:`decoder`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["METHODS", "Encoded", "Source", "DecodedSource", "as_source", "encode", "decoder", "register_codec",
           "quantize", "dequantize", "choose_components"]

METHODS: dict = {}
STORAGE_DTYPES = ("float16", "float32", "int8")
F16_MAX = 65504.0


def register_codec(name):
    """Class decorator: add a codec class (with ``encode`` and ``Decoder``) to :data:`METHODS`."""

    def deco(cls):
        cls.name = name
        METHODS[name] = cls
        return cls

    return deco


@dataclass
class Encoded:
    """A codec's output: arrays (numpy, any of float16/float32/float64/int32/uint16) and JSON params.

    ``shape`` is ``(V, L, H, W)``.
    """

    method: str
    shape: tuple
    arrays: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays.values()))


class Source:
    """Uniform read access to a stack or an in-memory array (V, L, H, W, 3).

    ``view_slot(v)`` returns float32 (L, H, W, 3) and refuses NaN/Inf, naming the shot.
    """

    def __init__(self, *, data=None, stack=None, view_dir=None, light_dir=None, name="array",
                 attrs=None):
        self.stack = stack
        self.data = data
        if stack is not None:
            self.shape5 = tuple(stack.normtex.shape)
            self.view_dir = np.asarray(stack.nominal_view_dir, np.float64)
            self.light_dir = np.asarray(stack.nominal_light_dir, np.float64)
            self.name = str(stack.path)
            self.attrs = stack.attrs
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
        self.V, self.L, self.H, self.W, _ = self.shape5
        if min(self.shape5) < 1:
            raise ValueError(f"{self.name}: empty stack {self.shape5}")

    def enable_cache(self, max_bytes: int = 2**30) -> bool:
        """Keep the view slots (float32) in memory after their first read, if all of them fit in
        ``max_bytes``: a source read many times (the codec trade table: 2 passes per codec setting)
        then reads its zarr chunks once. Returns whether the cache is on."""
        self._cache = {} if self.V * self.L * self.H * self.W * 3 * 4 <= max_bytes else None
        return self._cache is not None

    def view_slot(self, v: int) -> np.ndarray:
        cache = getattr(self, "_cache", None)
        if cache is not None and v in cache:
            return cache[v].copy()
        x = (self.stack.view_slot(v) if self.stack is not None
             else np.asarray(self.data[v], dtype=np.float32))
        if self.stack is not None:
            x = self._fill_missing(v, x)
        if not np.all(np.isfinite(x)):
            bad = np.flatnonzero(~np.isfinite(x).reshape(self.L, -1).all(axis=1))[0]
            raise ValueError(f"{self.name}: shot (view {v}, light {bad}) has NaN/Inf texels")
        if cache is not None:
            cache[v] = x.copy()
        return x

    def _fill_missing(self, v, x):
        """Shots not ok (flagged or missing: zeros in the stack) take the image of the nearest ok light.

        Encoding them as black would spend components on holes; the nearest measured light is
        what the renderer's interpolation would show there anyway.
        """
        if not hasattr(self, "_ok"):
            self._ok = np.asarray(self.stack.shot_ok[...], bool)
        ok = self._ok[v]
        if ok.all() or not ok.any():
            if not ok.any():
                log.warning("%s: view slot %d has no usable shot", self.name, v)
            return x
        cos = self.light_dir @ self.light_dir[ok].T
        src = np.flatnonzero(ok)[np.argmax(cos, axis=1)]
        bad = np.flatnonzero(~ok)
        log.info("%s: view slot %d: %d shots not ok, filled from the nearest ok light", self.name, v, len(bad))
        x[bad] = x[src[bad]]
        return x

    def dask(self):
        """The stack as a lazy float32 dask array (V, L, H, W, 3), one chunk per view slot."""
        import dask.array as da  # noqa: PLC0415

        if self.data is not None:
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

    def __init__(self, dec, *, view_dir, light_dir, name="decoded", attrs=None, shape=None):
        self.stack, self.data = None, None
        self.texture = dec if callable(dec) else dec.texture
        shape = tuple(shape if shape is not None else dec.shape)
        self.shape5 = (*shape, 3)
        self.V, self.L, self.H, self.W = shape
        self.view_dir = _dirs(view_dir, self.V, f"{name}: view_dir")
        self.light_dir = _dirs(light_dir, self.L, f"{name}: light_dir")
        self.name, self.attrs = name, dict(attrs or {})

    def view_slot(self, v: int) -> np.ndarray:
        return np.stack([self.texture(v, l) for l in range(self.L)]).astype(np.float32)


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


def quantize(x, dtype: str, *, axis=None):
    """Store ``x`` as ``dtype`` without float16 overflow: returns ``(q, scale)``.

    For float16 the values are divided by a float32 ``scale`` (the max magnitude over
    ``axis``, kept as a broadcastable array) so ``|q| <= 1``; any finite float32 input
    survives. "int8" rounds ``127 * x / scale`` (for weights, whose error is small next
    to the codec's). For float32 ``scale`` is None.
    """
    if dtype not in STORAGE_DTYPES:
        raise ValueError(f"storage dtype must be one of {STORAGE_DTYPES}, not {dtype!r}")
    x = np.asarray(x)
    if dtype == "float32":
        return x.astype(np.float32), None
    m = np.max(np.abs(x), axis=axis, keepdims=axis is not None, initial=0.0).astype(np.float64)
    scale = np.where(m > 0, m, 1.0).astype(np.float32)
    if dtype == "int8":
        return np.round(x / scale * 127).clip(-127, 127).astype(np.int8), np.asarray(scale / 127, np.float32)
    return (x / scale).astype(np.float16), np.asarray(scale, np.float32)


def dequantize(q, scale) -> np.ndarray:
    """Inverse of :func:`quantize` (float32)."""
    q = np.asarray(q, np.float32)
    return q if scale is None else q * scale


def store(arrays: dict, name: str, x, dtype: str, *, axis=None) -> None:
    """Quantize ``x`` into ``arrays[name]`` (and ``arrays[name + '.scale']`` for float16)."""
    q, s = quantize(x, dtype, axis=axis)
    arrays[name] = q
    if s is not None:
        arrays[name + ".scale"] = np.atleast_1d(s)


def load(arrays: dict, name: str) -> np.ndarray:
    """Inverse of :func:`store` (float32)."""
    return dequantize(arrays[name], arrays.get(name + ".scale"))


def choose_components(eigvals, *, n_values: int, components=None, error_target=None) -> int:
    """Component count from eigenvalues (descending energies) of a centred data matrix.

    ``components`` caps the count; ``error_target`` (RMSE per value, data units) picks the
    smallest count whose residual ``sqrt(sum(dropped eigenvalues) / n_values)`` meets it.
    Components beyond the numerical rank (eigenvalue <= 1e-12 * largest) are never kept.
    """
    ev = np.clip(np.asarray(eigvals, np.float64), 0, None)
    rank = int(np.sum(ev > 1e-12 * ev[0])) if len(ev) and ev[0] > 0 else 0
    cap = rank if components is None else min(int(components), rank)
    if components is not None and int(components) > rank:
        log.info("requested %s components but the data has rank %d", components, rank)
    if error_target is None:
        return cap
    resid = np.sqrt(np.clip(ev.sum() - np.concatenate([[0.0], np.cumsum(ev)]), 0, None) / n_values)
    ok = np.flatnonzero(resid[: cap + 1] <= float(error_target))
    return int(ok[0]) if len(ok) else cap


_CONTROLLER = []
_LIMITED: dict = {}  # thread id -> the limit its enclosing blas_threads() set


@contextlib.contextmanager
def blas_threads(n=None):
    """Limit BLAS threads (default ``$BTFRIG_BLAS_THREADS`` or 1) for the enclosed block.

    The codecs do many small products (81 x 81 Gram matrices); on a shared 2-core machine
    a multi-threaded OpenBLAS spins and was measured 30-100x slower than one thread. The
    threadpoolctl controller is created once (a fresh ``threadpool_limits`` costs ~0.6 ms).
    """
    try:
        from threadpoolctl import ThreadpoolController  # noqa: PLC0415
    except ImportError:  # pragma: no cover - declared dependency
        yield
        return
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    n = int(n or os.environ.get("BTFRIG_BLAS_THREADS", 1))
    if _LIMITED.get(threading.get_ident()) == n:  # nested (a loop over 6561 slot decodes): already limited;
        yield                                     # each limit() costs ~0.3 ms, 8 s of an 81 x 81 export
        return
    with _CONTROLLER[0].limit(limits=n, user_api="blas"):
        prev = _LIMITED.get(threading.get_ident())
        _LIMITED[threading.get_ident()] = n
        try:
            yield
        finally:
            if prev is None:
                _LIMITED.pop(threading.get_ident(), None)
            else:
                _LIMITED[threading.get_ident()] = prev


def encode(source, *, method: str = "pvpca", view_dir=None, light_dir=None, **options) -> Encoded:
    """Encode a stack (or an array (V, L, H, W, 3) with its directions) with codec ``method``.

    Options are the codec's (``components``, ``error_target``, ``dtype``, ...; see each
    codec module). Returns an :class:`Encoded`.
    """
    if method not in METHODS:
        raise ValueError(f"unknown compression method {method!r} (one of {sorted(METHODS)})")
    src = as_source(source, view_dir=view_dir, light_dir=light_dir)
    with blas_threads():
        enc = METHODS[method]().encode(src, **options)
    enc.params.setdefault("view_dir", src.view_dir.tolist())
    enc.params.setdefault("light_dir", src.light_dir.tolist())
    return enc


def decoder(encoded: Encoded):
    """A decoder (``texture``, ``texels``) for an :class:`Encoded`."""
    if encoded.method not in METHODS:
        raise ValueError(f"unknown compression method {encoded.method!r}")
    return METHODS[encoded.method].Decoder(encoded)


def texel_index(texels, H: int, W: int) -> np.ndarray:
    t = np.asarray(texels, np.int64)
    if t.size and (t.min() < 0 or t.max() >= H * W):
        raise ValueError(f"texel index out of range [0, {H * W})")
    return t


def raw_nbytes(shape, itemsize: int = 2) -> int:
    """Bytes of the uncompressed stack (V, L, H, W) x RGB at ``itemsize`` bytes per value."""
    return int(math.prod(shape) * 3 * itemsize)


# the codec modules register themselves on import
from btfrig.compress import clusterpca, dfmf, fullpca, pvcluster, pvpca  # noqa: E402, F401
