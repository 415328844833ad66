"""End to end on a small synthetic run (stand-in renderer, exact truth)."""

import io
import json
import shutil

import numpy as np
import pytest

from btfrig.frames import angle_between, dir_from_angles
from btfrig.postprocess.pipeline import postprocess_run, resolve_settings, summary_path
from btfrig.stackformat import open_stack
from btfrig.testing.synthetic import sample_truth
from btfrig.testing.synthrun import make_synthetic_run
from pp_helpers import SMALL_CAM

DIRS = np.array([dir_from_angles(0, 0), dir_from_angles(np.deg2rad(45), 0.3), dir_from_angles(np.deg2rad(45), 3.4)])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("pp") / "run"
    truth = make_synthetic_run(d, cam=SMALL_CAM, view_dirs=DIRS, light_dirs=DIRS, brackets=(1.0, 4.0), seed=3,
                               exposure_scale=0.6)
    return d, truth


def _psnr(a, b, valid):
    return 10 * np.log10(1.0 / np.mean((a[valid] - b[valid]) ** 2))  # data range 1 (reflectance factor)


def test_run_to_stack_matches_truth(run, tmp_path):
    d, truth = run
    s = postprocess_run(d, out=tmp_path / "st.zarr", resolution=64)
    st = open_stack(tmp_path / "st.zarr", require_complete=True)
    assert st.shape == (3, 3, 64, 64, 3) and st.attrs["colour_space"] == "linear sRGB (D65)"
    assert np.asarray(st.shot_ok[...]).all() and s["counts"] == {"sample_shots": 9, "ok": 9, "flagged": 0,
                                                                  "missing": 0}
    by_vl = {(t["view_index"], t["light_index"]): t for t in truth["shots"].values() if t["role"] == "sample"}
    for (v, l), t in by_vl.items():
        valid = np.asarray(st.valid[v, l])
        assert valid.mean() > 0.9 and valid[2:-2, 2:-2].all()  # edge band: plate mixed in
        gt = sample_truth(64, t["light_dir"])
        assert _psnr(np.asarray(st.normtex[v, l]), gt, valid) > 30
        # measured directions replace the nominal ones and are closer to the truth
        vd = np.asarray(st.view_dir[v, l])
        assert np.rad2deg(angle_between(vd, t["view_dir"])) < 0.5  # 606 px camera: weak perspective
    cc = s["colour_chart"]
    assert cc["heldout_de00_mean"] < 1.6 and len(cc["delta_e00"]) == 24
    assert set(s["registration_residuals"]["per_elevation"]) == {"0", "45"}
    on_disk = json.loads(summary_path(tmp_path / "st.zarr").read_text())
    assert on_disk["counts"]["ok"] == 9 and on_disk["white"]["shots_used"] == 5
    assert (tmp_path / "camera_calibration.json").exists() is False  # no geocal shots: config intrinsics
    assert on_disk["camera"]["source"] == "config"


def test_corrupt_frames_and_pose_flags(run, tmp_path):
    d, truth = run
    bad = tmp_path / "run"
    shutil.copytree(d, bad)
    shots = sorted((bad / "shots").glob("000000_b*.dng"))
    shots[0].write_bytes(shots[0].read_bytes()[:2000])  # fails its sha256: dropped by read_run
    # a frame that was corrupt when captured (its sha matches): decoding fails, by name
    f4 = bad / "shots" / "000004_b0.dng"
    f4.write_bytes(b"\x00" * 4096)
    from btfrig.fileio import sha256_file

    lines = (bad / "journal.jsonl").read_text().splitlines()
    fixed = []
    for line in lines:
        r = json.loads(line)
        if r.get("file") == "shots/000004_b0.dng":
            r["sha256"] = sha256_file(f4)
        fixed.append(json.dumps(r))
    (bad / "journal.jsonl").write_text("\n".join(fixed) + "\n")
    s = postprocess_run(bad, out=tmp_path / "b.zarr", resolution=16, progress_stream=io.StringIO())
    reasons = " | ".join(f["reason"] for f in s["flags"])
    assert "000004_b0.dng" in reasons and "shots/000000_b0.dng" in json.dumps(s["flags"])
    st = open_stack(tmp_path / "b.zarr")
    ok = np.asarray(st.shot_ok[...])
    assert ok.sum() == 8 and not ok[1, 1]  # shot 4 = (view 1, light 1); shot 0 still has its other bracket
    assert not np.asarray(st.valid[1, 1]).any()
    from btfrig.errors import UnusableOutputError

    with pytest.raises(UnusableOutputError, match="unusable"):  # every view slot flagged: not installed
        postprocess_run(d, out=tmp_path / "p.zarr", resolution=8, max_pose_error_deg=0.001)
    s = json.loads(summary_path(tmp_path / "p.zarr").read_text())
    assert s["counts"]["flagged"] >= 8 and all("pose" in f["reason"] for f in s["flags"])
    assert not (tmp_path / "p.zarr").exists() and s["installed"] is False


def test_cli_float16_previews_and_settings(run, tmp_path, capsys):
    from btfrig.cli import main

    d, _ = run
    rc = main(["postprocess", str(d), "--out", str(tmp_path / "c.zarr"), "--resolution", "1", "--dtype", "float16",
               "--previews"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "colour:" in out.out and "ETA" in out.err
    st = open_stack(tmp_path / "c.zarr")
    assert st.normtex.dtype == np.float16 and st.shape[2:] == (1, 1, 3)
    assert len(list((tmp_path / "c.zarr_previews").glob("*.png"))) >= 2
    with pytest.raises(ValueError, match="unknown"):
        resolve_settings({"postprocess": {"resolutoin": 3}})
    assert main(["postprocess", str(tmp_path / "nope")]) == 1


@pytest.mark.slow
def test_dask_workers_give_the_same_stack(run, tmp_path):
    d, _ = run
    postprocess_run(d, out=tmp_path / "a.zarr", resolution=32)
    postprocess_run(d, out=tmp_path / "b.zarr", resolution=32, workers=2)
    a, b = open_stack(tmp_path / "a.zarr"), open_stack(tmp_path / "b.zarr")
    np.testing.assert_array_equal(np.asarray(a.normtex[...]), np.asarray(b.normtex[...]))
    np.testing.assert_array_equal(np.asarray(a.view_dir[...]), np.asarray(b.view_dir[...]))


def test_shot_processor_for_batch(run):
    from btfrig.pipeline.shotwork import get_processor
    from btfrig.postprocess.calibrate import group_shots
    from btfrig.runformat import read_run

    d, _ = run
    proc = get_processor("auto", resolution=16)
    calib = proc.prepare(str(d))
    assert proc.grid(str(d), calib)["resolution"] == (16, 16)
    shot = group_shots(read_run(d), "sample")[0]
    res = proc.process_shot(str(d), shot, calib)
    assert res.ok and res.texture.shape == (16, 16, 3) and res.info["markers"] == 8
