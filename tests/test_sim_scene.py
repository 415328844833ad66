"""Rendered holder: markers upright and detectable; projected corners match the render."""

import numpy as np
import pytest

from btfrig.sim.cameramodel import CameraModel
from btfrig.sim.materials import load_material
from btfrig.sim.scene import RigScene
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


@pytest.mark.parametrize("theta, need", [(0, 8), (45, 8), (60, 8), (75, 4)])
def test_markers_detected_upright_with_their_ids(theta, need):
    cam = CameraModel(512, 384, 1666.7, 1666.7, 255.5, 191.5)
    rs = _scene(cam, spectral=True, spp=8)
    g = shot(theta, 90.0)
    img = rs.render(g, target="sample", seed=3)[..., 1]
    found = _detect(img)
    truth = projected_marker_corners(g, cam)
    assert len(found) >= need, f"only {sorted(found)} detected at {theta} deg"
    for i, c in found.items():
        assert 0 <= i < 8
        # Upright and unmirrored: the id decodes and its corners lie on marker i's projection, in
        # order (ArUco corners are ~1-2 px off at 75 deg, NOTES.md; precision is tested below).
        assert np.abs(c - truth[i]).max() < (1.5 if theta < 70 else 3.0), (i, c, truth[i])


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
