"""Grazing views on the simulated rig: the commanded pose through the rig, refined by the marker images.

The shot is rendered by the rig simulator's camera (planar stand-in renderer, the 512 x 384 camera of
configs/sim-rig.yaml) at the true pose: the commanded axis positions plus a positioning error. The
postprocessing sees only the DNG, the journal-like frame record (with ``commanded``) and the rig
config, and its registration is compared with the true pose.
"""

from __future__ import annotations

import io
import pickle
import sys
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import yaml

from btfrig.config import Config
from btfrig.frames import dir_from_angles
from btfrig.holder import DEFAULT_HOLDER as L
from btfrig.postprocess.calibrate import camera_from_config
from btfrig.postprocess.registration import image_to_plane
from btfrig.postprocess.shots import DEFAULT_SETTINGS, ShotFlag, measure_shot
from btfrig.rig.kinematics import PosePrior, RigModel, sample_to_camera

sys.path.insert(0, str(Path(__file__).parent))
from sim_helpers import FakeRig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RES = 256
#: The positioning error of the shot (axis units, deg): 0.1 deg class, as sim.positioning_error offsets.
ERROR = {"rail": 0.1, "yaw": -0.12, "tilt": 0.08, "roll": 0.1}


def _config(name="sim-rig.yaml", *, renderer="planar", spp=None):
    data = yaml.safe_load((ROOT / "configs" / name).read_text())
    data["sim"]["renderer"] = renderer
    data["sim"]["time_scale"] = 1.0e4
    if spp is not None:
        data["sim"]["render"]["spp"] = spp
    return Config.from_dict(data, name)


def _shot(tmp_path, cfg, theta_deg, phi_deg=50.0, error=ERROR):
    """Render one grazing shot; returns (frame records, true (R, t))."""
    from btfrig.sim.camera import SimCamera

    rig = RigModel.from_config(cfg)
    pose = rig.solve(dir_from_angles(np.deg2rad(theta_deg), np.deg2rad(phi_deg)),
                     dir_from_angles(np.deg2rad(30), np.deg2rad(200)))
    true = {k: v + error.get(k, 0.0) for k, v in pose.positions.items()}
    g = rig.forward(true)
    cam = SimCamera(cfg, sim_rig=FakeRig(g))
    path = tmp_path / f"v{theta_deg:g}.dng"
    path.write_bytes(cam._frame_bytes(0.02, 1.0, path.name))
    frames = [{"path": str(path), "exposure_s": 0.02, "gain": 1.0, "view_dir": list(pose.view_dir),
               "light_dir": list(pose.light_dir), "commanded": pose.positions}]
    return frames, sample_to_camera(g)


def _error_texels(reg, R, t, camera) -> float:
    import cv2

    xy = L.texel_centres(RES).reshape(-1, 2)[::37]
    uv, _ = cv2.projectPoints(np.c_[xy, np.zeros(len(xy))], cv2.Rodrigues(R)[0], t, camera.K, camera.dist)
    e = (image_to_plane(reg, uv.reshape(-1, 2)) - xy) / (L.opening_size / RES)
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


@pytest.mark.parametrize("theta_deg", [80, 85])
def test_grazing_shot_registers_within_half_a_texel(tmp_path, theta_deg):
    cfg = _config()
    frames, (R, t) = _shot(tmp_path, cfg, theta_deg)
    camera = camera_from_config(cfg.data)
    m = measure_shot(frames, resolution=RES, settings=DEFAULT_SETTINGS, camera=camera,
                     pose_prior=PosePrior.from_config(cfg.data))
    assert m.info["registration_method"] == "prior+markers"
    err = _error_texels(m.registration, R, t, camera)
    assert err <= 0.5, err
    # the prior alone is several texels off: the fit did the work
    prior = PosePrior.from_config(cfg.data)(frames[0])
    from btfrig.postprocess.registration import pose_registration

    assert _error_texels(pose_registration(*prior, camera, method="prior", sigma_px=0), R, t, camera) > 1.0
    assert m.info["est_registration_error_texels"] <= DEFAULT_SETTINGS["max_registration_error_texels"]


def test_grazing_shot_without_prior_is_flagged(tmp_path):
    cfg = _config()
    frames, _ = _shot(tmp_path, cfg, 85)
    with pytest.raises(ShotFlag, match="markers"):
        measure_shot(frames, resolution=RES, settings=DEFAULT_SETTINGS, camera=camera_from_config(cfg.data))


