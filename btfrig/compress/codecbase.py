"""The base every BTF codec imports: :class:`Encoded`, the codec and decoder protocols, storage helpers.

Every codec turns a normtexture stack (V view slots x L lights x H x W texels x RGB,
reflectance factor, linear; read through a :class:`~btfrig.compress.source.Source`) into an
:class:`Encoded` (named numpy arrays plus JSON parameters) and back through a decoder with two methods:

- ``texture(v, l) -> (H, W, 3) float32``: one reconstructed normtexture;
- ``texels(v, l, t) -> (N, 3) float32``: vectorized lookups of shot ``(v[i], l[i])``
  at flat texel index ``t[i] = row * W + col``.

A codec (:class:`Codec`) is a class with a ``name``, an ``encode(src, *, option=default, ...)``
method whose keyword-only parameters are exactly the options it takes, and a nested ``Decoder``
class. The registry that maps names to codecs is :data:`btfrig.compress.codecs.BTF_ENCODING_METHODS`.

This module imports no codec and nothing above ``btfrig.compress``: it is the bottom of the
codec modules, so the registry, which imports them all, cannot form a cycle.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Protocol

import numpy as np

from btfrig.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["Encoded", "Codec", "BTFDecoder", "quantize", "dequantize", "store", "load", "choose_components",
           "blas_threads", "texel_index", "raw_nbytes", "slot_textures"]

STORAGE_DTYPES = ("float16", "float32", "int8")


@dataclass
class Encoded:
    """A codec's output: arrays (numpy, any of float16/float32/float64/int32/uint16) and JSON params.

    ``shape`` is ``(V, L, H, W)``. ``sampling`` carries what the measurement adds to the slot
    labels (``params["view_dir"]``/``["light_dir"]``), each key optional: ``measured_view_dir``,
    ``measured_light_dir`` (V, L, 3) float64, the directions each shot was actually taken at
    (sample-local unit vectors), and ``pairs`` (P, 2) int64, the measured (view, light) slots of a
    pair list (docs/samplings.md). Codecs never read it.
    """

    method: str
    shape: tuple
    arrays: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    sampling: dict = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays.values()))


class BTFDecoder(Protocol):
    """What a codec's ``Decoder(encoded)`` returns: reconstructed shots of a ``(V, L, H, W)`` BTF."""

    shape: tuple

    def texture(self, v: int, l: int) -> np.ndarray:
        """Shot ``(v, l)``: (H, W, 3) float32."""

    def texels(self, v: Any, l: Any, t: Any) -> np.ndarray:
        """Shots ``(v[i], l[i])`` at flat texel indices ``t[i]``: (N, 3) float32."""


class Codec(Protocol):
    """A BTF codec class: ``name``, ``encode`` (its keyword-only parameters are its options), ``Decoder``.

    The members are read-only properties so that a plain class attribute, a method and a nested
    class satisfy them. ``encode`` is typed ``Callable[..., Encoded]`` because each codec takes its
    own options; :func:`btfrig.compress.codecs.encode` checks them against the signature first.
    """

    @property
    def name(self) -> str:
        """The method name, the codec's key in the registry and the ``method`` of what it encodes."""

    @property
    def encode(self) -> Callable[..., Encoded]:
        """``encode(src, *, option=default, ...) -> Encoded`` of a :class:`~btfrig.compress.source.Source`."""

    @property
    def Decoder(self) -> Callable[[Encoded], BTFDecoder]:  # noqa: N802 - the nested class of each codec
        """``Decoder(encoded)``: the reconstruction of what ``encode`` returned."""


def quantize(x, dtype: str, *, axis=None):
    """Store ``x`` as ``dtype`` without float16 overflow: returns ``(q, scale)``.

    For float16 the values are divided by a float32 ``scale`` (the max magnitude over
    ``axis``, kept as a broadcastable array) so ``|q| <= 1``; any finite float32 input
    survives. "int8" rounds ``127 * x / scale`` (for weights, whose error is small next
    to the codec's). For float32 ``scale`` is None.
    """
    if dtype not in STORAGE_DTYPES:
        raise ConfigError(f"storage dtype must be one of {STORAGE_DTYPES}, not {dtype!r}")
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


_CONTROLLER: list[Any] = []
_LIMITED: dict[int, int] = {}  # thread id -> the limit its enclosing blas_threads() set


@contextlib.contextmanager
def blas_threads(n=None) -> Iterator[None]:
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
    me = threading.get_ident()
    if _LIMITED.get(me) == n:  # nested (a loop over 6561 slot decodes): already limited;
        yield                  # each limit() costs ~0.3 ms, 8 s of an 81 x 81 export
        return
    with _CONTROLLER[0].limit(limits=n, user_api="blas"):
        prev = _LIMITED.get(me)
        _LIMITED[me] = n
        try:
            yield
        finally:
            if prev is None:
                _LIMITED.pop(me, None)
            else:
                _LIMITED[me] = prev


def slot_textures(dec, v: int) -> np.ndarray:
    """Every light of view slot ``v`` decoded: (L, H, W, 3) float32.

    Uses the decoder's own ``view_slot(v)`` where it has one (one product per slot instead of
    one per shot: per-view PCA decodes a slot 10-50x faster so), else stacks ``texture(v, l)``.
    """
    fn = getattr(dec, "view_slot", None)
    if fn is not None:
        return np.asarray(fn(int(v)), np.float32)
    return np.stack([np.asarray(dec.texture(int(v), l), np.float32) for l in range(dec.shape[1])])


def texel_index(texels, H: int, W: int) -> np.ndarray:
    t = np.asarray(texels, np.int64)
    if t.size and (t.min() < 0 or t.max() >= H * W):
        raise ValueError(f"texel index out of range [0, {H * W})")
    return t


def raw_nbytes(shape, itemsize: int = 2) -> int:
    """Bytes of the uncompressed stack (V, L, H, W) x RGB at ``itemsize`` bytes per value."""
    return int(math.prod(shape) * 3 * itemsize)
