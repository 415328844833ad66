"""Rig kinematics: round trips over H1/H2/dome151 for all three topologies, and every extreme."""

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from btfrig.sampling import get_sampling
from btfrig.config import Config, load_config
from btfrig.frames import angle_between, angles_from_dir, dir_from_angles
from btfrig.rig.kinematics import RigModel, Unreachable, hidden_fraction, look_at, rot_y, rot_z, separate
from btfrig.rig.topologies.reference import zyz_branches

ROOT = Path(__file__).resolve().parents[1]

TOL = 1e-9  # rad


def d(theta_deg, phi_deg):
    return dir_from_angles(math.radians(theta_deg), math.radians(phi_deg))


def data(path):
    return copy.deepcopy(load_config(ROOT / path).data)


def rig_from(path, edit=None):
    c = data(path)
    if edit:
        edit(c["rig"])
    return RigModel.from_config(Config.from_dict(c))


def dome_rig(sampling):
    def edit(r):
        n = len(get_sampling(sampling))
        r["dome"]["sampling"] = sampling
        r["axes"]["camera"]["count"] = r["axes"]["lamp"]["count"] = n
    return rig_from("configs/dome-rig.yaml", edit)


def roundtrip(rig, sampling):
    s = get_sampling(sampling)
    last, worst, adjusted = None, 0.0, 0
    for v in s.dirs:
        for l in s.dirs:
            p = rig.solve(v, l, previous=last)
            if last is None:
                np.testing.assert_array_equal(rig.forward(p.positions).local_view_dir(), p.achieved_view_dir)
            last = p
            worst = max(worst, angle_between(p.achieved_view_dir, v))
            want, note = separate(v, l, min_separation=rig.min_separation, max_theta=rig.max_theta,
                                  acceptable=lambda x: rig._direction_ok(x, "light"))
            assert (note is None) == (not p.notes)
            if note:
                adjusted += 1
                sep = angle_between(p.achieved_view_dir, p.achieved_light_dir)
                assert abs(sep - rig.min_separation) < TOL
            worst = max(worst, angle_between(p.achieved_light_dir, want))
    assert worst < TOL, worst
    return adjusted


@pytest.mark.parametrize("config", ["configs/sim-rig.yaml", "configs/koudelka-rig.yaml"])
@pytest.mark.parametrize("sampling", ["h1", "h2", pytest.param("dome151", marks=pytest.mark.slow)])
def test_roundtrip_moving_rigs(config, sampling):
    adjusted = roundtrip(rig_from(config), sampling)
    assert adjusted >= len(get_sampling(sampling))  # at least every view == light pair was separated


@pytest.mark.parametrize("sampling", ["h1", "h2", pytest.param("dome151", marks=pytest.mark.slow)])
def test_roundtrip_dome(sampling):
    rig = dome_rig(sampling)
    assert rig.parallel_cameras == len(get_sampling(sampling))
    assert roundtrip(rig, sampling) == 0  # flash beside the lens: no separation needed


def test_frontal_view_is_finite_and_continuous():
    rig = rig_from("configs/sim-rig.yaml")
    light = d(45, 90)
    base = rig.solve([0, 0, 1.0], light)
    assert all(math.isfinite(x) for x in base.positions.values())
    for eps in (1e-14, 1e-10, 1e-7):
        for phi in (0, 90, 200):
            p = rig.solve(dir_from_angles(eps, math.radians(phi)), light, previous=base)
            jump = max(abs((p.positions[n] - base.positions[n] + 180) % 360 - 180) for n in base.positions)
            assert jump < 1e-4, (eps, phi, jump)
    # sweeping the light azimuth around a frontal view moves every joint smoothly
    last = rig.solve([0, 0, 1.0], d(45, 0))
    for phi in np.arange(0, 360, 2.0):
        p = rig.solve([0, 0, 1.0], d(45, phi), previous=last)
        step = max(abs((p.positions[n] - last.positions[n] + 180) % 360 - 180) for n in p.positions)
        assert step < 5.0, (phi, step)
        last = p


@pytest.mark.parametrize("config", ["configs/sim-rig.yaml", "configs/koudelka-rig.yaml"])
@pytest.mark.parametrize("view, expect", [
    ((45, 30), (37, 30)),   # towards the normal along the view's meridian
    ((0, 0), (8, 0)),       # frontal: azimuth 0
    ((5, 120), (13, 120)),  # closer to the normal than 8 deg: away from it
])
def test_view_equals_light_is_separated(config, view, expect):
    rig = rig_from(config)
    p = rig.solve(d(*view), d(*view))
    assert angle_between(p.achieved_light_dir, d(*expect)) < TOL
    assert angle_between(p.achieved_view_dir, d(*view)) < TOL
    assert p.notes and p.notes[0].startswith("minimum separation applied: light moved 8.0 deg away from view")
    np.testing.assert_array_equal(p.light_dir, d(*view))  # the request is kept as asked