def test_frontal_shot_keeps_its_markers(tmp_path):
    cfg = _config()
    frames, (R, t) = _shot(tmp_path, cfg, 30)
    camera = camera_from_config(cfg.data)
    m = measure_shot(frames, resolution=RES, settings=DEFAULT_SETTINGS, camera=camera,
                     pose_prior=PosePrior.from_config(cfg.data))
    assert m.info["registration_method"] == "markers"
    assert _error_texels(m.registration, R, t, camera) <= 0.25


def test_pose_prior_is_the_commanded_pose_and_pickles():
    cfg = _config()
    rig = RigModel.from_config(cfg)
    pose = rig.solve(dir_from_angles(np.deg2rad(60), 0.5), dir_from_angles(np.deg2rad(20), 2.0))
    prior = pickle.loads(pickle.dumps(PosePrior.from_config(cfg.data)))
    R, t = prior({"commanded": pose.positions})
    # the camera sits at the commanded view direction, 1 m (the rail radius) from the sample centre
    c = -R.T @ t
    assert np.linalg.norm(c) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(c / np.linalg.norm(c), pose.achieved_view_dir, atol=1e-9)
    assert prior({"view_dir": [0, 0, 1]}) is None  # no commanded positions: no prior
    assert PosePrior.from_config({}) is None


def test_the_light_comes_from_the_measured_pose_and_the_prior_lamp():
    """``PosePrior.lamp_in_camera`` with the commanded pose gives the solver's achieved light direction;
    with the pose moved by a positioning error (a roll about the view included) it gives that pose's
    true light direction, which turning the light with the view's least rotation misses."""
    import cv2

    from btfrig.postprocess.registration import Registration, corrected_directions

    cfg = _config()
    rig = RigModel.from_config(cfg)
    prior = PosePrior.from_config(cfg.data)
    for v, lt in ((dir_from_angles(np.deg2rad(60), 0.5), dir_from_angles(np.deg2rad(20), 2.0)),
                  (dir_from_angles(np.deg2rad(80), 4.0), dir_from_angles(np.deg2rad(45), 1.0))):
        pose = rig.solve(v, lt)
        rec = {"commanded": pose.positions}
        R, t = prior(rec)
        lamp = prior.lamp_in_camera(rec)
        assert lamp.shape == (4,) and lamp[3] == 1.0
        reg = Registration(H=np.eye(3), R=R, t=t)
        vd, ld = corrected_directions(reg, pose.achieved_view_dir, pose.achieved_light_dir, lamp)
        assert np.allclose(ld, pose.achieved_light_dir, atol=1e-9) and np.allclose(vd, pose.achieved_view_dir)
        # the sample rolled by 0.5 deg about the view and shifted 0.5 mm (camera and lamp stay): the view
        # barely moves, the light by about 0.5 deg times the sine of the view-light angle
        dR = cv2.Rodrigues(np.deg2rad(0.5) * pose.achieved_view_dir)[0]
        off = np.array([0.0005, -0.0003, 0.0])
        R1, t1 = R @ dR, t - R @ dR @ off
        lamp_s = R1.T @ (lamp[:3] - t1)
        true_l = lamp_s / np.linalg.norm(lamp_s)
        reg1 = Registration(H=np.eye(3), R=R1, t=t1)
        _, ld1 = corrected_directions(reg1, pose.achieved_view_dir, pose.achieved_light_dir, lamp)
        _, ld_view = corrected_directions(reg1, pose.achieved_view_dir, pose.achieved_light_dir)
        err = np.degrees(np.arccos(np.clip(ld1 @ true_l, -1, 1)))
        err_view = np.degrees(np.arccos(np.clip(ld_view @ true_l, -1, 1)))
        assert err < 1e-5 and err_view > 0.2, (err, err_view)
    assert prior.lamp_in_camera({"view_dir": [0, 0, 1]}) is None


def _dry_run(tmp_path, config_name, thetas):
    from btfrig.acquisition.cli import measure

    csv = tmp_path / "s.csv"
    csv.write_text("theta_deg,phi_deg\n" + "".join(f"{t},{p}\n" for t, p in thetas))
    out = io.StringIO()
    with redirect_stdout(out):
        assert measure(str(ROOT / "configs" / config_name), None, sampling=csv, dry_run=True) == 0
    return out.getvalue()


