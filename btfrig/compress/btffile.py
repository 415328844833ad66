"""The native BTF file (``.btfz``): one self-describing binary file; see docs/btf-format.md.

Layout: an 8-byte magic, the header length (uint64 LE), the SHA-256 of the header, a
UTF-8 JSON header, then the codec's arrays (little-endian, 64-byte aligned), each
listed in the header with dtype, shape, offset, byte count and SHA-256.

Reading never trusts the header: the header length is bounded by the file size,
every array's offset and size are checked against the file before anything is
allocated, arrays may not overlap, and every checksum is verified. A damaged file
raises :class:`BTFFileError` (a ``ValueError``) with one line naming the file.

Large files (docs/btf-format.md, "Large files"): :func:`read_btf` memory-maps the large arrays of
a file over :data:`LAZY_FILE_BYTES` instead of reading them (their place in the file is checked,
their checksums are :func:`verify_btf`'s); :mod:`~btfrig.compress.btfstream` writes the same
layout one view slot at a time.

Missing slots (:mod:`~btfrig.compress.missing`) are the optional header field ``missing_slots``
(its own ``version``; the file's ``version`` is unchanged): a file without it, written before btfrig
recorded them, reads as having none.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import struct
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from btfrig.compress.codecbase import Encoded
from btfrig.compress.codecs import decoder
from btfrig.compress.missing import FIELD as MISSING_FIELD
from btfrig.compress.missing import MissingSlots
from btfrig.errors import FileFormatError, MissingInputError
from btfrig.fileio import atomic_write

if TYPE_CHECKING:
    from btfrig.compress.evaluate import BTF

log = logging.getLogger(__name__)

__all__ = ["MAGIC", "BTFFileError", "MissingFileError", "write_btf", "save_btf", "read_btf", "verify_btf", "open_btf",
           "FORMAT", "VERSION", "SAMPLING_ARRAYS"]

MAGIC = b"BTFRIG\x00\x01"
FORMAT = "btfrig-btf"
VERSION = 1
_PREFIX = struct.Struct("<8sQ32s")  # magic, header length, sha256(header)
_ALIGN = 64
MAX_HEADER = 64 * 2**20
WRITE_BLOCK = 64 * 2**20  # bytes per write() and per hash update of a large array
#: :func:`read_btf` with ``lazy=None`` maps the arrays of files larger than this instead of reading them
LAZY_FILE_BYTES = 2**30
#: in a lazily read file, arrays of at least this many bytes are memory-mapped (not read, not hashed at open)
LAZY_ARRAY_BYTES = 16 * 2**20
_DTYPES = {"float16", "float32", "float64", "int8", "uint8", "uint16", "int32", "int64"}


class BTFFileError(FileFormatError):
    """A BTF file is damaged, truncated or not a BTF file (message: one line naming the file)."""


class MissingFileError(BTFFileError, MissingInputError):
    """The BTF file does not exist."""


def _meta_from_attrs(attrs: dict) -> dict:
    """Everything the stack recorded (provenance, postprocess calibration summary, units...)
    except its own format tags, which must not shadow the BTF header's."""
    skip = ("format", "version", "complete", "arrays", "params", "sampling", "method", "shape", "file_size",
            "software", MISSING_FIELD, "pairs")
    return {k: v for k, v in attrs.items() if k not in skip}


