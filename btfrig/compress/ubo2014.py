"""Bonn UBO2014 ``.btf`` files (DFMF, signature ``!DFMF08FC``): writer and a checking reader.

Byte layout (little-endian; as read by ``btf.hh`` ``LoadBTF`` and btf-extractor):

===========================  ==============================================================
``!DFMF08FC``                signature (9 bytes; no ``R``: no rotations)
common header                uint32 size (bytes of this header incl. extensions), uint32
                             version (3), char[80] measurement setup, char[80] image sensor,
                             char[80] light source, float32 pixels per mm, float32[3] RGB
                             scale; version > 1: uint32 cosine flag; version > 2: uint32
                             length + XML string
directions                   uint32 V; per view: float32 theta, phi (radians), uint32 L, then
                             L x float32 (theta, phi) (the light list, repeated per view)
size                         uint32 width, uint32 height
DFMF header                  uint32 K, uint32 colour model (11), float32[3] colour mean,
                             float32[9] colour transform (both unused by readers)
per channel (3)              uint8 element size (2 half / 4 float), uint32 K_c, uint32 rows
                             (= L*L: readers require V == L), uint32 columns (= W*H),
                             K_c x scalars (singular values), U rows x K_c (row =
                             view * L + light), SxV columns x K_c (texel rows stored
                             bottom-up: file row 0 is the bottom edge)
===========================  ==============================================================

The file must end exactly after the last channel. The colour model is 0 (linear RGB:
public readers return the stored values as they are) or 11 (log-luminance: ``btf.hh``
clamps the decoded RGB to [0, 1]). A model-11 file of HDR data (values above 1) holds
the values divided by ``rgb_scale``; the scale is written into the header's RGB-scale
field, the measurement-setup string (``btfrig: multiply RGB by S``, what readers show) and
the XML, and our reader multiplies it back. Model-0 files and model-11 files of data in
[0, 1] have ``rgb_scale`` 1: what a public reader returns is the value.

Reading checks every size against the file before allocating and every stored value
(directions, pixels per mm, the scale, the factors) for finiteness; a damaged file is a
:class:`~btfrig.errors.FileFormatError` naming the file and what is wrong.
"""

from __future__ import annotations

import json
import logging
import os
import struct
from pathlib import Path

import numpy as np

from btfrig.compress.codecbase import Encoded
from btfrig.compress.dfmf import COLOUR_MODELS
from btfrig.errors import FileFormatError
from btfrig.fileio import atomic_write
from btfrig.frames import angles_from_dir, dir_from_angles

log = logging.getLogger(__name__)

__all__ = ["write_ubo2014", "read_ubo2014", "parse_ubo2014", "SIGNATURE"]

SIGNATURE = b"!DFMF08FC"
_COMMON = struct.Struct("<II80s80s80sf3f")  # 264 bytes
HEADER_VERSION = 3


def _s80(text: str) -> bytes:
    return text.encode("ascii", "replace")[:79].ljust(80, b"\0")


