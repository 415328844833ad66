"""Postprocessing accuracy against exact ground truth (synthetic stand-in renders).

Prints three tables:

1. Registration: RMS geometric error of the rectified texture in normtexture pixels
   (true image position of each texel centre mapped back through the estimated pose),
   per view elevation, with the marker count, the pose error, and whether the shot
   would be flagged (postprocess thresholds).
2. Colour: held-out (leave-patches-out) CIEDE2000 per chart (ColorChecker N Ohta, BabelColor
   Average, ColorChecker SG), noise-free spectral baseline with each candidate's design
   condition number, and through the whole pipeline (rendered chart + white reference).
3. Radiometry: per-shot PSNR (linear, data range 1.0 = perfect white) of the normtexture
   against the truth, split into the parts due to noise (noisy vs noise-free twin
   run), registration (estimated vs true pose, noise-free), and colour (the fitted
   correction applied to the exact camera RGB of the sample).

Usage: ``python benchmarks/postprocess_accuracy.py [--scale 1.0] [--resolution 1024]``
(scale 1.0 = the seed's raw size 3032 x 2008). Grazing views to 85 deg at the small camera and at
the seed's raw size (docs/registration.md)::

    python benchmarks/postprocess_accuracy.py --resolution 256 --skip-radiometry \\
        --cameras sim-rig.yaml sim-rig-6mp.yaml --thetas 0 30 60 70 75 80 85

Each registration row: the marker count, how the shots were registered (``markers``, the pose
prior refined by the marker images ``prior+markers``, or the ``prior`` alone), the error of the
pose used and of the commanded pose (``prior rms``), and the seconds per shot of the registration.

``--mitsuba`` prints only the registration of shots rendered by the rig simulator's Mitsuba camera
(H1 and H2 rings and 70/80 deg, ``benchmarks/grazing_mitsuba.py``) for the ``--cameras`` configs
(default sim-rig.yaml), with the previous and the fast pose fit side by side::

    python benchmarks/postprocess_accuracy.py --mitsuba --resolution 256 --spp 4 --azimuths 2 \
        --cameras sim-rig.yaml

``--white`` prints only the white-strategy trade table (nearest / separable / every configuration:
radiometric error against truth and white-shot count) of ``benchmarks/white_strategies.py``.

Against the rig simulator (Mitsuba): measure a run, postprocess it, render the
simulator's ground truth at the same sampling and resolution, then compare::

    btfrig measure CFG --out RUN            # sim.renderer: mitsuba
    btfrig postprocess RUN --resolution 128
    btfrig groundtruth MATERIAL --sampling CSV --resolution 128 -o GT.zarr
    python benchmarks/postprocess_accuracy.py --compare RUN/normtextures.zarr GT.zarr
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from btfrig.frames import angle_between, dir_from_angles
from btfrig.holder import DEFAULT_HOLDER as L
from btfrig.postprocess import spectra
from btfrig.postprocess.camcal import CameraModel
from btfrig.postprocess.colourcal import fit_colour_correction
from btfrig.postprocess.markers import detect_markers
from btfrig.postprocess.pipeline import postprocess_run, process_sample_shot
from btfrig.postprocess.raw import decode_raw
from btfrig.postprocess.raw import read_bayer
from btfrig.postprocess.region import Bracket, Exposure
from btfrig.postprocess.registration import (Registration, RegistrationError, estimate_registration, image_to_plane,
                                             pose_registration)
from btfrig.postprocess.shots import (DEFAULT_SETTINGS, SHOT_PATHS, ShotFlag, bracket_markers, measure_shot,
                                      register_shot)
from btfrig.testing.synthetic import (SAMPLE_PATCHES, SynthCamera, look_at_pose, perturb_pose, project_points,
                                          render_cfa, sample_truth, sample_weights, write_dng)


def registration_table(cam, res, thetas, n_phi, tmp, *, label="", shot_paths=SHOT_PATHS):
    """Registration error per view elevation for both shot paths, with the pose prior (module docstring)."""
    s = {**DEFAULT_SETTINGS, "resolution": res}
    camm = CameraModel(cam.K, np.asarray(cam.dist, float), (cam.width, cam.height))
    xy = L.texel_centres(res).reshape(-1, 2)[::97]
    print(f"\n## Registration{label}: RMS error of the rectified geometry, normtexture px ({res}x{res}), "
          f"raw {cam.width}x{cam.height}; the pose prior is the commanded pose (truth off by up to 0.3 deg, 0.5 mm)")
    print(f"{'shot path':<10} {'theta_v':>7} {'shots':>5} {'markers':>7} {'method':>24} {'pose rms':>9} "
          f"{'H rms':>8} {'max':>7} {'prior rms':>9} {'view err deg':>12} {'flagged':>7} {'s/shot':>7}")
    for th in thetas:
        acc = {p: {"err": [], "herr": [], "nm": [], "verr": [], "perr": [], "flagged": 0, "methods": {}, "t": []}
               for p in shot_paths}
        for k in range(n_phi):
            rng = np.random.default_rng(int(1000 * th + k))
            view = dir_from_angles(np.deg2rad(th), 0.4 + 2 * np.pi * k / n_phi)
            R0, t0 = look_at_pose(view, cam.distance)  # the commanded pose
            R, t = perturb_pose(R0, t0, rng, rot_deg=0.3, trans_m=0.0005)
            # a camera integrates over its pixel: at grazing views the plate under one pixel spans several mm,
            # which the stand-in's point samples must resolve (1.2 mm apart)
            mm_per_px = 1000 * cam.distance / (cam.f_px * max(np.cos(np.deg2rad(th)), 1e-3))
            ss = int(np.clip(np.ceil(mm_per_px / 1.2), 2, 8))
            cfa = render_cfa(cam, R, t, target="sample", light_dir=[0, 0, 1], exposure=1.0, rng=rng, supersample=ss)
            write_dng(tmp / "r.dng", cfa, black_level=cam.black_level, white_level=cam.white_level)
            frames = [{"path": str(tmp / "r.dng"), "exposure_s": 1.0, "gain": 1.0, "view_dir": list(view),
                       "light_dir": [0.0, 0.0, 1.0]}]
            uv = project_points(np.c_[xy, np.zeros(len(xy))], R, t, cam)

            def err_of(r):
                e = (image_to_plane(r, uv) - xy) / (L.opening_size / res)
                return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

            for path in shot_paths:
                a = acc[path]
                t_0 = time.perf_counter()
                if path == "full-frame":
                    rad = decode_raw(tmp / "r.dng").rgb
                    corners = detect_markers(rad)
                    lum = rad.mean(axis=-1)

                    def luminance_at(x0, y0, x1, y1, lum=lum):
                        x0, y0 = max(int(x0), 0), max(int(y0), 0)
                        return lum[y0:max(int(y1), y0), x0:max(int(x1), x0)], (x0, y0)
                    size = (rad.shape[1], rad.shape[0])
                else:
                    br = Bracket([Exposure(read_bayer(tmp / "r.dng"), 1.0)], noise_floor=s["noise_floor"])
                    corners, luminance_at, size = bracket_markers(br), br.luminance, br.size
                a["nm"].append(len(corners))
                try:
                    reg, _ = register_shot(corners, frames, luminance_at=luminance_at, frame_size=size, resolution=res,
                                           settings=s, layout=L, camera=camm, check_pose=True,
                                           pose_prior=lambda fr: (R0, t0))
                except ShotFlag:
                    reg = None
                    a["flagged"] += 1
                a["t"].append(time.perf_counter() - t_0)
                a["perr"].append(err_of(pose_registration(R0, t0, camm, method="prior", sigma_px=0.0)))
                if reg is None:
                    continue
                a["methods"][reg.method] = a["methods"].get(reg.method, 0) + 1
                a["err"].append(err_of(reg))
                try:
                    a["herr"].append(err_of(estimate_registration(corners, min_markers=s["min_markers"])))
                except RegistrationError:
                    pass
                a["verr"].append(float(np.rad2deg(angle_between(reg.view_dir, -R.T @ t))))

        def f(v, agg):
            return f"{agg(v):.3f}" if v else "-"

        def rms(v):
            return np.sqrt(np.mean(np.square(v)))

        for path in shot_paths:  # each elevation as soon as it is done (a raw-size table takes long)
            a = acc[path]
            meth = ",".join(f"{m} {n}" for m, n in sorted(a["methods"].items())) or "-"
            print(f"{path:<10} {th:>7} {n_phi:>5} {np.mean(a['nm']):>7.1f} {meth:>24} "
                  f"{f(a['err'], rms):>9} {f(a['herr'], rms):>8} {f(a['err'], max):>7} "
                  f"{f(a['perr'], rms):>9} {f(a['verr'], np.mean):>12} {a['flagged']:>7} "
                  f"{np.mean(a['t']):>7.2f}", flush=True)


def camera_of_config(name) -> SynthCamera:
    """The stand-in camera with a shipped config's sensor size, focal length and distortion."""
    import yaml

    from btfrig.resources import resolve

    c = yaml.safe_load(Path(resolve(name)).read_text())["camera"]
    d = c.get("distortion") or {}
    return SynthCamera(int(c["width"]), int(c["height"]), float(c["intrinsics"]["fx"]), 1.0,
                       tuple(float(d.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")))


def colour_baseline(chart=spectra.DEFAULT_CHART):
    """Noise-free held-out fit of a chart: camera RGB of its spectra (recovered for Lab-only charts) under D65
    against its reference (:func:`btfrig.postprocess.spectra.chart_reference_srgb`)."""
    r = spectra.chart_reflectances(chart)
    cam = spectra.camera_rgb(r) / spectra.camera_rgb(np.ones(31))
    return fit_colour_correction(cam, spectra.chart_reference_srgb(chart), homogeneous_only=False)


#: The charts of the per-chart colour table.
CHARTS = ("ColorChecker N Ohta", "BabelColor Average", "ColorChecker SG")


def psnr(a, b, valid):
    mse = float(np.mean((np.asarray(a, np.float64)[valid] - np.asarray(b, np.float64)[valid]) ** 2))
    return 10 * np.log10(1.0 / mse) if mse > 0 else float("inf")


def radiometry(cam, res, tmp, thetas, shot_paths=SHOT_PATHS):
    from btfrig.postprocess.calibrate import group_shots, prepare_calibration
    from btfrig.runformat import read_run

    vd = np.array([dir_from_angles(np.deg2rad(t), 0.4) for t in thetas])
    ld = np.array([dir_from_angles(0, 0), dir_from_angles(np.deg2rad(45), 3.0)])
    rendered = {}
    for noise in (True, False):
        d = tmp / f"run_noise{int(noise)}"
        t0 = time.perf_counter()
        from btfrig.testing.synthrun import make_synthetic_run

        truth = make_synthetic_run(d, cam=cam, view_dirs=vd, light_dirs=ld, white="all", seed=5, noise=noise)
        print(f"(rendered {'noisy' if noise else 'noise-free'} run in {time.perf_counter() - t0:.0f} s)", flush=True)
        rendered[noise] = (read_run(d), truth)
    out = {}
    for path in shot_paths:
        settings = {**DEFAULT_SETTINGS, "resolution": res, "shot_path": path}
        runs = {noise: (run, prepare_calibration(run, settings=settings), truth)
                for noise, (run, truth) in rendered.items()}
        out[path] = _radiometry_table(runs, res, path)
    return out


def _radiometry_table(runs, res, path):
    from btfrig.postprocess.calibrate import group_shots

    cc_summary = runs[True][1].summary["colour_chart"]
    # colour part: the fitted correction applied to the exact white-referenced camera RGB of the sample
    cal_clean = runs[False][1]
    xy = L.texel_centres(res)
    w = sample_weights(xy, box=L.opening_size / res)
    refl = spectra.chart_reflectances()[list(SAMPLE_PATCHES)]
    cam_rgb = w @ (spectra.camera_rgb(refl) / spectra.camera_rgb(np.ones(31)))
    colour_only = cal_clean.colour.apply(cam_rgb.astype(np.float32))
    truth_n = sample_truth(res, [0, 0, 1])
    psnr_colour = psnr(colour_only, truth_n, np.ones((res, res), bool))
    print(f"\n## Radiometry ({path} shot path): PSNR (dB, linear, data range 1.0) of the {res}x{res} normtexture "
          f"vs truth")
    print(f"{'theta_v':>7} {'theta_l':>7} {'total':>7} {'noise':>7} {'registr.':>8} {'colour':>7} "
          f"{'true pose, no noise':>20}")
    for shot_n, shot_c in zip(group_shots(runs[True][0], "sample"), group_shots(runs[False][0], "sample")):
        t = runs[False][2]["shots"][shot_c["shot"]]
        gt = sample_truth(res, t["light_dir"])
        tex_n, val_n, *_ = process_sample_shot(shot_n, runs[True][1], resolution=res)
        tex_c, val_c, *_ = process_sample_shot(shot_c, cal_clean, resolution=res)
        reg_true = Registration(H=np.eye(3), camera=cal_clean.camera, R=t["R"], t=t["t"])
        try:
            m = measure_shot(shot_c["frames"], resolution=res, settings=cal_clean.settings, darks=cal_clean.darks,
                             camera=cal_clean.camera, registration=reg_true)
        except ShotFlag as exc:
            print(f"{shot_c['shot']}: {exc}")
            continue
        E, _ = cal_clean.white.lookup(shot_c["frames"][0]["view_dir"], shot_c["frames"][0]["light_dir"],
                                      resolution=res)
        tex_t = cal_clean.colour.apply(m.texture / E)
        v = val_n & val_c & m.valid
        if not v.any():
            print(f"{np.rad2deg(np.arccos(t['view_dir'][2])):>7.0f}  flagged")
            continue
        print(f"{np.rad2deg(np.arccos(t['view_dir'][2])):>7.0f} {np.rad2deg(np.arccos(t['light_dir'][2])):>7.0f} "
              f"{psnr(tex_n, gt, v):>7.2f} {psnr(tex_n, tex_c, v):>7.2f} {psnr(tex_c, tex_t, v):>8.2f} "
              f"{psnr_colour:>7.2f} {psnr(tex_t, gt, v):>20.2f}")
    return cc_summary


def compare_stacks(measured, truth):
    """PSNR table of a postprocessed stack against a ground-truth stack (same sampling and size)."""
    from btfrig.stackformat import open_stack

    a, g = open_stack(measured), open_stack(truth)
    if a.shape != g.shape:
        raise SystemExit(f"{measured}: shape {a.shape} != ground truth {g.shape}")
    print(f"\n## PSNR (dB, linear, data range 1.0) of {measured} vs ground truth {truth}")
    print(f"{'view':>4} {'light':>5} {'theta_v':>7} {'theta_l':>7} {'PSNR':>6} {'gain-corr.':>10} "
          f"{'mean R,G,B measured':>22} {'truth':>22} {'valid':>6}")
    for v in range(a.shape[0]):
        for li in range(a.shape[1]):
            tv = np.rad2deg(np.arccos(a.nominal_view_dir[v][2]))
            tl = np.rad2deg(np.arccos(a.nominal_light_dir[li][2]))
            if not a.shot_ok[v, li]:
                print(f"{v:>4} {li:>5} {tv:>7.0f} {tl:>7.0f}  flagged")
                continue
            x, y = np.asarray(a.normtex[v, li], np.float64), np.asarray(g.normtex[v, li], np.float64)
            m = np.asarray(a.valid[v, li]) & np.asarray(g.valid[v, li])
            k = (x[m] * y[m]).sum(0) / (x[m] ** 2).sum(0)  # per-channel gain: PSNR without the colour bias
            mx, my = x[m].mean(0), y[m].mean(0)
            print(f"{v:>4} {li:>5} {tv:>7.0f} {tl:>7.0f} {psnr(x, y, m):>6.2f} {psnr(x * k, y, m):>10.2f} "
                  f"{' '.join(f'{c:.4f}' for c in mx):>22} {' '.join(f'{c:.4f}' for c in my):>22} {m.mean():>6.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare", nargs=2, metavar=("STACK", "GROUND_TRUTH"), default=None,
                    help="only compare a postprocessed stack with a ground-truth stack")
    ap.add_argument("--scale", type=float, default=1.0, help="raw size as a fraction of 3032 x 2008")
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--azimuths", type=int, default=2)
    ap.add_argument("--thetas", type=float, nargs="+", default=[0, 15, 30, 45, 60, 70, 75, 80, 85],
                    help="view elevations of the registration table, degrees")
    ap.add_argument("--skip-radiometry", action="store_true")
    ap.add_argument("--white", action="store_true",
                    help="only the white-strategy trade table (benchmarks/white_strategies.py: measures a small run)")
    ap.add_argument("--white-run", type=Path, default=None, help="with --white: reuse this white-all run")
    ap.add_argument("--white-rings", default="small", help="with --white: sampling of the measured run")
    ap.add_argument("--shot-paths", nargs="+", choices=SHOT_PATHS, default=list(SHOT_PATHS),
                    help="shot paths of the registration table")
    ap.add_argument("--cameras", nargs="+", default=None, metavar="CONFIG",
                    help="registration table for the cameras of these configs (e.g. sim-rig.yaml sim-rig-6mp.yaml: "
                         "the small camera and the seed's raw size) instead of --scale")
    ap.add_argument("--mitsuba", action="store_true",
                    help="only the registration table of Mitsuba-rendered shots (benchmarks/grazing_mitsuba.py)")
    ap.add_argument("--rings", nargs="+", choices=("h1", "h2", "-"), default=["h1", "h2", "-"],
                    help="with --mitsuba: the samplings' rings ('-': 70 and 80 deg)")
    ap.add_argument("--spp", type=int, default=4, help="with --mitsuba: samples per pixel of the renders")
    args = ap.parse_args(argv)
    if args.mitsuba:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from grazing_mitsuba import mitsuba_table

        tmp = Path(tempfile.mkdtemp(prefix="pp_acc_mi_"))
        try:
            thetas = None if "--thetas" not in (argv if argv is not None else sys.argv) else args.thetas
            for name in args.cameras or ["sim-rig.yaml"]:
                mitsuba_table(name, res=args.resolution, rings=args.rings, thetas=thetas, n_shots=args.azimuths,
                              spp=args.spp, tmp=tmp)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return
    if args.compare:
        compare_stacks(*args.compare)
        return
    if args.white:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import white_strategies

        white_strategies.main(["--rings", args.white_rings, "--resolution", str(min(args.resolution, 64))]
                              + (["--run", str(args.white_run)] if args.white_run else []))
        return
    cam = SynthCamera().scaled(args.scale)
    tmp = Path(tempfile.mkdtemp(prefix="pp_acc_"))
    try:
        thetas = [int(t) if float(t).is_integer() else t for t in args.thetas]
        if args.cameras:
            for name in args.cameras:
                registration_table(camera_of_config(name), args.resolution, thetas, args.azimuths, tmp,
                                   label=f" ({name} camera)", shot_paths=args.shot_paths)
        else:
            registration_table(cam, args.resolution, thetas, args.azimuths, tmp, shot_paths=args.shot_paths)
        print("\n## Colour: held-out (leave-patches-out) CIEDE2000 per chart, noise-free spectra (Nikon 5100, D65)")
        print(f"{'chart':<22} {'patches':>7} {'method':<18} {'mean':>6} {'max':>6} {'design cond.':>12}")
        for chart in CHARTS:
            base = colour_baseline(chart)
            for name, sc in base.candidates.items():
                print(f"{chart:<22} {sc.size:>7} {name:<18} {sc.mean():>6.2f} {sc.max():>6.2f} "
                      f"{base.conditioning[name]['condition']:>12.1f}")
            for name, why in base.refused.items():
                print(f"{chart:<22} {'':>7} {name:<18} refused: {why}")
        from btfrig import charts

        de = charts.recovered_error(charts.load_chart(charts.SG))
        print(f"(ColorChecker SG: spectra recovered from its D50 Lab (btfrig.charts, Otsu 2018), back to Lab within "
              f"dE00 mean {de.mean():.3f} max {de.max():.3f}; reference = the given Lab adapted to D65)")
        if not args.skip_radiometry:
            for path, cc in radiometry(cam, args.resolution, tmp, [0, 30, 60, 75]).items():
                if cc:
                    for name, sc in cc["candidates"].items():
                        print(f"{'pipeline (' + path + '): rendered chart, noisy':<42} {name:<18} "
                              f"{sc['mean']:>6.2f} {sc['max']:>6.2f}")
                    print(f"chosen ({path}): {cc['method']} (white rule {cc['white_rule']})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
