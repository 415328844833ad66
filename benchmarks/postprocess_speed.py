"""Postprocessing speed: seconds per shot per stage on one core, and run throughput with Dask.

Table 1: one sample shot at the seed's raw size (3032 x 2008, 45 deg view, a 2-exposure
bracket with its darks), each stage timed alone (median of ``--repeat``), single-threaded
(OpenCV and BLAS limited to one thread), for the full-frame path ("before") and the region
path ("after", the default), as seconds and as ratios to the bare decode of the same
frames in the same run (rawpy read + OpenCV bilinear demosaic); then both paths end to
end (measurement, white division, colour correction) with their peak traced memory (tracemalloc:
numpy and OpenCV arrays), and the region path's whole shot as ``btfrig postprocess`` runs it
(``process_sample_shot``: also the per-texel noise estimate, the edge blend and the fill of
invalid texels; a flat white).
Table 2: a small synthetic run postprocessed in-process and with a Dask LocalCluster of
``--workers`` processes; seconds per shot and the extrapolation to 81 x 81 = 6561 shots.

Usage: ``python benchmarks/postprocess_speed.py [--scale 1.0] [--out-resolution 1024]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import io  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from btfrig.frames import dir_from_angles  # noqa: E402
from btfrig.postprocess.camcal import CameraModel  # noqa: E402
from btfrig.postprocess.hdr import merge_exposures  # noqa: E402
from btfrig.postprocess.markers import detect_markers  # noqa: E402
from btfrig.postprocess.pipeline import postprocess_run, process_sample_shot  # noqa: E402
from btfrig.postprocess.raw import decode_raw  # noqa: E402
from btfrig.postprocess.registration import estimate_registration, rectify  # noqa: E402
from btfrig.testing.synthetic import SynthCamera, look_at_pose, render_cfa, write_dng  # noqa: E402
from btfrig.testing.synthrun import make_synthetic_run  # noqa: E402


def _t(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _bracket(cam, tmp, exposures=(1.0, 4.0)):
    """A 45 deg sample shot as a 2-exposure bracket (the long one clips the bright plate), and its darks."""
    R, t = look_at_pose(dir_from_angles(np.deg2rad(45), 0.4), cam.distance)
    frames, darks = [], {}
    for b, e in enumerate(exposures):
        cfa = render_cfa(cam, R, t, target="sample", light_dir=[0, 0, 1], exposure=e, rng=np.random.default_rng(b))
        write_dng(tmp / f"b{b}.dng", cfa, black_level=cam.black_level, white_level=cam.white_level)
        dark = render_cfa(cam, R, t, target="sample", light_dir=[0, 0, 1], exposure=e, lamp_on=False,
                          rng=np.random.default_rng(10 + b))
        darks[0.01 * e] = (dark.astype(np.float32) - cam.black_level)
        frames.append({"path": str(tmp / f"b{b}.dng"), "exposure_s": 0.01 * e, "gain": 1.0, "bracket_index": b,
                       "view_dir": dir_from_angles(np.deg2rad(45), 0.4).tolist(), "light_dir": [0.0, 0.0, 1.0]})
    return frames, darks


def _cpu(fn, repeat):
    """Median CPU seconds of this process (all threads) per call: what a loaded machine does not inflate."""
    ts = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        ts.append(time.process_time() - t0)
    return float(np.median(ts))


def bare_decode(paths):
    """The floor: rawpy read of every frame + OpenCV's bilinear demosaic (uint16), nothing else."""
    import cv2
    import rawpy

    for p in paths:
        with rawpy.imread(str(p)) as raw:
            cv2.cvtColor(raw.raw_image_visible, cv2.COLOR_BayerBG2RGB)