def test_close_pair_moves_along_great_circle_and_near_horizon_flips():
    rig = rig_from("configs/sim-rig.yaml")
    v, l = d(45, 30), d(47, 33)
    p = rig.solve(v, l)
    a = p.achieved_light_dir
    assert abs(angle_between(v, a) - math.radians(8)) < TOL
    assert abs(np.dot(np.cross(v, l), a)) < 1e-12  # on the circle through v and l
    assert angle_between(a, l) < angle_between(a, v)  # moved away from the view, beyond l
    p = rig.solve(d(85, 0), d(87, 0))
    assert angle_between(p.achieved_light_dir, d(77, 0)) < TOL
    assert "other side of the view" in p.notes[0]


@pytest.mark.parametrize("config", ["configs/sim-rig.yaml", "configs/koudelka-rig.yaml"])
def test_grazing_pairs_roundtrip(config):
    rig = rig_from(config)
    last = None
    for tv in (75, 80, 85):
        for tl in (75, 80, 85):
            for dphi in (0, 37, 90, 180, 300):
                v, l = d(tv, 10), d(tl, 10 + dphi)
                p = rig.solve(v, l, previous=last)
                last = p
                assert angle_between(p.achieved_view_dir, v) < TOL
                if not p.notes:
                    assert angle_between(p.achieved_light_dir, l) < TOL


def test_below_plate_and_bad_input():
    rig = rig_from("configs/sim-rig.yaml")
    with pytest.raises(Unreachable, match="view_dir below the plate plane limit: theta 89.50 deg"):
        rig.solve(d(89.5, 0), d(30, 0))
    with pytest.raises(Unreachable, match="light_dir below the plate plane"):
        rig.solve(d(30, 0), [1.0, 0.0, -0.1])
    with pytest.raises(ValueError, match="view_dir: need a finite non-zero 3-vector"):
        rig.solve([0, 0, 0], d(30, 0))
    with pytest.raises(ValueError, match="light_dir"):
        rig.solve(d(30, 0), [np.nan, 0, 1])


def test_holder_rim_hides_and_shadows():
    def tall(r):
        r["holder"]["rim_height_mm"] = 10.0
    rig = rig_from("configs/sim-rig.yaml", tall)
    with pytest.raises(Unreachable, match=r"holder rim hides \d+\.\d% of the sample for the view_dir at theta 85"):
        rig.solve(d(85, 0), d(30, 0))
    with pytest.raises(Unreachable, match="holder rim shadows .* light_dir at theta 85"):
        rig.solve(d(30, 0), d(85, 45))
    rig.solve(d(75, 0), d(75, 180))  # 10 tan 75 = 37 mm < 40 mm between opening and rim: nothing hidden


def test_the_rims_thickness_is_configuration_for_the_simulator_and_the_fit():
    """``rig.holder.rim_thickness_mm`` reaches the one reader (``holder_rim``), the simulator's mesh (its outer
    face) and the fit's mask (a ray past the plate meets a thicker wall's top); a height of 0 is no rim."""
    from btfrig.holder import Rim, rim_hidden
    from btfrig.rig.kinematics import holder_rim
    from btfrig.sim.geometry import rim_mesh

    assert holder_rim(None) == Rim(0.002, 0.09, 0.005)
    assert holder_rim({"holder": {"rim_height_mm": 0.0}}) is None
    thick = holder_rim({"holder": {"rim_thickness_mm": 12.0, "rim_half_size_mm": 95.0}})
    assert thick == pytest.approx((0.002, 0.095, 0.012))
    verts, _, _ = rim_mesh(thick)
    assert np.abs(verts[:, :2]).max() == pytest.approx(0.107)
    assert np.abs(rim_mesh(Rim(0.002, 0.095))[0][:, :2]).max() == pytest.approx(0.100)
    # 85 deg from the -x side: the ray from x = 0.125 climbs 2 mm over 22.9 mm towards -x, to x = 0.102: past
    # the outer face of a 5 mm wall (0.100), into a 12 mm one (0.107); from x = 0.135 it stays clear of both
    eye = np.array([-10.0, 0.0, 10.0 * math.tan(math.radians(5.0))])
    x, y = np.array([0.125, 0.135]), np.zeros(2)
    assert rim_hidden(x, y, eye, Rim(0.002, 0.095)).tolist() == [False, False]
    assert rim_hidden(x, y, eye, thick).tolist() == [True, False]
    rig = rig_from("configs/sim-rig.yaml", lambda r: r["holder"].update(rim_height_mm=0.0))
    assert rig.rim_height == 0.0 and rig.rim_half_size == pytest.approx(0.09)


