"""The planar stand-in renderer: markers where the camera model projects them, shading, targets."""

import numpy as np

from btfrig.holder import WHITE_REFLECTANCE
from btfrig.sim import spectral
from btfrig.sim.cameramodel import CameraModel
from btfrig.sim.planar import PlanarRenderer
from btfrig.sim.schema import sim_defaults
from sim_helpers import edge_fit_corners, projected_marker_corners, shot


def _renderer(dist=(0.0,) * 5):
    cam = CameraModel(512, 384, 1666.7, 1666.7, 255.5, 191.5, dist)
    return cam, PlanarRenderer(cam, lamp=sim_defaults()["lamp"])


def test_markers_are_detected_at_their_projection():
    import cv2

    cam, r = _renderer((-0.04, 0.01, 0.0, 0.0, 0.0))
    for theta in (0.0, 45.0, 60.0):
        g = shot(theta, 90.0)
        img = r.render(g, target="white")[..., 1]
        g8 = np.clip(img / img.max() * 255, 0, 255).astype(np.uint8)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
        det.setDetectorParameters(params)
        corners, ids, _ = det.detectMarkers(g8)
        truth = projected_marker_corners(g, cam)
        assert ids is not None and len(ids) == 8, theta
        for c, i in zip(corners, ids.ravel()):
            assert np.abs(c[0] - truth[i]).max() < 2.5, (theta, i)  # identity + order; precision below


def test_projection_matches_render_edges():
    for dist in [(0.0,) * 5, (-0.04, 0.01, 0.0, 0.0, 0.0)]:
        cam, r = _renderer(dist)
        g = shot(45.0, 90.0)
        img = r.render(g, target="white")[..., 1]
        truth = projected_marker_corners(g, cam)
        # 2 x 2 point samples per pixel: edges are quantised to ~1/4 px.
        assert max(np.abs(edge_fit_corners(img, truth[k]) - truth[k]).max() for k in range(8)) < 0.3


def test_white_target_shading_is_lambertian():
    cam, r = _renderer()
    g = shot(0.0, 0.0, light_theta_deg=40.0)
    img = r.render(g, target="white")
    white = WHITE_REFLECTANCE * spectral.camera_rgb(1.0, lamp=spectral.lamp_spectrum(),
                                                    sensitivities=spectral.camera_sensitivities())
    # Centre pixel sees the origin; irradiance there is I cos(40) / d^2 with I = E d^2.
    assert np.allclose(img[191:193, 255:257].mean(axis=(0, 1)), white * np.cos(np.radians(40.0)), rtol=2e-3)


def test_targets_differ_and_back_side_is_dark():
    cam, r = _renderer()
    g = shot(30.0)
    imgs = {t: r.render(g, target=t) for t in ("sample", "white", "chart", "geocal")}
    c = np.s_[150:230, 200:310]
    means = {t: float(v[c].mean()) for t, v in imgs.items()}
    assert len(set(np.round(list(means.values()), 3))) == 4 and means["white"] == max(means.values())
    under = shot(30.0, light_theta_deg=120.0)  # lamp below the plate
    assert r.render(under, target="white").max() == 0
