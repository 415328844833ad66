"""Ground truth: the flat Lambertian reads albedo * cos(theta_l) everywhere; stack layout."""

import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.sim.groundtruth import GroundTruthRenderer, groundtruth, ortho_to_world
from btfrig.stackformat import open_stack

pytestmark = pytest.mark.mitsuba


def test_flat_lambertian_is_albedo_times_cos_theta_l():
    r = GroundTruthRenderer("flat", resolution=24, spp=32)
    for tv, pv, tl, pl in [(0, 0, 0, 0), (45, 1.0, 30, 2.0), (75, 4.0, 60, 0.5), (30, 0, 80, 3.0)]:
        img = r.render(dir_from_angles(np.radians(tv), pv), dir_from_angles(np.radians(tl), pl), seed=tv)
        want = 0.5 * np.cos(np.radians(tl))
        # Per-texel Monte Carlo noise (spectral sampling); the mean over 576 texels is tight.
        assert np.abs(img.mean(axis=(0, 1)) - want).max() < 0.01 * 0.5 + 0.004, (tv, tl, img.mean(axis=(0, 1)))
        assert np.abs(img - want).max() < 0.25 * want + 0.02
    assert not r.render([0, 0, 1], dir_from_angles(np.radians(100), 0.0)).any()  # light below the horizon


def test_texel_grid_orientation_matches_holder_layout():
    # Film column j / row i must land on texel (i, j): row 0 at +y, column 0 at -x.
    m = ortho_to_world([0, 0, 1], size=0.1)
    x_c, y_c = 1 - 2 * (0 + 0.5) / 10, 1 - 2 * (0 + 0.5) / 10  # texel (0, 0) of a 10 x 10 grid
    p = m @ [x_c, y_c, 0.0, 1.0]
    assert np.allclose(p[:2], [-0.045, 0.045])
    with pytest.raises(ValueError, match="view_dir"):
        ortho_to_world([1, 0, 0], size=0.1)


def test_groundtruth_writes_a_complete_stack(tmp_path):
    views = dir_from_angles(np.radians([0.0, 45.0]), np.radians([0.0, 90.0]))
    lights = dir_from_angles(np.radians([0.0, 60.0]), np.radians([0.0, 180.0]))
    path = groundtruth("woven", views, lights, 16, dest=tmp_path / "gt.zarr", spp=4, mesh_texels_per_mm=4.0)
    st = open_stack(path, require_complete=True)
    assert st.shape == (2, 2, 16, 16, 3) and st.attrs["colour_space"] == "linear sRGB (D65)"
    assert np.asarray(st.shot_ok[...]).all()
    tex = st.view_slot(0)
    assert np.isfinite(tex).all() and tex[0].mean() > tex[1].mean() > 0  # 60 deg light is dimmer
    assert np.allclose(st.nominal_view_dir, views)


@pytest.mark.slow
def test_dask_workers_give_the_same_stack(tmp_path):
    views = dir_from_angles(np.radians([0.0, 45.0]), np.radians([0.0, 90.0]))
    lights = dir_from_angles(np.radians([20.0]), np.radians([0.0]))
    a = groundtruth("flat", views, lights, 8, dest=tmp_path / "a.zarr", spp=4, seed=3)
    b = groundtruth("flat", views, lights, 8, dest=tmp_path / "b.zarr", spp=4, seed=3, workers=2)
    assert np.array_equal(open_stack(a).view_slot(1), open_stack(b).view_slot(1))


def test_texels_see_their_own_point_of_the_relief():
    # Plaster holes are dark under a steep light: the texel image must correlate with the
    # heightfield sampled at the texel centres in the holder's orientation, not a mirrored one.
    from btfrig.holder import DEFAULT_HOLDER
    from btfrig.sim.materials import heightfield, load_material

    res = 48
    r = GroundTruthRenderer("plaster", resolution=res, spp=8, max_depth=2)
    lum = r.render([0, 0, 1], dir_from_angles(np.radians(10.0), 0.0))[..., 1]
    x, y, z, _ = heightfield(load_material("plaster"), texels_per_mm=2.0)
    tc = DEFAULT_HOLDER.texel_centres(res)
    j = np.clip(np.round((tc[..., 0] - x[0]) / (x[1] - x[0])).astype(int), 0, len(x) - 1)
    i = np.clip(np.round((y[0] - tc[..., 1]) / (y[0] - y[1])).astype(int), 0, len(y) - 1)
    zt = z[i, j]

    def corr(a):
        return np.corrcoef(a.ravel(), lum.ravel())[0, 1]

    right = corr(zt)
    assert right > 0.3 and right > corr(zt[::-1]) + 0.2 and right > corr(zt[:, ::-1]) + 0.2
