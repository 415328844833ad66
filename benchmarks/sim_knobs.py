"""Render knobs of the simulated camera: seconds per image and error against a converged reference.

For one shot of the rig (default: corduroy sample, view 45 deg, light 30 deg, the default
512 x 384 camera) each knob is varied alone from the defaults of ``btfrig.sim.schema``;
each row renders once and is compared with a converged reference render (spectral,
high spp, deep paths, fine mesh) by PSNR in linear camera-RGB radiance with an explicit
data range: the radiance of the white reference lit along the normal (green channel).

Errors are taken over the pixels that see the sample opening. The noise floor is the sensor's own shot + read noise at the default exposure
(``--exposure``, 10 ms: the white reference at ~50 % of full scale), in the same units:
``MSE_noise = mean(L / (k t) + (sigma_r / (k t))^2)`` over the reference image, with k
electrons per radiance-second. A setting whose render MSE is below MSE_noise
(PSNR above the floor) is invisible under the camera's own noise.

RGB variants: "camera RGB" renders band-averaged camera-channel reflectances (the
spectral variant's own material spectra), "sRGB" renders sRGB and converts with a 3 x 3
matrix. The last lines report their colour error on the chart: CIEDE2000
between the 24 patches' colours from the RGB and the spectral render, both mapped to XYZ
with one 3 x 3 camera-RGB -> XYZ matrix fitted on the exact spectral values.

Usage: ``python benchmarks/sim_knobs.py [--material corduroy] [--ref-spp 256] [--quick]``
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from btfrig.holder import WHITE_REFLECTANCE, chart_patch_centres  # noqa: E402
from btfrig.sim import spectral  # noqa: E402
from btfrig.sim.cameramodel import camera_model_from_config  # noqa: E402
from btfrig.sim.materials import load_material  # noqa: E402
from btfrig.sim.scene import RigScene  # noqa: E402
from btfrig.sim.schema import sim_defaults  # noqa: E402
from sim_helpers import shot  # noqa: E402


def render(render_cfg, *, material, geometry, target="sample", seed=1, repeat=2):
    d = sim_defaults()
    rs = RigScene(load_material(material), camera_model_from_config(None), render=render_cfg, lamp=d["lamp"])
    rs.render(geometry, target=target, seed=seed + 1000)  # load + JIT (at this spp) outside the timing
    t0 = time.perf_counter()
    for r in range(repeat):
        img = rs.render(geometry, target=target, seed=seed + r)
    return img.astype(np.float64), (time.perf_counter() - t0) / repeat, rs.variant


def opening_mask(geometry, camera):
    """Pixels that see the sample opening (where the normtextures come from)."""
    import cv2

    from btfrig.holder import DEFAULT_HOLDER

    to_cam = np.linalg.inv(geometry.camera_to_world)
    c = DEFAULT_HOLDER.opening_corners()
    uv = camera.project((to_cam[:3, :3] @ c.T).T + to_cam[:3, 3])
    m = np.zeros((camera.height, camera.width), np.uint8)
    cv2.fillConvexPoly(m, np.round(uv).astype(np.int32), 1)
    return m.astype(bool)


def psnr(img, ref, data_range, mask, mse_ref=0.0):
    mse = max(float(np.mean((img[mask] - ref[mask]) ** 2)) - mse_ref, 1e-30)
    return 10 * np.log10(data_range ** 2 / mse), mse


def chart_de00(rgb_img, spec_img, geometry, camera):
    import colour

    warnings.simplefilter("ignore")
    to_cam = np.linalg.inv(geometry.camera_to_world)
    pts = np.c_[chart_patch_centres(), np.zeros(24)]
    uv = camera.project((to_cam[:3, :3] @ pts.T).T + to_cam[:3, 3])
    lamp = spectral.lamp_spectrum()
    refl = spectral.colorchecker_reflectances()
    cam_exact = spectral.camera_rgb(refl, lamp=lamp, sensitivities=spectral.camera_sensitivities())
    xyz_exact = np.einsum("pn,n,nk->pk", refl, lamp, spectral.cie_xyz_cmfs()) * spectral.DLAMBDA / np.pi
    m, *_ = np.linalg.lstsq(cam_exact, xyz_exact, rcond=None)

    def patches(img):
        return np.array([img[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4].reshape(-1, 3).mean(0) for u, v in uv])

    white = spectral.xyz_white_scale(lamp)  # Y of the white diffuser at unit irradiance
    wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    lab = [colour.XYZ_to_Lab(patches(img) @ m / white, wp) for img in (rgb_img, spec_img)]
    de = colour.delta_E(lab[0], lab[1], method="CIE 2000")
    return float(de.mean()), float(de.max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--material", default="corduroy")
    ap.add_argument("--view-deg", type=float, default=45.0)
    ap.add_argument("--light-deg", type=float, default=30.0)
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--exposure", type=float, default=0.01)
    ap.add_argument("--quick", action="store_true", help="fewer rows (a smoke run)")
    args = ap.parse_args(argv)

    base = sim_defaults()["render"]
    sens = sim_defaults()["sensor"]
    g = shot(args.view_deg, 90.0, light_theta_deg=args.light_deg, light_phi_deg=0.0)
    cam = camera_model_from_config(None)
    data_range = WHITE_REFLECTANCE * spectral.camera_rgb(1.0, lamp=spectral.lamp_spectrum(),
                                                        sensitivities=spectral.camera_sensitivities())[1]
    ref_cfg = {**base, "spectral": True, "spp": args.ref_spp, "max_depth": 8, "mesh_texels_per_mm": 8.0}
    ref, t_ref, variant = render(ref_cfg, material=args.material, geometry=g, seed=99)
    ref2, _, _ = render(ref_cfg, material=args.material, geometry=g, seed=199)
    kt = sens["electrons_per_unit"] * args.exposure
    mask = opening_mask(g, cam)
    # The reference's own Monte Carlo noise (from two seeds) is subtracted from every row's MSE.
    mse_ref = 0.5 * float(np.mean((ref[mask] - ref2[mask]) ** 2))
    ref = 0.5 * (ref + ref2)
    mse_ref *= 0.5
    mse_noise = float(np.mean(np.clip(ref[mask], 0, None) / kt + (sens["read_noise_e"] / kt) ** 2))
    floor = 10 * np.log10(data_range ** 2 / mse_noise)
    print(f"# defaults {base}")
    print(f"# {args.material}, view {args.view_deg:g} deg, light {args.light_deg:g} deg, camera "
          f"{cam.width}x{cam.height}, variant {variant}; reference: spectral, {args.ref_spp} spp, depth 8, "
          f"mesh 8/mm ({t_ref:.1f} s)")
    print(f"# errors over the {mask.sum()} pixels that see the sample opening; reference noise "
          f"(PSNR {10 * np.log10(data_range ** 2 / mse_ref):.1f} dB, two seeds averaged) subtracted")
    print(f"# PSNR data range = white reference radiance (green) = {data_range:.3f}; sensor noise floor at "
          f"{args.exposure * 1e3:g} ms: PSNR {floor:.1f} dB")
    rows = [("defaults", {})]
    rows += [(f"sampler={s}", {"sampler": s}) for s in ("independent", "stratified", "ldsampler")]
    spps = [4, 16, 32] if args.quick else [2, 4, 16, 32, 64]
    rows += [(f"spp={s}", {"spp": s}) for s in spps]
    rows += [(f"max_depth={d}", {"max_depth": d}) for d in ([2, 4] if args.quick else [2, 4, 8])]
    rows += [(f"mesh_texels_per_mm={m:g}", {"mesh_texels_per_mm": m}) for m in ([1, 4] if args.quick else [1, 4, 8])]
    rows += [("resolution_scale=2", {"resolution_scale": 2}), ("integrator=direct", {"integrator": "direct"}),
             ("crop=false", {"crop": False}),
             ("mesh_texels_per_mm=2", {"mesh_texels_per_mm": 2.0}),
             ("spectral (spp 8)", {"spectral": True}),
             ("spectral + spp=16", {"spectral": True, "spp": 16}),
             ("spectral + spp=32", {"spectral": True, "spp": 32}),
             ("spectral + spp=64", {"spectral": True, "spp": 64}),
             ("sRGB + 3x3 matrix", {"spectral": False, "rgb_mode": "srgb"}),
             ("sRGB + direct + spp=64", {"spectral": False, "rgb_mode": "srgb", "integrator": "direct", "spp": 64})]
    if not args.quick:
        rows += [("spp=128", {"spp": 128}), ("spectral + spp=128", {"spectral": True, "spp": 128}),
                 ("direct + spp=64", {"integrator": "direct", "spp": 64})]
    print(f"{'setting':<26}{'s/image':>9}{'PSNR dB':>9}{'vs floor':>10}  below noise")
    for name, change in rows:
        cfg = {**copy.deepcopy(base), **change}
        img, dt, _ = render(cfg, material=args.material, geometry=g, seed=7)
        p, mse = psnr(img, ref, data_range, mask, mse_ref)
        print(f"{name:<26}{dt:>9.3f}{p:>9.1f}{p - floor:>+10.1f}  {'yes' if mse < mse_noise else 'no'}")
    # Colour cost of the RGB variant, on the chart (noise-free enough at 64 spp).
    chart_cfg = {**base, "spectral": True, "spp": 64}
    spec_img, _, _ = render(chart_cfg, material=args.material, geometry=shot(0.0, 0.0), target="chart")
    for mode in ("camera", "srgb"):
        rgb_img, _, _ = render({**chart_cfg, "spectral": False, "rgb_mode": mode}, material=args.material,
                               geometry=shot(0.0, 0.0), target="chart")
        mean_de, max_de = chart_de00(rgb_img, spec_img, shot(0.0, 0.0), cam)
        print(f"# RGB variant ({mode} RGB) colour error on the 24-patch chart vs spectral: "
              f"mean dE00 {mean_de:.2f}, max {max_de:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