def write_ubo2014(path, encoded: Encoded, *, meta: dict | None = None) -> Path:
    """Write a DFMF :class:`Encoded` as a UBO2014 ``.btf`` file (atomically)."""
    path = Path(path)
    if encoded.method != "dfmf":
        raise ValueError(f"{path}: UBO2014 export needs a 'dfmf' encoding, not {encoded.method!r}")
    V, L, H, W = encoded.shape
    if V != L:
        raise FileFormatError(f"{path}: UBO2014 readers need as many views as lights (have {V} x {L})")
    meta = dict(meta or {})
    p = encoded.params
    scale = float(p.get("rgb_scale", 1.0))
    model = int(p.get("colour_model", 11))
    if model not in COLOUR_MODELS:
        raise ValueError(f"{path}: colour model {model} cannot be written (UBO2014 readers know {COLOUR_MODELS})")
    xml = ("<btfrig rgb_scale=\"%r\" colour_model=\"%d\"><![CDATA[%s]]></btfrig>"
           % (scale, model, json.dumps({k: meta.get(k) for k in ("colour_space", "units", "provenance")}))).encode()
    size = _COMMON.size + 4 + 4 + len(xml)
    out = bytearray(SIGNATURE)
    out += _COMMON.pack(size, HEADER_VERSION, _s80(scale_note(scale)), _s80(str(meta.get("colour_space", ""))),
                        _s80("btfrig normtextures"), float(meta.get("pixels_per_mm", 0.0)), scale, scale, scale)
    out += struct.pack("<I", 0) + struct.pack("<I", len(xml)) + xml
    tv, pv = angles_from_dir(np.asarray(p["view_dir"], np.float64))
    tl, pl = angles_from_dir(np.asarray(p["light_dir"], np.float64))
    lights = np.stack([tl, pl], axis=1).astype("<f4").tobytes()
    out += struct.pack("<I", V)
    for v in range(V):
        out += struct.pack("<ffI", tv[v], pv[v], L) + lights
    out += struct.pack("<II", W, H)
    ks = [encoded.arrays[f"u{c}"].shape[1] for c in range(3)]
    if min(ks) < 1:  # readers refuse K = 0: never write a file our own reader would refuse
        raise ValueError(f"{path}: every channel needs at least one DFMF component (have {ks})")
    for c in range(3):
        if not all(np.all(np.isfinite(encoded.arrays[f"{k}{c}"])) for k in ("u", "sxv")):
            raise ValueError(f"{path}: channel {c} factors are not finite")
    out += struct.pack("<II", max(ks), model) + struct.pack("<3f", 0, 0, 0) + np.eye(3, dtype="<f4").tobytes()
    esize = 2 if p.get("dtype", "float16") == "float16" else 4
    et = "<f2" if esize == 2 else "<f4"
    for c in range(3):
        U = np.asarray(encoded.arrays[f"u{c}"])
        SxV = np.asarray(encoded.arrays[f"sxv{c}"]).reshape(H, W, -1)[::-1].reshape(H * W, -1)  # bottom-up
        S = np.asarray(encoded.arrays[f"s{c}"])
        if esize == 2:  # informational only (readers do not use them); keep them finite in half
            S = np.clip(S, -65504, 65504)
        out += struct.pack("<BIII", esize, U.shape[1], L * L, W * H)
        out += S.astype(et).tobytes() + U.astype(et).tobytes() + np.ascontiguousarray(SxV).astype(et).tobytes()
    with atomic_write(path, "wb") as f:
        f.write(bytes(out))
    log.info("wrote UBO2014 %s (%d bytes)", path, len(out))
    return path


def scale_note(scale: float) -> str:
    """The measurement-setup string: says by what a reader must multiply decoded RGB (when not 1)."""
    return "btfrig" if scale == 1.0 else f"btfrig: multiply RGB by {scale:.6g} (rgb_scale)"