def write_btf(path, encoded: Encoded, *, meta: dict | None = None) -> Path:
    """Write ``encoded`` (with ``meta``: colour space, units, pixels_per_mm, provenance) atomically.

    The sampling (``view_dir``, ``light_dir``: sample-local unit vectors) comes from
    ``encoded.params``. Returns the path.
    """
    from btfrig._version import __version__  # noqa: PLC0415

    path = Path(path)
    params = dict(encoded.params)
    sampling = {"frame": "sample-local (btfrig.frames)", "view_dir": params.pop("view_dir", None),
                "light_dir": params.pop("light_dir", None)}
    extra = _sampling_arrays(encoded, sampling)
    meta = json.loads(json.dumps(meta or {}))
    meta.setdefault("units", "reflectance factor")
    meta.setdefault("colour_space", "linear sRGB (D65)")
    table, blobs = [], []
    for name, arr in {**encoded.arrays, **extra}.items():
        a = _le(arr, f"{path}: array {name!r}")
        b = _bytes_view(a)  # the array's own memory: no serialised copy (an 8 GB file is not held twice)
        table.append({"name": name, "dtype": a.dtype.name, "shape": list(a.shape), "nbytes": len(b),
                      "sha256": hashlib.sha256(b).hexdigest()})
        blobs.append(b)
    header = {"format": FORMAT, "version": VERSION, "method": encoded.method,
              "shape": [int(s) for s in encoded.shape], "params": params, "sampling": sampling,
              "software": {"btfrig": __version__}, **meta, "arrays": table}
    missing = params.pop(MISSING_FIELD, None)
    if missing is not None:  # its own field, beside (not inside) the codec's params and the sampling
        header[MISSING_FIELD] = missing

    # offsets depend on the header length, which depends on the offsets: iterate to a fixed point
    hlen = 0
    for _ in range(10):
        off = _align(_PREFIX.size + hlen)
        for entry in table:
            entry["offset"] = off
            off = _align(off + entry["nbytes"])
        header["file_size"] = table[-1]["offset"] + table[-1]["nbytes"] if table else _PREFIX.size + hlen
        hbytes = json.dumps(header, separators=(",", ":")).encode()
        if len(hbytes) == hlen:
            break
        hlen = len(hbytes)
    with atomic_write(path, "wb") as f:
        f.write(_PREFIX.pack(MAGIC, len(hbytes), hashlib.sha256(hbytes).digest()))
        f.write(hbytes)
        for entry, b in zip(table, blobs):
            f.write(b"\0" * (entry["offset"] - f.tell()))
            for i in range(0, len(b), WRITE_BLOCK):
                f.write(b[i:i + WRITE_BLOCK])
    log.info("wrote %s (%s, %d bytes)", path, encoded.method, header["file_size"])
    return path


def _le(arr, what: str) -> np.ndarray:
    """``arr`` as a C-contiguous little-endian array of a storable dtype (no copy when it already is)."""
    a = np.ascontiguousarray(arr)
    if a.dtype.name not in _DTYPES:
        raise ValueError(f"{what} has unsupported dtype {a.dtype}")
    return a.astype(a.dtype.newbyteorder("<"), copy=False)


def _bytes_view(a: np.ndarray) -> memoryview:
    """The bytes of a C-contiguous array, as a flat memoryview of its own buffer."""
    return a.reshape(-1).view(np.uint8).data if a.size else memoryview(b"")


#: Arrays of the file's own (not the codec's): the measured directions and the pair list.
SAMPLING_ARRAYS = {"measured_view_dir": "sampling/measured_view_dir",
                   "measured_light_dir": "sampling/measured_light_dir", "pairs": "sampling/pairs"}


def _sampling_arrays(encoded: Encoded, sampling: dict) -> dict:
    """The arrays of ``encoded.sampling`` by their file names, and their entries in the header's
    ``sampling`` (``measured``, ``pairs``: each with its own ``version``, absent when not known)."""
    V, L = encoded.shape[:2]
    s = encoded.sampling or {}
    out: dict[str, np.ndarray] = {}
    mv, ml = s.get("measured_view_dir"), s.get("measured_light_dir")
    if mv is not None and ml is not None:
        for key, a in (("measured_view_dir", mv), ("measured_light_dir", ml)):
            a = np.asarray(a, np.float64)
            if a.shape != (V, L, 3) or not np.all(np.isfinite(a)):
                raise ValueError(f"sampling {key}: expected finite (V, L, 3) = ({V}, {L}, 3), got {a.shape}")
            out[SAMPLING_ARRAYS[key]] = a.astype(np.float32)
        sampling["measured"] = {"version": 1, "view_dir": SAMPLING_ARRAYS["measured_view_dir"],
                                "light_dir": SAMPLING_ARRAYS["measured_light_dir"]}
    if s.get("pairs") is not None:
        out[SAMPLING_ARRAYS["pairs"]] = np.asarray(s["pairs"], np.int32).reshape(-1, 2)
        sampling["pairs"] = {"version": 1, "array": SAMPLING_ARRAYS["pairs"]}
    return out