def test_dry_run_warns_where_markers_are_too_small(tmp_path):
    text = _dry_run(tmp_path, "sim-rig-fast.yaml", [(0, 0), (85, 30)])  # the 128 x 96 camera
    warn = [ln for ln in text.splitlines() if ln.startswith("warning: view theta 85 deg")]
    assert warn and "cannot be registered" in warn[0] and "128x96" in warn[0], text
    assert "theta   0 deg (1 views)" in text


def test_dry_run_has_no_warning_where_the_fit_registers(tmp_path):
    text = _dry_run(tmp_path, "sim-rig.yaml", [(0, 0), (85, 30)])  # the 512 x 384 camera
    assert not [ln for ln in text.splitlines() if ln.startswith("warning: view theta")], text
    line = next(ln for ln in text.splitlines() if ln.startswith("  theta  85 deg"))
    assert "prior+markers" in line


def test_dry_run_counts_the_markers_behind_the_rim(tmp_path):
    """The dry run sees the holder's rim: at 85 deg (small camera) it hides the near markers in part, as the
    rendered shots show (3 along a side, 4 towards a corner); a 20 mm rim at 60 deg hides the 3 near markers
    whole (it climbs 34.6 mm over the 12 mm between their outer edge and the rim; the sample opening stays
    clear), so they are neither decodable nor used by the fit, and a postprocessing that wants 6 markers is
    warned before anything moves."""
    text = _dry_run(tmp_path, "sim-rig.yaml", [(0, 0), (85, 30), (85, 0)])
    line = next(ln for ln in text.splitlines() if ln.startswith("  theta  85 deg"))
    assert "7-8 in frame, 3-4 behind the rim, 0-0 decodable: prior+markers 2" in line, line
    assert "0-0 behind the rim, 8-8 decodable" in next(ln for ln in text.splitlines() if ln.startswith("  theta   0"))

    d = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    d["rig"]["holder"]["rim_height_mm"] = 20.0
    tall = tmp_path / "tall.yaml"
    tall.write_text(yaml.safe_dump(d, sort_keys=False))
    text = _dry_run(tmp_path, str(tall), [(0, 0), (60, 0)])
    line = next(ln for ln in text.splitlines() if ln.startswith("  theta  60 deg"))
    assert "8-8 in frame, 3-3 behind the rim, 5-5 decodable: markers 1" in line, line
    assert not [ln for ln in text.splitlines() if ln.startswith("warning: view theta")], text
    d["postprocess"] = {**(d.get("postprocess") or {}), "min_markers": 6}
    tall.write_text(yaml.safe_dump(d, sort_keys=False))
    warn = [ln for ln in _dry_run(tmp_path, str(tall), [(0, 0), (60, 0)]).splitlines()
            if ln.startswith("warning: view theta 60 deg")]
    assert warn and "cannot be registered" in warn[0] and "the holder's rim hides 3-3 of them in part" in warn[0]


@pytest.fixture(scope="module")
def mitsuba_85(tmp_path_factory):
    """An 85 deg shot rendered by the simulator's Mitsuba camera (small camera, 2 spp: the marker edges need
    no converged shading): (config, frames, true (R, t))."""
    pytest.importorskip("mitsuba")
    cfg = _config(renderer="mitsuba", spp=2)
    frames, true = _shot(tmp_path_factory.mktemp("mi85"), cfg, 85)
    return cfg, frames, true


@pytest.mark.mitsuba
def test_mitsuba_grazing_shot_behind_the_rim_is_flagged_or_within_half_a_texel(mitsuba_85):
    """At 85 deg (azimuth 50) the rendered rim hides most of the near markers: the shot is flagged by its own
    estimate or registered within half a texel, never registered silently wrong. Without the rim's mask the
    fit lands where the rim's faces pull it: far off, with an estimate that does not say so."""
    cfg, frames, (R, t) = mitsuba_85
    camera = camera_from_config(cfg.data)
    prior = PosePrior.from_config(cfg.data)
    assert prior.rim == (0.002, 0.09, 0.005)
    try:
        m = measure_shot(frames, resolution=RES, settings=DEFAULT_SETTINGS, camera=camera, pose_prior=prior)
    except ShotFlag as exc:
        assert "estimated error" in str(exc)
    else:
        assert m.info["registration_method"] == "prior+markers"
        assert _error_texels(m.registration, R, t, camera) <= 0.5


