"""What the stack's per-chunk CRC-32C costs: write and read a stack with and without it.

``PYTHONPATH=. python benchmarks/stack_checksum_cost.py [--shots 36] [--repeat 3]`` prints, per
resolution (64 and 256 texels), the best-of-``repeat`` seconds to write every shot and read every
view slot back, with the codec chain of :mod:`btfrig.stackformat` (zstd + crc32c) and with zstd
alone, and the difference in per cent.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
from zarr.codecs import ZstdCodec

from btfrig import stackformat
from btfrig.frames import dir_from_angles


def _time(root: Path, res: int, n: int, tag: str) -> tuple[float, float]:
    k = int(np.sqrt(n))
    dirs = np.array([dir_from_angles(np.deg2rad(10 + 60 * i / k), 0.5 * i) for i in range(k)])
    rng = np.random.default_rng(0)
    tex = rng.uniform(0, 1, (res, res, 3)).astype(np.float32)
    path = root / f"{tag}-{res}-{time.monotonic_ns()}.zarr"
    t0 = time.perf_counter()
    st = stackformat.create_stack(path, nominal_view_dir=dirs, nominal_light_dir=dirs, resolution=res,
                                  pixels_per_mm=1.0)
    for v in range(k):
        for l in range(k):
            st.write_shot(v, l, tex)
    stackformat.finalize_stack(st)
    t1 = time.perf_counter()
    if tag == "crc32c":
        st = stackformat.open_stack(path)
        for v in range(k):
            st.view_slot(v)
    else:  # the old chain does not pass the format check: read the arrays as before
        for v in range(k):
            np.asarray(st.group["normtex"][v], np.float32)
    return t1 - t0, time.perf_counter() - t1


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shots", type=int, default=36)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        for res in (64, 256):
            best = {}
            for tag in ("crc32c", "zstd only"):
                runs = []
                for _ in range(a.repeat):
                    if tag == "crc32c":
                        runs.append(_time(Path(d), res, a.shots, tag))
                    else:
                        with mock.patch.object(stackformat, "_codecs", lambda: {"compressors": (ZstdCodec(level=0),),
                                                                                "config": stackformat._CONFIG}):
                            runs.append(_time(Path(d), res, a.shots, tag))
                best[tag] = (min(r[0] for r in runs), min(r[1] for r in runs))
            (wc, rc), (wz, rz) = best["crc32c"], best["zstd only"]
            print(f"{res}x{res}, {a.shots} shots: write {wc:.3f} s with crc32c vs {wz:.3f} s without "
                  f"({100 * (wc / wz - 1):+.1f} %); read {rc:.3f} s vs {rz:.3f} s ({100 * (rc / rz - 1):+.1f} %)")


if __name__ == "__main__":
    main()
