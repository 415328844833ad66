"""Rendered holder: markers upright and detectable; projected corners match the render."""

import numpy as np
import pytest

from btfrig.sim.cameramodel import CameraModel
from btfrig.sim.materials import load_material
from btfrig.sim.scene import CROP_QUANTUM_PX, RigScene
from btfrig.sim.schema import sim_defaults
from sim_helpers import edge_fit_corners, projected_marker_corners, shot

pytestmark = pytest.mark.mitsuba


def _scene(cam, **render):
    d = sim_defaults()
    d["render"].update(render)
    return RigScene(load_material("flat"), cam, render=d["render"], lamp=d["lamp"])


def _detect(img):
    import cv2

    g8 = np.clip(img / np.percentile(img, 99.5) * 255, 0, 255).astype(np.uint8)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det.setDetectorParameters(p)
    corners, ids, _ = det.detectMarkers(g8)
    return {} if ids is None else {int(i): c[0] for i, c in zip(ids.ravel(), corners)}


@pytest.mark.parametrize("theta, need", [(0, 8), (45, 8), (60, 8), (75, 3)])
def test_markers_detected_upright_with_their_ids(theta, need):
    # At 75 deg the far markers are ~6 px tall on this 512 x 384 camera and detection depends on
    # the render's noise (2-5 of 8 over seeds): require the pipeline's minimum (3) in 3 of 4 seeds.
    cam = CameraModel(512, 384, 1666.7, 1666.7, 255.5, 191.5)
    rs = _scene(cam, spectral=True, spp=8)
    g = shot(theta, 90.0)
    counts = []
    for seed in range(4 if theta >= 70 else 1):
        found = _detect(rs.render(g, target="sample", seed=seed)[..., 1])
        counts.append(len(found))
    assert sum(c >= need for c in counts) >= (3 if theta >= 70 else 1), f"{counts} markers detected at {theta} deg"
    truth = projected_marker_corners(g, cam)
    for i, c in found.items():
        assert 0 <= i < 8
        # Upright and unmirrored: the id decodes and its corners lie on marker i's projection, in
        # order (plain ArUco corners are up to ~2.5 px off at 60-75 deg over render seeds, measured;
        # precision is tested below).
        assert np.abs(c - truth[i]).max() < (1.0 if theta < 50 else 3.0), (i, c, truth[i])


@pytest.mark.slow
@pytest.mark.parametrize("dist", [(0.0,) * 5, (-0.12, 0.03, 0.0008, -0.0005, 0.0)])
def test_projected_corners_match_render_to_0p05_px(dist):
    # Off-centre principal point checks the sign of Mitsuba's principal_point_offset; the
    # distorted case checks the exact inverse remap; OpenCV pixel-centre convention throughout.
    cam = CameraModel(512, 384, 1666.7, 1666.7, 250.3, 195.7, dist)
    rs = _scene(cam, spectral=False, spp=256, integrator="direct")
    errs = []
    for theta, phi in [(0, 0), (40, 60)]:
        g = shot(theta, phi)
        img = rs.render(g, target="white")[..., 1]
        truth = projected_marker_corners(g, cam)
        for k in range(8):
            fit = edge_fit_corners(img, truth[k], half_width=2.5)
            errs.append(fit - truth[k])
    errs = np.concatenate(errs)
    rms = np.sqrt(np.mean(np.sum(errs ** 2, axis=1)))
    assert rms < 0.05, f"corner RMS error {rms:.3f} px"
    assert np.abs(errs.mean(axis=0)).max() < 0.02, f"corner bias {errs.mean(axis=0)} px"


@pytest.mark.parametrize("theta, phi", [(0, 0), (45, 30), (80, 120)])
def test_cropped_render_traces_everything_that_is_visible(theta, phi):
    """``render.crop`` traces only the scene's projected box: nothing visible falls outside it,
    and inside it the radiance is the full render's (up to Monte Carlo noise)."""
    cam = CameraModel(512, 384, 1666.7, 1666.7, 250.3, 195.7)
    g = shot(theta, phi)
    full = _scene(cam, spectral=False, spp=32, crop=False).render_undistorted(g, target="white", seed=1)
    rs = _scene(cam, spectral=False, spp=32, crop=True)
    crop = rs.render_undistorted(g, target="white", seed=1)
    scene, _ = rs._scene("white")
    cam_local = np.linalg.inv(g.sample_to_world) @ g.camera_to_world
    (x0, y0), (cw, ch) = rs.crop_window(scene, cam_local)
    w, h = cam.render_size()
    # it does crop where the holder is foreshortened (the window is the scene box's, snapped outward)
    assert cw * ch <= w * h and (theta < 60 or cw * ch < 0.6 * w * h)
    assert cw % CROP_QUANTUM_PX == 0 or x0 + cw == w
    inside = np.zeros((h, w), bool)
    inside[y0:y0 + ch, x0:x0 + cw] = True
    assert np.all(crop[~inside] == 0) and np.all(full[~inside] == 0)
    lit = full[..., 1] > 0
    assert abs(crop[lit].mean() / full[lit].mean() - 1) < 0.01


def test_window_render_is_the_same_window_of_the_full_render():
    """``window=`` renders exactly those film pixels: the white target under the ``direct`` integrator
    (a delta lamp: no Monte Carlo noise but the sub-pixel positions) matches the full render's window
    where the radiance is smooth (no edge within 3 x 3 pixels) to 0.5 % of its peak, and the window
    matches the full render better unshifted than shifted by one pixel in any direction (a shifted or
    flipped window fails). Mitsuba seeds a sample from its index in the film's wavefront, so the
    window is another realization of those pixels, not the same bits."""
    from scipy import ndimage

    cam = CameraModel(128, 96, 416.7, 416.7, 63.5, 47.5)
    rs = _scene(cam, spectral=False, spp=16, crop=False, integrator="direct")
    g = shot(30, 40)
    full = rs.render_undistorted(g, target="white", seed=3)
    x0, y0, cw, ch = 40, 24, 48, 40
    win = rs.render_undistorted(g, target="white", seed=3, window=(x0, y0, cw, ch))
    assert win.shape == (ch, cw, 3) and win.dtype == np.float32
    ref = full[y0:y0 + ch, x0:x0 + cw]
    top = ref[..., 1].max()
    gl = ref[..., 1]
    smooth = (ndimage.maximum_filter(gl, 3) - ndimage.minimum_filter(gl, 3)) <= 0.03 * top
    assert smooth.sum() > 0.2 * smooth.size, smooth.sum()
    assert np.abs(win - ref)[smooth].max() < 5e-3 * top
    err = {(dx, dy): float(np.abs(win - full[y0 + dy:y0 + dy + ch, x0 + dx:x0 + dx + cw]).mean())
           for dx in (-1, 0, 1) for dy in (-1, 0, 1)}
    assert err[0, 0] < 0.5 * min(e for k, e in err.items() if k != (0, 0)), err
    with pytest.raises(ValueError, match="not inside"):
        rs.render_undistorted(g, target="white", window=(100, 0, 64, 10))
