"""A wheel built from this tree, installed in a fresh virtual environment, works from any directory.

The wheel is built from a copy of the files it is made of (so no ``build/`` or ``*.egg-info``
lands in the checkout), installed with ``--no-deps`` into a new venv, and run from an unrelated
working directory without ``PYTHONPATH``. The new venv borrows the third-party dependencies of
the environment running the tests through a ``.pth`` file, which Python reads after the venv's
own ``site-packages``: btfrig itself can only come from the wheel.
"""

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WHEEL_SOURCES = ("pyproject.toml", "README.md", "LICENSE", "btfrig", "configs")

pytestmark = pytest.mark.slow


def _build_wheel(dest: Path) -> tuple[Path, str]:
    src = dest / "src"
    src.mkdir()
    for name in WHEEL_SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    # the running environment's setuptools when it is new enough, else pip's isolated build env
    import setuptools

    isolation = [] if int(setuptools.__version__.split(".")[0]) < 77 else ["--no-build-isolation"]
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation, "-w", str(dest / "dist"),
                        str(src)], capture_output=True, text=True, timeout=300)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log
    (wheel,) = (dest / "dist").glob("btfrig-*.whl")
    return wheel, log


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(venv python, wheel, build log)`` with btfrig installed from a freshly built wheel."""
    tmp = tmp_path_factory.mktemp("install")
    wheel, log = _build_wheel(tmp)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)  # its own pip (ensurepip)
    py = venv / "bin" / "python"
    r = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)],
                       capture_output=True, text=True, timeout=300, env=_clean_env())
    assert r.returncode == 0, r.stdout + r.stderr
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                             capture_output=True, text=True, check=True).stdout.strip()
    deps = [p for p in site.getsitepackages() + [sysconfig.get_path("purelib")] if Path(p).is_dir()]
    (Path(purelib) / "btfrig_test_dependencies.pth").write_text("".join(f"{p}\n" for p in dict.fromkeys(deps)))
    return py, wheel, log


def _clean_env() -> dict:
    """The environment without this checkout (or any other) on the module path."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}


def _run(program, *args, cwd, timeout=300):
    """``program args`` (a file in the venv's ``bin``) from ``cwd``, without this checkout on the path."""
    env = _clean_env()
    env["PATH"] = f"{program.parent}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run([str(program), *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env,
                          timeout=timeout)


def test_wheel_holds_every_module_the_configs_the_license_and_py_typed(installed):
    py, wheel, log = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "btfrig").rglob("*.py")}
    assert modules <= names, sorted(modules - names)  # pyproject's package list is complete
    data = {"btfrig/_configs/" + p.relative_to(ROOT / "configs").as_posix()
            for p in (ROOT / "configs").rglob("*") if p.is_file() and p.suffix in (".yaml", ".csv")}
    assert data and data <= names, sorted(data - names)
    assert "btfrig/py.typed" in names and any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "License-Expression: BSD-3-Clause" in meta
    assert "BSD 3-Clause License" in (ROOT / "LICENSE").read_text()
    warnings = [ln for ln in log.splitlines() if "warning" in ln.lower() or "deprecat" in ln.lower()]
    assert not warnings, "\n".join(warnings)  # e.g. setuptools' project.license table deprecation


def test_installed_command_from_another_directory(installed, tmp_path):
    py, wheel, _ = installed
    btfrig = py.parent / "btfrig"
    r = _run(btfrig, "--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == f"btfrig {wheel.name.split('-')[1]}", r.stderr
    code = ("import json, btfrig, btfrig.resources as res\n"
            "from btfrig.config import load_config\n"
            "from btfrig.sim.materials import load_material\n"
            "cfgs = res.shipped_names(); mats = res.shipped_names('materials')\n"
            "for n in cfgs: load_config(n)\n"
            "for m in mats: load_material(m.split('/')[-1][:-5])\n"
            "print(json.dumps({'package': btfrig.__file__, 'data': str(res.data_dir()), 'configs': cfgs,"
            " 'materials': mats}))\n")
    r = _run(py, "-c", code, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    venv = py.parent.parent.resolve()
    assert Path(info["package"]).resolve().is_relative_to(venv) and Path(info["data"]).resolve().is_relative_to(venv)
    assert set(info["configs"]) == {p.name for p in (ROOT / "configs").glob("*.yaml")}
    assert len(info["materials"]) == len(list((ROOT / "configs" / "materials").glob("*.yaml")))
    (tmp_path / "three.csv").write_text("theta_deg,phi_deg\n0,0\n40,0\n40,180\n")
    r = _run(btfrig, "measure", "sim-rig.yaml", "--out", "r", "--sampling", "three.csv", "--dry-run", "--json",
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["directions"] == 3 and Path(out["config"]).resolve().is_relative_to(venv) and not (tmp_path / "r").exists()


def test_installed_demo_with_a_relative_output_from_another_directory(installed, tmp_path):
    """``btfrig demo`` from the wheel: shipped config and material by name, the cheapest settings."""
    py, _, _ = installed
    (tmp_path / "tiny.csv").write_text("theta_deg,phi_deg\n0,0\n40,0\n40,120\n40,240\n")
    # sim-rig.yaml (Mitsuba camera, 2 spp): the planar stand-in's 128x96 camera of sim-rig-fast.yaml is too small
    # for the holder's markers, so postprocessing (rightly) refuses every shot of it
    r = _run(py.parent / "btfrig", "demo", "--out", "out", "--config", "sim-rig.yaml", "--sampling", "tiny.csv",
             "--resolution", "16", "--spp", "2", "--brackets", "1", "--material", "plaster", "--components", "2",
             "-q", cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    (demo,) = (tmp_path / "out").glob("demo-*")
    for name in ("sample.btfz", "sample.btf", "report.html", "demo.json"):
        assert (demo / name).is_file(), name
    assert json.loads((demo / "demo.json").read_text())["settings"]["material"] == "plaster"
