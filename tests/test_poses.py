"""solve_all: every pair solved before anything moves; every unreachable pair reported with its reason."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from btfrig.acquisition.poses import PosesUnreachable, UnreachablePair, format_unreachable, solve_all
from btfrig.sampling import get_sampling
from btfrig.config import Config, load_config
from btfrig.frames import angle_between
from btfrig.rig.kinematics import RigModel
from btfrig.rig.motion import move_time

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rig():
    return RigModel.from_config(load_config(ROOT / "configs/sim-rig.yaml"))


def test_all_h1_pairs_solve_in_view_major_order(rig):
    s = get_sampling("h1")
    poses, unreachable = solve_all(rig, s.dirs, s.dirs)
    assert unreachable == [] and len(poses) == 81 * 81
    assert list(poses)[:3] == [(0, 0), (0, 1), (0, 2)]
    p = poses[(5, 40)]
    assert angle_between(p.view_dir, s.dirs[5]) < 1e-12 and angle_between(p.achieved_light_dir, s.dirs[40]) < 1e-9
    assert sum(bool(p.notes) for p in poses.values()) == 81  # exactly the view == light pairs
    rec = json.loads(json.dumps(p.as_record()))
    assert rec["positions"] == p.positions and rec["notes"] == [] and len(rec["achieved_light_dir"]) == 3
    steps = [move_time(rig, a, b) for a, b in zip(list(poses.values())[:-1], list(poses.values())[1:])]
    assert max(steps) < 30.0  # chained solutions: no move beyond a full sweep of the slowest axis


def test_unreachable_pairs_all_reported_with_reasons():
    c = copy.deepcopy(load_config(ROOT / "configs/sim-rig.yaml").data)
    c["rig"]["axes"]["rail"]["limits_deg"] = [-130, 130]  # 68 + 68 deg opposite needs 136
    c["rig"]["holder"]["rim_height_mm"] = 6.0
    rig = RigModel.from_config(Config.from_dict(c))
    s = get_sampling("h1")
    poses, unreachable = solve_all(rig, s.dirs, s.dirs)
    assert len(poses) + len(unreachable) == 81 * 81 and len(unreachable) > 81
    reasons = {u.reason.split(":")[0] for u in unreachable}
    assert any(r.startswith("holder rim hides") for r in reasons)
    assert any("axis rail" in u.reason for u in unreachable)
    assert all(isinstance(u, UnreachablePair) and (u.view_index, u.light_index) not in poses for u in unreachable)
    text = format_unreachable(unreachable, limit=3)
    lines = text.splitlines()
    assert lines[0] == f"{len(unreachable)} unreachable pair(s):" and len(lines) == 5
    assert lines[1].startswith("  view ") and " x light " in lines[1]
    assert lines[-1] == f"  ... and {len(unreachable) - 3} more"
    err = PosesUnreachable(unreachable)
    assert "\n" not in str(err) and str(err).startswith(f"{len(unreachable)} unreachable (view, light) pair(s)")


def test_pairs_order_and_previous(rig):
    s = get_sampling("h2")
    order = [(3, 7), (0, 0), (80, 1)]
    poses, _ = solve_all(rig, s.dirs, s.dirs, pairs=order, previous=rig.home())
    assert list(poses) == order


def test_bad_arguments(rig):
    s = get_sampling("h1")
    with pytest.raises(ValueError, match=r"view_dirs must have shape \(n, 3\)"):
        solve_all(rig, s.dirs[:, :2], s.dirs)
    with pytest.raises(IndexError, match=r"pair \(0, 99\) out of range"):
        solve_all(rig, s.dirs, s.dirs, pairs=[(0, 99)])
    with pytest.raises(ValueError, match="light_dirs"):
        solve_all(rig, s.dirs, np.zeros((0, 3)))


def test_docstring_examples(monkeypatch):
    import doctest

    from btfrig.acquisition import poses

    monkeypatch.chdir(ROOT)
    assert doctest.testmod(poses).failed == 0