def _peak_mib(fn):
    import tracemalloc

    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def stage_table(cam, res, repeat, tmp):
    """Both shot paths stage by stage on one 2-exposure bracket, as ratios to the bare decode of its frames."""
    import cv2

    from btfrig.postprocess import spectra
    from btfrig.postprocess.colourcal import fit_colour_correction
    from btfrig.postprocess.markers import detect_markers_coarse
    from btfrig.postprocess.raw import read_bayer
    from btfrig.postprocess.region import Bracket, Exposure, opening_window
    from btfrig.postprocess.shots import DEFAULT_SETTINGS, MARKER_DECIMATION, measure_shot

    cv2.setNumThreads(1)
    frames, darks = _bracket(cam, tmp)
    paths = [f["path"] for f in frames]
    camm = CameraModel(cam.K, np.zeros(5), (cam.width, cam.height))
    exps = [f["exposure_s"] for f in frames]
    floor, _ = _t(lambda: bare_decode(paths), repeat)
    refl = spectra.chart_reflectances()
    cc = fit_colour_correction(spectra.camera_rgb(refl), spectra.reference_srgb(refl))
    E = np.ones((res, res, 3), np.float32)
    settings = {**DEFAULT_SETTINGS, "resolution": res}

    before = []
    s, frs = _t(lambda: [decode_raw(p, dark_cfa=darks[e]) for p, e in zip(paths, exps)], repeat)
    before.append(("decode + dark + bilinear demosaic, 2 frames", s))
    s, (rad, valid) = _t(lambda: merge_exposures([f.rgb for f in frs], exps, saturated=[f.saturated for f in frs],
                                                 full_scale=frs[0].full_scale), repeat)
    before.append(("HDR merge (2-exposure bracket, whole frame)", s))
    s, corners = _t(lambda: detect_markers(rad), repeat)
    before.append((f"markers on the whole frame + edge refinement ({len(corners)})", s))
    s, reg = _t(lambda: estimate_registration(corners, camera=camm), repeat)
    before.append(("pose (solvePnP IPPE + LM)", s))
    s, (tex, _) = _t(lambda: rectify(rad, reg, resolution=res, invalid=~valid), repeat)
    before.append((f"resample to {res}x{res} (whole frame)", s))
    s, _ = _t(lambda: cc.apply(tex / E), repeat)
    before.append((f"white division + colour correction ({res}x{res})", s))
    del frs, rad, valid

    after = []
    s, bay = _t(lambda: [read_bayer(p) for p in paths], repeat)
    after.append(("read photosites (uint16), 2 frames", s))
    br = Bracket([Exposure(b, e, darks[e]) for b, e in zip(bay, exps)], noise_floor=settings["noise_floor"])
    f = MARKER_DECIMATION
    s, small = _t(lambda: br.decimated_luminance(f), repeat)
    after.append((f"{f}x-decimated HDR luminance", s))
    s, corners2 = _t(lambda: detect_markers_coarse(small, factor=f, luminance_at=br.luminance), repeat)
    after.append((f"markers decimated + full-res windows ({len(corners2)})", s))
    s, reg2 = _t(lambda: estimate_registration(corners2, camera=camm), repeat)
    after.append(("pose (solvePnP IPPE + LM)", s))
    win = opening_window(reg2, frame_size=br.size)
    s, (rad2, valid2, _, org) = _t(lambda: br.radiance(*win), repeat)
    npx = (win[2] - win[0]) * (win[3] - win[1])
    after.append((f"dark + demosaic + merge, opening window ({npx / (cam.width * cam.height):.0%} of frame)", s))
    s, (tex2, _) = _t(lambda: rectify(rad2, reg2, resolution=res, invalid=~valid2, origin=org, frame_size=br.size),
                      repeat)
    after.append((f"resample to {res}x{res} (window)", s))
    s, _ = _t(lambda: cc.apply(tex2 / E), repeat)
    after.append((f"white division + colour correction ({res}x{res})", s))
    del bay, br, small, rad2, valid2

    shot, cpu = {}, {"bare decode": _cpu(lambda: bare_decode(paths), repeat)}
    for path in ("full-frame", "region"):
        st = {**settings, "shot_path": path}

        def one(st=st):
            cc.apply(measure_shot(frames, resolution=res, settings=st, darks=darks, camera=camm).texture / E)

        shot[path], _ = _t(one, repeat)
        cpu[path] = _cpu(one, repeat)
    peak = {p: _peak_mib(lambda p=p: measure_shot(frames, resolution=res, settings={**settings, "shot_path": p},
                                                  darks=darks, camera=camm))
            for p in ("full-frame", "region")}
    # the whole shot as btfrig postprocess runs it: also the per-texel noise, the edge blend and the fill
    whole = "region, whole shot (+ noise, blend, fill)"
    cal = _ShotCalibration(settings, darks, camm, cc, E)
    shot_rec = {"frames": frames}

    def full():
        assert process_sample_shot(shot_rec, cal, resolution=res, noise_out={})[4], "the benchmark shot was flagged"

    shot[whole], _ = _t(full, repeat)
    cpu[whole] = _cpu(full, repeat)
    peak[whole] = _peak_mib(full)
    quiet = "region, whole shot, postprocess.noise: false"

    def no_noise():
        assert process_sample_shot(shot_rec, cal, resolution=res, noise_out=None)[4], "the benchmark shot was flagged"

    shot[quiet], _ = _t(no_noise, repeat)
    cpu[quiet] = _cpu(no_noise, repeat)
    peak[quiet] = _peak_mib(no_noise)
    print(f"\n## One sample shot, 2-exposure bracket, raw {cam.width}x{cam.height}, output {res}x{res}, one core")
    print(f"bare decode (rawpy read + OpenCV bilinear demosaic) of the 2 frames: {floor:.3f} s = 1.00")
    for title, rows in (("before: full-frame path", before), ("after: region path (default)", after)):
        print(f"\n{title:<66} {'s':>7} {'x decode':>9}")
        for name, v in rows:
            print(f"{name:<66} {v:>7.3f} {v / floor:>9.2f}")
        tot = sum(v for _, v in rows)
        print(f"{'sum of stages':<66} {tot:>7.3f} {tot / floor:>9.2f}")
    print(f"\n{'per shot, end to end (measure_shot + white + colour)':<52} {'s':>7} {'x decode':>9} {'cpu s':>7} "
          f"{'x decode':>9} {'peak MiB':>9}")
    print(f"{'bare decode':<52} {floor:>7.3f} {1.0:>9.2f} {cpu['bare decode']:>7.3f} {1.0:>9.2f} {'':>9}")
    for p in ("full-frame", "region", whole, quiet):
        print(f"{p:<52} {shot[p]:>7.3f} {shot[p] / floor:>9.2f} {cpu[p]:>7.3f} {cpu[p] / cpu['bare decode']:>9.2f} "
              f"{peak[p]:>9.0f}")
    d = np.abs(tex2 - tex)[np.isfinite(tex) & np.isfinite(tex2)]
    print(f"region vs full-frame texture: max |diff| / max value {d.max() / max(float(np.max(tex)), 1e-12):.2e}; "
          f"corner shift max {max(np.abs(corners2[k] - corners[k]).max() for k in corners if k in corners2):.3f} px")
    return shot["region"]


