"""The noise estimate's spatial gain, texel by texel: the closed form and the white-noise field against the truth.

A texel's variance is ``G_c v_c`` (:mod:`btfrig.postprocess.noise`); ``G_c``, the sum of the squared
photosite weights of the texel through the shot's bilinear demosaic and resampling, is found two ways:

* ``bayer_sample_gain``, the closed form, where the resampling takes one sample per texel;
* ``spatial_gain``, a unit white-noise photosite field pushed through the same two steps, squared and
  smoothed over 8 texels (the general estimator; before the closed form it served every shot, smoothed over 3).

Table 1 holds each against the exact ``G_c`` (each photosite's weight measured by unit photosites on a
lattice sparser than a texel's reach, ``P x P`` passes) for five geometries: the seed's 1024^2 from a
6 MP frame and the demo's 256^2 from the small camera (one sample per texel), and 512^2 and 256^2 from
6 MP and 128^2 from the small camera (several samples: the white-noise field serves). Relative error of
``G`` per texel (RMS, 99th percentile, mean), the exact ``G``'s own texel-to-texel spread (the beat of the
sample position against the photosites, which the smoothing flattens), and each estimator's CPU time at
one thread (the closed form's from the resampling maps that the shot's texture leaves; the white noise's with its own
demosaic and resampling).

Table 2 checks the whole chain on repeated shots (``btfrig.sim.sensor.expose``, the simulator's noise law,
``--repeats`` seeds at one fixed pose, 256^2 and 128^2 from the small camera): the log ratio of the repeats'
variance to the predicted variance per texel, whose spread is the repeats' own chi-square scatter alone
(``sqrt(trigamma(k/2))``) when the prediction is right texel by texel.

Usage: ``PYTHONPATH=. python benchmarks/noise_gain.py [--repeats 48]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from btfrig.frames import dir_from_angles  # noqa: E402
from btfrig.holder import DEFAULT_HOLDER  # noqa: E402
from btfrig.postprocess.camcal import CameraModel  # noqa: E402
from btfrig.postprocess.noise import SensorNoise, bayer_sample_gain, spatial_gain  # noqa: E402
from btfrig.postprocess.raw import demosaic_bilinear  # noqa: E402
from btfrig.postprocess.region import opening_window  # noqa: E402
from btfrig.postprocess.registration import (TexelMaps, pose_registration, rectify,  # noqa: E402
                                             texel_footprint_px)
from btfrig.testing.synthetic import SynthCamera, look_at_pose  # noqa: E402

#: The simulated camera's mosaic (RGGB), colour of frame photosite [y % 2, x % 2].
TILE = np.array([[0, 1], [1, 2]], np.int8)


def _cpu(fn, repeat=5):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        ts.append(time.process_time() - t0)
    return float(np.median(ts)), out


class Geometry:
    """One shot's demosaic and resampling as linear maps of the photosite box that the opening reads."""

    def __init__(self, cam: SynthCamera, theta_deg: float, resolution: int, phi: float = 0.4):
        R, t = look_at_pose(dir_from_angles(np.deg2rad(theta_deg), phi), cam.distance)
        camera = CameraModel(cam.K, np.zeros(5), (cam.width, cam.height))
        self.reg = pose_registration(R, t, camera, method="true pose", sigma_px=0.0)
        self.resolution = resolution
        self.frame = (cam.width, cam.height)
        x0, y0, x1, y1 = opening_window(self.reg, frame_size=self.frame, layout=DEFAULT_HOLDER)
        # one photosite of halo on each side (the demosaic's reach), inside the frame
        self.box = (max(x0 - 1, 0), max(y0 - 1, 0), min(x1 + 1, cam.width), min(y1 + 1, cam.height))
        self.inner = np.s_[y0 - self.box[1]:y1 - self.box[1], x0 - self.box[0]:x1 - self.box[0]]
        self.origin = (x0, y0)
        bx0, by0, bx1, by1 = self.box
        self.channels = np.roll(TILE, (-(by0 % 2), -(bx0 % 2)), axis=(0, 1))
        self.channels = np.tile(self.channels, ((by1 - by0 + 1) // 2, (bx1 - bx0 + 1) // 2))[:by1 - by0, :bx1 - bx0]
        self.shape = (by1 - by0, bx1 - bx0)
        self.maps = TexelMaps()
        (fi, fj), _ = texel_footprint_px(self.reg, resolution=resolution)
        self.footprint = (fi, fj)

    def demosaic(self, z):
        return demosaic_bilinear(z, self.channels)[self.inner]

    def resample(self, rgb):
        return rectify(rgb, self.reg, resolution=self.resolution, origin=self.origin, frame_size=self.frame,
                       maps=self.maps)[0]

    def exact(self) -> np.ndarray:
        """``G_c`` from each photosite's own weight: unit photosites ``P`` apart, ``P^2`` passes."""
        reach = int(np.ceil(max(self.footprint))) + 4  # the samples' spread and the 4x4 of each sample
        P = reach + 1
        acc = None
        for a in range(P):
            for b in range(P):
                z = np.zeros(self.shape, np.float32)
                z[a::P, b::P] = 1.0
                t = np.asarray(self.resample(self.demosaic(z)), np.float64)
                acc = t * t if acc is None else acc + t * t
        return acc

    def keep_maps(self):
        """Resample once, as the shot's texture does before the noise estimate: its maps are then kept."""
        self.resample(self.demosaic(np.zeros(self.shape, np.float32)))

    def closed_form(self):
        single = self.maps.single_sample(self.reg)
        return None if single is None else bayer_sample_gain(*single, TILE, self.origin)

    def white_noise(self, smooth_texels=None):
        """:func:`spatial_gain` of this geometry, smoothed over ``smooth_texels`` (None: its default)."""
        kw = {} if smooth_texels is None else {"smooth_texels": smooth_texels}
        return spatial_gain(self.demosaic, self.resample, self.shape, **kw)


def gain_table(cases):
    print("## Spatial gain G per texel against the exact G (interior texels, all three channels)")
    print(f"{'geometry':<34} {'texel px':>9} {'exact spread':>12} {'estimator':<26} {'rms err':>8} {'p99 err':>8} "
          f"{'mean err':>9} {'CPU s':>7}")
    for name, cam, theta, res in cases:
        g = Geometry(cam, theta, res)
        ex = g.exact()
        m = np.zeros((res, res), bool)
        b = max(res // 40, 3)
        m[b:-b, b:-b] = True
        spread = float(np.mean(ex[m].std(axis=0) / ex[m].mean(axis=0)))
        fp = f"{g.footprint[0]:.2f}x{g.footprint[1]:.2f}"
        rows = []
        g.keep_maps()
        s, cf = _cpu(g.closed_form)
        if cf is not None:
            rows.append(("closed form (one sample)", cf, s))
        s, wn = _cpu(g.white_noise)
        rows.append(("white noise, smoothed 8", wn, s))
        s, wn3 = _cpu(lambda: g.white_noise(3.0))
        rows.append(("white noise, smoothed 3", wn3, s))
        s, wn0 = _cpu(lambda: g.white_noise(0.0))
        rows.append(("white noise, unsmoothed", wn0, s))
        for k, (est, val, s) in enumerate(rows):
            r = val[m] / ex[m] - 1
            lead = f"{name:<34} {fp:>9} {spread:>12.3f}" if k == 0 else f"{'':<34} {'':>9} {'':>12}"
            print(f"{lead} {est:<26} {np.sqrt(np.mean(r ** 2)):>8.4f} {np.quantile(np.abs(r), 0.99):>8.4f} "
                  f"{r.mean():>+9.4f} {s:>7.4f}")


def repeated_table(repeats, tmp, res=256):
    """The whole chain on ``repeats`` seeded shots of one pose: predicted against the repeats' variance."""
    from scipy.special import polygamma

    from btfrig.postprocess.noise import merged_variance
    from btfrig.postprocess.shots import DEFAULT_SETTINGS, measure_shot
    from btfrig.sim.sensor import expose
    from btfrig.testing.synthetic import render_cfa, write_dng

    cam = SynthCamera().scaled(0.2)
    full_well, read_e = 20000.0, 3.0
    sensor = {"black_level": cam.black_level, "white_level": cam.white_level, "bits": 14, "full_well_e": full_well,
              "read_noise_e": read_e, "electrons_per_unit": 1.0}
    noise = SensorNoise((cam.white_level - cam.black_level) / full_well, read_e)
    theta, phi, light, level = 30.0, 0.3, (0.5, 0.0, 0.6), 0.15
    R, t = look_at_pose(dir_from_angles(np.deg2rad(theta), phi), cam.distance)
    mean_dn = render_cfa(cam, R, t, target="sample", light_dir=light, exposure=1.0, noise=False,
                         supersample=2).astype(np.float64) - cam.black_level
    ms = []
    reg = None
    for k in range(repeats):
        raw = expose(mean_dn * level / noise.dn_per_e, exposure_s=1.0, gain=1.0, sensor=sensor, seed=1000 * k,
                     mosaic_input=True)
        p = tmp / f"s{k}.dng"
        write_dng(p, raw, black_level=cam.black_level, white_level=cam.white_level, exposure_s=1.0)
        fr = [{"path": str(p), "exposure_s": 1.0, "gain": 1.0, "bracket_index": 0,
               "view_dir": dir_from_angles(np.deg2rad(theta), phi).tolist(), "light_dir": list(light)}]
        if reg is None:
            reg = measure_shot(fr, resolution=res, settings=DEFAULT_SETTINGS).registration
        ms.append(measure_shot(fr, resolution=res, settings=DEFAULT_SETTINGS, registration=reg, noise=noise))
        p.unlink()
    ok = np.logical_and.reduce([m.valid for m in ms])[2:-2, 2:-2]
    emp = np.stack([m.texture for m in ms]).var(axis=0, ddof=1)[2:-2, 2:-2][ok]
    pred = ms[0].variance[2:-2, 2:-2][ok]
    # the white-noise estimate of the same texels: the same merged-photosite variance times its gain
    v = merged_variance(ms[0].texture, [(1.0, 1.0)], noise=noise, full_scale=cam.white_level - cam.black_level,
                        noise_floor=DEFAULT_SETTINGS["noise_floor"])[2:-2, 2:-2][ok]
    used = pred / v  # the gain the pipeline used
    g = Geometry(cam, theta, res)
    g.reg = reg
    g.keep_maps()
    wn = g.white_noise()[2:-2, 2:-2][ok]
    cf = g.closed_form()
    same = "n/a" if cf is None else f"{np.max(np.abs(cf[2:-2, 2:-2][ok] / used - 1)):.1e}"
    k = repeats - 1
    want_mean, want_sd = polygamma(0, k / 2) + np.log(2 / k), np.sqrt(polygamma(1, k / 2))
    print(f"\n## The whole chain: {repeats} seeded shots of one pose (small camera {cam.width}x{cam.height}, 30 deg, "
          f"{res}^2, footprint {g.footprint[0]:.2f}x{g.footprint[1]:.2f} px), {ok.sum()} texels x 3 channels")
    print(f"log(variance of the repeats / predicted variance), per texel; chi-square alone: mean {want_mean:+.4f}, "
          f"sd {want_sd:.4f}")
    print(f"{'prediction':<44} {'mean R':>8} {'mean G':>8} {'mean B':>8} {'sd R':>7} {'sd G':>7} {'sd B':>7} "
          f"{'sd / chi2':>9}")
    wn3 = g.white_noise(3.0)[2:-2, 2:-2][ok]
    for name, pv in (("btfrig postprocess (the pipeline's variance)", pred), ("white-noise gain, smoothed 8", v * wn),
                     ("white-noise gain, smoothed 3", v * wn3)):
        lr = np.log(emp / pv)
        mu, sd = lr.mean(axis=0), lr.std(axis=0)
        print(f"{name:<44} {mu[0]:>+8.4f} {mu[1]:>+8.4f} {mu[2]:>+8.4f} {sd[0]:>7.4f} {sd[1]:>7.4f} {sd[2]:>7.4f} "
              f"{np.mean(sd) / want_sd:>9.2f}")
    print(f"(the pipeline's gain against the closed form of this geometry: max relative difference {same})")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=48)
    args = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)
    six = SynthCamera()
    small = SynthCamera().scaled(0.2)
    gain_table([("6 MP 3032x2008, 45 deg, 1024^2", six, 45.0, 1024),
                (f"small {small.width}x{small.height}, 30 deg, 256^2", small, 30.0, 256),
                ("6 MP 3032x2008, 45 deg, 512^2", six, 45.0, 512),
                ("6 MP 3032x2008, 45 deg, 256^2", six, 45.0, 256),
                (f"small {small.width}x{small.height}, 30 deg, 128^2", small, 30.0, 128)])
    with tempfile.TemporaryDirectory() as d:
        repeated_table(args.repeats, Path(d), 256)  # one sample per texel: the closed form
        repeated_table(args.repeats, Path(d), 128)  # several: the white-noise field


if __name__ == "__main__":
    main()