@pytest.mark.mitsuba
def test_mitsuba_shot_at_80_deg_registers_past_the_rim(tmp_path):
    """80 deg, azimuth 50: the rim hides the near markers' outer strips; masked, the fit registers within half a
    texel, and without the mask it is worse."""
    pytest.importorskip("mitsuba")
    from btfrig.postprocess.posefit import refine_pose
    from btfrig.postprocess.raw import read_bayer
    from btfrig.postprocess.region import Bracket, Exposure
    from btfrig.postprocess.registration import pose_registration
    from btfrig.postprocess.shots import _prior_sigma_px

    cfg = _config(renderer="mitsuba", spp=2)
    frames, (R, t) = _shot(tmp_path, cfg, 80)
    camera = camera_from_config(cfg.data)
    prior = PosePrior.from_config(cfg.data)
    m = measure_shot(frames, resolution=RES, settings=DEFAULT_SETTINGS, camera=camera, pose_prior=prior)
    masked = _error_texels(m.registration, R, t, camera)
    assert m.info["registration_method"] == "prior+markers" and masked <= 0.5
    br = Bracket([Exposure(read_bayer(frames[0]["path"]), 1.0)], noise_floor=DEFAULT_SETTINGS["noise_floor"])
    R0, t0 = prior(frames[0])
    s0 = max(_prior_sigma_px(R0, t0, camera, DEFAULT_SETTINGS, L), 1.0)
    err = {}
    for rim in (prior.rim, None):
        fit = refine_pose(br.luminance, R0, t0, camera, frame_size=br.size, prior_sigma_px=s0, rim=rim,
                          lamp=prior.lamp_in_camera(frames[0]))
        err[rim] = _error_texels(pose_registration(fit.R, fit.t, camera, method="prior+markers",
                                                   sigma_px=fit.sigma_px), R, t, camera)
    assert err[prior.rim] <= 0.5 and err[None] > 1.5 * err[prior.rim], err


@pytest.mark.mitsuba
def test_fast_pose_fit_is_faster_than_the_previous_fit_and_as_accurate(mitsuba_85):
    """The fast fit (default) against the previous one (``fast=False``) on the same shot, in the same process:
    CPU time as a ratio, and the two poses' errors."""
    import time

    from btfrig.postprocess.posefit import refine_pose
    from btfrig.postprocess.raw import read_bayer
    from btfrig.postprocess.region import Bracket, Exposure
    from btfrig.postprocess.registration import pose_registration
    from btfrig.postprocess.shots import _prior_sigma_px

    cfg, frames, (R, t) = mitsuba_85
    camera = camera_from_config(cfg.data)
    br = Bracket([Exposure(read_bayer(frames[0]["path"]), 1.0)], noise_floor=DEFAULT_SETTINGS["noise_floor"])
    R0, t0 = PosePrior.from_config(cfg.data)(frames[0])
    s0 = max(_prior_sigma_px(R0, t0, camera, DEFAULT_SETTINGS, L), 1.0)
    cpu, err = {}, {}
    for fast in (True, False, True):  # the first call pays the imports and the class raster
        c0 = time.process_time()
        fit = refine_pose(br.luminance, R0, t0, camera, frame_size=br.size, prior_sigma_px=s0, fast=fast)
        cpu[fast] = time.process_time() - c0
        err[fast] = _error_texels(pose_registration(fit.R, fit.t, camera, method="prior+markers",
                                                    sigma_px=fit.sigma_px), R, t, camera)
    assert cpu[True] <= 0.75 * cpu[False], cpu  # 6 steps of a cheaper step against 12; the window set-up is shared
    assert err[True] <= max(1.25 * err[False], err[False] + 0.05), err


