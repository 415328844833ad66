import numpy as np
import pytest

from btfrig.frames import dir_from_angles
from btfrig.holder import WHITE_REFLECTANCE
from btfrig.postprocess.radiometry import WhiteReference, normal_irradiance, subtract_dark

V = [dir_from_angles(np.deg2rad(t), 0.3) for t in (0, 30, 60)]
LGT = [dir_from_angles(np.deg2rad(t), 1.0) for t in (0, 40, 70)]


def _E(v, l, n=8):
    """A separable truth: lamp factor (light index l) x vignetting (view index v), smooth."""
    y, x = np.mgrid[0:n, 0:n] / n
    lamp = (1 + l * 0.1) * (1 - 0.2 * x)
    vig = (1 - 0.1 * v) * (1 - 0.3 * y)
    return np.stack([lamp * vig * g for g in (0.6, 1.0, 0.8)], -1).astype(np.float32)


def test_normal_irradiance_divides_reflectance_and_cosine():
    W = np.full((4, 4, 3), 0.5, np.float32)
    E = normal_irradiance(W, dir_from_angles(np.deg2rad(60), 0))
    np.testing.assert_allclose(E, 0.5 / (WHITE_REFLECTANCE * 0.5), rtol=1e-6)
    with pytest.raises(ValueError, match="grazing"):
        normal_irradiance(W, [1, 0, 0.01])


def test_lookup_exact_separable_nearest():
    wr = WhiteReference()
    # the "cross" plan: every view at light 0, the frontal view at every light
    pairs = {(v, 0) for v in range(3)} | {(0, l) for l in range(3)}
    for v, l in sorted(pairs):
        wr.add(V[v], LGT[l], _E(v, l))
    E, how = wr.lookup(V[2], LGT[0], resolution=8)
    assert how == "exact"
    np.testing.assert_allclose(E, _E(2, 0), rtol=1e-6)
    E, how = wr.lookup(V[2], LGT[2], resolution=8)
    assert how == "separable"
    np.testing.assert_allclose(E, _E(2, 2), rtol=1e-5)
    E, how = wr.lookup(V[2], dir_from_angles(np.deg2rad(45), 2.0), resolution=16)
    assert how == "nearest" and E.shape == (16, 16, 3)


def test_bad_white_and_dark():
    wr = WhiteReference()
    with pytest.raises(ValueError, match="without signal"):
        wr.add(V[0], LGT[0], np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="no white"):
        wr.lookup(V[0], LGT[0], resolution=4)
    np.testing.assert_array_equal(subtract_dark(np.ones((2, 2, 3)), np.full((2, 2, 3), 0.25)), 0.75)
    with pytest.raises(ValueError, match="shape"):
        subtract_dark(np.ones((2, 2, 3)), np.ones((3, 3, 3)))


def test_white_rules_restrict_the_lookup_and_are_checked():
    from btfrig.postprocess.radiometry import WhiteReference

    z, x = np.array([0.0, 0.0, 1.0]), np.array([np.sin(0.5), 0.0, np.cos(0.5)])
    y = np.array([0.0, np.sin(0.5), np.cos(0.5)])
    wr = WhiteReference(rules=("nearest",))
    for v, l, val in ((z, z, 1.0), (z, x, 2.0), (y, z, 3.0)):
        wr.add(v, l, np.full((2, 2, 3), val, np.float32))
    E, how = wr.lookup(y, x, resolution=2)
    assert how == "nearest" and E[0, 0, 0] in (2.0, 3.0)
    wr.rules = ("exact", "separable", "nearest")
    E, how = wr.lookup(y, x, resolution=2)
    assert how == "separable" and E[0, 0, 0] == pytest.approx(2.0 * 3.0 / 1.0)
    with pytest.raises(ValueError, match="white rules"):
        WhiteReference(rules=("closest",))
    with pytest.raises(ValueError, match="by the rules"):
        WhiteReference(entries=wr.entries, rules=("exact",)).lookup(y, x, resolution=2)


def _reference_lookup(entries, view_dir, light_dir, same=np.deg2rad(0.75)):
    """The white rules written out one entry at a time (the lookup before it was vectorized)."""
    from btfrig.frames import angle_between as ang

    def find(v, l):
        return next((e for e in entries if ang(e.view_dir, v) < same and ang(e.light_dir, l) < same), None)

    e = find(view_dir, light_dir)
    if e is not None:
        return e.E, "exact"
    at_light = [x for x in entries if ang(x.light_dir, light_dir) < same]
    at_view = [x for x in entries if ang(x.view_dir, view_dir) < same]
    for a in sorted(at_light, key=lambda x: ang(x.view_dir, view_dir)):
        for b in sorted(at_view, key=lambda x: ang(x.light_dir, light_dir)):
            c = find(a.view_dir, b.light_dir)
            if c is not None:
                return a.E * (b.E / c.E), "separable"
    d = [ang(x.view_dir, view_dir) + ang(x.light_dir, light_dir) for x in entries]
    return entries[int(np.argmin(d))].E, "nearest"


def test_the_vectorized_lookup_picks_the_same_white_as_the_rules_one_entry_at_a_time():
    """A cross white plan (two views at every light) with duplicates and jitter below the 0.75 deg
    match: every rule, ties and order of preference included, gives the same map as the
    entry-by-entry rules; a new list of entries is seen."""
    rng = np.random.default_rng(5)
    views = [dir_from_angles(np.deg2rad(t), np.deg2rad(p)) for t, p in ((0, 0), (30, 0), (30, 90), (60, 45), (75, 10))]
    lights = [dir_from_angles(np.deg2rad(t), np.deg2rad(p)) for t, p in ((0, 0), (45, 180), (45, 270), (70, 30))]

    def jitter(d):
        d = np.asarray(d, float) + rng.normal(0, np.deg2rad(0.2), 3)
        return d / np.linalg.norm(d)

    wr = WhiteReference()
    for v in views:  # every view at light 1 (twice: ties), the frontal view at every light
        for _ in range(2):
            wr.add(jitter(v), jitter(lights[1]), rng.uniform(1, 2, (4, 4, 3)))
    for l in lights:  # and a second view at every light: the separable rule has two A to choose from
        wr.add(jitter(views[0]), jitter(l), rng.uniform(1, 2, (4, 4, 3)))
        wr.add(jitter(views[1]), jitter(l), rng.uniform(1, 2, (4, 4, 3)))
    hows = set()
    for v in views + [dir_from_angles(np.deg2rad(20), 1.0)]:
        for l in lights + [dir_from_angles(np.deg2rad(50), 2.0)]:
            E, how = wr.lookup(v, l, resolution=4)
            want, want_how = _reference_lookup(wr.entries, v, l)
            assert how == want_how, (v, l)
            np.testing.assert_array_equal(E, want.astype(np.float32))
            hows.add(how)
    assert hows == {"exact", "separable", "nearest"}
    wr.entries = wr.entries[:3]  # a new list (benchmarks/white_strategies.py does this) is not the cached one
    E, how = wr.lookup(views[4], lights[3], resolution=4)
    assert how == "nearest" and np.array_equal(E, _reference_lookup(wr.entries, views[4], lights[3])[0])
