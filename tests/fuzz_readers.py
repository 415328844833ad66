"""Random mutations of small BTF files through our readers (run by test_compress_fuzz.py in a child
process whose address space is bounded, so that a huge allocation fails the run instead of the machine).

``python fuzz_readers.py KIND N SEED`` prints one JSON line: counts of clean refusals and good reads,
and every other exception (kind, mutation, repr) as a failure.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import sys

import numpy as np

from btfrig.compress import btffile
from btfrig.compress.codecs import encode
from btfrig.compress.evaluate import BTF
from btfrig.compress.ubo2014 import parse_ubo2014, write_ubo2014
from btfrig.errors import BtfrigError
from compress_helpers import small_btf

INTERESTING_U32 = [0, 1, 2, 3, 4, 11, 255, 65535, 2**16 + 1, 2**31 - 1, 2**31, 2**32 - 1]
INTERESTING_F32 = [0.0, -1.0, 1e-45, 1e30, -1e30, float("inf"), float("-inf"), float("nan"), 3.3, 100.0]
INTERESTING_JSON = [0, -1, 1, 2, 2**31, 10**6, 10**12, 1e308, -1e308, 0.5, "x", "", None, True, [], {}, [0, 0],
                    [[0, 0, 1]], "float16", "dfmf", "pvpca", "log"]


def sample_files(tmp):
    """(native .btfz bytes, UBO2014 .btf bytes) of a 3 x 3 x 4 x 4 woven BTF."""
    x, d = small_btf(4, 3)
    p = btffile.write_btf(tmp + "/f.btfz", encode(x, method="pvpca", view_dir=d, light_dir=d, components=2))
    q = write_ubo2014(tmp + "/f.btf", encode(x, method="dfmf", view_dir=d, light_dir=d, components=2))
    with open(p, "rb") as f, open(q, "rb") as g:
        return f.read(), g.read()


def _generic(data: bytes, rng) -> tuple[str, bytes]:
    k = rng.integers(4)
    if k == 0:
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 5))):
            i = int(rng.integers(len(b)))
            b[i] ^= int(rng.integers(1, 256))
        return "flip", bytes(b)
    if k == 1:
        return "truncate", data[:int(rng.integers(len(data)))]
    if k == 2:
        return "extend", data + rng.bytes(int(rng.integers(1, 65)))
    i, n = int(rng.integers(len(data))), int(rng.integers(1, 33))
    return "overwrite", data[:i] + rng.bytes(n) + data[i + n:]


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, list) and obj:
        for i, v in enumerate(obj[:4]):
            yield from _leaves(v, path + (i,))
    yield path


def _btfz_header_edit(data: bytes, rng) -> bytes:
    _, hlen, _ = struct.unpack("<8sQ32s", data[:48])
    h = json.loads(data[48:48 + hlen])
    paths = [p for p in _leaves(h) if p]
    path = paths[int(rng.integers(len(paths)))]
    node = h
    for k in path[:-1]:
        node = node[k]
    old = node[path[-1]]
    pool = INTERESTING_JSON + ([old * 2, old + 1, -old] if isinstance(old, int) and not isinstance(old, bool) else [])
    node[path[-1]] = pool[int(rng.integers(len(pool)))]
    hb = json.dumps(h, separators=(",", ":")).encode()
    if len(hb) <= hlen:
        hb = hb.ljust(hlen)
    return struct.pack("<8sQ32s", btffile.MAGIC, len(hb), hashlib.sha256(hb).digest()) + hb \
        + data[48 + hlen:]


def _ubo_fields(data: bytes):
    """(offset, 'I' | 'f' | 'B') of every header field of a UBO2014 file written by btfrig."""
    f = [(9, "I"), (13, "I")] + [(257 + 4 * i, "f") for i in range(4)] + [(273, "I"), (277, "I")]
    pos = 281 + struct.unpack_from("<I", data, 277)[0]
    (V,) = struct.unpack_from("<I", data, pos)
    f.append((pos, "I"))
    pos += 4
    for _ in range(V):
        f += [(pos, "f"), (pos + 4, "f"), (pos + 8, "I")]
        (L,) = struct.unpack_from("<I", data, pos + 8)
        f += [(pos + 12 + 4 * i, "f") for i in range(min(2 * L, 4))]
        pos += 12 + 8 * L
    f += [(pos, "I"), (pos + 4, "I"), (pos + 8, "I"), (pos + 12, "I")] + [(pos + 16 + 4 * i, "f") for i in range(12)]
    pos += 64
    for _ in range(3):
        esize, K, rows, cols = struct.unpack_from("<BIII", data, pos)
        f += [(pos, "B"), (pos + 1, "I"), (pos + 5, "I"), (pos + 9, "I")]
        pos += 13 + esize * K * (1 + rows + cols)
    return f


def _ubo_header_edit(data: bytes, rng, fields) -> bytes:
    off, fmt = fields[int(rng.integers(len(fields)))]
    if fmt == "B":
        v = struct.pack("<B", int(rng.choice([0, 1, 2, 3, 4, 8, 255])))
    elif fmt == "I":
        v = struct.pack("<I", INTERESTING_U32[int(rng.integers(len(INTERESTING_U32)))])
    else:
        v = struct.pack("<f", INTERESTING_F32[int(rng.integers(len(INTERESTING_F32)))])
    return data[:off] + v + data[off + len(v):]


def _use(btf: BTF) -> None:
    """Decode what a user would and check it: every texel of every measured shot (one ``eval``),
    and a texture between the measured directions."""
    V, L, H, W = btf.shape
    v, l, row, col = (a.reshape(-1) for a in np.meshgrid(np.arange(V), np.arange(L), np.arange(H), np.arange(W),
                                                          indexing="ij"))
    uv = np.stack([(col + 0.5) / W, 1 - (row + 0.5) / H], axis=1)
    every = btf.eval(uv, btf.view_dir[v], btf.light_dir[l], interp="nearest")
    between = btf.texture([0.1, 0.2, 0.9], [-0.3, 0.1, 0.8], interp="nearest")
    for o in (every, between):
        if not (np.all(np.isfinite(o)) and o.min() >= 0):
            raise AssertionError(f"decoded values not finite or negative: min {o.min()}")
    if between.shape != (H, W, 3) or every.shape != (V * L * H * W, 3):
        raise AssertionError(f"decoded shapes {between.shape}, {every.shape} for {btf.shape}")


def run(kind: str, n: int, seed: int, tmp: str) -> dict:
    native, ubo = sample_files(tmp)
    data = native if kind == "btfz" else ubo
    fields = _ubo_fields(ubo)
    rng = np.random.default_rng(seed)
    counts = {"refused": 0, "read": 0}
    failures = []
    for i in range(n):
        if rng.random() < 0.3:
            how = "header"
            m = _btfz_header_edit(data, rng) if kind == "btfz" else _ubo_header_edit(data, rng, fields)
        else:
            how, m = _generic(data, rng)
        try:
            if kind == "btfz":
                enc, header = btffile._read(io.BytesIO(m), len(m), "f.btfz")
                btf = BTF(enc, meta=header, path="f.btfz")
            else:
                enc, meta = parse_ubo2014(m, "f.btf")
                btf = BTF(enc, meta=meta, path="f.btf")
            _use(btf)
            counts["read"] += 1
        except BtfrigError:
            counts["refused"] += 1
        except Exception as exc:  # noqa: BLE001 - what the fuzz is looking for
            failures.append({"i": i, "how": how, "error": f"{type(exc).__name__}: {exc}"[:300]})
    return {"kind": kind, "n": n, **counts, "failures": failures[:20], "n_failures": len(failures)}


if __name__ == "__main__":
    import resource
    import tempfile
    import warnings

    warnings.simplefilter("error")  # as pytest runs: a RuntimeWarning is a failure
    limit = int(sys.argv[4]) if len(sys.argv) > 4 else 3 << 30
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    with tempfile.TemporaryDirectory() as tmp:
        print(json.dumps(run(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), tmp)))
