"""Auto-exposure vs the calibration targets: per measured run, the chosen exposures and what
postprocessing made of the white reference and the colour chart.

Reads each RUN's journal (``exposure`` record: bracket, per-role shortest exposures, test
shots) and ``RUN/postprocess.json`` (flags, white shots used, colour chart held-out
CIEDE2000, camera calibration RMS and chessboard views) and prints one table row per run; no measuring of its own. Produce the runs with
``btfrig measure CONFIG --out RUN ...`` then ``btfrig postprocess RUN`` (e.g. on the config
and sampling ``btfrig demo`` derives: ``DEMO/rig.yaml``, ``DEMO/sampling.csv``), once with
and once without the change under study.

Usage: ``python benchmarks/exposure_calibration_targets.py RUN [RUN ...]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def row(run: Path) -> dict:
    from btfrig.runformat import read_run

    r = read_run(run, verify=False)
    exp = r.exposure or {}
    pp = json.loads((run / "postprocess.json").read_text())
    chart = pp.get("colour_chart") or {}
    flags = pp.get("flags") or []
    return {
        "run": str(run),
        "bracket_s": ", ".join(f"{e['exposure_s']:.4g}" for e in exp.get("exposures", [])),
        "tested_roles": ",".join(sorted({t.get("role", "sample") for t in exp.get("tests", [])})) or "-",
        "white_flags": sum(f.get("role") == "white" for f in flags),
        "white_total": len({s["shot"] for s in r.shots("white")}),
        "white_used": (pp.get("white") or {}).get("shots_used"),
        "chart_patches": len(chart.get("heldout_de00_per_patch", [])),
        "de00_mean": chart.get("heldout_de00_mean"),
        "de00_max": chart.get("heldout_de00_max"),
        "frames": len(r.shots()),
        "camcal": (pp.get("camera") or {}),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args(argv)
    rows = [row(p) for p in args.runs]
    head = ["run", "bracket_s", "tested_roles", "white_flags", "white_used", "chart_patches", "de00_mean",
            "de00_max", "frames", "camcal_rms_px (views)"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        cells = [r["run"], r["bracket_s"], r["tested_roles"], f"{r['white_flags']}/{r['white_total']}",
                 f"{r['white_used']}/{r['white_total']}", str(r["chart_patches"]),
                 f"{r['de00_mean']:.2f}" if r["de00_mean"] is not None else "-",
                 f"{r['de00_max']:.2f}" if r["de00_max"] is not None else "-", str(r["frames"]),
                 f"{r['camcal'].get('rms_px', float('nan')):.3f} ({r['camcal'].get('n_views', '-')})"]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
