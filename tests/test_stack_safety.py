"""Nothing lost, nothing silently wrong: output paths, swaps, stale temporaries, damaged stacks (issue 15)."""

import errno
import json
import os
import re
import subprocess

import numpy as np
import pytest

from btfrig.errors import BtfrigError, DiskFullError, FileFormatError, OutputExistsError, \
    UnusableOutputError
from btfrig.fileio import clean_stale_temporaries, swap_in
from btfrig.frames import dir_from_angles
from btfrig.postprocess import pipeline as pp
from btfrig.postprocess.pipeline import postprocess_run, summary_path, unusable_reason, unusable_summary_path
from btfrig.stackformat import DIMS, create_stack, open_stack
from btfrig.testing.synthrun import make_synthetic_run
from pipeline_synth import make_stack, ring_dirs
from pp_helpers import SMALL_CAM

DIRS = np.array([dir_from_angles(0, 0), dir_from_angles(np.deg2rad(45), 0.3)])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("safety") / "run"
    make_synthetic_run(d, cam=SMALL_CAM, view_dirs=DIRS, light_dirs=DIRS, brackets=(1.0,), seed=5,
                       exposure_scale=0.6)
    return d


def _tree(path):
    """Every file under ``path`` with its bytes (what must survive untouched)."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def _cli(args, capsys):
    from btfrig.cli import main

    rc = main(args)
    return rc, capsys.readouterr()


# 1. outputs that are not finished stacks are refused ---------------------------------------------

def test_out_run_dir_file_or_other_dir_is_refused_untouched(run, tmp_path, capsys):
    before = _tree(run)
    rc, io = _cli(["postprocess", str(run), "--out", str(run), "--resolution", "4"], capsys)
    assert rc == 1 and "refusing to touch" in io.err and len(io.err.strip().splitlines()) == 1
    assert _tree(run) == before  # journal, config and every DNG still there
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    rc, io = _cli(["postprocess", str(run), "--out", str(f)], capsys)
    assert rc == 1 and "is a file" in io.err and f.read_text() == "mine"
    other = tmp_path / "photos"
    other.mkdir()
    (other / "a.jpg").write_bytes(b"x")
    with pytest.raises(OutputExistsError, match="not a btfrig normtexture stack"):
        postprocess_run(run, out=other, resolution=4)
    assert _tree(other) == {"a.jpg": b"x"}
    inc = tmp_path / "inc.zarr"
    create_stack(inc, nominal_view_dir=DIRS, nominal_light_dir=DIRS, resolution=2, pixels_per_mm=1.0)
    with pytest.raises(OutputExistsError, match="incomplete"):
        postprocess_run(run, out=inc, resolution=4)
    with pytest.raises(OutputExistsError):  # create_stack(overwrite=True) also replaces only finished stacks
        create_stack(other, nominal_view_dir=DIRS, nominal_light_dir=DIRS, resolution=2, pixels_per_mm=1.0,
                     overwrite=True)


def test_failed_rerun_keeps_previous_stack_and_summary(run, tmp_path, monkeypatch):
    out = tmp_path / "st.zarr"
    postprocess_run(run, out=out, resolution=4)
    stack_before, summ_before = _tree(out), summary_path(out).read_bytes()
    calls = []

    def dies(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed half way through the rerun
        return real(*a, **k)

    real = pp._task
    monkeypatch.setattr(pp, "_task", dies)
    with pytest.raises(KeyboardInterrupt):
        postprocess_run(run, out=out, resolution=8)
    assert _tree(out) == stack_before and summary_path(out).read_bytes() == summ_before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["st.postprocess.json", "st.zarr"]  # no partial left
    monkeypatch.setattr(pp, "_task", real)
    s = postprocess_run(run, out=out, resolution=8)  # a finished stack is replaced whole
    assert open_stack(out).shape[2] == 8 and json.loads(summary_path(out).read_text())["settings"]["resolution"] == 8
    assert s["counts"]["ok"] == 4 and sorted(p.name for p in tmp_path.iterdir()) == ["st.postprocess.json",
                                                                                     "st.zarr"]


# 3. stale temporaries ------------------------------------------------------------------------------

def test_clean_stale_temporaries_only_dead_and_ours(tmp_path):
    dead, live = _dead_pid(), os.getpid()
    (tmp_path / f".out.btfz.tmp-{dead}").write_bytes(b"half")
    (tmp_path / f".out.btfz.tmp-{live}").write_bytes(b"being written")
    (tmp_path / f".other.btf.tmp-{dead}").write_bytes(b"other name")
    (tmp_path / f".s.zarr.partial-{dead}").mkdir()
    (tmp_path / f".s.zarr.partial-{dead}" / "zarr.json").write_text("{}")
    for name in (".out.btfz.tmp-abc", "out.btfz.tmp-1", ".out.btfz.bak-1", "user.txt"):
        (tmp_path / name).write_text("not ours")
    removed = clean_stale_temporaries(tmp_path, "out.btfz")
    assert [p.name for p in removed] == [f".out.btfz.tmp-{dead}"]
    removed = clean_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted([f".other.btf.tmp-{dead}", f".s.zarr.partial-{dead}"])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f".out.btfz.tmp-{live}", ".out.btfz.tmp-abc", "out.btfz.tmp-1", ".out.btfz.bak-1", "user.txt"])


def test_swap_killed_between_renames_is_restored(tmp_path):
    final, new = tmp_path / "s.zarr", tmp_path / "new"
    final.mkdir()
    (final / "a").write_text("old")
    new.mkdir()
    (new / "a").write_text("new")
    swap_in(new, final)
    assert (final / "a").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]
    os.replace(final, tmp_path / f".s.zarr.old-{_dead_pid()}")  # killed after the first rename
    clean_stale_temporaries(tmp_path, "s.zarr")
    assert (final / "a").read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]


def test_postprocess_and_compress_remove_stale_temporaries(run, tmp_path, capsys):
    dead = _dead_pid()
    out = tmp_path / "st.zarr"
    (tmp_path / f".st.zarr.partial-{dead}").mkdir()
    (tmp_path / f".st.postprocess.json.tmp-{dead}").write_text("{")
    postprocess_run(run, out=out, resolution=4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["st.postprocess.json", "st.zarr"]
    (tmp_path / f".s.btfz.tmp-{dead}").write_bytes(b"half a file")
    (tmp_path / f".s.btf.tmp-{dead}").write_bytes(b"half a file")
    rc, io = _cli(["compress", str(out), "--components", "2", "-o", str(tmp_path / "s.btfz")], capsys)
    assert rc == 0, io.err
    rc, io = _cli(["export", str(tmp_path / "s.btfz"), "--components", "2", "-o", str(tmp_path / "s.btf")], capsys)
    assert rc == 0, io.err
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())


# 2. incomplete stacks are refused unless told otherwise --------------------------------------------

def test_incomplete_stack_refused_by_readers_and_compress(tmp_path, capsys):
    st = create_stack(tmp_path / "s.zarr", nominal_view_dir=DIRS, nominal_light_dir=DIRS, resolution=4,
                      pixels_per_mm=1.0)
    st.write_shot(0, 0, np.full((4, 4, 3), 0.5, np.float32))
    st.write_shot(1, 0, np.full((4, 4, 3), 0.25, np.float32))  # every view slot has a usable shot
    with pytest.raises(FileFormatError, match="incomplete.*--allow-incomplete"):
        open_stack(tmp_path / "s.zarr")
    assert open_stack(tmp_path / "s.zarr", require_complete=False).shape == (2, 2, 4, 4, 3)
    args = ["compress", str(tmp_path / "s.zarr"), "--components", "1", "-o", str(tmp_path / "o.btfz")]
    rc, io = _cli(args, capsys)
    assert rc == 1 and "incomplete" in io.err and not (tmp_path / "o.btfz").exists()
    rc, io = _cli(args + ["--allow-incomplete"], capsys)
    assert rc == 0, io.err


def test_the_one_chunk_writer_stores_a_shot_or_a_view_slot_and_nothing_shared(tmp_path):
    st = create_stack(tmp_path / "s.zarr", nominal_view_dir=DIRS, nominal_light_dir=DIRS, resolution=4,
                      pixels_per_mm=1.0, dtype="float16")
    valid = np.ones((4, 4), bool)
    valid[0, 0] = False
    st.write_shot_chunks(0, 1, np.full((4, 4, 3), 0.5, np.float64), valid)
    st.write_shot_chunks(1, slice(None), np.stack([np.full((4, 4, 3), 0.25), np.full((4, 4, 3), 0.75)]))
    assert st.normtex.dtype == np.float16 and float(st.normtex[0, 1, 2, 2, 0]) == 0.5
    assert np.asarray(st.valid[0, 1]).sum() == 15 and not st.valid[0, 1, 0, 0]
    assert float(st.normtex[1, 0, 0, 0, 1]) == 0.25 and float(st.normtex[1, 1, 3, 3, 2]) == 0.75
    assert np.asarray(st.valid[1]).all()
    assert not np.asarray(st.shot_ok[...]).any()  # the shared table is left to the stack's owner
    with pytest.raises(ValueError, match=r"shot \(view 0, light 0\) has NaN/Inf texels"):
        st.write_shot_chunks(0, 0, np.full((4, 4, 3), np.inf))
    assert not st.chunk_file("normtex", (0, 0, 0, 0, 0)).exists()  # refused before anything is written


# 4. damaged stacks -----------------------------------------------------------------------------------

def _small(tmp_path, res=4):
    p = tmp_path / "s.zarr"
    make_stack(p, ring_dirs()[:2], ring_dirs()[:3], res=res, flagged=[(0, 1)])
    return p


def test_missing_chunk_of_ok_shot_names_the_shot(tmp_path):
    p = _small(tmp_path)
    (p / "normtex" / "c" / "1" / "2" / "0" / "0" / "0").unlink()
    with pytest.raises(FileFormatError, match=r"view slot 1, light slot 2; view theta 30\.0 phi 0\.0 deg, light theta 30\.0.*missing"):
        open_stack(p)
    (p / "normtex" / "c" / "0" / "1" / "0" / "0" / "0").unlink()  # a flagged shot: not used, not an error
    q = _small(tmp_path / "b")
    (q / "normtex" / "c" / "0" / "1" / "0" / "0" / "0").unlink()
    assert open_stack(q).view_slot(0).shape == (3, 4, 4, 3)


def test_truncated_or_flipped_chunk_is_a_file_format_error(tmp_path):
    p = _small(tmp_path)
    st = open_stack(p)
    f = p / "normtex" / "c" / "1" / "2" / "0" / "0" / "0"
    good = f.read_bytes()
    f.write_bytes(good[: len(good) // 2])
    with pytest.raises(FileFormatError, match="view slot 1, light slot 2"):
        st.view_slot(1)
    b = bytearray(good)
    b[len(b) // 2] ^= 0x10
    f.write_bytes(bytes(b))
    with pytest.raises(FileFormatError, match="view slot 1, light slot 2"):
        st.view_slot(1)
    (p / "shot_ok" / "c" / "0" / "0").write_bytes(b"\x00")
    with pytest.raises(FileFormatError, match="shot_ok"):
        open_stack(p)


def _read_all(st, v=None):
    views = range(st.shape[0]) if v is None else [v]
    ok = st.shot_ok_mask()
    out = {"ok": ok, "view_dir": np.asarray(st.view_dir[...]), "light_dir": np.asarray(st.light_dir[...]),
           "nominal": (st.nominal_view_dir, st.nominal_light_dir)}
    for w in views:
        out[w] = (st.view_slot(w)[ok[w]], st.valid_slot(w)[ok[w]])
    return out


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


def _json_edit(rng, text):
    doc = json.loads(text)
    leaves = []

    def walk(node, parent, key):
        if isinstance(node, dict):
            for k, x in node.items():
                walk(x, node, k)
        elif isinstance(node, list):
            for i, x in enumerate(node):
                walk(x, node, i)
        if parent is not None:
            leaves.append((parent, key))

    walk(doc, None, None)
    parent, key = leaves[rng.integers(len(leaves))]
    choices = [0, 1, -1, 5, 2**40, 0.5, "big", "float16", "float64", "bool", ".", None, [], {}, True, "crc32c"]
    if rng.random() < 0.2 and isinstance(parent, dict):
        del parent[key]
    else:
        parent[key] = choices[rng.integers(len(choices))]
    return json.dumps(doc).encode()


def test_fuzz_stack_reader(tmp_path):
    """10^4 random mutations of a small stack: every read is correct data or a clean BtfrigError.

    Byte flips, truncations, appended bytes and deleted files of every file, and edited values or
    deleted keys in every zarr.json. A data chunk (normtex, valid) is read through a handle opened
    before the mutation (what a long read sees); anything else is read by a fresh open.
    """
    rng = np.random.default_rng(15)
    p = _small(tmp_path, res=3)
    truth = _read_all(open_stack(p))
    files = sorted(f for f in p.rglob("*") if f.is_file())
    data_chunks = [f for f in files if "c" in f.relative_to(p).parts and f.relative_to(p).parts[0] in
                   ("normtex", "valid")]
    others = [f for f in files if f not in data_chunks]
    held = open_stack(p)
    n, outcomes = int(os.environ.get("FUZZ_N", 10_000)), {"error": 0, "same": 0}
    for i in range(n):
        meta = i % 20 == 0
        f = others[rng.integers(len(others))] if meta else data_chunks[rng.integers(len(data_chunks))]
        orig = f.read_bytes()
        kind = int(rng.integers(5 if f.name == "zarr.json" else 4))
        if kind == 0:
            b = bytearray(orig)
            b[rng.integers(len(b))] ^= int(rng.integers(1, 256))
            f.write_bytes(bytes(b))
        elif kind == 1:
            f.write_bytes(orig[: rng.integers(len(orig))])
        elif kind == 2:
            f.unlink()
        elif kind == 3:
            f.write_bytes(orig + bytes(rng.integers(0, 256, rng.integers(1, 9), dtype=np.uint8)))
        else:
            f.write_bytes(_json_edit(rng, orig))
        try:
            if meta:
                got, want = _read_all(open_stack(p)), truth
            else:
                name, v = f.relative_to(p).parts[0], int(f.relative_to(p).parts[2])
                ok = truth["ok"][v]
                got = (held.view_slot(v) if name == "normtex" else held.valid_slot(v))[ok]
                want = truth[v][0 if name == "normtex" else 1]
            assert _same(got, want), f"mutation {i} ({kind}) of {f.relative_to(p)} read wrong data"
            outcomes["same"] += 1
        except BtfrigError:
            outcomes["error"] += 1
        finally:
            f.write_bytes(orig)
    assert sum(outcomes.values()) == n and outcomes["error"] > n // 2
    assert _same(_read_all(open_stack(p)), truth)


def test_arrays_carry_dimension_names(tmp_path):
    p = _small(tmp_path)
    for name, dims in DIMS.items():
        if name == "noise":  # optional (format 4): this stack was made without it
            assert not (p / name).exists()
            continue
        meta = json.loads((p / name / "zarr.json").read_text())
        assert meta["dimension_names"] == list(dims)
        assert len(dims) == len(meta["shape"])
    import xarray  # a test dependency (pyproject's test extra)

    ds = xarray.open_zarr(p, consolidated=False)
    assert ds["normtex"].dims == DIMS["normtex"]


# 5. unusable output, bad settings, a full disk -------------------------------------------------------

def test_unusable_reasons():
    ok = np.ones((3, 4), bool)
    assert unusable_reason(ok, 0) is None
    assert unusable_reason(~ok, 0) == "no shot is usable"
    ok[1] = False
    assert "view slot 1" in unusable_reason(ok, 0)
    assert "7 of 12 shots are missing" in unusable_reason(np.ones((3, 4), bool), 7)


def test_unusable_output_exits_nonzero_and_keeps_previous(run, tmp_path, capsys):
    out = tmp_path / "st.zarr"
    rc, io = _cli(["postprocess", str(run), "--out", str(out), "--resolution", "4"], capsys)
    assert rc == 0, io.err
    before, summ = _tree(out), summary_path(out).read_bytes()
    from btfrig.cli import main

    with pytest.raises(UnusableOutputError, match="no shot is usable.*previous one is kept.*rerun"):
        postprocess_run(run, out=out, resolution=4, max_pose_error_deg=1e-6)
    assert _tree(out) == before and summary_path(out).read_bytes() == summ
    why = json.loads(unusable_summary_path(out).read_text())
    assert why["installed"] is False and why["counts"]["flagged"] == 4
    assert main(["postprocess", str(run), "--out", str(tmp_path / "new.zarr"), "--resolution", "4",
                 "--workers", "1"]) == 0


@pytest.mark.parametrize("args,match", [(["--workers", "0"], "workers must be"), (["--workers", "-2"], "workers"),
                                        (["--resolution", "0"], "resolution must be"),
                                        (["--resolution", "2000000"], r"needs up to \d+\.\d+ GiB.*GiB free")])
def test_bad_settings_refused_before_writing(run, tmp_path, capsys, args, match):
    out = tmp_path / "new" / "st.zarr"
    before = _tree(run)
    rc, io = _cli(["postprocess", str(run), "--out", str(out)] + args, capsys)
    assert rc == 1 and len(io.err.strip().splitlines()) == 1
    assert re.search(match, io.err), io.err
    assert not (tmp_path / "new").exists() and _tree(run) == before


def test_disk_full_while_writing_leaves_previous_stack(run, tmp_path, monkeypatch, capsys):
    out = tmp_path / "st.zarr"
    postprocess_run(run, out=out, resolution=4)
    before, summ = _tree(out), summary_path(out).read_bytes()
    calls = []
    real = pp._write_chunk

    def full(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*a, **k)

    monkeypatch.setattr(pp, "_write_chunk", full)
    rc, io = _cli(["postprocess", str(run), "--out", str(out), "--resolution", "8"], capsys)
    errs = [line for line in io.err.splitlines() if line.startswith("btfrig")]
    assert rc == 1 and len(errs) == 1 and "disk filled" in errs[0] and "Traceback" not in io.err
    assert _tree(out) == before and summary_path(out).read_bytes() == summ
    assert sorted(p.name for p in tmp_path.iterdir()) == ["st.postprocess.json", "st.zarr"]
    with pytest.raises(DiskFullError):
        calls.clear()
        postprocess_run(run, out=out, resolution=8)


def test_disk_full_on_a_real_small_tmpfs(run, tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        out = mnt / "st.zarr"
        postprocess_run(run, out=out, resolution=4)
        before = _tree(out)
        pp_check = pp._check_settings  # the up-front estimate would refuse; test the write itself
        try:
            pp._check_settings = lambda *a, **k: None
            with pytest.raises(DiskFullError):
                postprocess_run(run, out=out, resolution=160)
        finally:
            pp._check_settings = pp_check
        assert _tree(out) == before
        assert not any(p.name.startswith(".") for p in mnt.iterdir())
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
