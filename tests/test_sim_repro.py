"""Reproducible simulation: a relief's vertex normals, and so its renders, do not depend on the load.

Mitsuba computes missing vertex normals at load time with parallel atomic adds, whose order
(and so the normals' last bits) changed with every load; btfrig now computes them itself in a
fixed order and writes them into the PLY (:func:`btfrig.sim.geometry.vertex_normals`).
"""

import numpy as np
import pytest

from btfrig.sim import geometry as geo
from btfrig.sim.cameramodel import CameraModel
from btfrig.sim.materials import heightfield, load_material
from btfrig.sim.scene import RigScene
from btfrig.sim.schema import sim_defaults
from sim_helpers import shot


def _tent(n=41):
    """A heightfield of two planes meeting at x = 0 (z = 0.2 |x|): normals known exactly."""
    x = np.linspace(-1.0, 1.0, n)
    y = np.linspace(1.0, -1.0, n)
    z = 0.2 * np.abs(x)[None, :].repeat(n, axis=0)
    return geo.grid_mesh(x, y, z)


def test_vertex_normals_are_the_faces_normals_and_the_ridge_their_mean():
    v, f, _ = _tent()
    n = geo.vertex_normals(v, f)
    left, right = v[:, 0] < -1e-9, v[:, 0] > 1e-9
    ridge = ~left & ~right
    expect_r = np.array([-0.2, 0.0, 1.0]) / np.hypot(0.2, 1.0)
    assert np.allclose(n[right], expect_r, atol=1e-12)
    assert np.allclose(n[left], expect_r * [-1, 1, 1], atol=1e-12)
    assert np.allclose(n[ridge], [0.0, 0.0, 1.0], atol=1e-12)  # equal angles on both sides
    # a vertex no face uses gets +z, not NaN
    assert np.array_equal(geo.vertex_normals(np.vstack([v, [[5.0, 5.0, 5.0]]]), f)[-1], [0.0, 0.0, 1.0])


def test_write_ply_stores_the_normals(tmp_path):
    v, f, uv = _tent(5)
    n = geo.vertex_normals(v, f)
    p = geo.write_ply(tmp_path / "t.ply", v, f, uv, normals=n)
    head, _, body = p.read_bytes().partition(b"end_header\n")
    assert b"property float nx" in head and b"property float u" in head
    vert = np.frombuffer(body[: len(v) * 8 * 4], "<f4").reshape(len(v), 8)
    assert np.array_equal(vert[:, 3:6], n.astype(np.float32)) and np.array_equal(vert[:, 6:], uv.astype(np.float32))


def _relief_scene():
    d = sim_defaults()
    d["render"].update(spp=2)
    return RigScene(load_material("corduroy"), CameraModel(64, 48, 208.3, 208.3, 31.5, 23.5),
                    render=d["render"], lamp=d["lamp"])


@pytest.mark.mitsuba
def test_two_loads_of_a_relief_give_the_same_normals_and_radiance_bits():
    """Old code: each load's Mitsuba-computed normals hashed differently (3 of 3 loads)."""
    g = shot(30.0, light_theta_deg=45.0)
    normals, images = [], []
    for _ in range(2):
        rs = _relief_scene()
        images.append(rs.render(g, target="sample", seed=7))
        _, params = rs._scene("sample")
        normals.append(np.array(params["sample_0.vertex_normals"]))
    assert normals[0].size > 10000 and np.array_equal(normals[0], normals[1])
    assert images[0].max() > 0 and np.array_equal(images[0], images[1])
    # Mitsuba uses the PLY's normals (float32 of the numpy ones, renormalised: within 1 ulp) instead of
    # its own, which differ from these by up to ~3e-6 (corduroy has one BSDF: one PLY of all faces)
    mat = load_material("corduroy")
    x, y, z, _ = heightfield(mat, texels_per_mm=float(sim_defaults()["render"]["mesh_texels_per_mm"]), half_size=None)
    v, f, _ = geo.grid_mesh(x, y, z)
    assert len(mat.bsdfs) == 1
    assert np.allclose(normals[0], geo.vertex_normals(v, f).astype(np.float32).ravel(), rtol=0, atol=2e-7)
