"""Capture-time shot check: a lamp flicker, a failed focus and a bumped sample are each noticed while the
run goes on, retaken (or flagged), and ``resume --retake-flagged`` measures exactly the flagged frames
again without overwriting anything."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from btfrig.acquisition.shotcheck import ShotChecker, shot_metrics
from btfrig.cli import main
from btfrig.runformat import read_journal, read_run
from btfrig.sim.camera import FLICKER_FACTOR, spoil_radiance

ROOT = Path(__file__).resolve().parents[1]
FOUR = "theta_deg,phi_deg\n0,0\n30,0\n45,200\n60,90\n"


# -- the checker alone ------------------------------------------------------------------------------
def _m(lamp, sharp=0.25, markers=None):
    d = {"lamp": lamp, "sharp": sharp, "saturated_frac": 0.0, "plate_px": 1000}
    if markers is not None:
        d["markers"], d["pose"] = markers, "ok"
    return d


def test_judge_needs_references_then_flags_a_dim_lamp_and_a_blur():
    c = ShotChecker(min_reference=3)
    assert c.judge(_m(15.0), 0).status == "unknown"  # nothing to compare with: never an alarm
    for view, lamp in [(0, 15.0), (1, 15.5), (2, 14.8)]:
        c.accept(_m(lamp), view)
    v = c.judge(_m(15.0 * FLICKER_FACTOR), 3)  # a view never seen: the run-wide lamp reference judges
    assert v.status == "bad" and v.reasons == ["lamp"]
    assert c.judge(_m(15.2), 3).status == "unknown"  # lamp fine, no sharpness reference for view 3 yet
    assert c.judge(_m(15.2, sharp=0.24), 0).status == "ok"
    bad = c.judge(_m(15.2, sharp=0.05), 0)
    assert bad.status == "bad" and bad.reasons == ["sharp"]
    assert c.judge(_m(15.0 * 1.4), 0).reasons == ["lamp"]  # too bright is off too


def test_bad_frames_never_enter_the_references(tmp_path, monkeypatch):
    import btfrig.acquisition.shotcheck as sc

    c = ShotChecker(min_reference=1)
    levels = iter([15.0, 5.0, 5.0, 5.0, 15.0])
    monkeypatch.setattr(sc, "preview", lambda path, with_peak=False: (np.zeros((8, 8), np.float32),) * 2 if with_peak
                        else np.zeros((8, 8), np.float32))
    monkeypatch.setattr(sc, "shot_metrics", lambda img, **kw: _m(next(levels)))
    shot = {"role": "sample", "lamp": True, "light_dir": [0, 0, 1], "view_index": 0, "positions": None}
    got = [c(tmp_path / "x.dng", shot, exposure_s=0.01, gain=1.0).status for _ in range(5)]
    assert got == ["unknown", "bad", "bad", "bad", "ok"]


def test_marker_count_is_judged_only_where_the_view_shows_a_steady_count():
    c = ShotChecker(min_reference=1, marker_drop=2)
    for n in (8, 8):
        c.accept(_m(15.0, markers=n), 0)
    for n in (2, 4):
        c.accept(_m(15.0, markers=n), 1)
    assert c.judge(_m(15.0, markers=5), 0).reasons == ["markers"]
    assert c.judge(_m(15.0, markers=7), 0).status == "ok"
    assert c.judge(_m(15.0, markers=0), 1).status == "ok"  # view 1's count changes with the light: no verdict


def test_seed_rebuilds_the_references_from_journaled_verdicts():
    rec = (lambda status, lamp: {"type": "shot", "view_index": 0, "check": {
        "status": status, "metrics": {"lamp": lamp, "sharp": 0.25}}})
    c = ShotChecker(min_reference=2)
    assert c.seed([rec("ok", 15.0), rec("bad", 3.0), rec("unknown", 15.4), {"type": "shot"}]) == 2
    assert c.judge(_m(7.0), 0).reasons == ["lamp"]
    assert c.judge(_m(15.1), 0).status == "ok"


def test_metrics_see_the_simulated_flicker_and_defocus():
    rng = np.random.default_rng(0)
    img = np.zeros((192, 256, 3), np.float32)
    img[::12, :] = 1.0  # sharp stripes on the "plate" (the blur is 3.1 px at 256 px)
    img += 0.2 + 0.01 * rng.random(img.shape, dtype=np.float32)
    plate = np.ones((192, 256), bool)
    plate[48:144, 64:192] = False
    kw = dict(exposure_s=0.01, gain=1.0, light_dir=[0, 0, 1], plate=plate, sample=~plate)
    base = shot_metrics(img.mean(axis=2), **kw)
    dim = shot_metrics(spoil_radiance(img, {"flicker"}).mean(axis=2), **kw)
    blur = shot_metrics(spoil_radiance(img, {"defocus"}).mean(axis=2), **kw)
    assert dim["lamp"] == pytest.approx(FLICKER_FACTOR * base["lamp"], rel=1e-5)
    assert dim["sharp"] == pytest.approx(base["sharp"], rel=1e-4)  # scale-free
    assert blur["sharp"] < 0.3 * base["sharp"]
    assert spoil_radiance(img, {"bump"}) is not None  # without a re-render a bump changes nothing
    np.testing.assert_array_equal(spoil_radiance(img, {"bump"}), img)


# -- on the simulated rig ---------------------------------------------------------------------------
def _config(tmp_path, faults) -> Path:
    """configs/sim-rig.yaml, planar stand-in at 256 x 192 (>= 4 markers at most views, as
    tests/test_pose_check.py), four directions, sample shots only."""
    d = yaml.safe_load((ROOT / "configs" / "sim-rig.yaml").read_text())
    w, h = 256, 192
    d["camera"].update(width=w, height=h)
    d["camera"]["intrinsics"] = {"fx": 1666.7 / 2, "fy": 1666.7 / 2, "cx": (w - 1) / 2, "cy": (h - 1) / 2}
    d["sim"] = {"renderer": "planar", "time_scale": 1e7, "seed": 0, "faults": list(faults)}
    (tmp_path / "four.csv").write_text(FOUR)
    d["acquisition"] = {"sampling": str(tmp_path / "four.csv"),
                        "calibration": {"geocal_poses": 0, "white": "none", "chart": False, "dark": False},
                        "exposure": {"policy": "fixed", "exposure_s": 0.01}}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def _targets(cfg_path) -> list[int]:
    """Plan shots that are at least the third of their view (references exist there), in plan order."""
    from btfrig.acquisition.plan import prepare_plan
    from btfrig.config import load_config

    seen: dict = {}
    out = []
    for s in prepare_plan(load_config(cfg_path))["shots"]:
        n = seen[s["view_index"]] = seen.get(s["view_index"], 0) + 1
        if s["role"] == "sample" and n >= 3 and s["shot"] >= 4:
            out.append(s["shot"])
    return out


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    """One run with a lamp flicker and a bumped sample (one exposure each: retaken) and a focus that fails
    for three captures in a row (the frame and both retakes: flagged)."""
    tmp = tmp_path_factory.mktemp("shotcheck")
    probe = _config(tmp, [])
    flick, bump, blur = _targets(probe)[:3]
    # capture command n (1-based) takes plan shot n - 1 plus the retakes before it: one per fault before
    faults = [{"device": "camera", "kind": "flicker", "at": flick + 1},
              {"device": "camera", "kind": "bump", "at": bump + 2},
              {"device": "camera", "kind": "defocus", "at": blur + 3, "count": 3}]
    cfg = _config(tmp, faults)
    run = tmp / "run"
    assert main(["--quiet", "measure", str(cfg), "--out", str(run)]) == 0
    return run, {"flicker": flick, "bump": bump, "defocus": blur}


def _records(run, shot):
    return [r for r in read_journal(run) if r["type"] == "shot" and r["shot"] == shot]


def test_flicker_and_bump_are_retaken_during_the_run(faulty_run):
    run, at = faulty_run
    for kind, reason in (("flicker", "lamp"), ("bump", "pose")):
        recs = _records(run, at[kind])
        assert [r["check"]["outcome"] for r in recs] == ["retaken", "accepted"], kind
        assert reason in recs[0]["check"]["reasons"], (kind, recs[0]["check"])
        assert recs[1]["check"]["status"] == "ok" and recs[1]["check_retake"] == 1
        assert recs[0]["file"] != recs[1]["file"] and (run / recs[0]["file"]).is_file()  # nothing overwritten
    faults = [r for r in read_journal(run) if r["type"] == "fault"]
    assert {(f["kind"], f["shot"]) for f in faults} >= {("shot_check", at["flicker"]), ("shot_check", at["bump"])}


def test_failed_focus_is_retaken_twice_then_flagged(faulty_run):
    run, at = faulty_run
    recs = _records(run, at["defocus"])
    assert [r["check"]["outcome"] for r in recs] == ["retaken", "retaken", "flagged"]
    assert all("sharp" in r["check"]["reasons"] for r in recs)
    assert read_run(run).flagged() == [(at["defocus"], 0)]


def test_a_clean_frame_is_never_bad(faulty_run):
    """No false alarm: every bad verdict of the run is one of the injected faults."""
    run, at = faulty_run
    bad = {r["shot"] for r in read_journal(run) if r["type"] == "shot" and r.get("check", {}).get("status") == "bad"}
    assert bad == set(at.values())
    stop = [r for r in read_journal(run) if r["type"] == "stop"][-1]
    sc = stop["shot_checks"]
    assert sc["retaken"] == 4 and sc["flagged"] == 1 and sc["checked"] > 0 and sc["median_cost_s"] > 0


def test_resume_retake_flagged_measures_exactly_the_flagged_frames(faulty_run, tmp_path):
    import shutil

    src, at = faulty_run
    run = tmp_path / "run"
    shutil.copytree(src, run)
    before = read_journal(run)
    files = {p.name: p.read_bytes() for p in (run / "shots").iterdir()}
    assert main(["--quiet", "resume", str(run), "--retake-flagged"]) == 0
    after = read_journal(run)
    assert after[:len(before)] == before  # the history is kept: nothing rewritten
    new = [r for r in after[len(before):] if r["type"] == "shot"]
    assert [(r["shot"], r["bracket_index"]) for r in new] == [(at["defocus"], 0)]
    assert new[0]["check"]["status"] == "ok" and new[0]["retake"] >= 1
    resume = [r for r in after if r["type"] == "resume"][-1]
    assert resume["retake_flagged"] == [[at["defocus"], 0]]
    assert all((run / "shots" / n).read_bytes() == b for n, b in files.items())  # no frame overwritten
    r = read_run(run)
    assert r.flagged() == [] and r.status().done == r.status().total
    assert main(["--quiet", "resume", str(run), "--retake-flagged"]) == 0  # nothing flagged: nothing to do
    assert len(read_journal(run)) == len(after)


# -- exposure brackets: every exposure judged ---------------------------------------------------------
def test_structure_frame_is_the_longest_unclipped_exposure():
    from btfrig.acquisition.shotcheck import structure_frame

    br = [(0.005, 1.0), (0.02, 1.0), (0.08, 1.0)]
    # a plate at 0.2 of the range in the 5 ms frame is 0.8 at 20 ms and clips at 80 ms: the 20 ms frame
    assert [structure_frame(0.2 * h / 0.005, b, br) for b, (h, _) in enumerate(br) if b < 2] == [False, True]
    assert structure_frame(0.1, 0, br) is False  # 0.4 at 20 ms, 1.6 at 80 ms: the 20 ms frame
    assert structure_frame(0.2, 1, br) is False  # 0.8 at 80 ms still fits: the 80 ms frame
    assert structure_frame(0.8, 2, br) is True
    assert structure_frame(0.99, 0, br) is True and structure_frame(0.99, 1, br) is False  # all clip: shortest
    assert structure_frame(float("nan"), 0, br) is True and structure_frame(float("nan"), 1, br) is False
    assert structure_frame(0.99, 0, None) is True and structure_frame(0.99, 0, [(0.01, 1.0)]) is True


def test_clipped_plate_gives_no_lamp_verdict_and_other_exposures_skip_sharpness():
    c = ShotChecker(min_reference=1)
    c.accept(_m(15.0), 0)
    c.accept(_m(15.0), 0)
    v = c.judge({**_m(15.0 * FLICKER_FACTOR, sharp=0.01), "structure": False}, 0)
    assert v.reasons == ["lamp"]  # the lamp at every exposure, the blur not at this one
    assert c.judge({**_m(15.0, sharp=0.01), "structure": False}, 0).status == "ok"


def _bracket(monkeypatch, exposures_s):
    """Runs take the bracket ``exposures_s`` (the auto-exposure's decision replaced, no test shots)."""
    import btfrig.acquisition.exposure as exposure

    def decide(bright, dark, *, policy, exposure_range, calibration):
        return {"exposures": [{"exposure_s": float(t), "gain": 1.0} for t in exposures_s], "t_short": 0.0,
                "t_long": 0.0, "tests": [], "warnings": [], "policy": "test bracket"}
        yield  # noqa: unreachable - a generator, as exposure._decide

    monkeypatch.setattr(exposure, "_decide", decide)


def test_every_exposure_of_a_bracket_is_judged(tmp_path, monkeypatch):
    """A flicker and a failed focus in the longer exposure of a 5 ms / 20 ms bracket (the 20 ms frame is
    the structure frame here: the plate stays below saturation) are retaken; with the shortest exposure
    alone judged they went unnoticed. (shotcheck.JUDGE_LONGER_EXPOSURES, on by default, set here anyway.)"""
    import btfrig.acquisition.shotcheck as shotcheck

    monkeypatch.setattr(shotcheck, "JUDGE_LONGER_EXPOSURES", True)
    _bracket(monkeypatch, [0.005, 0.02])
    flick, blur = 9, 11  # third or later frames of their views (tests/test_shotcheck.py _targets)
    assert {flick, blur} <= set(_targets(_config(tmp_path, [])))
    # capture command n: shot s bracket b is 2 s + b + 1, plus one for each retake before it
    faults = [{"device": "camera", "kind": "flicker", "at": 2 * flick + 2},
              {"device": "camera", "kind": "defocus", "at": 2 * blur + 2 + 1}]
    cfg = _config(tmp_path, faults)
    run = tmp_path / "run"
    assert main(["--quiet", "measure", str(cfg), "--out", str(run)]) == 0
    recs = [r for r in read_journal(run) if r["type"] == "shot"]
    bad = {(r["shot"], r["bracket_index"]): r["check"]["reasons"] for r in recs if r["check"]["status"] == "bad"}
    assert set(bad) == {(flick, 1), (blur, 1)}  # no false alarm at either exposure
    assert "lamp" in bad[flick, 1] and "sharp" in bad[blur, 1]  # a blur may lose markers too
    for s in (flick, blur):
        got = [r["check"]["outcome"] for r in recs if (r["shot"], r["bracket_index"]) == (s, 1)]
        assert got == ["retaken", "accepted"]
    checked = [r for r in recs if "check" in r]
    assert {r["bracket_index"] for r in checked} == {0, 1} and len(checked) == len(recs)
    structure = {(r["shot"], r["bracket_index"]) for r in checked if r["check"]["metrics"]["structure"]}
    assert structure == {(r["shot"], 1) for r in recs}  # one structure frame per shot: here the longer one
    assert all(r["check"]["metrics"].get("markers") is not None for r in checked if r["bracket_index"] == 1)


# -- the dome's capture groups ---------------------------------------------------------------------
def _dome(tmp_path, faults) -> Path:
    """A reduced dome (4 flashes x 4 cameras, btfrig.testing.dome) at 256 x 192 with the pose check on every
    frame, sample shots only."""
    from btfrig.testing.dome import reduced_dome

    path = reduced_dome(tmp_path, n_dirs=4, width=256)
    d = yaml.safe_load(path.read_text())
    d["sim"] = {"renderer": "planar", "time_scale": 1e7, "seed": 0, "faults": list(faults)}
    d["acquisition"]["calibration"].update(white="none", dark=False)
    d["acquisition"]["pose_check"] = {"enabled": True, "every_n": 1}
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def dome_run(tmp_path_factory):
    """A dome run: a flicker on one camera of flash 1; a bump and a failed focus on two cameras of flash 2,
    the bumped camera's retakes out of focus twice (flagged). The sim counts capture commands per frame:
    flash g's cameras are captures 4 g + 1 .. 4 g + 4, then that group's retakes."""
    tmp = tmp_path_factory.mktemp("dome_check")
    faults = [{"device": "camera", "kind": "flicker", "at": 6},  # shot 5 (flash 1); its retake is capture 9
              {"device": "camera", "kind": "bump", "at": 10},  # shot 8 (flash 2: captures 10-13)
              {"device": "camera", "kind": "defocus", "at": 11},  # shot 9
              {"device": "camera", "kind": "defocus", "at": 14},  # shot 8's first retake (shots 8, 9: 14, 15)
              {"device": "camera", "kind": "defocus", "at": 16}]  # shot 8's second retake
    cfg = _dome(tmp, faults)
    run = tmp / "run"
    assert main(["--quiet", "measure", str(cfg), "--out", str(run)]) == 0
    return run


def test_dome_group_frames_are_judged_and_retaken_together(dome_run):
    recs = [r for r in read_journal(dome_run) if r["type"] == "shot"]
    by = {}
    for r in recs:
        by.setdefault(r["shot"], []).append(r)
    bad = {s for s, rs in by.items() if any(r["check"]["status"] == "bad" for r in rs)}
    assert bad == {5, 8, 9}  # the injected ones only
    assert [r["check"]["outcome"] for r in by[5]] == ["retaken", "accepted"] and by[5][0]["check"]["reasons"] == ["lamp"]
    assert by[8][0]["check"]["reasons"] == ["pose"] and "sharp" in by[9][0]["check"]["reasons"]
    assert [r["check"]["outcome"] for r in by[9]] == ["retaken", "accepted"]
    assert [r["check"]["outcome"] for r in by[8]] == ["retaken", "retaken", "flagged"]
    # one trigger for the group's bad cameras, after the group's own, under the same flash
    assert by[8][0]["sim_time_s"] == by[9][0]["sim_time_s"] < by[8][1]["sim_time_s"] == by[9][1]["sim_time_s"]
    assert by[8][1]["sim_time_s"] < by[8][2]["sim_time_s"]
    assert {r["light_index"] for r in by[8] + by[9]} == {by[8][0]["light_index"]}
    assert read_run(dome_run).flagged() == [(8, 0)]
    stop = [r for r in read_journal(dome_run) if r["type"] == "stop"][-1]
    assert stop["shot_checks"]["retaken"] == 4 and stop["shot_checks"]["flagged"] == 1


def test_dome_resume_retake_flagged(dome_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(dome_run, run)
    before = read_journal(run)
    assert main(["--quiet", "resume", str(run), "--retake-flagged"]) == 0
    new = [r for r in read_journal(run)[len(before):] if r["type"] == "shot"]
    assert [(r["shot"], r["bracket_index"], r["check"]["status"]) for r in new] == [(8, 0, "ok")]
    assert read_run(run).flagged() == []


def test_a_quad_with_one_clipped_channel_counts_as_saturated(tmp_path):
    """A grey plate bright enough that green clips in most quads while red and blue do not: the
    quad mean stays below the saturation level and, unchecked, its median passed for a lamp level
    (it is no longer linear in the light: the bracket's longer exposures were judged 27 % dim).
    With the quads' peak the plate counts as clipped and the lamp is not judged there."""
    from btfrig.acquisition.shotcheck import preview
    from btfrig.testing.synthetic import write_dng

    black, white = 256, 4095
    rng = np.random.default_rng(1)
    h, w = 48, 64
    grey = rng.uniform(0.85, 1.1, (h // 2, w // 2))  # linear signal of each quad, 1.0 = full scale
    cfa = np.empty((h, w))
    gains = {(0, 0): 0.7, (0, 1): 1.15, (1, 0): 1.15, (1, 1): 0.6}  # RGGB: green is the brightest
    for (dy, dx), g in gains.items():
        cfa[dy::2, dx::2] = np.clip(grey * g, 0, 1)
    raw = np.round(black + cfa * (white - black)).astype(np.uint16)
    write_dng(tmp_path / "f.dng", raw, black_level=black, white_level=white)
    mean, peak = preview(tmp_path / "f.dng", with_peak=True)
    np.testing.assert_array_equal(mean, preview(tmp_path / "f.dng"))
    plate = np.ones(mean.shape, bool)
    kw = dict(exposure_s=0.01, gain=1.0, light_dir=[0, 0, 1], plate=plate, sample=plate)
    by_mean = shot_metrics(mean, **kw)
    by_peak = shot_metrics(mean, peak=peak, **kw)
    assert by_mean["plate_clip"] < 0.05  # the mean hides the clipped green
    assert by_peak["plate_clip"] > 0.9 and by_peak["saturated_frac"] > 0.9 and by_peak["plate_p99"] >= 0.98
    c = ShotChecker()
    assert not by_peak["plate_clip"] <= c.max_plate_clip  # so __call__ leaves the lamp unjudged
