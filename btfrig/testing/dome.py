"""A reduced camera-array dome config: few directions, cheap to simulate (tests and benchmarks).

:func:`reduced_dome` writes ``configs/dome-rig.yaml`` cut down to ``n_dirs`` directions (as many cameras
as flashes), a 64x48 planar-rendered camera, a fixed exposure, no chart, chessboard or pose check, so a
whole simulated run takes seconds (``tests/test_parallel_capture.py``, ``benchmarks/dome_timing.py``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from btfrig.resources import shipped_path

__all__ = ["reduced_dome"]


def reduced_dome(out_dir, *, n_dirs: int = 5, links: int = 0, transfer_s: float = 1.5,
                 exposure_s: float = 0.01, width: int = 64) -> Path:
    """Write a reduced dome config (and its directions CSV) into ``out_dir``; return the config's path.

    Parameters
    ----------
    out_dir : path-like
        An existing directory.
    n_dirs : int
        Directions: theta evenly over 0-60 deg, phi in 73 deg steps; cameras = flashes = ``n_dirs``.
    links : int
        ``camera.parallel_transfers`` (0: a download link per camera).
    transfer_s, exposure_s : float
        ``camera.transfer_time_s`` and the fixed ``acquisition.exposure.exposure_s``, seconds.
    width : int
        Camera width, px (height 3/4 of it; the intrinsics scale with it). The capture-time shot check needs
        256 or more to see the holder plate (at 64 it gives no verdict).
    """
    out_dir = Path(out_dir)
    th = np.linspace(0.0, 60.0, n_dirs)
    csv = out_dir / "dome-dirs.csv"
    csv.write_text("theta_deg,phi_deg\n" + "".join(f"{t:.1f},{(73.0 * i) % 360:.1f}\n" for i, t in enumerate(th)))
    src = shipped_path("dome-rig.yaml")
    if src is None:
        raise FileNotFoundError("dome-rig.yaml: not among btfrig's shipped configs")
    data = yaml.safe_load(src.read_text())
    data["rig"]["dome"]["sampling"] = str(csv)
    for ax in ("camera", "lamp"):
        data["rig"]["axes"][ax]["count"] = n_dirs
    k, w, h = width / 64, int(width), int(width) * 3 // 4
    data["camera"].update(width=w, height=h, intrinsics={"fx": 135.4 * k, "fy": 135.4 * k, "cx": (w - 1) / 2,
                                                         "cy": (h - 1) / 2},
                          transfer_time_s=float(transfer_s), parallel_transfers=int(links))
    data["sim"] = {"renderer": "planar"}
    data["acquisition"] = {"sampling": str(csv), "exposure": {"policy": "fixed", "exposure_s": float(exposure_s)},
                           "calibration": {"geocal_poses": 0, "chart": False}, "pose_check": {"enabled": False}}
    path = out_dir / "dome-small.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
