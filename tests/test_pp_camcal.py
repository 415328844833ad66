import numpy as np
import pytest

from btfrig.postprocess.camcal import (CameraModel, calibrate_camera, find_chessboard, load_camera, save_camera)
from btfrig.holder import DEFAULT_HOLDER as L
from btfrig.postprocess.markers import detect_markers
from btfrig.postprocess.raw import decode_raw
from btfrig.postprocess.registration import estimate_registration, image_to_plane
from btfrig.testing.synthetic import SynthCamera, project_points
from pp_helpers import render_dng

CAM = SynthCamera(dist=(-0.08, 0.05, 0.0, 0.0, 0.0)).scaled(0.25)


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    d = tmp_path_factory.mktemp("geocal")
    out = []
    for k, (th, ph) in enumerate([(0, 0), (40, 0.3), (40, 2.0), (50, 3.5), (50, 5.0), (55, 1.2), (45, 4.2)]):
        render_dng(d / f"g{k}.dng", theta_deg=th, phi=ph, target="chessboard", cam=CAM, seed=k)
        out.append(decode_raw(d / f"g{k}.dng").rgb.mean(-1))
    return out


def test_zhang_recovers_intrinsics_and_distortion(boards, tmp_path):
    found = [find_chessboard(b) for b in boards]
    assert sum(c is not None for c in found) >= 6
    cam = calibrate_camera(boards)
    assert cam.rms_px < 0.3 and cam.n_views >= 6
    # a narrow-angle camera (+-10 deg): focal length and distance trade off, the board fills
    # only the centre, so the parameters are loose ...
    assert abs(cam.K[0, 0] / CAM.f_px - 1) < 0.03 and abs(cam.K[1, 1] / CAM.f_px - 1) < 0.03
    assert abs(cam.K[0, 2] - CAM.K[0, 2]) < 0.05 * CAM.width and abs(cam.K[1, 2] - CAM.K[1, 2]) < 0.05 * CAM.height
    # ... but what registration needs, the plane-to-image map, is accurate
    R, t = render_dng(tmp_path / "s.dng", theta_deg=45, cam=CAM, seed=11)
    reg = estimate_registration(detect_markers(decode_raw(tmp_path / "s.dng").rgb), camera=cam)
    xy = L.texel_centres(256).reshape(-1, 2)[::17]
    uv = project_points(np.c_[xy, np.zeros(len(xy))], R, t, CAM)
    err = np.sqrt(np.mean(np.sum((image_to_plane(reg, uv) - xy) ** 2, axis=1))) / (L.opening_size / 256)
    assert err < 0.25
    save_camera(tmp_path / "cam.json", cam)
    back = load_camera(tmp_path / "cam.json")
    np.testing.assert_allclose(back.K, cam.K)
    assert back.rms_px == cam.rms_px


def test_too_few_boards_and_bad_file(boards, tmp_path):
    with pytest.raises(ValueError, match="chessboards"):
        calibrate_camera([np.zeros((100, 100))] * 3 + boards[:2])
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(ValueError, match="x.json"):
        load_camera(tmp_path / "x.json")
    assert isinstance(CameraModel.from_json(CameraModel(np.eye(3), np.zeros(5), (1, 1)).to_json()), CameraModel)


def test_principal_point_is_held_at_the_centre_unless_freed(boards):
    """A board in the middle of a narrow view cannot place the principal point (it trades off
    against the board poses), so by default it is held at the image centre with fx = fy."""
    h, w = boards[0].shape
    held = calibrate_camera(boards)
    assert held.K[0, 2] == (w - 1) / 2 and held.K[1, 2] == (h - 1) / 2 and held.K[0, 0] == held.K[1, 1]
    free = calibrate_camera(boards, principal_point="free")
    assert free.K[0, 2] != held.K[0, 2] and free.rms_px <= held.rms_px + 1e-9
    with pytest.raises(ValueError, match="principal_point"):
        calibrate_camera(boards, principal_point="middle")