def _read_sampling_arrays(name, sampling: dict, arrays: dict, V: int, L: int) -> dict:
    """``Encoded.sampling`` from a file's header and arrays (old files: empty); removes the arrays
    from ``arrays`` (the codec's)."""
    out: dict[str, np.ndarray] = {}
    for an in SAMPLING_ARRAYS.values():
        if an in arrays and not any(isinstance(e, dict) and an in e.values() for e in sampling.values()):
            _fail(name, f"array {an!r} is not named by the header's sampling section")
    m = sampling.get("measured")
    if m is not None:
        if not (isinstance(m, dict) and m.get("version") == 1):
            _fail(name, f"sampling.measured: unsupported entry {str(m)[:80]!r} (this reader knows version 1)")
        for key, what in (("measured_view_dir", "view_dir"), ("measured_light_dir", "light_dir")):
            got = arrays.pop(m.get(what), None) if isinstance(m.get(what), str) else None
            if got is None or got.shape != (V, L, 3):
                _fail(name, f"sampling.measured.{what}: needs a ({V}, {L}, 3) array")
            d = np.asarray(got, np.float64)
            n = np.linalg.norm(d, axis=-1)
            if not np.all(np.abs(n - 1) < 1e-3):
                _fail(name, f"sampling.measured.{what} must hold unit 3-vectors")
            out[key] = d / n[..., None]
    p = sampling.get("pairs")
    if p is not None:
        if not (isinstance(p, dict) and p.get("version") == 1 and isinstance(p.get("array"), str)):
            _fail(name, f"sampling.pairs: unsupported entry {str(p)[:80]!r} (this reader knows version 1)")
        got = arrays.pop(p["array"], None)
        if got is None or got.ndim != 2 or got.shape[1] != 2 or len(got) == 0 or got.dtype.kind != "i":
            _fail(name, "sampling.pairs: needs a non-empty (P, 2) integer array")
        pa = np.asarray(got, np.int64)
        if pa.min() < 0 or pa[:, 0].max() >= V or pa[:, 1].max() >= L:
            _fail(name, f"sampling.pairs: a pair outside the {V} x {L} slots")
        if len(np.unique(pa, axis=0)) != len(pa):
            _fail(name, "sampling.pairs: a pair is listed twice")
        out["pairs"] = pa
    return out


def save_btf(encoded: Encoded, path, *, attrs: dict | None = None) -> Path:
    """:func:`write_btf` with the stack's attributes (``NormtextureStack.attrs``) as metadata.

    Keeps colour space, units, pixels_per_mm, size_mm, material, provenance (run, rig config
    fingerprint, software) and the postprocess summary (calibration results) as the stack
    recorded them.
    """
    return write_btf(path, encoded, meta=_meta_from_attrs(attrs or {}))


def _align(n: int) -> int:
    return (n + _ALIGN - 1) // _ALIGN * _ALIGN


def read_btf(path, *, lazy: bool | None = None) -> tuple[Encoded, dict]:
    """Read and verify a native BTF file; returns ``(encoded, header)``.

    Parameters
    ----------
    lazy : bool or None
        ``False``: read every array and verify its checksum and values. ``True``: memory-map each
        array of at least :data:`LAZY_ARRAY_BYTES` (read-only ``numpy.memmap``; a decoder then reads
        only the view slots and texels it is asked for) and check only its place in the file (offset,
        size, overlaps, padding); the smaller arrays are read and verified as with ``False``.
        :func:`verify_btf` checks the mapped arrays' checksums in blocks. ``None`` (default): lazy
        for files larger than :data:`LAZY_FILE_BYTES`.
    """
    path = Path(path)
    try:
        size = os.path.getsize(path)
        if lazy is None:
            lazy = size > LAZY_FILE_BYTES
        with open(path, "rb") as f:
            return _read(f, size, str(path), mapped=path if lazy else None)
    except BTFFileError:
        raise
    except OSError as exc:
        raise BTFFileError(f"{path}: cannot read ({exc.strerror or exc})") from None


def _fail(name, msg):
    raise BTFFileError(f"{name}: {msg}")