@pytest.mark.parametrize("name", ["sim-rig.yaml", "sim-rig-6mp.yaml", "strong"])
def test_subsample_rays_match_the_exact_undistortion(name):
    """The pose fit's sub-pixel rays (each pixel's centre ray plus the undistortion's Jacobian times the
    offset) against ``cv2.undistortPoints`` of every ray, over the whole frame, corners included: within
    1e-3 px for each configured lens and for a strong one (radial and tangential terms), where the
    centre ray plus the offset over the focal length is 10 times further off."""
    import cv2

    from btfrig.postprocess.posefit import _normalized, _subsample_rays

    if name == "strong":
        K = np.array([[800.0, 0, 640], [0, 800.0, 480], [0, 0, 1]])
        dist = np.array([-0.25, 0.08, 0.004, -0.003, 0.0])
    else:
        camera = camera_from_config(_config(name).data)
        K, dist = np.asarray(camera.K, np.float64), np.asarray(camera.dist, np.float64).ravel()
    w, h = int(round(2 * K[0, 2])), int(round(2 * K[1, 2]))
    uu, vv = np.meshgrid(np.linspace(0.5, w - 1.5, 41), np.linspace(0.5, h - 1.5, 31))
    centres = np.stack([uu.ravel(), vv.ravel()], axis=1)
    o = (np.arange(8) + 0.5) / 8 - 0.5
    su, sv = np.meshgrid(o, o)
    offsets = np.stack([su.ravel(), sv.ravel()], axis=1)
    n_centre = _normalized(centres, K, dist)
    got = _subsample_rays(n_centre, offsets, K, dist)
    exact = _normalized((centres[:, None, :] + offsets[None]).reshape(-1, 2), K, dist)
    err_px = np.abs(got.astype(np.float64) - exact).max() * K[0, 0]
    assert err_px < 1e-3, err_px
    if name == "strong":
        naive = (n_centre[:, None, :] + offsets[None] / K[0, 0]).reshape(-1, 2)
        assert np.abs(naive - exact).max() * K[0, 0] > 10 * err_px


def test_cached_pixel_rays_equal_the_direct_ones_and_stay_bounded(monkeypatch):
    """The pose fit's per-pixel ray tiles (cached per lens) give, bit for bit, the rays that undistorting
    the window's own pixels gives, for windows across tile edges and at the frame's origin; the cache
    holds at most ``RAY_CACHE_BYTES`` (oldest dropped), and another lens gets tiles of its own."""
    from btfrig.postprocess import posefit as pf

    camera = camera_from_config(_config("sim-rig.yaml").data)
    K, dist = np.asarray(camera.K, np.float64), np.asarray(camera.dist, np.float64).ravel()
    strong = np.array([-0.25, 0.08, 0.004, -0.003, 0.0])
    tile_bytes = pf.RAY_TILE_PX ** 2 * 6 * 4
    monkeypatch.setattr(pf, "RAY_CACHE_BYTES", 5 * tile_bytes)
    monkeypatch.setattr(pf, "_RAY_TILES", pf.OrderedDict())
    for lens in (dist, strong):
        for x0, y0, w, h in ((0, 0, 7, 5), (60, 61, 70, 9), (127, 200, 3, 130), (300, 100, 64, 64)):
            n, du, dv = pf._pixel_rays(x0, y0, w, h, K, lens)
            vv, uu = np.mgrid[y0:y0 + h, x0:x0 + w].astype(np.float64)
            n_direct = pf._normalized(np.stack([uu.ravel(), vv.ravel()], axis=1), K, lens)
            du_direct, dv_direct = pf._inverse_jacobians(n_direct, K, lens)
            assert n.shape == (w * h, 2) and n.dtype == np.float32
            assert np.array_equal(n, n_direct) and np.array_equal(du, du_direct) and np.array_equal(dv, dv_direct)
            assert len(pf._RAY_TILES) <= 5
    assert {key[0][1] for key in pf._RAY_TILES} == {strong.tobytes()}  # the last lens's tiles, the oldest dropped
    # the strong lens is not the configured one: its rays differ (the tiles are not shared between lenses)
    assert not np.array_equal(pf._pixel_rays(300, 100, 4, 4, K, strong)[0], pf._pixel_rays(300, 100, 4, 4, K, dist)[0])


class _PriorWithoutLamp:
    """The rig's prior with no lamp position: registration turns the light with the view (the old rule)."""

    def __init__(self, prior):
        self.prior = prior

    def __call__(self, record):
        return self.prior(record)


