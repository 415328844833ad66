"""ABRDF importance sampling (btfrig.mitsuba.importance): the map, the pdf, the samples, without Mitsuba."""

from __future__ import annotations

import numpy as np
import pytest

from btfrig.compress.btffile import open_btf
from btfrig.mitsuba.importance import SlotSampler, hemisphere_to_square, square_to_hemisphere
from btfrig.mitsuba.lookup import BTFLookup
from render_helpers import glossy_btf, lambert_btf


@pytest.fixture(scope="module")
def glossy(tmp_path_factory):
    return SlotSampler(BTFLookup(open_btf(glossy_btf(tmp_path_factory.mktemp("g") / "g.btfz"))))


def _view(n, theta_deg=40.0, phi_deg=20.0):
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.repeat([[np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)]], n, 0)


def test_concentric_map_round_trips_onto_the_hemisphere():
    u = np.random.default_rng(0).random((20000, 2))
    w = square_to_hemisphere(u)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), 1, atol=1e-12)
    assert w[:, 2].min() >= 0
    np.testing.assert_allclose(hemisphere_to_square(w), u, atol=1e-12)


def test_pdf_integrates_to_one_and_matches_the_samples(glossy):
    rng = np.random.default_rng(1)
    n = 400000
    z, ph = rng.random(n), rng.random(n) * 2 * np.pi
    wu = np.stack([np.sqrt(1 - z * z) * np.cos(ph), np.sqrt(1 - z * z) * np.sin(ph), z], 1)
    pdf = glossy.factor(_view(n), wu) * wu[:, 2] / np.pi
    assert abs((pdf * 2 * np.pi).mean() - 1) < 0.01  # uniform-hemisphere estimate of the integral
    w, F = glossy.sample(_view(n), rng.random((n, 2)))
    np.testing.assert_allclose(F, glossy.factor(_view(n), w), rtol=0, atol=0)  # sample and pdf agree
    # the samples fall in the cells as often as the pdf says
    G = glossy.G
    u = hemisphere_to_square(w)
    cell = np.minimum((u[:, 1] * G).astype(int), G - 1) * G + np.minimum((u[:, 0] * G).astype(int), G - 1)
    want = glossy.F[glossy._slot(_view(1))[0]] / G ** 2
    got = np.bincount(cell, minlength=G * G) / n
    assert np.abs(got - want).max() < 5 * np.sqrt(want.max() / n)


def test_a_glossy_slot_concentrates_samples_in_its_lobe_and_a_lambertian_one_does_not(glossy, tmp_path):
    assert glossy.F.max() > 5 and glossy.F.min() >= glossy.mix - 1e-12
    w, _ = glossy.sample(_view(50000), np.random.default_rng(2).random((50000, 2)))
    mirror = _view(1)[0] * [-1, -1, 1]
    assert np.mean(w @ mirror > np.cos(np.radians(20))) > 0.3  # cosine sampling: about 0.06
    flat = SlotSampler(BTFLookup(open_btf(lambert_btf(tmp_path / "l.btfz"))))
    # rho / cos is constant but for the interpolation of the cosine: about plain cosine sampling
    np.testing.assert_allclose(flat.F, 1.0, atol=0.1)
