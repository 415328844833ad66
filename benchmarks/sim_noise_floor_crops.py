"""The noise-floor rule at the 6 MP camera, per pixel, on film windows over the holder's opening.

``benchmarks/sim_noise_floor.py`` decides the simulated camera's spp and depth end to end at
512 x 384: camera RGB at 8 spp, depth 3 is the cheapest setting whose render error, as it reaches
the normtextures, is at most 10 % of the pipeline's own floor (9.6 %, docs/benchmarks.md). Running
that whole pipeline at 3032 x 2008 is not affordable here (its 32-spp spectral reference had not
finished one 6 MP frame in 16 minutes), but a render's Monte Carlo error is per pixel, so this
script renders only film windows (``RigScene.render_undistorted(window=...)``, Mitsuba's film
``crop_offset`` / ``crop_size``) over the opening at a few views, for both cameras:

* window: the bounding box of the projected central 60 x 60 mm of the 100 mm opening (every
  pixel sees the sample), at most ``--max-window`` px per side (centred);
* reference: spectral, ``--ref-spp`` spp, depth 6 (sim_noise_floor.py's reference), on the window;
* candidates (camera RGB): two renders each (seeds 0 and 1; the second one is timed, so the
  kernel compile is left out); error = MSE against the reference over the window (all three
  channels, both seeds), PSNR with data range = a perfect white diffuser's radiance (green) at
  the same view and light (the white target rendered in the same window, divided by its
  reflectance), as ``sim_knobs.py`` reports it;
* time per full frame: the second render's CPU seconds (all threads) x the area of the film window
  a full ``crop: true`` render traces at that view / the window's area.

Rule at 6 MP (the 512 x 384 decision carried over per pixel): a setting is accepted when its
PSNR against the reference, pooled over the views, is at least that of the setting accepted at
512 x 384 (camera RGB 8 spp depth 3) measured the same way on the 512 x 384 camera in the same
run. The assumption: the pipeline's floor per texel at 6 MP -> 1024^2 is not lower than at
512 x 384 -> 256^2 (both put about one camera pixel on a texel at the pole; the floor is not
measured at 6 MP here). The reference's own noise is in every error (its variance is about
candidate spp / ref spp of a candidate's, before the spectral renderer's higher per-sample noise).

Usage::

    PYTHONPATH=. python benchmarks/sim_noise_floor_crops.py [--views 0,45,60,85] [--ref-spp 256]
        [--max-window 192] [--configs configs/sim-rig.yaml,configs/sim-rig-6mp.yaml]

Writes ``benchmarks/out/sim_noise_floor_crops.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's btfrig

JSON_OUT = ROOT / "benchmarks" / "out" / "sim_noise_floor_crops.json"
REF_DEPTH = 6
#: (name, sim.render overrides) of the candidates; camera RGB as the schema's defaults.
SETTINGS = [("camera RGB spp=4", {"spp": 4}), ("camera RGB spp=8", {"spp": 8}), ("camera RGB spp=16", {"spp": 16}),
            ("camera RGB spp=32", {"spp": 32}), ("camera RGB spp=8 depth=2", {"spp": 8, "max_depth": 2}),
            ("camera RGB spp=4 depth=2", {"spp": 4, "max_depth": 2})]
ACCEPTED_512 = "camera RGB spp=8"  # docs/benchmarks.md: the cheapest setting accepted at 512 x 384
LIGHT_THETA_DEG, LIGHT_PHI_DEG = 30.0, 0.0
VIEW_PHI_DEG = 90.0


def shot(view_theta_deg: float):
    """Camera 1 m along the view direction (azimuth 90 deg), lamp 2 m along (30 deg, 0 deg)."""
    from btfrig.frames import ShotGeometry, dir_from_angles
    from btfrig.sim.scene import look_at_camera

    v = dir_from_angles(np.radians(view_theta_deg), np.radians(VIEW_PHI_DEG))
    lamp = dir_from_angles(np.radians(LIGHT_THETA_DEG), np.radians(LIGHT_PHI_DEG)) * 2.0
    return ShotGeometry(np.eye(4), look_at_camera(v), lamp, lamp_aim_world=np.zeros(3))


def opening_window(rs, g, *, half_mm: float = 30.0, max_side: int | None = None) -> tuple[int, int, int, int]:
    """(x0, y0, w, h) render pixels: bounding box of the projected central square, capped and centred."""
    cam_local = np.linalg.inv(g.sample_to_world) @ g.camera_to_world
    to_cam = np.linalg.inv(cam_local)
    h = half_mm / 1000
    pts = np.array([[x, y, 0.0] for x in (-h, h) for y in (-h, h)])
    pc = pts @ to_cam[:3, :3].T + to_cam[:3, 3]
    f, cx, cy = rs.camera.render_intrinsics(rs.ss)
    u, v = f * pc[:, 0] / pc[:, 2] + cx, f * pc[:, 1] / pc[:, 2] + cy
    x0, x1 = int(np.ceil(u.min())), int(np.floor(u.max()))
    y0, y1 = int(np.ceil(v.min())), int(np.floor(v.max()))
    if max_side:
        if x1 - x0 > max_side:
            x0 = (x0 + x1 - max_side) // 2
            x1 = x0 + max_side
        if y1 - y0 > max_side:
            y0 = (y0 + y1 - max_side) // 2
            y1 = y0 + max_side
    return x0, y0, x1 - x0, y1 - y0


def _renderer_from(data: dict):
    from btfrig.sim.camera import make_renderer

    return make_renderer(data)  # reads a plain mapping as it reads a Config's ``.data``


def timed(rs, g, **kw):
    c0 = time.process_time()
    img = rs.render_undistorted(g, **kw)
    return img, time.process_time() - c0


def study(cfg_path: str, views, args) -> dict:
    from btfrig.config import load_config

    cfg = load_config(ROOT / cfg_path)
    data = json.loads(json.dumps(cfg.data, default=str))
    base = dict(data["sim"]["render"])
    cap = args.max_window if int(data["camera"]["width"]) > 1000 else None
    out = {"config": cfg_path, "camera": f"{data['camera']['width']}x{data['camera']['height']}", "views": {}}
    ref_rs = _renderer_from({**data, "sim": {**data["sim"], "render": {**base, "spectral": True, "spp": args.ref_spp,
                                                                         "max_depth": REF_DEPTH}}})
    white_rs = _renderer_from({**data, "sim": {**data["sim"], "render": {**base, "spectral": False, "spp": 16,
                                                                           "integrator": "direct"}}})
    cands = {name: _renderer_from({**data, "sim": {**data["sim"], "render": {**base, "spectral": False, **o}}})
             for name, o in SETTINGS}
    for th in views:
        g = shot(th)
        win = opening_window(ref_rs, g, max_side=cap)
        ref, t_ref = timed(ref_rs, g, target="sample", seed=7, window=win)
        scene, _ = ref_rs._scene("sample")  # loaded by the render above (the lamp's intensity needs a shot)
        cam_local = np.linalg.inv(g.sample_to_world) @ g.camera_to_world
        _, (cw, ch) = ref_rs.crop_window(scene, cam_local)
        area_ratio = cw * ch / (win[2] * win[3])
        white, _ = timed(white_rs, g, target="white", seed=7, window=win)
        from btfrig.holder import WHITE_REFLECTANCE

        data_range = float(np.mean(white[..., 1])) / WHITE_REFLECTANCE
        row = {"window": win, "full_frame_window": [cw, ch], "area_ratio": area_ratio, "data_range": data_range,
               "ref_cpu_s": t_ref, "settings": {}}
        for name, rs in cands.items():
            a, _ = timed(rs, g, target="sample", seed=0, window=win)
            b, t = timed(rs, g, target="sample", seed=1, window=win)
            sse = float(np.sum((a - ref) ** 2) + np.sum((b - ref) ** 2))
            row["settings"][name] = {"sse": sse, "n": int(2 * ref.size), "cpu_s": t,
                                     "cpu_s_full_frame": t * area_ratio}
        out["views"][str(th)] = row
        print(f"# {out['camera']} view {th:g} deg: window {win} ({win[2] * win[3]} px; a full crop:true frame "
              f"traces {cw}x{ch}, {area_ratio:.1f}x), reference {t_ref:.1f} CPU-s, white radiance {data_range:.3f}",
              flush=True)
    return out


def psnr(mse: float, data_range: float) -> float:
    return float(10 * np.log10(data_range ** 2 / mse)) if mse > 0 else float("inf")


def report(results: list[dict], views, out=print) -> dict:
    names = [n for n, _ in SETTINGS]
    table = {}
    for r in results:
        vs = [r["views"][str(th)] for th in views]
        t = {}
        for n in names:
            # pooled over views, each view's squared error in units of its white radiance
            mse = float(np.mean([v["settings"][n]["sse"] / v["settings"][n]["n"] / v["data_range"] ** 2 for v in vs]))
            t[n] = {"psnr": psnr(mse, 1.0), "psnr_views": [psnr(v["settings"][n]["sse"] / v["settings"][n]["n"],
                                                                 v["data_range"]) for v in vs],
                    "cpu_s_full_frame": float(np.mean([v["settings"][n]["cpu_s_full_frame"] for v in vs]))}
        table[r["camera"]] = t
    cams = list(table)
    small, big = cams[0], cams[-1]
    bar = table[small][ACCEPTED_512]["psnr"]
    vh = " ".join(f"{'dB ' + format(th, 'g'):>8}" for th in views)
    out(f"# PSNR vs the reference (spectral, depth {REF_DEPTH}) over the windows, data range = white radiance; "
        f"pooled over views {', '.join(format(v, 'g') for v in views)} deg; CPU-s per full frame extrapolated "
        f"from the window's area (mean over views); bar = {small} {ACCEPTED_512}: {bar:.2f} dB")
    out(f"{'camera':>10} {'setting':<26} {'CPU-s/frame':>11} {'PSNR dB':>8} {vh}  accepted")
    for cam in cams:
        for n in names:
            e = table[cam][n]
            ok = "yes" if e["psnr"] >= bar else "no"
            pv = " ".join(f"{p:>8.2f}" for p in e["psnr_views"])
            out(f"{cam:>10} {n:<26} {e['cpu_s_full_frame']:>11.2f} {e['psnr']:>8.2f} {pv}  {ok}")
    acc = [n for n in names if table[big][n]["psnr"] >= bar]
    best = min(acc, key=lambda n: table[big][n]["cpu_s_full_frame"]) if acc else None
    out(f"# cheapest accepted at {big}: {best}" if best else f"# nothing accepted at {big}")
    return {"table": table, "bar_db": bar, "cheapest_accepted": best}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", default="0,45,60,85", help="view polar angles, deg")
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--max-window", type=int, default=192, help="largest window side at the 6 MP camera, px")
    ap.add_argument("--configs", default="configs/sim-rig.yaml,configs/sim-rig-6mp.yaml")
    ap.add_argument("--settings", default=None, help="comma-separated SETTINGS names (default: all)")
    ap.add_argument("--json", default=str(JSON_OUT))
    args = ap.parse_args(argv)
    if args.settings:
        known = dict(SETTINGS)
        names = [n.strip() for n in args.settings.split(",")]
        if ACCEPTED_512 not in names or any(n not in known for n in names):
            raise SystemExit(f"--settings: names of {list(known)}, including {ACCEPTED_512!r} (the bar)")
        SETTINGS[:] = [(n, known[n]) for n in names]
    views = [float(x) for x in args.views.split(",")]
    results = [study(c, views, args) for c in args.configs.split(",")]
    summary = report(results, views)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"args": vars(args), "results": results, **summary}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
