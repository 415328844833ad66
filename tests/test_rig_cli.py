"""``btfrig check CONFIG`` against the simulated rig."""

import copy

import yaml

from btfrig.cli import main
from test_station import CONFIG


def write_config(tmp_path, faults=()):
    data = yaml.safe_load(CONFIG.read_text())
    data["rig"]["devices"] = {k: v for k, v in data["rig"]["devices"].items() if v["type"] != "camera"}
    data.setdefault("sim", {})["faults"] = list(faults)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(copy.deepcopy(data)))
    return path


def test_check_all_ok(tmp_path, capsys):
    rc = main(["check", str(write_config(tmp_path)), "--time-scale", "100"])
    out = capsys.readouterr().out
    assert rc == 0
    lines = out.splitlines()
    assert lines[0].split() == ["device", "model", "firmware", "position", "limits", "error"]
    rows = {ln.split()[0]: ln for ln in lines[2:]}
    assert set(rows) == {"rail", "yaw", "tilt", "roll", "lamp"}
    assert "XM430-W350" in rows["tilt"] and "[-10, 180] deg" in rows["tilt"] and rows["tilt"].endswith("ok")
    assert "1.1h" in rows["rail"] and "off (OFF, 150 W)" in rows["lamp"]


def test_check_fault_exits_nonzero(tmp_path, capsys):
    # the tilt servo overheats on its first command (the ping): the connect fails for it only
    cfg = write_config(tmp_path, [{"device": "servos", "kind": "overheat", "id": 2, "at": 1},
                                  {"device": "lamp", "kind": "missing_reply", "p": 1.0}])
    rc = main(["check", str(cfg)])
    captured = capsys.readouterr()
    assert rc == 1
    rows = {ln.split()[0]: ln for ln in captured.out.splitlines()[2:]}
    assert "hardware error: overheating" in rows["tilt"]
    assert rows["yaw"].endswith("ok") and rows["rail"].endswith("ok")
    assert "no reply to '*IDN?'" in rows["lamp"]
    assert "2 device(s) with errors: tilt, lamp" in captured.err


def test_check_without_ports_is_one_line_error(tmp_path, capsys):
    data = yaml.safe_load(CONFIG.read_text())
    data["rig"]["devices"]["servos"]["simulate"] = False
    data["rig"]["devices"]["servos"]["port"] = "/dev/does-not-exist"
    data["rig"]["devices"] = {k: v for k, v in data["rig"]["devices"].items() if v["type"] != "camera"}
    path = tmp_path / "real.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr()
    rows = {ln.split()[0]: ln for ln in out.out.splitlines()[2:]}
    assert "cannot open /dev/does-not-exist" in rows["yaw"] and rows["rail"].endswith("ok")