def test_hidden_fraction_matches_strip_geometry():
    h, r, s = 0.010, 0.090, 0.050
    for theta in (70, 80, 84):
        strip = max(0.0, h * math.tan(math.radians(theta)) - (r - s))
        f = hidden_fraction(d(theta, 0), rim_height=h, rim_half_size=r, opening_half_size=s, grid=400)
        assert f == pytest.approx(strip / (2 * s), abs=0.003)
    assert hidden_fraction(d(0, 0), rim_height=h, rim_half_size=r, opening_half_size=s) == 0.0
    # along the diagonal a point is shadowed once max(x, y) > r - reach / sqrt(2)
    reach = h * math.tan(math.radians(84))
    c = r - reach / math.sqrt(2)
    diag = hidden_fraction(d(84, 45), rim_height=h, rim_half_size=r, opening_half_size=s, grid=400)
    assert diag == pytest.approx(1 - ((c + s) / (2 * s)) ** 2, abs=0.005)


def test_joint_limits_name_axis_and_limit():
    def narrow_tilt(r):
        r["axes"]["tilt"]["limits_deg"] = [-10, 60]
    rig = rig_from("configs/sim-rig.yaml", narrow_tilt)
    with pytest.raises(Unreachable) as e:
        rig.solve([0, 0, 1.0], d(30, 0))  # frontal view needs tilt 90
    assert e.value.reason.startswith("no solution within joint limits: axis tilt: ")
    assert "beyond upper limit [-10, 60]" in e.value.reason

    def narrow_rail(r):
        r["axes"]["rail"]["limits_deg"] = [-160, 160]
    rig = rig_from("configs/sim-rig.yaml", narrow_rail)
    with pytest.raises(Unreachable, match="axis rail: 170.000 deg beyond upper limit") as e:
        rig.solve(d(85, 0), d(85, 180))  # view-light angle 170 deg
    assert "axis rail: -170.000 deg beyond lower limit" in e.value.reason


def test_previous_pose_picks_the_nearest_branch():
    rig = rig_from("configs/sim-rig.yaml")
    v, l = d(40, 20), d(60, 200)
    first = rig.solve(v, l)
    cands = [c for c in rig.topology.candidates(v, l, rig.home()) if rig.limit_violation(c) is None]
    assert len(cands) >= 2
    other = next(c for c in cands if abs(c["rail"] - first.positions["rail"]) > 1)
    again = rig.solve(v, l, previous=other)
    for n in other:
        assert again.positions[n] == pytest.approx(other[n], abs=1e-9)
    assert angle_between(again.achieved_light_dir, l) < TOL


def test_zyz_decomposition_near_gimbal_lock_keeps_yaw():
    for tilt in (0.0, 1e-13):
        r = rot_z(0.0) @ rot_y(tilt) @ rot_z(0.7)
        (a, b, c), _ = zyz_branches(r, previous_yaw_deg=25.0)
        assert a == 25.0
        back = rot_z(math.radians(a)) @ rot_y(math.radians(b)) @ rot_z(math.radians(c))
        np.testing.assert_allclose(back, r, atol=1e-12)
    r = rot_z(1.0) @ rot_y(0.8) @ rot_z(-2.0)
    for a, b, c in zyz_branches(r, previous_yaw_deg=0.0):
        back = rot_z(math.radians(a)) @ rot_y(math.radians(b)) @ rot_z(math.radians(c))
        np.testing.assert_allclose(back, r, atol=1e-14)


def test_koudelka_lamp_overhead_keeps_arm_azimuth():
    rig = rig_from("configs/koudelka-rig.yaml")
    v, l = d(30, 270), d(60, 90)  # puts the lamp straight above the sample
    p = rig.solve(v, l, previous={"lamp_az": 37.0})
    assert p.positions["lamp_el"] == pytest.approx(90.0, abs=1e-9)
    assert p.positions["lamp_az"] == pytest.approx(37.0)
    assert angle_between(p.achieved_light_dir, l) < TOL and angle_between(p.achieved_view_dir, v) < TOL
    near = rig.solve(d(30, 270), d(60.001, 90), previous=p)  # just off the singularity: finite
    assert all(math.isfinite(x) for x in near.positions.values())


def test_dome_selects_cameras_and_reports_misses():
    rig = rig_from("configs/dome-rig.yaml")
    s = get_sampling("dome151")
    p = rig.solve(s.dirs[10], s.dirs[99])
    assert p.positions == {"camera": 10, "lamp": 99} and (p.camera_index, p.lamp_index) == (10, 99)
    g = rig.forward(p.positions)
    assert (g.camera_index, g.lamp_index) == (10, 99)
    with pytest.raises(Unreachable, match=r"no dome camera within 0.01 deg of the view_dir \(theta 20.00"):
        rig.solve(d(20, 3), s.dirs[0])
    with pytest.raises(ValueError, match="rig.axes.camera.count: 81 positions but the dome sampling dome151 has 151"):
        rig_from("configs/dome-rig.yaml", lambda r: r["axes"]["camera"].update(count=81))


