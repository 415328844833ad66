import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.postprocess.shots import DEFAULT_SETTINGS, ShotFlag, measure_shot
from btfrig.testing.synthetic import write_dng
from pp_helpers import SMALL_CAM, render_dng


def _frames(path, theta=0.0, exposure_s=0.01):
    d = dir_from_angles(np.deg2rad(theta), 0.3).tolist()
    return [{"path": str(path), "exposure_s": exposure_s, "gain": 1.0, "view_dir": d, "light_dir": [0, 0, 1],
             "bracket_index": 0}]


def test_measure_shot_registers_and_times(tmp_path):
    render_dng(tmp_path / "a.dng", theta_deg=30, seed=1)
    m = measure_shot(_frames(tmp_path / "a.dng", 30), resolution=32, settings=DEFAULT_SETTINGS)
    assert m.texture.shape == (32, 32, 3) and m.valid[2:-2, 2:-2].all()
    assert m.info["markers"] == 8 and set(m.info["timing_s"]) == {"decode", "hdr", "register", "resample"}
    assert np.allclose(np.linalg.norm(m.view_dir), 1)


def test_black_saturated_corrupt_and_grazing_shots_are_flagged(tmp_path):
    c = SMALL_CAM
    write_dng(tmp_path / "black.dng", np.full((c.height, c.width), c.black_level, np.uint16),
              black_level=c.black_level, white_level=c.white_level)
    write_dng(tmp_path / "sat.dng", np.full((c.height, c.width), c.white_level, np.uint16),
              black_level=c.black_level, white_level=c.white_level)
    (tmp_path / "bad.dng").write_bytes(b"II*\x00" + b"\x00" * 100)
    render_dng(tmp_path / "g.dng", theta_deg=85, seed=2)
    for name, what in (("black", "markers"), ("sat", "markers"), ("bad", "bad.dng"), ("g", "markers")):
        with pytest.raises(ShotFlag, match=what):
            measure_shot(_frames(tmp_path / f"{name}.dng"), resolution=8, settings=DEFAULT_SETTINGS)


def test_pose_disagreement_is_flagged(tmp_path):
    render_dng(tmp_path / "a.dng", theta_deg=30, seed=1)
    from btfrig.postprocess.camcal import CameraModel

    cam = CameraModel(SMALL_CAM.K, np.zeros(5), (SMALL_CAM.width, SMALL_CAM.height))
    with pytest.raises(ShotFlag, match="pose"):  # commanded 45 deg, shot at 30 deg
        measure_shot(_frames(tmp_path / "a.dng", 45), resolution=8, settings=DEFAULT_SETTINGS, camera=cam)