def verify_btf(path) -> dict:
    """Read a native BTF file through, block by block, and verify every array's checksum and values.

    What :func:`read_btf` with ``lazy=True`` leaves unchecked, in constant memory (one block of
    :data:`WRITE_BLOCK` bytes at a time). Returns the header; raises :class:`BTFFileError`.
    """
    path = Path(path)
    _, header = read_btf(path, lazy=True)  # the header, the layout and the small arrays
    try:
        with open(path, "rb") as f:
            for e in header["arrays"]:
                h, dt = hashlib.sha256(), np.dtype(e["dtype"]).newbyteorder("<")
                f.seek(e["offset"])
                left = e["nbytes"]
                while left:
                    b = f.read(min(left, WRITE_BLOCK // dt.itemsize * dt.itemsize))
                    if not b:
                        _fail(path, f"array {e['name']!r} is truncated")
                    h.update(b)
                    left -= len(b)
                    if dt.kind == "f" and not np.all(np.isfinite(np.frombuffer(b, dt))):
                        _fail(path, f"array {e['name']!r} holds non-finite values (damaged data)")
                if h.hexdigest() != e["sha256"]:
                    _fail(path, f"array {e['name']!r} checksum mismatch (damaged data)")
    except OSError as exc:
        raise BTFFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return header


def _read(f: io.BufferedReader, size: int, name: str, *, mapped: Path | None = None):
    if size < _PREFIX.size:
        _fail(name, f"truncated: {size} bytes, shorter than the {_PREFIX.size}-byte prefix")
    magic, hlen, hsha = _PREFIX.unpack(f.read(_PREFIX.size))
    if magic != MAGIC:
        _fail(name, "not a btfrig BTF file (bad magic)")
    if hlen > min(size - _PREFIX.size, MAX_HEADER):
        _fail(name, f"header length {hlen} exceeds the file ({size} bytes) - truncated or damaged")
    hbytes = f.read(hlen)
    if hashlib.sha256(hbytes).digest() != hsha:
        _fail(name, "header checksum mismatch (damaged header)")
    try:
        header = json.loads(hbytes)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        _fail(name, f"header is not valid JSON ({exc})")
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        _fail(name, f"not a btfrig BTF file (format={header.get('format') if isinstance(header, dict) else None!r})")
    if header.get("version") != VERSION:
        _fail(name, f"unsupported version {header.get('version')!r} (this reader knows {VERSION})")
    if header.get("file_size") != size:
        _fail(name, f"file has {size} bytes, header says {header.get('file_size')} - truncated or extended")
    shape = header.get("shape")
    if not (isinstance(shape, list) and len(shape) == 4 and all(isinstance(s, int) and 0 < s < 2**31 for s in shape)):
        _fail(name, f"bad shape {shape!r} in header")
    # every codec stores at least one byte per texel (a mean, labels or factors): a texture the
    # file cannot hold is a damaged header, refused before a decoder allocates it
    if shape[2] * shape[3] > size:
        _fail(name, f"shape {shape} claims {shape[2] * shape[3]} texels, more than a {size}-byte file can hold")
    table = header.get("arrays")
    if not isinstance(table, list):
        _fail(name, "header has no array table")
    spans = []
    for e in table:
        _check_entry(name, e, size)
        spans.append((e["offset"], e["offset"] + e["nbytes"], e["name"]))
    spans.sort()
    if spans and spans[0][0] < _PREFIX.size + hlen:
        _fail(name, f"array {spans[0][2]!r} overlaps the header")
    for (a0, a1, an), (b0, b1, bn) in zip(spans, spans[1:]):
        if b0 < a1:
            _fail(name, f"arrays {an!r} and {bn!r} overlap")
    # the alignment padding is written as zeros and covered by no checksum: check it is still zeros
    ends = [_PREFIX.size + hlen] + [a1 for _, a1, _ in spans]
    for end, (b0, _, bn) in zip(ends, spans):
        if b0 - end > _ALIGN:
            _fail(name, f"{b0 - end} bytes of padding before array {bn!r} (at most {_ALIGN - 1} are written)")
        f.seek(end)
        if f.read(b0 - end).strip(b"\0"):
            _fail(name, f"the padding before array {bn!r} is not zeros (damaged file)")
    arrays: dict[str, np.ndarray] = {}
    for e in table:
        if mapped is not None and e["nbytes"] >= LAZY_ARRAY_BYTES:
            # bounds were checked above; the checksum and values are verify_btf's (lazy: not read here)
            arrays[e["name"]] = np.memmap(mapped, dtype=np.dtype(e["dtype"]).newbyteorder("<"), mode="r",
                                          offset=e["offset"], shape=tuple(e["shape"]))
            continue
        f.seek(e["offset"])
        b = f.read(e["nbytes"])
        if len(b) != e["nbytes"]:
            _fail(name, f"array {e['name']!r} is truncated")
        if hashlib.sha256(b).hexdigest() != e["sha256"]:
            _fail(name, f"array {e['name']!r} checksum mismatch (damaged data)")
        a = np.frombuffer(b, dtype=np.dtype(e["dtype"]).newbyteorder("<")).reshape(e["shape"])
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            _fail(name, f"array {e['name']!r} holds non-finite values (damaged data)")
        arrays[e["name"]] = a
    sampling, params = header.get("sampling") or {}, header.get("params") or {}
    if not (isinstance(sampling, dict) and isinstance(params, dict)):
        _fail(name, "header fields 'sampling' and 'params' must be objects")
    params = dict(params)
    V, L = shape[:2]
    for key, n in (("view_dir", V), ("light_dir", L)):
        try:
            d = np.asarray(sampling.get(key), np.float64)
        except (TypeError, ValueError):
            d = np.zeros(0)
        if d.shape != (n, 3) or not np.all(np.abs(d) <= 2):  # also refuses NaN
            _fail(name, f"sampling.{key} must be {n} unit 3-vectors")
        if not np.all(np.abs(np.linalg.norm(d, axis=1) - 1) < 1e-3):
            _fail(name, f"sampling.{key} must be {n} unit 3-vectors (lengths differ from 1)")
        params[key] = d.tolist()
    if header.get(MISSING_FIELD) is not None:
        try:
            MissingSlots.from_json(header[MISSING_FIELD], shape, name)
        except FileFormatError as exc:
            raise BTFFileError(str(exc)) from None
        params[MISSING_FIELD] = header[MISSING_FIELD]
    extra = _read_sampling_arrays(name, sampling, arrays, V, L)
    enc = Encoded(str(header.get("method")), tuple(shape), arrays, params, extra)
    try:
        decoder(enc)  # shape consistency of the codec's arrays
    except BTFFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - any inconsistency in a damaged file is one clear error
        _fail(name, f"inconsistent {header.get('method')!r} data ({type(exc).__name__}: {exc})")
    return enc, header


def _check_entry(name, e, size):
    if not isinstance(e, dict) or not isinstance(e.get("name"), str):
        _fail(name, f"bad array entry {str(e)[:80]!r}")
    an = e["name"]
    if not isinstance(e.get("dtype"), str) or e["dtype"] not in _DTYPES:
        _fail(name, f"array {an!r}: unsupported dtype {e.get('dtype')!r}")
    shp = e.get("shape")
    if not (isinstance(shp, list) and len(shp) <= 8 and all(isinstance(s, int) and 0 <= s <= size for s in shp)):
        _fail(name, f"array {an!r}: bad shape {str(shp)[:80]} (a dimension longer than the file)")
    off, nb = e.get("offset"), e.get("nbytes")
    if not (isinstance(off, int) and isinstance(nb, int) and off >= 0 and nb >= 0):
        _fail(name, f"array {an!r}: bad offset/size")
    if math.prod(shp) * np.dtype(e["dtype"]).itemsize != nb:
        _fail(name, f"array {an!r}: {nb} bytes do not match shape {shp} of {e['dtype']}")
    if off + nb > size:
        _fail(name, f"array {an!r} ends at byte {off + nb}, past the end of the file ({size}) - truncated")
    if not isinstance(e.get("sha256"), str):
        _fail(name, f"array {an!r}: missing checksum")


def open_btf(path: str | os.PathLike) -> BTF:
    """Open a native ``.btfz`` or a Bonn UBO2014 ``.btf`` file as a :class:`~btfrig.compress.evaluate.BTF`.

    Raises
    ------
    BTFFileError
        (a :class:`~btfrig.errors.FileFormatError`) the file is missing (:class:`MissingFileError`,
        also a ``FileNotFoundError``), a directory, not a BTF file, truncated or damaged.
    """
    from btfrig.compress.evaluate import BTF  # noqa: PLC0415

    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"{path}: no such BTF file")
    if path.is_dir():
        raise BTFFileError(f"{path}: is a directory, not a BTF file (.btfz or .btf)")
    try:
        with open(path, "rb") as f:
            first = f.read(1)
    except OSError as exc:
        raise BTFFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if first == b"!":
        from btfrig.compress.ubo2014 import read_ubo2014  # noqa: PLC0415

        enc, meta = read_ubo2014(path)
        return BTF(enc, meta=meta, path=path)
    enc, header = read_btf(path)
    meta = {k: v for k, v in header.items() if k not in ("arrays", "params", "sampling", MISSING_FIELD)}
    return BTF(enc, meta=meta, path=path)