class _FlatWhite:
    """A white reference of one value everywhere (the benchmark's shot has no white shots)."""

    def __init__(self, E):
        self.E = E

    def lookup(self, view_dir, light_dir, *, resolution):
        return self.E, "flat (benchmark)"


class _ShotCalibration:
    """What :func:`btfrig.postprocess.pipeline.process_sample_shot` reads of a run's calibration."""

    def __init__(self, settings, darks, camera, colour, E):
        from btfrig.holder import DEFAULT_HOLDER
        from btfrig.postprocess.noise import sensor_noise

        self.settings, self.darks, self.camera, self.colour = settings, darks, camera, colour
        self.white, self.layout, self.pose_prior, self.noise = _FlatWhite(E), DEFAULT_HOLDER, None, sensor_noise(None)


def throughput(cam, res, workers, tmp, n_views=3, n_lights=2):
    vd = np.array([dir_from_angles(np.deg2rad(t), 0.4) for t in (0, 30, 60)[:n_views]])
    ld = np.array([dir_from_angles(np.deg2rad(t), 2.0 + k) for k, t in enumerate((0, 45, 30, 60, 15, 50)[:n_lights])])
    d = tmp / f"run_{cam.width}"
    make_synthetic_run(d, cam=cam, view_dirs=vd, light_dirs=ld, seed=2)
    n = len(vd) * len(ld)
    rows = []
    for w in (1, workers):
        t0 = time.perf_counter()
        s = postprocess_run(d, out=tmp / f"st_{w}.zarr", resolution=res, workers=w, progress_stream=io.StringIO())
        el = time.perf_counter() - t0
        per = (el - s["timing_s"]["calibration"] - s["timing_s"]["cluster_start"]) / n
        rows.append((w, el, s["timing_s"]["calibration"], s["timing_s"]["cluster_start"], per))
    print(f"\n## Throughput, raw {cam.width}x{cam.height}, output {res}x{res}, {n} sample shots "
          f"(+ {len(vd) + len(ld) - 1} white, 1 chart, 1 dark)")
    print(f"{'workers':>7} {'total s':>8} {'calib s':>8} {'cluster s':>9} {'s/shot':>7} {'81x81 run (min)':>16}")
    for w, el, cal, clu, per in rows:
        print(f"{w:>7} {el:>8.1f} {cal:>8.1f} {clu:>9.1f} {per:>7.3f} {per * 6561 / 60:>16.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out-resolution", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-throughput", action="store_true")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="pp_speed_"))
    try:
        stage_table(SynthCamera().scaled(args.scale), args.out_resolution, args.repeat, tmp)
        if not args.skip_throughput:
            # the simulator's default camera (512 x 384) and the seed's raw size, both at 256 x 256
            throughput(SynthCamera(width=512, height=384, f_px=1666.7), 256, args.workers, tmp, n_lights=6)
            throughput(SynthCamera().scaled(args.scale), 256, args.workers, tmp, n_views=2)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
