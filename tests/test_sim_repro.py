"""Reproducible simulation: the same shot renders to the same bits in every process.

Two causes fixed: Mitsuba computed a relief's missing vertex normals at load time with
parallel atomic adds, whose order (and so the normals' last bits) changed with every load
(btfrig now computes them in a fixed order and writes them into the PLY:
:func:`btfrig.sim.geometry.vertex_normals`); and a samples-per-pixel count that is not a
power of two let a pixel's samples straddle two parallel work blocks of the film's atomic
adds (btfrig now renders such counts in power-of-two passes: :func:`btfrig.sim.scene.render_passes`).
"""

import numpy as np
import pytest

from btfrig.sim import geometry as geo
from btfrig.sim.cameramodel import CameraModel
from btfrig.sim.materials import heightfield, load_material
from btfrig.sim.scene import MAX_PASS_SPP, RigScene, render_passes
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


def test_render_passes_are_powers_of_two_that_sum_to_spp():
    for sampler, base in (("multijitter", 2), ("independent", 2), ("stratified", 4)):
        for spp in range(1, 3000):
            p = render_passes(spp, sampler)
            assert sum(p) == spp and p == sorted(p, reverse=True) and max(p) <= MAX_PASS_SPP
            assert all(n == base ** round(np.log(n) / np.log(base)) for n in p), (spp, p)
    assert render_passes(8) == [8] and render_passes(16, "stratified") == [16]  # today's single render
    assert render_passes(6) == [4, 2] and render_passes(8, "stratified") == [4, 4]
    with pytest.raises(ValueError, match="spp"):
        render_passes(0)


@pytest.mark.mitsuba
def test_a_non_power_of_two_spp_renders_the_same_bits_every_time():
    """Old code (one 6-spp render): 5 different films in 5 renders of one shot on 2 threads."""
    d = sim_defaults()
    rs = RigScene(load_material("flat"), CameraModel(512, 384, 1666.7, 1666.7, 255.5, 191.5),
                  render=d["render"], lamp=d["lamp"])
    g = shot(30.0, light_theta_deg=45.0)
    first = rs.render_undistorted(g, target="white", seed=7, spp=6)
    for _ in range(6):
        assert np.array_equal(rs.render_undistorted(g, target="white", seed=7, spp=6), first)
    # the passes (4 + 2 spp) average to the same radiance as one 8-spp render
    lit = first[..., 1] > 0.5 * first[..., 1].max()
    ref = rs.render_undistorted(g, target="white", seed=8, spp=8)
    assert lit.sum() > 1000 and abs(first[lit].mean() / ref[lit].mean() - 1) < 2e-3
