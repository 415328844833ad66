"""Material files and heightfields: relief below z=0, same surface for any patch size, errors name the file."""

import numpy as np
import pytest

from btfrig.config import Config
from btfrig.sim.materials import heightfield, load_material, material_from_dict
from btfrig.sim.variants import pick_variant


@pytest.mark.parametrize("name", ["flat", "corduroy", "woven", "plaster"])
def test_heightfields_sit_below_the_reference_plane(name):
    m = load_material(name)
    x, y, z, label = heightfield(m, texels_per_mm=2.0)
    assert z.max() <= 0 and z.shape == (len(y), len(x)) and y[0] > y[-1]
    if name != "flat":
        assert z.min() < -5e-4  # real mesostructure
        xb, yb, zb, _ = heightfield(m, texels_per_mm=2.0, half_size=0.07)
        k = (len(xb) - len(x)) // 2
        assert np.array_equal(zb[k:k + len(x), k:k + len(x)], z)  # the ground truth's padded patch
    assert set(np.unique(label)) <= set(range(len(m.bsdfs)))


def test_bad_material_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="known materials"):
        load_material("velvet")
    with pytest.raises(ValueError, match="params.depth: unknown"):
        material_from_dict({"kind": "corduroy", "params": {"depth": 1}, "bsdfs": [{"type": "diffuse"}]}, source="x.yaml")
    with pytest.raises(ValueError, match="x.yaml: bsdfs"):
        material_from_dict({"kind": "woven", "bsdfs": [{"type": "diffuse"}]}, source="x.yaml")


def test_sim_section_is_registered_and_validated():
    cfg = Config.from_dict({"sim": {"render": {"spp": 4}}})
    assert cfg.section("sim")["render"]["spp"] == 4 and cfg.section("sim")["sensor"]["bits"] == 12
    with pytest.raises(ValueError, match="sim.render.spp"):
        Config.from_dict({"sim": {"render": {"spp": 0}}})


def test_variant_choice_is_llvm_when_it_works_and_can_be_forced(monkeypatch):
    monkeypatch.setenv("BTFRIG_MI_BACKEND", "scalar")
    assert pick_variant(spectral=True) == "scalar_spectral"
    monkeypatch.setenv("BTFRIG_MI_BACKEND", "bogus")
    with pytest.raises(ValueError, match="BTFRIG_MI_BACKEND"):
        pick_variant(spectral=False)
    monkeypatch.delenv("BTFRIG_MI_BACKEND")
    assert pick_variant(spectral=False) in ("llvm_ad_rgb", "scalar_rgb")
