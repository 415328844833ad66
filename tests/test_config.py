"""Config loading: schemas, defaults, one-line errors naming file and field, fingerprint, diff."""

import copy
from pathlib import Path

import pytest
import yaml

from btfrig import config as cfgmod
from btfrig.config import Config, ConfigError, Field, ListOf, MapOf, Section, load_config, register_section

ROOT = Path(__file__).resolve().parents[1]

CONFIGS = ["configs/sim-rig.yaml", "configs/koudelka-rig.yaml", "configs/dome-rig.yaml"]


@pytest.fixture
def sim_data():
    with open(ROOT / "configs/sim-rig.yaml") as f:
        return yaml.safe_load(f)


def _err(data, path="configs/x.yaml"):
    with pytest.raises(ConfigError) as e:
        Config.from_dict(data, path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(path + ": ")
    return msg


@pytest.mark.parametrize("path", CONFIGS)
def test_shipped_configs_load_and_simulate(path):
    c = load_config(ROOT / path)
    assert c.path == str(ROOT / path)
    rig = c.section("rig")
    assert all(d["simulate"] and d["port"] is None for d in rig["devices"].values())
    assert c.section("camera")["width"] == 512 and c.section("camera")["height"] == 384


def test_defaults_filled_and_other_kind_fields_dropped():
    c = load_config(ROOT / "configs/sim-rig.yaml")
    rail = c.section("rig")["axes"]["rail"]
    assert rail["home_deg"] == 0.0 and "limits_mm" not in rail and "count" not in rail
    assert c.section("rig")["devices"]["cam"]["timeout_s"] == 0.5
    assert c.section("camera")["distortion"]["k3"] == 0.0
    lamp = load_config(ROOT / "configs/dome-rig.yaml").section("rig")["axes"]["lamp"]
    assert lamp["home_index"] == 0 and "limits_deg" not in lamp


def test_camera_focal_length_puts_plate_at_300_px():
    cam = load_config(ROOT / "configs/sim-rig.yaml").section("camera")
    radius = load_config(ROOT / "configs/sim-rig.yaml").section("rig")["reference"]["rail_radius_m"]
    assert abs(cam["intrinsics"]["fx"] * 0.18 / radius - 300) < 1


def test_out_of_range_message(sim_data):
    sim_data["rig"]["axes"]["tilt"]["limits_deg"] = [-200, 10]
    assert _err(sim_data) == "configs/x.yaml: rig.axes.tilt.limits_deg: value [-200, 10] out of range [-180, 180]"


def test_unknown_key_suggests(sim_data):
    ax = sim_data["rig"]["axes"]["rail"]
    ax["max_sped_deg_s"] = ax.pop("max_speed_deg_s")
    msg = _err(sim_data)
    assert "rig.axes.rail.max_sped_deg_s: unknown key (did you mean 'max_speed_deg_s'?)" in msg


def test_unknown_section_suggests(sim_data):
    sim_data["camra"] = sim_data.pop("camera")
    assert "camra: unknown section (did you mean 'camera'?)" in _err(sim_data)


def test_missing_required_and_missing_device(sim_data):
    d = copy.deepcopy(sim_data)
    del d["rig"]["topology"]
    assert _err(d).endswith("rig.topology: missing required field")
    d = copy.deepcopy(sim_data)
    d["rig"]["axes"]["yaw"]["device"] = "servo"
    assert _err(d).endswith("rig.axes.yaw.device: device 'servo' is not defined in rig.devices "
                            "(did you mean 'servos'?)")
    d = copy.deepcopy(sim_data)
    del d["rig"]["axes"]["rail"]["accel_deg_s2"]
    assert _err(d).endswith("rig.axes.rail.accel_deg_s2: missing required field for a rotary axis")


@pytest.mark.parametrize("edit, expect", [
    (lambda r: r["axes"]["rail"].update(kind="rotory"), "not one of ['rotary', 'linear', 'selector'] "
                                                        "(did you mean 'rotary'?)"),
    (lambda r: r["axes"]["rail"].update(max_speed_deg_s="fast"), "rig.axes.rail.max_speed_deg_s: expected a number"),
    (lambda r: r["axes"]["rail"].update(limits_deg=[10, -10]), "rig.axes.rail.limits_deg: min 10.0 >= max -10.0"),
    (lambda r: r["axes"]["rail"].update(limits_deg=[0, 1, 2]), "rig.axes.rail.limits_deg: expected 2 values"),
    (lambda r: r["axes"]["rail"].update(count=4), "rig.axes.rail.count: not a field of a rotary axis"),
    (lambda r: r["axes"]["rail"].update(home_deg=179), "rig.axes.rail.home_deg: home 179.0 outside limits"),
    (lambda r: r["axes"]["rail"].update(channel=[1]), "rig.axes.rail.channel: expected int or str"),
    (lambda r: r["devices"]["servos"].update(simulate=False), "rig.devices.servos.port: port is null but simulate"),
    (lambda r: r["devices"]["servos"].update(simulate="yes"), "rig.devices.servos.simulate: expected true/false"),
    (lambda r: r.update(topology="dome"), "rig.dome: missing section for topology 'dome'"),
    (lambda r: r.update(dome={}), "rig.dome: section for topology 'dome' given but rig.topology is 'reference'"),
    (lambda r: r["reference"].update(rail_axis="rial"), "rig.reference.rail_axis: axis 'rial' is not defined "
                                                        "in rig.axes (did you mean 'rail'?)"),
    (lambda r: r["axes"].update({"bad name": r["axes"]["rail"]}), "rig.axes.bad name: names must be identifiers"),
    (lambda r: r["holder"].update(rim_half_size_mm=40.0), "rig.holder.rim_half_size_mm: the rim must stand outside"),
    (lambda r: r["holder"].update(rim_thickness_mm=0.0), "rig.holder.rim_thickness_mm: "),
    (lambda r: r.update(min_separation_deg=float("nan")), "rig.min_separation_deg: expected a number, got NaN"),
    (lambda r: r["reference"].update(positioner_axes=["yaw", "yaw", "roll"]),
     "rig.reference: axis 'yaw' used for two roles"),
])
def test_rig_errors(sim_data, edit, expect):
    edit(sim_data["rig"])
    assert expect in _err(sim_data)


def test_camera_sensor_levels_checked(sim_data):
    sim_data["camera"]["sensor"]["white_level"] = 5000
    assert "camera.sensor.white_level: need black_level < white_level <= 2^bit_depth - 1 = 4095" in _err(sim_data)


def test_yaml_errors_name_file_and_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("rig:\n  name: [unclosed\n")
    with pytest.raises(ConfigError, match=rf"^{p}: line \d+: YAML syntax error"):
        load_config(p)
    p.write_text("rig:\n  name: a\n  name: b\n")
    with pytest.raises(ConfigError, match=rf"^{p}: line 3: duplicate key 'name'$"):
        load_config(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_exponent_without_dot_is_a_float(tmp_path, sim_data):
    text = yaml.safe_dump(sim_data).replace("exposure_range_s:\n  - 0.0001", "exposure_range_s:\n  - 1e-4")
    assert "1e-4" in text
    p = tmp_path / "c.yaml"
    p.write_text(text)
    assert load_config(p).section("camera")["exposure_range_s"][0] == 1e-4


def test_fingerprint_diff_and_yaml_roundtrip(sim_data):
    a = Config.from_dict(sim_data)
    b_data = copy.deepcopy(sim_data)
    b_data["rig"]["axes"]["rail"]["max_speed_deg_s"] = 10.0
    b_data["camera"]["width"] = 640
    b = Config.from_dict(b_data)
    assert a.fingerprint() != b.fingerprint() and len(a.fingerprint()) == 64
    assert a.diff(b) == ["rig.axes.rail.max_speed_deg_s", "camera.width"]
    assert a.diff(a) == []
    again = Config.from_dict(yaml.safe_load(a.to_yaml()))
    assert again.fingerprint() == a.fingerprint() and again.data == a.data
    assert Config.from_dict(sim_data).fingerprint() == a.fingerprint()  # deterministic


def test_section_missing(sim_data):
    del sim_data["camera"]
    c = Config.from_dict(sim_data, "c.yaml")
    assert "camera" in c.data  # registered and all-default: filled in
    with pytest.raises(ConfigError, match="^c.yaml: nothing: section missing$"):
        c.section("nothing")


def test_unregistered_known_section_passes_through(monkeypatch, sim_data):
    monkeypatch.delitem(cfgmod._SECTIONS, "compress", raising=False)
    monkeypatch.setattr(cfgmod, "SCHEMA_MODULES", ["btfrig.rig.schema"])
    sim_data["compress"] = {"anything": [1, 2], "goes": {"x": None}}
    c = Config.from_dict(sim_data)
    assert c.section("compress") == {"anything": [1, 2], "goes": {"x": None}}


def test_a_listed_schema_module_that_does_not_exist_is_an_error(monkeypatch):
    monkeypatch.setattr(cfgmod, "SCHEMA_MODULES", ["btfrig.rig.schema", "btfrig.not_written_yet.schema"])
    with pytest.raises(ModuleNotFoundError, match="btfrig.not_written_yet"):
        Config.from_dict({})


def test_schema_module_import_errors_are_not_hidden(monkeypatch, tmp_path):
    (tmp_path / "brokenschema_mod.py").write_text("import a_module_that_does_not_exist\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cfgmod, "SCHEMA_MODULES", ["brokenschema_mod"])
    with pytest.raises(ModuleNotFoundError):
        Config.from_dict({})


def test_custom_schema_mechanism(monkeypatch):
    monkeypatch.setattr(cfgmod, "_SECTIONS", dict(cfgmod._SECTIONS))
    register_section("demo", Section({
        "n": Field(int, default=3, range=(1, None)),
        "mode": Field(str, default="a", choices=("a", "b")),
        "gains": Field(list, default=[1.0], items=float, range=(0.0, 10.0)),
        "seed": Field(int, default=None),
        "opt": Field(dict, default={}),
        "inner": Section({"x": Field(float, default=0.5)}),
        "steps": ListOf(Section({"at": Field(int, required=True)})),
        "targets": MapOf(Section({"kind": Field(str, required=True)})),
    }, check=lambda d, fail: d["n"] != 7 or fail("n", "seven is unlucky")))
    c = Config.from_dict({"demo": {"n": 2, "steps": [{"at": 1}], "targets": {"w": {"kind": "white"}}}})
    assert c.section("demo") == {"n": 2, "mode": "a", "gains": [1.0], "seed": None, "opt": {},
                                 "inner": {"x": 0.5}, "steps": [{"at": 1}], "targets": {"w": {"kind": "white"}}}
    assert Config.from_dict({}).section("demo")["n"] == 3  # absent section: defaults
    for data, msg in [({"n": 0}, "demo.n: value 0 out of range [1, inf]"),
                      ({"n": True}, "demo.n: expected an integer"),
                      ({"n": 7}, "demo.n: seven is unlucky"),
                      ({"gains": [1, 20]}, "demo.gains: value [1, 20] out of range [0.0, 10.0]"),
                      ({"steps": [{}]}, "demo.steps[0].at: missing required field"),
                      ({"steps": {"at": 1}}, "demo.steps: expected a list"),
                      ({"targets": {"w": {"kind": 3}}}, "demo.targets.w.kind: expected a string"),
                      ({"inner": {"x": None}}, "demo.inner.x: must not be null")]:
        with pytest.raises(ConfigError) as e:
            Config.from_dict({"demo": data}, "d.yaml")
        assert str(e.value).startswith(f"d.yaml: {msg}") and "\n" not in str(e.value), data
    with pytest.raises(TypeError):
        Field(tuple)
    with pytest.raises(TypeError):
        register_section("x", {"not": "a section"})


def test_registered_sections_include_rig_and_camera():
    secs = cfgmod.registered_sections()
    assert "rig" in secs and "camera" in secs
