"""btfrig.resources: shipped configs by name, the user's own file first."""

from pathlib import Path

from btfrig import resources

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_names_with_or_without_the_configs_prefix():
    assert resources.shipped_path("sim-rig.yaml") == ROOT / "configs" / "sim-rig.yaml"
    assert resources.shipped_path("configs/sim-rig.yaml") == ROOT / "configs" / "sim-rig.yaml"
    assert resources.shipped_path("materials/woven.yaml") == ROOT / "configs" / "materials" / "woven.yaml"
    for name in ("nope.yaml", "../pyproject.toml", "/etc/hostname", "materials", ""):
        assert resources.shipped_path(name) is None, name


def test_resolve_prefers_the_users_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resources.resolve("sim-rig.yaml") == ROOT / "configs" / "sim-rig.yaml"
    (tmp_path / "sim-rig.yaml").write_text("mine\n")
    assert resources.resolve("sim-rig.yaml") == Path("sim-rig.yaml")
    assert resources.resolve("missing.yaml") == Path("missing.yaml")  # unchanged: the caller's error names it


def test_shipped_names_and_materials():
    assert {"sim-rig.yaml", "sim-rig-fast.yaml"} <= set(resources.shipped_names())
    assert "materials/woven.yaml" in resources.shipped_names("materials")
    assert resources.shipped_names("sampling", "*.csv") == ["sampling/example-12.csv"]
    from btfrig.sim.materials import MATERIALS_DIR, load_material

    assert MATERIALS_DIR == resources.data_dir() / "materials" and load_material("flat").kind == "flat"
