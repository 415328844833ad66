"""The woven synthetic material: cast shadows, parallax, H2 directions, a valid stack."""

import numpy as np

from btfrig.frames import angles_from_dir
from btfrig.stackformat import open_stack
from btfrig.testing.woven import WovenMaterial, h2_directions, sampling_directions, write_synthetic_stack


def test_h2_rings():
    d = h2_directions()
    assert d.shape == (81, 3)
    th = np.round(np.degrees(angles_from_dir(d)[0]))
    assert sorted(set(th)) == [0, 15, 30, 45, 60, 75]
    assert sampling_directions("h1").shape == (81, 3)


def test_shadows_grow_with_light_elevation_and_view_changes_image():
    m = WovenMaterial(resolution=32, periods=2, steps=24)
    d = h2_directions()
    x = m.render_view(d[0], d[[0, 60]])
    black = (x.max(axis=-1) == 0).mean(axis=(1, 2))
    assert black[0] < 0.02 and black[1] > 0.1  # grazing light: cast shadows
    y = m.render_view(d[70], d[[0]])
    assert np.abs(y - x[:1]).mean() > 0.01  # parallax/masking
    assert np.all(np.isfinite(x)) and x.min() >= 0


def test_write_stack(tmp_path):
    d = h2_directions()[:7]
    write_synthetic_stack(tmp_path / "w.zarr", resolution=8, periods=1, steps=8, directions=d)
    st = open_stack(tmp_path / "w.zarr", require_complete=True)
    assert st.shape == (7, 7, 8, 8, 3) and bool(np.all(st.shot_ok[...]))
    x = WovenMaterial(resolution=8, periods=1, steps=8).render_view(d[3], d)
    np.testing.assert_allclose(st.view_slot(3), x)
