"""Samplings: the thesis's H1/H2 tables, the Bonn dome's 151 directions, CSV files and their errors."""

from pathlib import Path

import numpy as np
import pytest

from btfrig.sampling import Sampling, SamplingError, get_sampling, ring_sampling
from btfrig.frames import angle_between, dir_from_angles

ROOT = Path(__file__).resolve().parents[1]

TABLE_5_1 = {  # theta per ring, dphi per ring (Table 5.1 of the seed thesis)
    "h1": ([0, 17, 34, 51, 68, 85], [None, 60, 30, 20, 18, 15]),
    "h2": ([0, 15, 30, 45, 60, 75], [None, 60, 30, 20, 18, 15]),
}


@pytest.mark.parametrize("name", ["h1", "h2"])
def test_h_samplings_follow_table_5_1(name):
    s = get_sampling(name)
    assert s.name == name and len(s) == 81 and s.dirs.shape == (81, 3)
    thetas, dphis = TABLE_5_1[name]
    counts = [int(np.sum(s.theta_deg == t)) for t in thetas]
    assert counts == [1, 6, 12, 18, 20, 24]
    for t, dphi in zip(thetas[1:], dphis[1:]):
        phi = s.phi_deg[s.theta_deg == t]
        assert phi[0] == 0.0  # every ring starts at phi = 0
        np.testing.assert_allclose(np.diff(phi), dphi)
    assert s.phi_deg[0] == 0.0 and s.theta_deg[0] == 0.0


def test_named_thesis_directions_are_in_h2():
    s = get_sampling("h2")
    for t, p in [(60, 342), (45, 300), (75, 45), (45, 200), (60, 144), (60, 18)]:
        assert s.index_of(dir_from_angles(np.radians(t), np.radians(p))) >= 0, (t, p)


def test_dirs_are_unit_vectors_from_frames():
    s = get_sampling("h1")
    np.testing.assert_allclose(np.linalg.norm(s.dirs, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(s.dirs, dir_from_angles(np.radians(s.theta_deg), np.radians(s.phi_deg)))
    with pytest.raises(ValueError):
        s.dirs[0, 0] = 1.0  # read-only


def test_dome151_rings_and_known_angles():
    s = get_sampling("dome151")
    assert len(s) == 151
    rings = [0, 11, 23.5, 30, 37.5, 45, 52.5, 60, 67.5, 75]
    assert [int(np.sum(s.theta_deg == t)) for t in rings] == [1, 6, 12, 12, 12, 18, 18, 24, 24, 24]
    assert sorted(set(s.theta_deg.tolist())) == rings
    assert s.phi_deg[s.theta_deg == 11][0] == 15.0 and s.phi_deg[s.theta_deg == 52.5][0] == 7.5
    for t, p in [(60, 270), (60, 135)]:  # btf-extractor's documented first UBO2014 angle pair
        assert s.index_of(dir_from_angles(np.radians(t), np.radians(p))) >= 0
    ang = angle_between(s.dirs[:, None], s.dirs[None])
    np.fill_diagonal(ang, np.inf)
    nearest = np.degrees(ang.min(axis=1))
    assert 5.0 < nearest.min() and nearest.max() < 16.0  # near-uniform coverage


def test_csv_example_and_passthrough():
    s = get_sampling(str(ROOT / "configs/sampling/example-12.csv"))
    assert len(s) == 12 and s.theta_deg[1] == 30.0 and s.phi_deg[2] == 72.0
    assert get_sampling(s) is s


def _write(tmp_path, text):
    p = tmp_path / "s.csv"
    p.write_text(text)
    return str(p)


def test_csv_wraps_phi_and_skips_comments(tmp_path):
    s = get_sampling(_write(tmp_path, "# c\ntheta_deg, phi_deg\n10,-90\n\n20,370\n"))
    assert s.phi_deg.tolist() == [270.0, 10.0]


@pytest.mark.parametrize("text, msg", [
    ("theta,phi\n0,0\n", "line 1: header must be 'theta_deg,phi_deg'"),
    ("theta_deg,phi_deg\n0,0\n10,abc\n", "line 3: not a number"),
    ("theta_deg,phi_deg\n0,0\n90,10\n", "line 3: theta_deg 90.0 not in [0, 90)"),
    ("theta_deg,phi_deg\n0,0\n-1,10\n", "line 3: theta_deg -1.0 not in [0, 90)"),
    ("theta_deg,phi_deg\n0,0,1\n", "line 2: expected 2 values"),
    ("theta_deg,phi_deg\n10,0\n20,5\n10,360\n", "line 4: duplicate direction (same as line 2)"),
    ("theta_deg,phi_deg\n0,0\n0,45\n", "line 3: duplicate direction (same as line 2)"),
    ("theta_deg,phi_deg\n", "no directions"),
    ("# only a comment\n", "empty sampling file"),
    ("theta_deg,phi_deg\nnan,0\n", "line 2: non-finite angle"),
])
def test_csv_errors_name_file_and_line(tmp_path, text, msg):
    path = _write(tmp_path, text)
    with pytest.raises(SamplingError) as e:
        get_sampling(path)
    assert str(e.value).startswith(path + ": ") and msg in str(e.value)
    assert "\n" not in str(e.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(SamplingError, match="cannot read"):
        get_sampling(str(tmp_path / "nope.csv"))
    with pytest.raises(SamplingError, match="unknown sampling 'h3'"):
        get_sampling("h3")


def test_from_angles_validates():
    with pytest.raises(SamplingError, match="theta 95.0"):
        Sampling.from_angles("x", [0, 95], [0, 0])
    with pytest.raises(SamplingError, match="duplicate"):
        ring_sampling("x", [(30.0, 4, 0.0), (30.0, 2, 180.0)])


def test_docstring_examples():
    import doctest

    from btfrig import sampling

    assert doctest.testmod(sampling).failed == 0
