"""The region path against the full-frame path it replaces: same radiance, same texture, same markers."""

import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.holder import DEFAULT_HOLDER
from btfrig.postprocess.camcal import CameraModel
from btfrig.postprocess.hdr import merge_exposures
from btfrig.postprocess.raw import _cfa_masks, decode_raw, read_bayer
from btfrig.postprocess.region import Bracket, Exposure, opening_window
from btfrig.postprocess.shots import DEFAULT_SETTINGS, ShotFlag, measure_shot
from btfrig.testing.synthetic import SynthCamera, project_points, write_dng
from pp_helpers import render_dng

#: 1516 x 1004: markers are detected at 2x decimation (the 6 MP camera uses 4x)
HALF_CAM = SynthCamera().scaled(0.5)


@pytest.fixture(scope="module")
def bracket(tmp_path_factory):
    """A 40 deg shot as a 2-exposure bracket (the long one clips the plate), darks at one exposure only."""
    d = tmp_path_factory.mktemp("bracket")
    rng = np.random.default_rng(3)
    frames = []
    for b, e in enumerate((1.0, 3.0)):
        R, t = render_dng(d / f"b{b}.dng", theta_deg=40, cam=HALF_CAM, seed=7, exposure=e, supersample=1)
        frames.append({"path": str(d / f"b{b}.dng"), "exposure_s": 0.01 * e, "gain": 1.0, "bracket_index": b,
                       "view_dir": dir_from_angles(np.deg2rad(40), 0.3).tolist(), "light_dir": [0.0, 0.0, 1.0]})
    # one dark, at the short exposure: the long one uses it scaled (the dark_factor path)
    darks = {0.01: rng.normal(3.0, 1.0, (HALF_CAM.height, HALF_CAM.width)).astype(np.float32)}
    return frames, darks, (R, t)


def _full_frame(frames, darks):
    dark_long = darks[0.01] * (0.03 / 0.01)
    frs = [decode_raw(frames[0]["path"], dark_cfa=darks[0.01]), decode_raw(frames[1]["path"], dark_cfa=dark_long)]
    return merge_exposures([f.rgb for f in frs], [0.01, 0.03], saturated=[f.saturated for f in frs],
                           full_scale=frs[0].full_scale)


def _bracket(frames, darks):
    return Bracket([Exposure(read_bayer(frames[0]["path"]), 0.01, darks[0.01]),
                    Exposure(read_bayer(frames[1]["path"]), 0.03, darks[0.01], 3.0)], noise_floor=0.002)


def test_window_radiance_is_the_full_frame_radiance(bracket):
    frames, darks, _ = bracket
    rad, valid = _full_frame(frames, darks)
    br = _bracket(frames, darks)
    long = br.exposures[1].bayer
    assert (long.raw >= long.clip_level).any()  # the long exposure clips: the merge's saturation rule is exercised
    W, H = br.size
    # interior windows at both CFA parities, and windows on every frame edge (the reflected border)
    for win in ((501, 300, 900, 641), (500, 301, 903, 640), (0, 0, 120, 77), (W - 97, H - 50, W, H), (-5, 400, 60, 460)):
        r, v, _, (x0, y0) = br.radiance(*win)
        sl = np.s_[y0:y0 + r.shape[0], x0:x0 + r.shape[1]]
        assert r.dtype == np.float32 and r.shape[:2] == v.shape
        np.testing.assert_array_equal(r, rad[sl])
        np.testing.assert_array_equal(v, valid[sl])


def test_channels_of_a_window_follow_the_mosaic(bracket):
    b = read_bayer(bracket[0][0]["path"])
    full = _cfa_masks(np.array([[0, 1], [3, 2]]), b.raw.shape)
    np.testing.assert_array_equal(b.tile, full[:2, :2])
    for y0, x0 in ((0, 0), (1, 0), (0, 1), (7, 12)):
        np.testing.assert_array_equal(b.channels(y0, x0, 5, 6), full[y0:y0 + 5, x0:x0 + 6])


def test_region_and_full_frame_shots_agree(bracket):
    frames, darks, (R, t) = bracket
    cam = CameraModel(HALF_CAM.K, np.zeros(5), (HALF_CAM.width, HALF_CAM.height))
    out = {}
    for path in ("full-frame", "region"):
        s = {**DEFAULT_SETTINGS, "shot_path": path}
        out[path] = measure_shot(frames, resolution=128, settings=s, darks=darks, camera=cam)
    a, b = out["full-frame"], out["region"]
    assert a.info["markers"] == b.info["markers"] == 8
    assert abs(a.info["residual_px"] - b.info["residual_px"]) < 0.05
    assert np.rad2deg(np.arccos(np.clip(a.view_dir @ b.view_dir, -1, 1))) < 0.01
    both = a.valid & b.valid
    assert both.mean() > 0.9 and (a.valid != b.valid).mean() < 0.005
    rel = np.abs(a.texture - b.texture)[both] / np.abs(a.texture[both]).max()
    assert rel.max() < 0.02 and rel.mean() < 1e-3  # only the registration differs (corner refinement start)
    # and with the same (true) registration the textures are the same up to float rounding
    from btfrig.postprocess.registration import Registration

    reg = Registration(H=np.eye(3), camera=cam, R=R, t=t)
    same = [measure_shot(frames, resolution=128, settings={**DEFAULT_SETTINGS, "shot_path": p}, darks=darks,
                         camera=cam, registration=reg) for p in ("full-frame", "region")]
    np.testing.assert_array_equal(same[0].valid, same[1].valid)
    np.testing.assert_allclose(same[0].texture, same[1].texture, rtol=1e-6, atol=1e-3)


