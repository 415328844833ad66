"""Spectral data and the Mitsuba spectral pipeline: specfilm integrates like camera_rgb."""

import numpy as np
import pytest

from btfrig.sim import spectral


def test_spectra_shapes_and_normalisation():
    n = len(spectral.WAVELENGTHS)
    assert spectral.camera_sensitivities().shape == (n, 3)
    assert spectral.colorchecker_reflectances().shape == (24, n)
    y = spectral.cie_xyz_cmfs()[:, 1]
    for kind in ("D65", "blackbody"):
        s = spectral.lamp_spectrum(kind, 6000.0)
        assert np.isclose(np.sum(s * y) / np.sum(y), 1.0)
    with pytest.raises(ValueError, match="camera_model"):
        spectral.camera_sensitivities("No Such Camera")


def test_white_maps_to_srgb_white_and_rgb_matrix_is_exact_on_white():
    lamp = spectral.lamp_spectrum()
    xyz = np.einsum("n,nk->k", lamp, spectral.cie_xyz_cmfs()) * spectral.DLAMBDA / np.pi
    srgb = xyz / spectral.xyz_white_scale(lamp) @ spectral.XYZ_TO_LINEAR_SRGB.T
    assert np.allclose(srgb, 1.0, atol=2e-3)  # D65 white -> sRGB (1, 1, 1)
    m = spectral.srgb_to_camera_matrix()
    white = np.pi * spectral.camera_rgb(1.0, lamp=lamp, sensitivities=spectral.camera_sensitivities())
    assert np.allclose(m @ np.ones(3), white)


@pytest.mark.mitsuba
def test_chart_patches_render_to_their_spectral_camera_rgb():
    from btfrig.holder import chart_patch_centres
    from btfrig.sim.cameramodel import CameraModel
    from btfrig.sim.materials import load_material
    from btfrig.sim.scene import RigScene
    from btfrig.sim.schema import sim_defaults
    from sim_helpers import shot

    d = sim_defaults()
    d["render"].update(spp=32, integrator="direct")
    cam = CameraModel(512, 384, 1666.7, 1666.7, 255.5, 191.5)
    g = shot(0.0, 0.0, light_theta_deg=0.001)
    img = RigScene(load_material("flat"), cam, render=d["render"], lamp=d["lamp"]).render(g, target="chart")
    to_cam = np.linalg.inv(g.camera_to_world)
    pts = np.c_[chart_patch_centres(), np.zeros(24)]
    uv = cam.project((to_cam[:3, :3] @ pts.T).T + to_cam[:3, 3])
    got = np.array([img[int(v) - 4:int(v) + 5, int(u) - 4:int(u) + 5].reshape(-1, 3).mean(0) for u, v in uv])
    lamp_local = g.lamp_pos_world
    want = spectral.camera_rgb(spectral.colorchecker_reflectances(), lamp=spectral.lamp_spectrum(),
                               sensitivities=spectral.camera_sensitivities())
    # Irradiance at each patch: I cos / r^2 with I = E |lamp - aim|^2 (point-like spot, inside its beam).
    p = pts - lamp_local
    r2 = np.sum(p ** 2, axis=1)
    irr = np.sum(lamp_local ** 2) * (-p[:, 2] / np.sqrt(r2)) / r2
    assert np.allclose(got, want * irr[:, None], rtol=0.02, atol=0.02)


@pytest.mark.mitsuba
def test_camera_rgb_mode_matches_spectral_on_the_chart():
    # Single-bounce Lambertian patches: camera-RGB band reflectances are exact.
    from btfrig.sim.cameramodel import CameraModel
    from btfrig.sim.materials import load_material
    from btfrig.sim.scene import RigScene
    from btfrig.sim.schema import sim_defaults
    from sim_helpers import shot

    d = sim_defaults()
    cam = CameraModel(256, 192, 833.0, 833.0, 127.5, 95.5)
    g = shot(0.0, 0.0)
    imgs = {}
    for spec in (True, False):
        r = {**d["render"], "spectral": spec, "rgb_mode": "camera", "spp": 64, "integrator": "direct"}
        imgs[spec] = RigScene(load_material("flat"), cam, render=r, lamp=d["lamp"]).render(g, target="chart")
    c = np.s_[70:120, 100:160]
    assert np.allclose(imgs[False][c].mean(axis=(0, 1)), imgs[True][c].mean(axis=(0, 1)), rtol=0.01)


def test_srgb_spectrum_in_the_scalar_fallback_equals_llvm(tmp_path):
    # the scalar variants are the fallback when the llvm probe fails (a loaded machine's probe timing
    # out): the spectrum must come out the same there, not a TypeError from an (4, N) Spectrum
    import os
    import subprocess
    import sys

    code = ("import sys, numpy as np; from btfrig.sim.spectral import srgb_reflectance_spectrum as f; "
            "np.save(sys.argv[1], f((0.2, 0.5, 0.7)))")
    out = {}
    for backend in ("llvm", "scalar"):
        out[backend] = tmp_path / f"{backend}.npy"
        subprocess.run([sys.executable, "-c", code, str(out[backend])], check=True,
                       env=dict(os.environ, BTFRIG_MI_BACKEND=backend))
    a, s = np.load(out["llvm"]), np.load(out["scalar"])
    assert a.shape == s.shape and np.allclose(a, s, atol=1e-6) and a.std() > 0