@pytest.mark.parametrize("theta_deg", [30, 60, 80])
def test_the_measured_light_direction_against_the_simulated_rigs_truth(tmp_path, theta_deg):
    """A shot rendered at the true axis positions (the commanded ones plus a 0.1 deg class error): the light
    direction measured with the rig's lamp against the true geometry's sample-to-lamp direction, by decoded
    markers (30, 60 deg) and by the marker-image fit (80 deg). With the errors on the sample's axes it is
    within 0.03 deg, where turning the nominal light with the view leaves most of the error. An error of
    the camera's rail moves the camera against the lamp, which one image cannot tell from a sample error:
    then the lamp's rule is still no worse than the old one."""
    cfg = _config()
    rig = RigModel.from_config(cfg)
    pose = rig.solve(dir_from_angles(np.deg2rad(theta_deg), np.deg2rad(50.0)),
                     dir_from_angles(np.deg2rad(30), np.deg2rad(200)))
    camera = camera_from_config(cfg.data)
    prior = PosePrior.from_config(cfg.data)
    sample_axes = {k: v for k, v in ERROR.items() if k != "rail"}
    for error in (sample_axes, ERROR):
        frames, _ = _shot(tmp_path, cfg, theta_deg, error=error)
        true_l = rig.forward({k: v + error.get(k, 0.0) for k, v in pose.positions.items()}).local_light_dir()
        err = {}
        for name, p in (("lamp", prior), ("view", _PriorWithoutLamp(prior))):
            m = measure_shot(frames, resolution=RES, settings=DEFAULT_SETTINGS, camera=camera, pose_prior=p)
            assert m.info["light_from"] == name
            err[name] = float(np.degrees(np.arccos(np.clip(np.dot(m.light_dir, true_l), -1, 1))))
        nominal = float(np.degrees(np.arccos(np.clip(np.dot(frames[0]["light_dir"], true_l), -1, 1))))
        if error is sample_axes:
            assert err["lamp"] < 0.03 and err["lamp"] < err["view"] / 2 and err["lamp"] < nominal / 3, (err, nominal)
        else:
            assert err["lamp"] <= err["view"] + 0.01, (err, nominal)


def test_a_slow_steady_final_stage_is_lengthened():
    """Two plain steps that point the same way and shrink by a steady 0.8 (what the Huber weights do at 6 MP):
    the second is taken ACCEL_FACTOR times, which leaves half the error that a plain step leaves; the step
    after it is plain again, and a step that turns, or shrinks fast (the small camera's), is left alone."""
    import cv2

    from btfrig.postprocess.posefit import ACCEL_FACTOR, _extrapolated
    from btfrig.testing.synthetic import SynthCamera, look_at_pose

    cam = SynthCamera()
    K, dist = cam.K, np.zeros(5)
    R, t = look_at_pose(dir_from_angles(np.deg2rad(85.0), 0.4), cam.distance)
    x_star = np.r_[cv2.Rodrigues(R)[0].ravel(), t]
    offset = np.array([2e-4, -1e-4, 3e-4, 1e-5, -2e-5, 1e-5])  # rad, m: a few pixels at the opening's corners

    def contraction(rho):
        x = x_star + offset
        step0 = -(1 - rho) * (x - x_star)
        s, acc, m0 = _extrapolated(step0, None, False, x[:3], x[3:], K, dist, L)
        assert not acc and np.array_equal(s, step0)
        x = x + s
        return x, -(1 - rho) * (x - x_star), m0

    x, step1, m0 = contraction(0.8)
    s, acc, m1 = _extrapolated(step1, m0, False, x[:3], x[3:], K, dist, L)
    assert acc
    np.testing.assert_allclose(s, ACCEL_FACTOR * step1)
    left = np.linalg.norm((x + s - x_star) / offset) / np.linalg.norm((x + step1 - x_star) / offset)
    assert left == pytest.approx((1 - ACCEL_FACTOR * 0.2) / 0.8)  # half the error a plain step leaves
    s, acc, _ = _extrapolated(step1, m1, True, x[:3], x[3:], K, dist, L)  # right after a lengthened step
    assert not acc and np.array_equal(s, step1)
    turned = step1 * np.array([1, -1, 1, -1, 1, -1])
    s, acc, _ = _extrapolated(turned, m0, False, x[:3], x[3:], K, dist, L)
    assert not acc and np.array_equal(s, turned)
    x, step1, m0 = contraction(0.5)  # steps that halve converge by themselves
    s, acc, _ = _extrapolated(step1, m0, False, x[:3], x[3:], K, dist, L)
    assert not acc and np.array_equal(s, step1)
    x, step1, m0 = contraction(0.99)  # no steady shrink
    s, acc, _ = _extrapolated(step1, m0, False, x[:3], x[3:], K, dist, L)
    assert not acc