def test_look_at_is_opencv():
    m = look_at([1.0, 0, 0])
    np.testing.assert_allclose(m[:3, 2], [-1, 0, 0])  # +z forward, to the origin
    np.testing.assert_allclose(m[:3, 1], [0, 0, -1])  # +y down
    np.testing.assert_allclose(m[:3, 0], [0, 1, 0])   # +x right
    top = look_at([0, 0, 0.65])
    np.testing.assert_allclose(top[:3, :3] @ top[:3, :3].T, np.eye(3), atol=1e-15)
    assert np.linalg.det(top[:3, :3]) == pytest.approx(1.0)


def test_axes_limits_and_forward_defaults():
    rig = rig_from("configs/sim-rig.yaml")
    assert set(rig.axes) == {"rail", "yaw", "tilt", "roll"} and rig.topology.name == "reference"
    assert rig.axes["rail"].device == "rail_ctl" and rig.axes["rail"].channel == "X"
    assert rig.axes["yaw"].channel == 1 and rig.axes["rail"].unit == "deg"
    assert rig.limit_violation({"rail": 176.0}).startswith("axis rail: 176.000 deg beyond upper limit")
    with pytest.raises(KeyError, match="unknown axis 'x'"):
        rig.limit_violation({"x": 0.0})
    g = rig.forward({"rail": 90.0})  # others at home: sample normal up, camera on +y
    np.testing.assert_allclose(g.camera_to_world[:3, 3], [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(g.local_light_dir(), [1.0, 0, 0])
    assert RigModel.from_config(load_config(ROOT / "configs/sim-rig.yaml").section("rig")).axes.keys() == rig.axes.keys()
    assert rig.parallel_cameras == 1


def test_separate_leaves_distant_pairs_alone():
    v, l = d(30, 0), d(30, 180)
    out, note = separate(v, l, min_separation=math.radians(8), max_theta=math.radians(89))
    assert note is None and np.array_equal(out, l)
    assert angles_from_dir(separate(v, v, min_separation=0.0, max_theta=1.5)[0])[0] == pytest.approx(math.radians(30))


def test_reference_general_geometry_roundtrip():
    """Lamp above the rail plane and off +x, camera rail raised and its zero turned: the rail formula is general."""
    def edit(r):
        r["reference"].update(lamp_position_m=[0.3, 1.8, 0.6], rail_height_m=0.2, rail_zero_azimuth_deg=40.0,
                              rail_radius_m=1.2)
    rig = rig_from("configs/sim-rig.yaml", edit)
    s = get_sampling("h2")
    last, solved = None, 0
    for v in s.dirs[::4]:
        for l in s.dirs[::3]:
            try:
                p = rig.solve(v, l, previous=last)
            except Unreachable as exc:
                assert exc.reason.startswith(("no solution within joint limits", "the rail circle never"))
                continue
            solved += 1
            last = p
            assert angle_between(p.achieved_view_dir, v) < TOL
            if not p.notes:
                assert angle_between(p.achieved_light_dir, l) < TOL
    assert solved > 0.8 * len(s.dirs[::4]) * len(s.dirs[::3])


def test_rail_cannot_make_small_angles_when_lamp_is_high():
    def edit(r):
        r["reference"].update(lamp_position_m=[0.0, 0.0, 2.0])  # lamp on the rail's axis
    with pytest.raises(Unreachable, match="lamp on the rail's axis"):
        rig_from("configs/sim-rig.yaml", edit).solve(d(30, 0), d(30, 180))

    def edit2(r):
        r["reference"].update(lamp_position_m=[1.0, 0.0, 1.0])  # 45 deg up: the rail sees it at >= 45 deg
    with pytest.raises(Unreachable, match="the rail circle never makes a view-light angle of 20.00 deg"):
        rig_from("configs/sim-rig.yaml", edit2).solve(d(30, 0), d(50, 0))


@pytest.mark.parametrize("path", ["configs/sim-rig.yaml", "configs/dome-rig.yaml"])
def test_topologies_receive_their_axes_not_the_model(path):
    from btfrig.rig import geometry, kinematics

    rig = rig_from(path)
    assert rig.topology.axes is rig.axes and not hasattr(rig.topology, "model")
    assert all(isinstance(a, geometry.Axis) for a in rig.topology.axes.values())
    assert kinematics.Unreachable is geometry.Unreachable and kinematics.look_at is geometry.look_at  # re-exported
