"""Streamed ``.btfz`` writing: a codec's arrays go to the file as they are computed (docs/btf-format.md).

:func:`compress_to_btf` encodes a stack straight into a native BTF file. A codec with an
``encode_into(src, sink, **options)`` method (per-view PCA) hands its arrays to a
:class:`BTFStreamWriter` view slot by view slot, so the peak memory is one slot's working set
whatever the number of view slots; any other codec is encoded in memory and written by
:func:`~btfrig.compress.btffile.write_btf`.

The file is the one :func:`~btfrig.compress.btffile.write_btf` writes (same magic, version and
layout; any reader of it reads this one). The header comes first but holds the offsets and
checksums of arrays that are only known at the end, so the writer reserves the longest header
those arrays can need (every number at its widest, every checksum at its 64 characters), writes
the arrays behind it as they come (hashing them block by block), and at the end writes the real
header padded with spaces (JSON allows trailing whitespace; the header checksum covers them).

Crash contract: everything is written to ``.NAME.tmp-PID`` beside the output, fsynced and renamed
over ``path`` only when complete (:func:`btfrig.fileio.atomic_write`); an exception or a kill on
the way leaves ``path`` as it was (the previous file, or none) and no temporary behind an
exception (one behind a kill is removed by :func:`btfrig.fileio.clean_stale_temporaries`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from btfrig.compress.btffile import (_DTYPES, _PREFIX, FORMAT, MAGIC, VERSION, WRITE_BLOCK, _align, _bytes_view, _le,
                                     _meta_from_attrs, _sampling_arrays, write_btf)
from btfrig.compress.codecbase import Encoded, blas_threads
from btfrig.compress.codecs import DecodedSource, as_source, check_options, encode, validate_method
from btfrig.compress.missing import FIELD as MISSING_FIELD
from btfrig.fileio import atomic_write

log = logging.getLogger(__name__)

__all__ = ["BTFStreamWriter", "compress_to_btf", "pvpca_slots_to_btf"]

_WIDEST = 2**63 - 1  # a placeholder at least as wide (in JSON digits) as any offset, size or dimension


class _Array:
    """One array of the file being written: its declared dtype and shape, its place, its running hash."""

    def __init__(self, name: str, dtype: str, shape: tuple):
        if dtype not in _DTYPES:
            raise ValueError(f"array {name!r}: unsupported dtype {dtype!r}")
        if any(s is None for s in shape[1:]) and shape[0] is None:
            raise ValueError(f"array {name!r}: only one dimension may be unknown")
        self.name, self.dtype, self.shape = name, np.dtype(dtype).newbyteorder("<"), tuple(shape)
        self.fixed = all(s is not None for s in shape)
        self.rows = 0  # rows (along axis 0) written so far
        self.offset: int | None = None
        self.nbytes = 0
        self.hash = hashlib.sha256()
        self.held: np.ndarray | None = None  # an array of unknown shape given whole, written at the end

    def entry(self) -> dict:
        shape = list(self.shape) if self.held is None else list(self.held.shape)
        if not self.fixed and self.held is None:
            shape[0] = self.rows
        return {"name": self.name, "dtype": self.dtype.name, "shape": [int(s) for s in shape],
                "nbytes": self.nbytes, "sha256": self.hash.hexdigest(), "offset": self.offset}

    def widest_entry(self) -> dict:
        return {"name": self.name, "dtype": self.dtype.name, "shape": [_WIDEST] * len(self.shape),
                "nbytes": _WIDEST, "sha256": "0" * 64, "offset": _WIDEST}


class BTFStreamWriter:
    """Write one ``.btfz`` file whose arrays arrive piece by piece (the sink of a codec's ``encode_into``).

    Use as a context manager: the file appears at ``path`` when the block ends without an
    exception, complete and fsynced; an exception leaves ``path`` untouched.

    Parameters
    ----------
    path : path-like
        The output file.
    method : str
        The codec (``method`` of the header).
    shape : (V, L, H, W)
    params : dict
        What every file of ``encode`` carries besides the codec's own parameters: ``view_dir``,
        ``light_dir`` (lists of sample-local unit vectors) and ``missing_slots``.
    sampling : dict
        ``Encoded.sampling`` (measured directions, pair list), written as the file's own arrays.
    meta : dict
        The header's metadata (units, colour space, provenance), as for ``write_btf``.

    Notes
    -----
    The codec calls, in this order: :meth:`begin` once (its parameters and every array it will
    give: name -> (dtype, shape), a shape whose first dimension is ``None`` grows); then
    :meth:`write` (rows along axis 0, in order) for the arrays it streams and :meth:`put` for the
    others. Arrays of known shape are laid out behind the header in the order declared; one
    growing array may be streamed (it follows them); the other growing arrays are given whole by
    :meth:`put` and written at the end (keep them small: they are held in memory until then).
    """

    def __init__(self, path, *, method: str, shape, params: dict, sampling: dict | None = None,
                 meta: dict | None = None):
        self.path = Path(path)
        self.method, self.shape = method, tuple(int(s) for s in shape)
        self._base_params = dict(params)
        self._sampling = dict(sampling or {})
        self._meta = json.loads(json.dumps(meta or {}))
        self._meta.setdefault("units", "reflectance factor")
        self._meta.setdefault("colour_space", "linear sRGB (D65)")
        self._arrays: dict[str, _Array] = {}
        self._streaming: _Array | None = None
        self._stream_end = 0
        self._ctx: Any = None
        self._f: Any = None
        self._header: dict | None = None
        self._reserve = 0

    # -- context ---------------------------------------------------------------------------------
    def __enter__(self) -> "BTFStreamWriter":
        self._ctx = atomic_write(self.path, "wb")
        self._f = self._ctx.__enter__()
        return self

    def __exit__(self, et, ev, tb):
        if et is None:
            try:
                self._finish()
            except BaseException as exc:  # noqa: BLE001 - the temporary goes, then the error propagates
                self._ctx.__exit__(type(exc), exc, exc.__traceback__)
                raise
        return self._ctx.__exit__(et, ev, tb)

    # -- what the codec calls ----------------------------------------------------------------------
    def begin(self, codec_params: dict, arrays: dict[str, tuple[str, tuple]]) -> None:
        """The codec's parameters and the arrays it will give (name -> (dtype, shape)); lays out the file."""
        if self._header is not None:
            raise RuntimeError("begin() called twice")
        from btfrig._version import __version__  # noqa: PLC0415

        params = {**dict(codec_params), **{k: v for k, v in self._base_params.items() if k not in codec_params}}
        sampling = {"frame": "sample-local (btfrig.frames)", "view_dir": params.pop("view_dir", None),
                    "light_dir": params.pop("light_dir", None)}
        extra = _sampling_arrays(Encoded(self.method, self.shape, sampling=self._sampling), sampling)
        missing = params.pop(MISSING_FIELD, None)
        for name, (dtype, shp) in arrays.items():
            self._arrays[name] = _Array(name, dtype, tuple(shp))
        for name, a in extra.items():
            self._arrays[name] = _Array(name, a.dtype.name, a.shape)
        self._header = {"format": FORMAT, "version": VERSION, "method": self.method, "shape": list(self.shape),
                        "params": params, "sampling": sampling, "software": {"btfrig": __version__},
                        **self._meta, "arrays": [a.widest_entry() for a in self._arrays.values()]}
        if missing is not None:
            self._header[MISSING_FIELD] = missing
        self._header["file_size"] = _WIDEST
        self._reserve = len(json.dumps(self._header, separators=(",", ":")).encode())
        off = _align(_PREFIX.size + self._reserve)
        for a in self._arrays.values():
            if a.fixed:
                a.offset = off
                off = _align(off + math.prod(a.shape) * a.dtype.itemsize)
        self._stream_end = off
        for name, a in extra.items():
            self.write(name, a)

    def write(self, name: str, rows) -> None:
        """Append ``rows`` (along axis 0) to array ``name``: a fixed-shape array or the one streamed array."""
        a = self._array(name)
        x = _le(rows, f"{self.path}: array {name!r}")
        if x.dtype != a.dtype:  # never a silent cast (float32 to float16 would overflow unscaled values)
            raise ValueError(f"{self.path}: array {name!r}: rows of {x.dtype.name}, declared {a.dtype.name}")
        if x.ndim != len(a.shape) or any(s is not None and s != t for s, t in zip(a.shape[1:], x.shape[1:])):
            raise ValueError(f"{self.path}: array {name!r}: rows of shape {x.shape[1:]}, declared {a.shape[1:]}")
        if a.fixed:
            if a.rows + len(x) > a.shape[0]:
                raise ValueError(f"{self.path}: array {name!r}: more than its {a.shape[0]} rows")
        elif self._streaming is not a:
            if a.shape[0] is not None:
                raise ValueError(f"{self.path}: array {name!r} grows along axis 1, not 0: give it whole with put()")
            if self._streaming is not None or a.held is not None:
                raise ValueError(f"{self.path}: array {name!r}: a second growing array cannot stream "
                                 f"({self._streaming.name if self._streaming else name!r} does); use put()")
            self._streaming, a.offset = a, self._stream_end
        b = _bytes_view(x)
        assert a.offset is not None  # laid out by begin() (fixed) or just above (the streamed array)
        self._f.seek(a.offset + a.nbytes)
        for i in range(0, len(b), WRITE_BLOCK):
            self._f.write(b[i:i + WRITE_BLOCK])
            a.hash.update(b[i:i + WRITE_BLOCK])
        a.nbytes += len(b)
        a.rows += len(x)

    def put(self, name: str, array) -> None:
        """Give array ``name`` whole (a fixed-shape array is written now, a growing one at the end)."""
        a = self._array(name)
        if a.rows or a.held is not None:
            raise ValueError(f"{self.path}: array {name!r} was already given")
        x = _le(array, f"{self.path}: array {name!r}")
        if x.dtype != a.dtype:
            raise ValueError(f"{self.path}: array {name!r} is {x.dtype.name}, declared {a.dtype.name}")
        if a.fixed:
            if x.shape != a.shape:
                raise ValueError(f"{self.path}: array {name!r} has shape {x.shape}, declared {a.shape}")
            self.write(name, x)
            return
        if x.ndim != len(a.shape) or any(s is not None and s != t for s, t in zip(a.shape, x.shape)):
            raise ValueError(f"{self.path}: array {name!r} has shape {x.shape}, declared {a.shape}")
        a.held = x

    def _array(self, name: str) -> _Array:
        if self._header is None:
            raise RuntimeError("begin() must come first")
        if name not in self._arrays:
            raise KeyError(f"{self.path}: array {name!r} was not declared in begin()")
        return self._arrays[name]

    # -- the end -----------------------------------------------------------------------------------
    def _finish(self) -> None:
        if self._header is None:
            raise RuntimeError(f"{self.path}: nothing was written (begin() never called)")
        off = _align(self._stream_end + (self._streaming.nbytes if self._streaming else 0))
        for a in self._arrays.values():
            if a.fixed and a.rows != a.shape[0]:
                raise ValueError(f"{self.path}: array {a.name!r} has {a.rows} of its {a.shape[0]} rows")
            if not a.fixed and a is not self._streaming:
                if a.held is None:
                    raise ValueError(f"{self.path}: array {a.name!r} was never given")
                a.offset = off
                b = _bytes_view(a.held)
                self._f.seek(off)
                self._f.write(b)
                a.hash.update(b)
                a.nbytes = len(b)
                off = _align(off + len(b))
        table = [a.entry() for a in self._arrays.values()]
        end = max((e["offset"] + e["nbytes"] for e in table), default=_PREFIX.size + self._reserve)
        self._header["arrays"] = table
        self._header["file_size"] = end
        hbytes = json.dumps(self._header, separators=(",", ":")).encode()
        if len(hbytes) > self._reserve:  # cannot happen: every placeholder is at least as wide
            raise RuntimeError(f"{self.path}: header of {len(hbytes)} bytes exceeds its reserve {self._reserve}")
        hbytes += b" " * (self._reserve - len(hbytes))
        self._f.truncate(end)  # the gaps are holes (zeros); nothing lies beyond the last array
        self._f.seek(0)
        self._f.write(_PREFIX.pack(MAGIC, len(hbytes), hashlib.sha256(hbytes).digest()))
        self._f.write(hbytes)
        log.info("wrote %s (%s, %d bytes, streamed)", self.path, self.method, end)


#: Stacks of at least this many bytes in float16 are encoded streamed (:class:`BTFStreamWriter`); smaller ones in
#: memory (the same arrays; the file only lacks the streamed header's padding).
STREAM_FROM_BYTES = 64 * 2**20


def _in_memory(src) -> bool:
    """Whether ``src`` is small enough to encode in memory (:data:`STREAM_FROM_BYTES`): the streamed
    header's reserve (the widest offsets and sizes) would outweigh a tiny file's arrays."""
    return src.V * src.L * src.H * src.W * 3 * 2 < STREAM_FROM_BYTES


def _file_params(src) -> dict:
    """The parameters every streamed file of ``src`` carries: its missing slots (refusing a view slot
    with nothing measured, before any file is opened; a decoded file's codec keeps its own) and the
    slots' nominal directions."""
    missing = src.missing_slots()
    params: dict = {}
    if not isinstance(src, DecodedSource):
        params[MISSING_FIELD] = missing.to_json()
    params.update(view_dir=src.view_dir.tolist(), light_dir=src.light_dir.tolist())
    return params


def compress_to_btf(source, path, *, method: str = "pvpca", attrs: dict | None = None, meta: dict | None = None,
                    **options) -> Path:
    """Encode ``source`` (a stack or :class:`~btfrig.compress.source.Source`) with ``method`` into ``path``.

    The file equals ``save_btf(encode(source, method=method, **options), path, attrs=attrs)``
    (arrays bit for bit); a codec with ``encode_into`` (``pvpca``) streams it, holding one view
    slot's working set at a time (module docstring). ``attrs`` are the stack's attributes, as for
    :func:`~btfrig.compress.btffile.save_btf`; ``meta`` replaces them when given. Returns ``path``.

    Raises
    ------
    ConfigError
        An unknown method or option (before any data is read or any file is opened).
    """
    cls = validate_method(method)
    check_options(method, options)
    meta = meta if meta is not None else _meta_from_attrs(attrs or {})
    src = as_source(source)
    codec = cls()
    if not hasattr(codec, "encode_into") or _in_memory(src):
        return write_btf(path, encode(src, method=method, **options), meta=meta)
    params = _file_params(src)
    with BTFStreamWriter(path, method=method, shape=(src.V, src.L, src.H, src.W), params=params,
                         sampling=getattr(src, "sampling", {}), meta=meta) as sink, blas_threads():
        codec.encode_into(src, sink, **options)
    return Path(path)


def pvpca_slots_to_btf(path, stack, slots, *, components: int, transform: str = "linear",
                       dtype: str = "float16") -> Path:
    """The ``pvpca`` file of ``stack`` from per-slot PCA results computed elsewhere, streamed.

    ``slots`` yields ``(mean (D,), comps (c, D), weights (L, c))`` per view slot in order, as
    :func:`~btfrig.compress.pvpca.slot_pca` returns them (the Dask batch's workers compute them).
    The file equals :func:`compress_to_btf`'s of the same stack and options (arrays bit for bit):
    the same parameters (nominal directions, missing slots), measured directions and metadata.
    Each slot is written as it arrives, so the memory held is one slot's factors plus the weights
    and scales (V x L x c values); a stack under :data:`STREAM_FROM_BYTES` is packed in memory,
    as :func:`compress_to_btf` does.
    """
    from btfrig.compress.pvpca import pack_slots, stream_slots

    src = as_source(stack)
    shape = (src.V, src.L, src.H, src.W)
    params = _file_params(src)
    sampling = dict(getattr(src, "sampling", {}))
    meta = _meta_from_attrs(dict(stack.attrs))
    if _in_memory(src):
        enc = pack_slots(shape, slots, dtype=dtype, transform=transform, components=components)
        enc.params.update(params)
        enc.sampling.update(sampling)
        return write_btf(path, enc, meta=meta)
    with BTFStreamWriter(path, method="pvpca", shape=shape, params=params, sampling=sampling, meta=meta) as sink:
        stream_slots(sink, shape, slots, dtype=dtype, transform=transform, components=components)
    return Path(path)