@pytest.mark.parametrize("theta_deg, phi_deg", [(85, 0), (85, 30), (80, 200), (75, 135), (60, 290)])
def test_the_rim_hides_what_the_planner_says_it_hides(theta_deg, phi_deg):
    """``holder.rim_hidden`` for a far eye against the rig's own ``hidden_fraction`` on the same lattice of
    the plate inside the rim (two implementations of one wall: the planner's directional one, the fit's
    perspective one)."""
    from btfrig.holder import Rim, rim_hidden
    from btfrig.rig.kinematics import hidden_fraction

    d = dir_from_angles(np.deg2rad(theta_deg), np.deg2rad(phi_deg))
    h, s, half, grid = 0.002, 0.09, 0.0895, 48
    c = (np.arange(grid) + 0.5) / grid * 2 * half - half
    px, py = np.meshgrid(c, c)
    hidden = rim_hidden(px, py, 1e5 * np.asarray(d), Rim(h, s))
    want = hidden_fraction(d, rim_height=h, rim_half_size=s, opening_half_size=half, grid=grid)
    assert abs(hidden.mean() - want) <= 1.0 / grid ** 2 + 1e-12, (hidden.mean(), want)
    assert want > 0  # every case hides something


def test_the_rim_stands_between_a_point_beyond_it_and_the_eye():
    """Beyond the plate the ray meets the rim's inner, top or outer face first when the wall's band lies
    within the ray's climb to the rim's height; points on the far side of the eye, or too far out, see past it."""
    from btfrig.holder import Rim, rim_hidden

    eye = np.array([-10.0, 0.0, 10.0 * np.tan(np.deg2rad(5.0))])  # 85 deg from the -x side: a climb of 22.9 mm
    x = np.array([-0.08, 0.0, 0.08, 0.0952, 0.11, 0.13, -0.10, np.nan])
    got = rim_hidden(x, np.zeros_like(x), eye, Rim(0.002, 0.09, 0.005))
    # inside 22.9 mm of the near wall | mid plate | far plate | beyond: over the far wall's band within the
    # climb, 15 mm on, 35 mm on (past it) | beyond the near wall, heading away | NaN
    assert got.tolist() == [True, False, False, True, True, False, False, False]


def test_saturated_marker_pixels_are_left_out_not_taken_for_black(tmp_path):
    """Pixels the luminance marks unobserved (NaN: saturated in every exposure) leave the fit; before, they
    entered it as black. Half of the white modules and quiet zones made NaN: the pose stays within 0.1 texel."""
    from btfrig.postprocess.posefit import refine_pose
    from btfrig.postprocess.raw import read_bayer
    from btfrig.postprocess.region import Bracket, Exposure
    from btfrig.postprocess.registration import pose_registration
    from btfrig.postprocess.shots import _prior_sigma_px

    cfg = _config()
    frames, (R, t) = _shot(tmp_path, cfg, 80)
    camera = camera_from_config(cfg.data)
    br = Bracket([Exposure(read_bayer(frames[0]["path"]), 1.0)], noise_floor=DEFAULT_SETTINGS["noise_floor"])
    R0, t0 = PosePrior.from_config(cfg.data)(frames[0])
    s0 = max(_prior_sigma_px(R0, t0, camera, DEFAULT_SETTINGS, L), 1.0)

    def clipped(x0, y0, x1, y1):
        lum, origin = br.luminance(x0, y0, x1, y1)
        lum = lum.copy()
        bright = lum > np.nanpercentile(lum, 80)
        bright[:, ::2] = False  # every other column: half of the bright pixels
        lum[bright] = np.nan
        return lum, origin

    err = {}
    for name, lum_at in (("all", br.luminance), ("clipped", clipped)):
        fit = refine_pose(lum_at, R0, t0, camera, frame_size=br.size, prior_sigma_px=s0)
        err[name] = _error_texels(pose_registration(fit.R, fit.t, camera, method="prior+markers",
                                                    sigma_px=fit.sigma_px), R, t, camera)
    assert err["clipped"] <= err["all"] + 0.1, err
