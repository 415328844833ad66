"""Negative texels of a normtexture stack: the dark configurations' noise after the white division (issue 12).

Prints, for the slots named by ``--slot V,L`` (default: the issue's (0, 40) and (40, 70)), the share of
valid texel values below zero, their median and minimum, and over every view slot the share of valid texels
with a negative channel (median, min, max over view slots). Reads one view slot at a time.

    PYTHONPATH=. .venv/bin/python benchmarks/negative_texels.py RUN/normtextures.zarr [--slot 40,70 ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from btfrig.stackformat import open_stack


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stack")
    ap.add_argument("--slot", action="append", default=None, metavar="V,L")
    args = ap.parse_args(argv)
    slots = [tuple(int(x) for x in s.split(",")) for s in (args.slot or ["0,40", "40,70"])]
    st = open_stack(args.stack)
    per_view = []
    for v in range(st.normtex.shape[0]):
        X, M = st.view_slot(v), st.valid_slot(v)
        per_view.append(100.0 * ((X < 0).any(axis=-1) & M).sum() / max(int(M.sum()), 1))
        for sv, sl in slots:
            if sv == v:
                x = X[sl][M[sl]].ravel()
                print(f"slot (view {v}, light {sl}): {100 * np.mean(x < 0):.2f} % of valid texel values negative, "
                      f"median {np.median(x):.4f}, min {x.min():.4f}")
    pv = np.asarray(per_view)
    print(f"valid texels with a negative channel, per view slot: median {np.median(pv):.2f} %, "
          f"min {pv.min():.2f} %, max {pv.max():.2f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