class _Reader:
    def __init__(self, data: bytes, name: str):
        self.b, self.pos, self.name = data, 0, name

    def take(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > len(self.b):
            raise FileFormatError(f"{self.name}: truncated UBO2014 file while reading {what} "
                             f"(need {n} bytes at offset {self.pos}, file has {len(self.b)})")
        out = self.b[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str, what: str):
        s = struct.Struct("<" + fmt)
        return s.unpack(self.take(s.size, what))


def _finite(name: str, what: str, x) -> None:
    x = np.asarray(x)
    if not np.all(np.isfinite(x)):
        bad = int(np.flatnonzero(~np.isfinite(x.reshape(-1)))[0])
        raise FileFormatError(f"{name}: {what} holds a non-finite value (element {bad}: "
                              f"{x.reshape(-1)[bad]}) - damaged file")


def read_ubo2014(path) -> tuple[Encoded, dict]:
    """Read a DFMF UBO2014 file (as written by :func:`write_ubo2014` or Bonn) into a 'dfmf' Encoded.

    Sizes are checked against the file before any array is allocated, and every stored value
    is checked finite.

    Raises
    ------
    FileFormatError
        The file is not a DFMF UBO2014 file, or is truncated, extended or damaged (one line
        naming the file and what is wrong).
    """
    path = Path(path)
    name = str(path)
    try:
        fsize = os.path.getsize(path)
        if fsize > 2**36:
            raise FileFormatError(f"{name}: {fsize} bytes is too large for a UBO2014 file")
        data = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(f"{name}: cannot read ({exc.strerror or exc})") from None
    return parse_ubo2014(data, name)


def parse_ubo2014(data: bytes, name: str = "UBO2014 data") -> tuple[Encoded, dict]:
    """:func:`read_ubo2014` of the file's bytes ``data`` (``name`` for messages)."""
    fsize = len(data)
    r = _Reader(data, name)
    sig = r.take(9, "signature")
    if sig != SIGNATURE:
        raise FileFormatError(f"{name}: not a DFMF UBO2014 file (signature {sig!r}, expected {SIGNATURE!r})")
    rotations = r.b[r.pos:r.pos + 1] == b"R"
    if rotations:
        r.take(1, "rotation flag")
    start = r.pos
    size, version, setup, sensor, light, ppmm, *rgb = r.unpack("II80s80s80sf3f", "common header")
    xml = b""
    if version > 1:
        r.unpack("I", "cosine flag")
    if version > 2:
        (n,) = r.unpack("I", "XML length")
        xml = r.take(n, "XML")
    if version > 3:
        (nch,) = r.unpack("I", "channel count")
        if nch != 3:
            raise FileFormatError(f"{name}: {nch} channels; only 3-channel DFMF is supported")
        for _ in range(nch):
            (n,) = r.unpack("I", "channel name length")
            r.take(n, "channel name")
    if r.pos - start != size:
        raise FileFormatError(f"{name}: common header size {size} does not match its content ({r.pos - start})")
    ours = xml.startswith(b"<btfrig rgb_scale=")
    _finite(name, "pixels per mm", ppmm)
    if ours:
        _finite(name, "the RGB scale", rgb)
    (V,) = r.unpack("I", "view count")
    if V == 0 or V * 12 > fsize:
        raise FileFormatError(f"{name}: implausible view count {V}")
    views, lights, L = [], None, None
    for v in range(V):
        t, ph, nl = r.unpack("ffI", f"view {v}")
        if L is None:
            if nl == 0 or nl * 8 > fsize:
                raise FileFormatError(f"{name}: implausible light count {nl}")
            L = nl
        elif nl != L:
            raise FileFormatError(f"{name}: view {v} has {nl} lights, view 0 has {L}")
        ang = np.frombuffer(r.take(8 * L, f"light list of view {v}"), "<f4").reshape(L, 2)
        lights = ang if lights is None else lights
        views.append((t, ph))
    assert L is not None and lights is not None  # V >= 1 views were read above
    W, H = r.unpack("II", "width and height")
    if rotations:
        (nrot,) = r.unpack("I", "rotation count")
        r.take(36 * nrot, "rotations")
    _, model, *_ = r.unpack("II3f9f", "DFMF header")
    if model not in COLOUR_MODELS:
        raise FileFormatError(f"{name}: colour model {model} (this reader decodes {COLOUR_MODELS})")
    vt = np.array(views, np.float64)
    _finite(name, "the view directions", vt)
    _finite(name, "the light directions", lights)
    arrays, ks, esize0 = {}, [], None
    for c in range(3):
        esize, K, rows, cols = r.unpack("BIII", f"channel {c} header")
        if esize not in (2, 4):
            raise FileFormatError(f"{name}: channel {c}: element size {esize} (only 2 and 4 are supported)")
        if rows != L * L or cols != W * H or V != L:
            raise FileFormatError(f"{name}: channel {c}: matrix {rows} x {cols} does not match "
                                  f"{V} views x {L} lights x {W} x {H} texels")
        if K == 0 or (K * (rows + cols + 1)) * esize > fsize - r.pos:
            raise FileFormatError(f"{name}: channel {c}: {K} components do not fit in the file (truncated?)")
        et = "<f2" if esize == 2 else "<f4"
        S = np.frombuffer(r.take(K * esize, f"channel {c} scalars"), et).astype(np.float32)
        U = np.frombuffer(r.take(rows * K * esize, f"channel {c} U"), et).reshape(rows, K)
        SxV = np.frombuffer(r.take(cols * K * esize, f"channel {c} SxV"), et).reshape(H, W, K)[::-1]
        for what, x in (("scalars", S), ("U", U), ("SxV", SxV)):
            _finite(name, f"channel {c} {what}", x)
        arrays[f"u{c}"], arrays[f"s{c}"] = U.copy(), S
        arrays[f"sxv{c}"] = np.ascontiguousarray(SxV).reshape(H * W, K)
        ks.append(K)
        esize0 = esize
    if r.pos != len(r.b):
        raise FileFormatError(f"{name}: {len(r.b) - r.pos} unexpected bytes after the data")
    scale = float(rgb[0]) if ours else 1.0  # only our own files carry the HDR scale (marked in the XML)
    if not scale > 0:
        raise FileFormatError(f"{name}: RGB scale {scale} is not positive")
    params = {"dtype": "float16" if esize0 == 2 else "float32", "components": ks, "rgb_scale": scale,
              "colour_model": int(model),
              "view_dir": dir_from_angles(vt[:, 0], vt[:, 1]).tolist(),
              "light_dir": dir_from_angles(lights[:, 0].astype(np.float64), lights[:, 1].astype(np.float64)).tolist()}
    meta = {"format": "UBO2014 DFMF", "pixels_per_mm": float(ppmm), "colour_model": int(model), "rgb_scale": scale,
            "measurement_setup": setup.rstrip(b"\0").decode("ascii", "replace"),
            "xml": xml.decode("utf-8", "replace")}
    return Encoded("dfmf", (V, L, H, W), arrays, params), meta
