"""Ordinary mistakes with compress / export / inspect end in one line and exit 1, never a traceback;
a full disk leaves no partial file and an existing good output untouched."""

import contextlib
import errno

import numpy as np
import pytest

from btfrig.cli import main
from btfrig.compress import btffile, btfstream, ubo2014
from btfrig.compress.btffile import read_btf
from btfrig.errors import DiskFullError
from btfrig.stackformat import create_stack, finalize_stack
from compress_helpers import small_btf


def _stack(run, ok=True):
    x, d = small_btf()
    st = create_stack(run / "normtextures.zarr", nominal_view_dir=d, nominal_light_dir=d, resolution=x.shape[2],
                      pixels_per_mm=4.0, provenance={})
    st.group["normtex"][...] = x
    st.group["valid"][...] = True
    st.group["shot_ok"][...] = ok
    finalize_stack(st)
    return run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run = _stack(tmp_path_factory.mktemp("run"))
    assert main(["compress", str(run), "--components", "3", "-o", str(run / "good.btfz")]) == 0
    return run


def _one_line_error(capsys, *needles):
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


@pytest.mark.parametrize("count", ["-3", "0"])
def test_compress_refuses_a_non_positive_component_count(run_dir, tmp_path, capsys, count):
    out = tmp_path / "x.btfz"
    assert main(["compress", str(run_dir), "--components", count, "-o", str(out)]) == 1
    _one_line_error(capsys, "--components", count)
    assert not out.exists()


@pytest.mark.parametrize("count", ["-1", "0"])
def test_export_refuses_a_non_positive_component_count(run_dir, tmp_path, capsys, count):
    out = tmp_path / "x.btf"
    assert main(["export", str(run_dir / "good.btfz"), "--components", count, "-o", str(out)]) == 1
    _one_line_error(capsys, "--components")
    assert not out.exists()


def test_output_that_is_a_directory_is_refused(run_dir, tmp_path, capsys):
    assert main(["compress", str(run_dir), "--components", "3", "-o", str(tmp_path)]) == 1
    _one_line_error(capsys, "is a directory")
    assert main(["export", str(run_dir / "good.btfz"), "-o", str(tmp_path)]) == 1
    _one_line_error(capsys, "is a directory")