def test_decimated_markers_are_as_accurate_as_full_frame_markers(bracket):
    frames, darks, (R, t) = bracket
    from btfrig.postprocess.markers import detect_markers, detect_markers_coarse

    br = _bracket(frames, darks)
    coarse = detect_markers_coarse(br.decimated_luminance(2), factor=2, luminance_at=br.luminance)
    full = detect_markers(_full_frame(frames, darks)[0])
    assert sorted(coarse) == sorted(full) == list(range(8))
    truth = DEFAULT_HOLDER.marker_corners()

    def rms(cs):
        e = [np.sum((project_points(truth[i], R, t, HALF_CAM) - c) ** 2, axis=1) for i, c in cs.items()]
        return float(np.sqrt(np.mean(e)))

    # the same edge refinement at full resolution: the start point (2x-decimated ArUco corners) hardly matters
    assert rms(coarse) < rms(full) + 0.02
    assert max(np.abs(coarse[i] - full[i]).max() for i in full) < 0.1


def test_opening_window_covers_the_opening_and_little_else(bracket):
    frames, darks, _ = bracket
    from btfrig.postprocess.registration import Registration, plane_to_image

    _, _, (R, t) = bracket
    cam = CameraModel(HALF_CAM.K, np.zeros(5), (HALF_CAM.width, HALF_CAM.height))
    reg = Registration(H=np.eye(3), camera=cam, R=R, t=t)
    x0, y0, x1, y1 = opening_window(reg, frame_size=(HALF_CAM.width, HALF_CAM.height))
    h = DEFAULT_HOLDER.opening_size / 2
    p = plane_to_image(reg, np.array([[-h, -h], [h, -h], [h, h], [-h, h]]))
    assert np.all(p >= [x0 + 2, y0 + 2]) and np.all(p <= [x1 - 3, y1 - 3])
    assert (x1 - x0) * (y1 - y0) < 0.25 * HALF_CAM.width * HALF_CAM.height


def test_region_path_flags_like_the_full_frame_path(tmp_path):
    c = SynthCamera().scaled(0.2)
    write_dng(tmp_path / "black.dng", np.full((c.height, c.width), c.black_level, np.uint16),
              black_level=c.black_level, white_level=c.white_level)
    (tmp_path / "bad.dng").write_bytes(b"II*\x00" + b"\x00" * 100)
    fr = {"exposure_s": 0.01, "gain": 1.0, "view_dir": [0, 0, 1], "light_dir": [0, 0, 1], "bracket_index": 0}
    for name, what in (("black", "markers"), ("bad", "bad.dng")):
        with pytest.raises(ShotFlag, match=what):
            measure_shot([{**fr, "path": str(tmp_path / f"{name}.dng")}], resolution=8, settings=DEFAULT_SETTINGS)
    with pytest.raises(ShotFlag, match="dark frame shape"):
        render_dng(tmp_path / "a.dng", cam=c)
        measure_shot([{**fr, "path": str(tmp_path / "a.dng")}], resolution=8, settings=DEFAULT_SETTINGS,
                     darks={0.01: np.zeros((4, 4), np.float32)})


def test_grazing_views_descend_to_finer_levels(tmp_path):
    """At 78 deg the 2x level defers a marker that the full-resolution level then finds; the pyramid finds about
    what the full frame finds (at this limit either may miss one the other refines), at the same corners."""
    from btfrig.postprocess.markers import detect_markers
    from btfrig.postprocess.shots import bracket_markers

    R, t = render_dng(tmp_path / "g.dng", theta_deg=78, cam=HALF_CAM, seed=4, supersample=1)
    br = Bracket([Exposure(read_bayer(tmp_path / "g.dng"), 1.0)], noise_floor=0.002)
    got = bracket_markers(br)
    full = detect_markers(decode_raw(tmp_path / "g.dng").rgb)
    assert len(full) >= 3 and len(got) >= len(full) - 1 and len(set(got) & set(full)) >= 4
    truth = DEFAULT_HOLDER.marker_corners()
    common = sorted(set(got) & set(full))

    def err(cs):
        return np.array([np.linalg.norm(project_points(truth[i], R, t, HALF_CAM) - cs[i], axis=1) for i in common])

    # at this limit the refinement's start point moves a corner by up to ~0.4 px either way
    assert err(got).max() < 1.5 and np.sqrt(np.mean(err(got) ** 2)) < np.sqrt(np.mean(err(full) ** 2)) + 0.15
