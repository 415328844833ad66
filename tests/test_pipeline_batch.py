"""Tests for btfrig.pipeline.batch / shotwork / compressout: Dask batches on synthetic runs.

The shot processor is the named stand-in (tests/pipeline_synth.py frames are the texture),
so these test the batch machinery: splitting, markers, resumption, failure isolation.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from btfrig.pipeline import shotwork
from btfrig.pipeline.batch import WORK, run_batch
from btfrig.stackformat import open_stack
from pipeline_synth import lambert, make_run

TESTS = Path(__file__).parent
BTFRIG = [sys.executable, "-m", "btfrig.cli"]


def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}


def _batch_cmd(runs, *extra):
    return [*BTFRIG, "batch", *map(str, runs), "--workers", "2", "--memory-limit", "1GiB",
            "--components", "4", *extra]


def _decoded(run):
    out = json.loads((run / "artefacts.json").read_text())
    path = run / out["compressed"]
    import btfrig

    return btfrig.open(path)


def _markers(runs):
    return {r: len(list((r / WORK / "shots").glob("*.json"))) if (r / WORK / "shots").exists() else 0
            for r in runs}


def _assert_same_outputs(a, b):
    sa, sb = open_stack(a / "normtextures.zarr", require_complete=True), open_stack(b / "normtextures.zarr")
    np.testing.assert_array_equal(sa.normtex[...], sb.normtex[...])
    np.testing.assert_array_equal(sa.valid[...], sb.valid[...])
    np.testing.assert_array_equal(sa.shot_ok[...], sb.shot_ok[...])
    np.testing.assert_array_equal(sa.light_dir[...], sb.light_dir[...])
    da, db = _decoded(a), _decoded(b)
    assert da.encoded.arrays.keys() == db.encoded.arrays.keys()
    for k in da.encoded.arrays:
        np.testing.assert_array_equal(da.encoded.arrays[k], db.encoded.arrays[k], err_msg=k)


@pytest.mark.slow
def test_kill_and_restart_redoes_only_unfinished(tmp_path):
    runs = [make_run(tmp_path / f"run{i}")[0] for i in range(2)]
    refs = []
    for r in runs:
        refs.append(tmp_path / "ref" / r.name)
        shutil.copytree(r, refs[-1])
    ref = subprocess.run(_batch_cmd(refs, "--processor", "standin"), capture_output=True, text=True,
                         env=_env(), timeout=300)
    assert ref.returncode == 0, ref.stderr[-3000:]

    proc = subprocess.Popen(_batch_cmd(runs, "--processor", "pipeline_synth:SlowStandIn"), env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    try:
        while sum(_markers(runs).values()) < 30:
            assert proc.poll() is None, "batch ended before it could be killed"
            assert time.monotonic() - t0 < 240, "batch made no progress"
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # the batch process (it hosts the scheduler) dies at once
        proc.wait()
        time.sleep(1.0)  # orphaned workers may finish the task in flight (chunk, then marker) ...
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # ... then the rest of its process group goes too
        except ProcessLookupError:
            pass
    time.sleep(0.5)
    at_kill = _markers(runs)
    assert 30 <= sum(at_kill.values()) < 110
    for r in runs:
        assert not (r / "normtextures.zarr").exists()  # no half-written output under the final name

    res = subprocess.run(_batch_cmd(runs, "--processor", "standin", "--json", str(tmp_path / "o.json")),
                         capture_output=True, text=True, env=_env(), timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    outcomes = {Path(o["run"]): o for o in json.loads((tmp_path / "o.json").read_text())}
    for r in runs:
        o = outcomes[r]
        assert o["status"] == "done"
        assert o["shots_reused"] == at_kill[r] and o["shots_redone"] == 55 - at_kill[r]
    for r, rr in zip(runs, refs):
        _assert_same_outputs(r, rr)

    again = subprocess.run(_batch_cmd(runs, "--processor", "standin", "--json", str(tmp_path / "p.json")),
                           capture_output=True, text=True, env=_env(), timeout=300)
    assert again.returncode == 0
    assert {o["status"] for o in json.loads((tmp_path / "p.json").read_text())} == {"skipped"}


@pytest.mark.slow
def test_failing_run_is_reported_and_others_finish(tmp_path):
    good = make_run(tmp_path / "good")[0]
    bad = make_run(tmp_path / "bad", corrupt=[(2, 1)])[0]
    outcomes = run_batch([good, bad, tmp_path / "absent"], processor="standin", workers=2, components=4,
                         memory_limit="1GiB")
    by = {Path(o.run).name: o for o in outcomes}
    assert by["good"].status == "done" and by["good"].shots_redone == 55 and by["good"].slots_redone == 11
    assert by["bad"].status == "failed" and "RawDecodeError" in by["bad"].reason and "000" in by["bad"].reason
    assert by["absent"].status == "failed" and "absent" in by["absent"].reason
    st = open_stack(good / "normtextures.zarr", require_complete=True)
    assert st.shot_ok[...].all()
    # the stand-in's texture is the frame itself; bilinear demosaicing of the blue gradient costs ~3e-3
    assert np.median(np.abs(st.normtex[0, 1] - lambert(16, st.nominal_light_dir[1]))) < 5e-3
    assert not (bad / "normtextures.zarr").exists()
    # the slot-split per-view PCA assembles to exactly what the codec computes in one process
    from btfrig.compress.codecs import encode

    import btfrig

    ref = encode(st, method="pvpca", components=4)
    got = btfrig.open(good / "sample.pvpca.btfz").encoded
    assert ref.arrays.keys() == got.arrays.keys()
    for k in ref.arrays:
        np.testing.assert_array_equal(ref.arrays[k], got.arrays[k], err_msg=k)


def test_shot_marker_detects_a_changed_chunk(tmp_path):
    from btfrig.pipeline.batch import _sample_shots
    from btfrig.runformat import read_run
    from btfrig.stackformat import create_stack

    run = make_run(tmp_path / "run")[0]
    r = read_run(run)
    st = create_stack(tmp_path / "s.zarr", nominal_view_dir=r.sampling.view_dirs,
                      nominal_light_dir=r.sampling.light_dirs, resolution=16, pixels_per_mm=0.16)
    proc = shotwork.get_processor("standin")
    shot = _sample_shots(r)[7]
    m = shotwork.run_shot(proc, str(run), shot, proc.prepare(run), str(tmp_path / "s.zarr"), tmp_path / "w")
    v, l = m["view_index"], m["light_index"]
    assert shotwork.verify_shot(st, tmp_path / "w", v, l) == m
    st.normtex[v, l] = np.zeros((16, 16, 3), np.float32)
    assert shotwork.verify_shot(st, tmp_path / "w", v, l) is None
    assert shotwork.verify_shot(st, tmp_path / "w", 0, 0) is None  # no marker


def test_unknown_processor_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown shot processor"):
        shotwork.get_processor("nope")


@pytest.mark.slow
def test_existing_scheduler_and_full_matrix_codec(tmp_path):
    """``--scheduler`` path: a cluster started elsewhere; the full-matrix codec runs as Dask arrays on it."""
    from distributed import LocalCluster

    from btfrig.compress.codecs import decoder, encode

    run = make_run(tmp_path / "run")[0]
    with LocalCluster(n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address="127.0.0.1:0",
                      processes=True) as cluster:
        (o,) = run_batch([run], scheduler=cluster.scheduler_address, processor="standin", codec="fullpca",
                         components=4)
    assert o.status == "done", o.reason
    assert o.outputs["compressed"] == "sample.fullpca.btfz" and o.slots_redone == 0
    import btfrig

    btf = btfrig.open(run / o.outputs["compressed"])
    st = open_stack(run / "normtextures.zarr")
    ref = decoder(encode(st, method="fullpca", components=4, out_of_core=False))
    assert btf.method == "fullpca"
    assert np.abs(btf.slot_texture(2, 3) - ref.texture(2, 3)).max() < 0.02


def test_slot_marker_detects_a_damaged_slot_file(tmp_path):
    from btfrig.compress.pvpca import slot_pca
    from pipeline_synth import make_stack, ring_dirs

    views, lights = ring_dirs(), ring_dirs((0, 45), (1, 4))
    st = make_stack(tmp_path / "s.zarr", views, lights)
    m = shotwork.run_slot(str(tmp_path / "s.zarr"), 2, tmp_path / "w", components=3)
    assert shotwork.verify_slot(tmp_path / "w", 2) == m
    with np.load(shotwork.slot_path(tmp_path / "w", 2)) as z:
        mean, comps, _, _ = slot_pca(st.view_slot(2).reshape(5, -1), components=3)
        np.testing.assert_array_equal(z["mean"], mean)
        assert z["comps"].shape == comps.shape
    p = shotwork.slot_path(tmp_path / "w", 2)
    p.write_bytes(p.read_bytes()[:-10])  # truncated (e.g. a crash while copying)
    assert shotwork.verify_slot(tmp_path / "w", 2) is None
    assert shotwork.verify_slot(tmp_path / "w", 0) is None


def test_batch_summary_layout_is_what_the_report_reads(tmp_path):
    from btfrig.pipeline.batchsummary import batch_summary
    from btfrig.pipeline.reportdata import registration_residuals
    from btfrig.runformat import read_run

    run = read_run(make_run(tmp_path / "run")[0])
    markers = [{"view_index": 0, "light_index": 0, "ok": True, "info": {"residual_px": 0.2}},
               {"view_index": 1, "light_index": 0, "ok": True, "info": {"residual_px": 0.3}},
               {"view_index": 1, "light_index": 1, "ok": False, "info": {"reason": "registration: 2 markers"}}]
    ok = np.zeros((11, 5), bool)
    ok[0, 0] = ok[1, 0] = True
    s = batch_summary(run, markers, ok, processor="standin")
    assert s["counts"] == {"sample_shots": 3, "ok": 2, "flagged": 1, "missing": 52}
    assert s["flags"][0]["reason"] == "registration: 2 markers"
    th, r = registration_residuals(s)
    assert th.tolist() == [0.0, 30.0] and r.tolist() == pytest.approx([0.2, 0.3])


@pytest.mark.parametrize("streamed", [False, True])
def test_batch_pvpca_file_equals_btfrig_compress_and_streams_one_slot_at_a_time(tmp_path, monkeypatch, streamed):
    """The batch's file from its workers' slot files: the arrays, directions and metadata of
    ``btfrig compress`` of the same stack (``compress_to_btf``), in memory below the streaming threshold
    and streamed above it; streamed, the client's peak holds about one slot's factors, not all of them."""
    import tracemalloc

    import btfrig
    from btfrig.compress import btfstream
    from btfrig.pipeline.compressout import write_pvpca
    from pipeline_synth import make_stack, ring_dirs

    views, lights = ring_dirs((0, 30, 60), (1, 6, 9)), ring_dirs((0, 45), (1, 4))
    st = make_stack(tmp_path / "s.zarr", views, lights, res=48, flagged=[(3, 2)])
    V = len(views)
    for v in range(V):
        shotwork.run_slot(str(tmp_path / "s.zarr"), v, tmp_path / "w", components=3)
    monkeypatch.setattr(btfstream, "STREAM_FROM_BYTES", 0 if streamed else 2**40)
    out = tmp_path / ("streamed" if streamed else "packed")
    out.mkdir()
    tracemalloc.start()
    name = write_pvpca(st, tmp_path / "w", out, stem="sample.pvpca", components=3)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    ref_path = btfstream.compress_to_btf(st, tmp_path / f"ref-{streamed}.btfz", method="pvpca", components=3,
                                         attrs=dict(st.attrs))
    got, ref = btfrig.open(out / name), btfrig.open(ref_path)
    assert got.encoded.arrays.keys() == ref.encoded.arrays.keys()
    for k in ref.encoded.arrays:
        np.testing.assert_array_equal(np.asarray(ref.encoded.arrays[k]), np.asarray(got.encoded.arrays[k]), err_msg=k)
    np.testing.assert_array_equal(got.view_dir, ref.view_dir)
    assert got.encoded.params == ref.encoded.params and got.meta == ref.meta
    slot_bytes = 3 * 48 * 48 * 3 * 8  # one slot's float64 eigen-textures as np.load gives them
    if streamed:
        assert peak < 3 * slot_bytes, (peak, slot_bytes)  # about one slot (measured: 0.29 MB for 0.17 MB)
    else:
        assert peak > V / 2 * slot_bytes, (peak, slot_bytes)  # every slot at once (1.9 MB for 16 slots)