def test_output_that_is_another_kind_of_file_is_not_overwritten(run_dir, tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("my lab notes\n")
    assert main(["compress", str(run_dir), "--components", "3", "-o", str(notes)]) == 1
    _one_line_error(capsys, "notes.txt", "not overwritten")
    assert main(["export", str(run_dir / "good.btfz"), "--components", "2", "-o", str(notes)]) == 1
    _one_line_error(capsys, "not overwritten")
    assert notes.read_text() == "my lab notes\n"


def test_inspect_a_directory_or_a_file_that_is_not_a_btf(tmp_path, capsys):
    assert main(["inspect", str(tmp_path)]) == 1
    _one_line_error(capsys, "is a directory")
    for name, data in (("a.txt", b"hello, not a BTF\n" * 4), ("b.btf", b"!not a dfmf file at all"), ("c.btfz", b"")):
        (tmp_path / name).write_bytes(data)
        assert main(["inspect", str(tmp_path / name)]) == 1
        _one_line_error(capsys, name)


def test_compress_refuses_a_stack_without_a_usable_shot(tmp_path, capsys):
    run = _stack(tmp_path / "run", ok=False)
    out = tmp_path / "x.btfz"
    assert main(["compress", str(run), "--components", "3", "-o", str(out)]) == 1
    _one_line_error(capsys, "no usable shot", "measure again")
    assert not out.exists()


def test_compress_refuses_a_view_slot_without_a_usable_shot(tmp_path, capsys):
    ok = np.ones((12, 12), bool)
    ok[5] = False
    run = _stack(tmp_path / "run", ok=ok)
    assert main(["compress", str(run), "--components", "3", "-o", str(tmp_path / "x.btfz")]) == 1
    _one_line_error(capsys, "view slot(s) [5]")


class _FillsUp:
    """A file that takes ``room`` bytes, then fails like a full disk."""

    def __init__(self, f, room):
        self.f, self.room = f, room

    def write(self, b):
        if len(b) > self.room:
            self.f.write(bytes(b[:self.room]))
            self.room = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(b)
        return self.f.write(b)

    def __getattr__(self, name):
        return getattr(self.f, name)


def _full_disk(monkeypatch, module, room=200):
    real = module.atomic_write

    @contextlib.contextmanager
    def fake(path, mode="wb"):
        with real(path, mode) as f:
            yield _FillsUp(f, room)

    monkeypatch.setattr(module, "atomic_write", fake)


@pytest.mark.parametrize("command", ["compress", "export"])
def test_full_disk_is_one_line_and_leaves_the_old_output(run_dir, tmp_path, capsys, monkeypatch, command):
    out = tmp_path / ("x.btfz" if command == "compress" else "x.btf")

    def argv(k, path):
        src = [str(run_dir)] if command == "compress" else [str(run_dir / "good.btfz")]
        return [command, *src, "--components", str(k), "-o", str(path)]

    assert main(argv(2, out)) == 0  # a good output first
    good = out.read_bytes()
    capsys.readouterr()
    for module in ((btffile, btfstream) if command == "compress" else (ubo2014,)):  # pvpca streams (btfstream)
        _full_disk(monkeypatch, module)
    assert main(argv(3, out)) == 1
    _one_line_error(capsys, "disk full", out.name)
    assert out.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no temporary left behind
    fresh = tmp_path / ("y" + out.suffix)  # a fresh name gets nothing at all
    assert main(argv(3, fresh)) == 1
    _one_line_error(capsys, "disk full")
    assert not fresh.exists()


def test_disk_full_error_is_an_oserror_and_a_btfrig_error():
    from btfrig.compress.cli import writing

    with pytest.raises(DiskFullError, match="x.btfz: disk full"):
        with writing("x.btfz"):
            raise OSError(errno.ENOSPC, "No space left on device")


def test_a_finished_output_of_the_same_kind_is_replaced(run_dir, tmp_path, capsys):
    out = tmp_path / "r.btfz"
    assert main(["compress", str(run_dir), "--components", "2", "-o", str(out)]) == 0
    assert main(["compress", str(run_dir), "--components", "3", "-o", str(out)]) == 0
    assert read_btf(out)[0].params["components"] == 3


def test_export_refuses_a_btf_of_zeros(tmp_path, capsys):
    from btfrig.compress.btffile import save_btf
    from btfrig.compress.codecs import encode

    x, d = small_btf()
    save_btf(encode(np.zeros_like(x), method="pvpca", view_dir=d, light_dir=d, components=2), tmp_path / "z.btfz")
    out = tmp_path / "z.btf"
    assert main(["export", str(tmp_path / "z.btfz"), "--components", "2", "-o", str(out)]) == 1
    _one_line_error(capsys, "zero everywhere")
    assert not out.exists()


@pytest.mark.parametrize("method, flag, value, takes", [
    ("fullpca", "--transform", "log", "it takes --components, --dtype, --error-target"),
    ("clusterpca", "--error-target", "0.01", "it takes --clusters, --components, --dtype"),
    ("dfmf", "--error-target", "0.01", "it takes --components, --dtype"),
    ("pvpca", "--clusters", "4", "it takes --components, --dtype, --error-target, --transform"),
])
def test_compress_refuses_a_flag_the_method_does_not_take(run_dir, tmp_path, capsys, method, flag, value, takes):
    out = tmp_path / "x.btfz"
    assert main(["compress", str(run_dir), "--method", method, flag, value, "-o", str(out)]) == 1
    _one_line_error(capsys, f"{flag}: --method {method} does not take it ({takes})")
    assert not out.exists()


def test_compress_refuses_an_unknown_method(run_dir, tmp_path, capsys):
    assert main(["compress", str(run_dir), "--method", "pvpac", "-o", str(tmp_path / "x.btfz")]) == 1
    _one_line_error(capsys, "unknown compression method 'pvpac' (one of ['clusterpca', 'dfmf', 'fullpca'")


@pytest.mark.parametrize("argv", [["inspect", "/nonexistent.btfz"], ["inspect", "/nonexistent.btf"],
                                  ["export", "/nonexistent.btfz", "-o", "{tmp}/x.btf"],
                                  ["compress", "/nonexistent-run", "-o", "{tmp}/x.btfz"]])
def test_a_missing_input_is_one_line(tmp_path, capsys, argv):
    argv = [a.format(tmp=tmp_path) for a in argv]
    assert main(argv) == 1
    _one_line_error(capsys, "/nonexistent")
